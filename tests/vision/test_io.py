"""Tests of relgraph_vision.io: model-file round trips, fp16 files and every way a file is bad."""

from __future__ import annotations

import collections
import struct

import pytest
import torch

import relgraph
from relgraph_vision import ModelConfig, build_model
from relgraph_vision import io as vio
from relgraph_vision.io import ModelFileError, ModelNotFoundError, load_model, save_model

TINY = {"backbone": "resnet18", "min_size": 64, "max_size": 64, "classes": ("box", "tape", "cup")}


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(ModelConfig(**TINY)).eval()


@pytest.fixture(scope="module")
def saved(model, tmp_path_factory):
    return save_model(model, tmp_path_factory.mktemp("io") / "sub" / "model.pt")


def _outputs(net):
    torch.manual_seed(1)
    images = [torch.rand(3, 64, 80), torch.rand(3, 72, 64)]
    with torch.no_grad():
        return net(images)


def _rewrite(saved, tmp_path, change):
    """A copy of the saved file with ``change(payload)`` applied."""
    payload = torch.load(saved, weights_only=True)
    change(payload)
    path = tmp_path / "changed.pt"
    torch.save(payload, path)
    return path


def test_round_trip_gives_identical_outputs(model, saved):
    """Saving and loading keeps the config, every weight and the exact eval outputs."""
    loaded = load_model(saved)
    assert loaded.config == model.config and not loaded.training
    for (name, a), (_, b) in zip(
        model.state_dict().items(), loaded.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    for a, b in zip(_outputs(model), _outputs(loaded), strict=True):
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]), key


def test_file_holds_version_config_and_classes(saved):
    """The file is a plain dict readable with weights_only, with its format fields."""
    payload = torch.load(saved, weights_only=True)
    assert payload["format"] == vio.FORMAT and payload["format_version"] == vio.FORMAT_VERSION
    assert payload["classes"] == ["box", "tape", "cup"]
    assert ModelConfig.model_validate_json(payload["config"]).backbone == "resnet18"
    assert payload["half"] is False


def test_half_file_is_smaller_and_loads_as_float32(model, saved, tmp_path):
    """half=True stores fp16 weights (about half the bytes); loading casts them back."""
    half = save_model(model, tmp_path / "half.pt", half=True)
    assert half.stat().st_size < 0.6 * saved.stat().st_size
    payload = torch.load(half, weights_only=True)
    assert payload["half"] is True
    assert all(
        t.dtype == torch.float16 for t in payload["state_dict"].values() if t.is_floating_point()
    )
    loaded = load_model(half)
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    for name, p in model.state_dict().items():
        if p.is_floating_point():
            torch.testing.assert_close(loaded.state_dict()[name], p, atol=2e-3, rtol=1e-3)


def test_corrupt_files_raise_model_file_error(saved, tmp_path):
    """Garbage bytes and a truncated model file are ModelFileErrors naming the file."""
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x80\x02not really a pickle" * 10)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(saved.read_bytes()[: saved.stat().st_size // 2])
    for path in (garbage, truncated):
        with pytest.raises(ModelFileError, match="truncated.pt|garbage.pt") as info:
            load_model(path)
        assert str(path) in str(info.value)
        assert isinstance(info.value, (ValueError, relgraph.RelGraphError))


def test_non_checkpoint_files_are_refused(model, tmp_path):
    """A bare state dict, another dict, a list, or a pickled object is not a model file."""
    cases = {
        "state.pt": model.state_dict(),
        "list.pt": [1, 2, 3],
        "object.pt": {"format": vio.FORMAT, "extra": collections.Counter("ab")},
    }
    for name, content in cases.items():
        torch.save(content, tmp_path / name)
        with pytest.raises(ModelFileError, match=name):
            load_model(tmp_path / name)


def test_weights_that_do_not_fit_are_listed(saved, tmp_path):
    """Missing, unexpected and wrongly shaped weights are named in the error."""

    def damage(payload):
        state = payload["state_dict"]
        first, second = list(state)[:2]
        del state[first]
        state["extra.weight"] = torch.zeros(2)
        name = next(k for k, v in state.items() if v.ndim == 4)
        state[name] = torch.zeros(1, 1, 1, 1)

    with pytest.raises(ModelFileError) as info:
        load_model(_rewrite(saved, tmp_path, damage))
    message = str(info.value)
    for words in (
        "changed.pt",
        "1 missing weights",
        "1 unexpected weights: extra.weight",
        "(1, 1, 1, 1)",
    ):
        assert words in message


def test_config_that_does_not_fit_the_weights(saved, tmp_path):
    """Weights saved for three classes under a config of four classes are refused."""

    def four_classes(payload):
        config = ModelConfig.model_validate_json(payload["config"])
        wider = config.model_copy(update={"classes": (*config.classes, "pen")})
        payload["config"] = wider.model_dump_json()
        payload["classes"] = list(wider.classes)

    with pytest.raises(ModelFileError, match="shape mismatches"):
        load_model(_rewrite(saved, tmp_path, four_classes))


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda p: p.update(format_version=99), "version 99"),
        (lambda p: p.update(config='{"backbone": "alexnet"}'), "ModelConfig"),
        (lambda p: p.update(classes=["box"]), "class names"),
        (lambda p: p.pop("state_dict"), "no state_dict"),
    ],
)
def test_bad_header_fields(saved, tmp_path, change, words):
    """A newer format, an invalid config, disagreeing classes or no weights are refused."""
    with pytest.raises(ModelFileError, match=words):
        load_model(_rewrite(saved, tmp_path, change))


def test_missing_paths(tmp_path):
    """A missing file is a ModelNotFoundError (also FileNotFoundError); a folder is refused."""
    with pytest.raises(FileNotFoundError, match="nothing.pt"):
        load_model(tmp_path / "nothing.pt")
    with pytest.raises(ModelFileError, match="folder"):
        load_model(tmp_path)


def test_default_model_absent_says_how_to_train(tmp_path, monkeypatch):
    """load_model() with no default installed names the path and the train command."""
    monkeypatch.setattr(vio, "DEFAULT_MODEL_PATH", tmp_path / "weights" / "default.pt")
    with pytest.raises(ModelNotFoundError) as info:
        load_model()
    assert "relgraph-vision train" in str(info.value)
    assert str(tmp_path / "weights" / "default.pt") in str(info.value)


def test_default_model_present_is_loaded(saved, monkeypatch):
    """load_model() with no path loads the default file when there is one."""
    monkeypatch.setattr(vio, "DEFAULT_MODEL_PATH", saved)
    assert load_model().config.classes == ("box", "tape", "cup")


def test_save_model_refuses_non_networks(tmp_path):
    """Saving something without a ModelConfig is a TypeError naming its type."""
    with pytest.raises(TypeError, match="Linear"):
        save_model(torch.nn.Linear(2, 2), tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()


def test_file_from_before_relation_norm_loads_without_it(model, tmp_path):
    """A file whose config lacks relation_norm (written before it existed) means a head without."""
    old = build_model(ModelConfig(**TINY, relation_norm=False)).eval()
    path = save_model(old, tmp_path / "old.pt")

    def drop(payload):
        import json

        fields = json.loads(payload["config"])
        del fields["relation_norm"]
        payload["config"] = json.dumps(fields)

    loaded = load_model(_rewrite(path, tmp_path, drop))
    assert loaded.config.relation_norm is False
    assert torch.equal(
        loaded.state_dict()["relation_head.fc.0.weight"],
        old.state_dict()["relation_head.fc.0.weight"],
    )


def test_load_weights_strict_and_partial(model, saved, tmp_path):
    """strict copies everything; partial keeps what fits and lists the rest; nothing fitting is refused."""
    target = build_model(ModelConfig(**TINY))
    assert vio.load_weights(target, saved) == []
    reference = model.state_dict()
    assert all(torch.equal(v, reference[k]) for k, v in target.state_dict().items())

    other = build_model(ModelConfig(**{**TINY, "classes": ("box", "tape")}))
    before = {k: v.clone() for k, v in other.state_dict().items()}
    with pytest.raises(ModelFileError, match="shape mismatches"):
        vio.load_weights(other, saved)
    assert all(torch.equal(before[k], v) for k, v in other.state_dict().items())  # untouched
    fresh = vio.load_weights(other, saved, strict=False)
    assert fresh and {k.split(".")[0] for k in fresh} == {"roi_heads", "grasp_head"}
    kept = [k for k in before if k not in fresh]
    assert all(torch.equal(other.state_dict()[k], model.state_dict()[k]) for k in kept)
    assert all(torch.equal(other.state_dict()[k], before[k]) for k in fresh)

    def rename(payload):
        payload["state_dict"] = {"other." + k: v for k, v in payload["state_dict"].items()}

    with pytest.raises(ModelFileError, match="none of its weights"):
        vio.load_weights(target, _rewrite(saved, tmp_path, rename), strict=False)


# --- hardening: damaged bytes, non-finite weights, fields of the wrong type -------------------


def _member_offset(path, name_part):
    """Byte offset of the data of the largest zip member whose name contains ``name_part``."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        info = max(
            (i for i in archive.infolist() if name_part in i.filename), key=lambda i: i.file_size
        )
    with open(path, "rb") as handle:  # the local header's name and extra (padding) lengths
        handle.seek(info.header_offset + 26)
        name_length, extra_length = struct.unpack("<HH", handle.read(4))
    return info.header_offset + 30 + name_length + extra_length, info


def test_flipped_weight_bytes_fail_the_crc(saved, tmp_path):
    """Bytes flipped inside a weight tensor are a ModelFileError naming the damaged member."""
    offset, info = _member_offset(saved, "/data/")
    data = bytearray(saved.read_bytes())
    for k in range(16, 48):
        data[offset + k] ^= 0xFF
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes(bytes(data))
    for load in (load_model, lambda p: vio.load_weights(build_model(ModelConfig(**TINY)), p)):
        with pytest.raises(ModelFileError, match="CRC-32") as caught:
            load(damaged)
        assert str(damaged) in str(caught.value) and info.filename in str(caught.value)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_weights_are_refused(saved, tmp_path, value):
    """A file whose weights hold NaN or infinity (valid CRCs: a diverged run) names the weight."""

    def poison(payload):
        name = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
        payload["state_dict"][name].view(-1)[3] = value

    path = _rewrite(saved, tmp_path, poison)
    with pytest.raises(ModelFileError, match="holds NaN or infinite values") as caught:
        load_model(path)
    assert "weight '" in str(caught.value)


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("classes", 5, "field 'classes' must be a list of str, got an int"),
        ("classes", "box", "field 'classes' must be a list of str, got a str"),
        ("classes", [1, 2], "field 'classes' must be a list of str"),
        ("config", 5, "field 'config' must be a JSON str"),
        ("config", "[" * 5000, "its config does not fit"),
        ("half", "yes", "field 'half' must be a bool"),
        ("format_version", True, "field 'format_version' must be a positive int"),
        ("format_version", 0, "field 'format_version' must be a positive int"),
        ("format_version", "1", "field 'format_version' must be a positive int"),
        ("state_dict", [1], "field 'state_dict' is not a dict of named tensors"),
    ],
)
def test_metadata_of_the_wrong_type_names_the_field(saved, tmp_path, field, value, words):
    """Each header field of the wrong type is a ModelFileError that names the field."""
    path = _rewrite(saved, tmp_path, lambda payload: payload.__setitem__(field, value))
    with pytest.raises(ModelFileError, match=words):
        load_model(path)


def test_shipped_default_model_passes_every_check():
    """The shipped default.pt (written before the checks existed) passes CRC and finite checks."""
    if not vio.DEFAULT_MODEL_PATH.exists():
        pytest.skip("no default model installed")
    vio.check_crc(vio.DEFAULT_MODEL_PATH)
    payload = vio._read(vio.DEFAULT_MODEL_PATH)
    assert payload["format_version"] == 1 and payload["state_dict"]


def test_save_model_refuses_a_write_protected_file_and_keeps_modes(model, tmp_path):
    """A model file with no write bit is refused (root too) and left as it was; a file that may
    be replaced keeps its permission bits, and no temporary file is left behind."""
    from relgraph.guard import InputError

    frozen = tmp_path / "frozen.pt"
    frozen.write_bytes(b"precious")
    frozen.chmod(0o444)
    with pytest.raises(InputError, match="frozen.pt: the file is not writable"):
        save_model(model, frozen)
    assert frozen.read_bytes() == b"precious"
    shared = tmp_path / "shared.pt"
    shared.write_bytes(b"old")
    shared.chmod(0o664)
    save_model(model, shared)
    assert (shared.stat().st_mode & 0o777) == 0o664 and load_model(shared).config == model.config
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frozen.pt", "shared.pt"]
    frozen.chmod(0o644)


def test_file_of_python_objects_is_refused_without_torchs_unsafe_advice(tmp_path):
    """A pickle holding Python objects is a ModelFileError that does not repeat torch's advice
    to load with weights_only=False (which would run code from the file)."""
    path = tmp_path / "pickled.pt"
    torch.save({"config": collections.OrderedDict, "obj": object()}, path)
    with pytest.raises(ModelFileError, match="Python objects other than tensors") as info:
        load_model(path)
    assert "weights_only" not in str(info.value) and "\n" not in str(info.value)
