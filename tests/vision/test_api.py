"""Tests of relgraph_vision.api: image loading, result_to_scene, detect and detect_batch."""

from __future__ import annotations

import re
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from torch import nn

import relgraph
from relgraph_vision import io as vio
from relgraph_vision.api import detect, detect_batch, load_image, result_to_scene

CLASSES = ["box", "tape", "cup"]


def _result(**overrides):
    """A contract-shaped eval result: box-0 (0.9) on tape (0.8), a weak cup (0.3)."""
    relations = np.tile(np.array([0.0, 0.0, 1.0]), (3, 3, 1))
    relations[0, 1] = [0.8, 0.1, 0.1]
    relations[1, 0] = [0.1, 0.8, 0.1]
    result = {
        "boxes": torch.tensor(
            [[10, 10, 60, 50], [30, 30, 90, 70], [0, 0, 20, 20]], dtype=torch.float32
        ),
        "labels": torch.tensor([1, 2, 3]),
        "scores": torch.tensor([0.9, 0.8, 0.3]),
        "relations": torch.tensor(relations, dtype=torch.float32),
        "grasps": torch.tensor(
            [
                [35, 30, 20, 8, 10.0],
                [40, 30, 20, 8, -90.0],
                [60, 50, 10, 5, 0.0],
                [5, 5, 4, 4, 0.0],
                [1, 1, 1, 1, 0.0],
            ]
        ),
        "grasp_scores": torch.tensor([0.6, 0.9, 0.7, 0.8, 0.99]),
        "grasp_labels": torch.tensor([1, 1, 2, 3, 1]),
        "grasp_object": torch.tensor([0, 0, 1, 2, -1]),
    }
    result.update(overrides)
    return result


class FakeNet(nn.Module):
    """Stands in for RelGraphNet: returns the same contract-shaped result for every image."""

    def __init__(self, result):
        super().__init__()
        self.config = SimpleNamespace(classes=list(CLASSES))
        self.weight = nn.Parameter(torch.zeros(1))
        self.result = result
        self.calls = []

    def forward(self, images, targets=None):
        assert not self.training, "detect must run the network in eval mode"
        self.calls.append([(tuple(i.shape), i.dtype, float(i.max())) for i in images])
        return [dict(self.result) for _ in images]


# --- load_image -------------------------------------------------------------------------------


def test_load_image_reads_a_file_as_rgb(tmp_path):
    """A PNG written by OpenCV (BGR) comes back in RGB order."""
    rgb = np.zeros((8, 10, 3), np.uint8)
    rgb[..., 0] = 200  # red
    cv2.imwrite(str(tmp_path / "red.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    loaded = load_image(tmp_path / "red.png")
    assert loaded.shape == (8, 10, 3) and loaded.dtype == np.uint8
    assert (loaded[..., 0] == 200).all() and (loaded[..., 1:] == 0).all()


def test_load_image_converts_grayscale_and_rgba():
    """(H, W), (H, W, 1) and (H, W, 4) arrays become (H, W, 3) RGB."""
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    assert (load_image(gray)[..., 2] == gray).all()
    assert load_image(gray[..., None]).shape == (3, 4, 3)
    rgba = np.dstack([np.full((3, 4), v, np.uint8) for v in (1, 2, 3, 4)])
    assert load_image(rgba)[0, 0].tolist() == [1, 2, 3]


@pytest.mark.parametrize(
    ("image", "error", "words"),
    [
        (np.zeros((4, 4, 3), np.float32), TypeError, "float32"),
        (np.zeros((4, 4, 3), np.int64), TypeError, "int64"),
        (np.zeros((4, 4, 2), np.uint8), ValueError, "(4, 4, 2)"),
        (np.zeros((1, 4, 4, 3), np.uint8), ValueError, "(1, 4, 4, 3)"),
        (np.zeros(5, np.uint8), ValueError, "(5,)"),
        (np.zeros((0, 4, 3), np.uint8), ValueError, "empty"),
        ([[0, 0, 0]], TypeError, "list"),
        (None, TypeError, "NoneType"),
        (torch.zeros(3, 4, 4), TypeError, "Tensor"),
    ],
)
def test_load_image_rejects_bad_arrays(image, error, words):
    """Each bad in-memory input raises the documented error naming what it got."""
    with pytest.raises(error, match=None) as info:
        load_image(image)
    assert words in str(info.value)


def test_load_image_rejects_bad_files(tmp_path):
    """Missing, empty, folder and non-image files raise OSError naming the path."""
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "notes.png").write_text("not an image")
    with pytest.raises(FileNotFoundError, match="nope.png"):
        load_image(tmp_path / "nope.png")
    for name in ("empty.png", "notes.png", ""):
        with pytest.raises(OSError, match=re.escape(str(tmp_path / name)) if name else "folder"):
            load_image(tmp_path / name)


# --- result_to_scene --------------------------------------------------------------------------


def test_result_to_scene_keeps_confident_objects_with_unique_ids():
    """Detections under the threshold are dropped; ids number each label by score."""
    scene = result_to_scene(_result(), CLASSES, 0.5)
    assert scene.ids == ("box-0", "tape-0")
    assert [o.label for o in scene.objects] == ["box", "tape"]
    assert scene.get("box-0").bbox == (10.0, 10.0, 60.0, 50.0)
    assert scene.get("tape-0").score == pytest.approx(0.8)
    assert result_to_scene(_result(), CLASSES, 0.0).ids == ("box-0", "tape-0", "cup-0")


def test_result_to_scene_orders_same_label_by_score():
    """Two boxes: the more confident one is box-0 whatever the model's order."""
    result = _result(labels=torch.tensor([1, 1, 3]), scores=torch.tensor([0.6, 0.95, 0.1]))
    scene = result_to_scene(result, CLASSES)
    assert scene.ids == ("box-0", "box-1")
    assert scene.get("box-0").bbox == (30.0, 30.0, 90.0, 70.0)
    # the pair keeps its meaning after reordering: the 0.6 box (now box-1) is on the other
    assert scene.to_matrix()[1, 0, 0] == pytest.approx(0.8)


def test_result_to_scene_pair_probabilities():
    """Every kept pair gets the model's (on, under, no_rel); plan reads "box on tape"."""
    scene = result_to_scene(_result(), CLASSES)
    np.testing.assert_allclose(scene.to_matrix()[0, 1], [0.8, 0.1, 0.1], atol=1e-6)
    plan = relgraph.plan(scene, target="tape-0")
    assert [s.object_id for s in plan.steps] == ["box-0", "tape-0"]


def test_result_to_scene_attaches_grasps_best_first():
    """Grasps go to their object best first; unattached ones and dropped owners vanish."""
    scene = result_to_scene(_result(), CLASSES)
    box_grasps = scene.get("box-0").grasps
    assert [g.score for g in box_grasps] == pytest.approx([0.9, 0.6])
    assert box_grasps[0].theta == pytest.approx(90.0)  # -90 wrapped into (-90, 90]
    assert len(scene.get("tape-0").grasps) == 1
    assert sum(len(o.grasps) for o in scene.objects) == 3  # cup's and the -1 grasp are gone


def test_result_to_scene_accepts_numpy_and_no_grasps():
    """Plain numpy arrays work, and a result without grasp keys gives grasp-less objects."""
    result = {k: v.numpy() for k, v in _result().items() if not k.startswith("grasp")}
    scene = result_to_scene(result, CLASSES)
    assert scene.ids == ("box-0", "tape-0") and all(o.grasps == () for o in scene.objects)


def test_result_to_scene_empty_result():
    """No detections give an empty scene that plan still accepts."""
    empty = {
        "boxes": torch.zeros(0, 4),
        "labels": torch.zeros(0, dtype=torch.int64),
        "scores": torch.zeros(0),
        "relations": torch.zeros(0, 0, 3),
    }
    scene = result_to_scene(empty, CLASSES)
    assert scene.ids == ()
    assert relgraph.plan(scene).steps == ()


def test_result_to_scene_rejects_bad_results():
    """Missing keys, disagreeing shapes, unknown labels and bad thresholds are ValueErrors."""
    result = _result()
    del result["relations"]
    with pytest.raises(ValueError, match="relations"):
        result_to_scene(result, CLASSES)
    with pytest.raises(ValueError, match="shapes disagree"):
        result_to_scene(_result(scores=torch.tensor([0.9, 0.8])), CLASSES)
    with pytest.raises(ValueError, match="label 4"):
        result_to_scene(_result(labels=torch.tensor([1, 2, 4])), CLASSES)
    with pytest.raises(ValueError, match="label 0"):
        result_to_scene(_result(labels=torch.tensor([0, 2, 3])), CLASSES)
    with pytest.raises(ValueError, match="1.5"):
        result_to_scene(_result(), CLASSES, 1.5)


# --- detect / detect_batch --------------------------------------------------------------------


def test_detect_runs_the_model_in_eval_mode_and_restores_it():
    """detect feeds one float [3, H, W] image in [0, 1] and leaves the model's mode alone."""
    model = FakeNet(_result()).train()
    scene = detect(np.full((40, 50, 3), 255, np.uint8), model)
    assert model.calls == [[((3, 40, 50), torch.float32, 1.0)]]
    assert model.training
    assert isinstance(relgraph.plan(scene, target="tape"), relgraph.Plan)


def test_detect_batch_batches_and_names_the_bad_image(tmp_path):
    """Images go batch_size at a time; a bad one is reported by its index."""
    model = FakeNet(_result())
    scenes = detect_batch([np.zeros((8, 8, 3), np.uint8)] * 3, model, batch_size=2)
    assert len(scenes) == 3 and [len(c) for c in model.calls] == [2, 1]
    with pytest.raises(FileNotFoundError, match=r"images\[1\]: .*missing.png"):
        detect_batch([np.zeros((8, 8), np.uint8), tmp_path / "missing.png"], model)
    with pytest.raises(TypeError, match="sequence of images"):
        detect_batch(np.zeros((8, 8, 3), np.uint8), model)


def test_detect_rejects_bad_arguments():
    """A non-network model and a threshold outside [0, 1] are refused before running."""
    image = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(TypeError, match="str"):
        detect(image, model="model.pt")
    with pytest.raises(ValueError, match="-0.1"):
        detect(image, FakeNet(_result()), score_threshold=-0.1)


def test_detect_without_default_model_says_how_to_train(tmp_path, monkeypatch):
    """model=None with no shipped model raises the helpful error, never random weights."""
    monkeypatch.setattr(vio, "DEFAULT_MODEL_PATH", tmp_path / "default.pt")
    with pytest.raises(vio.ModelFileError, match="relgraph-vision train"):
        detect(np.zeros((8, 8, 3), np.uint8))


def test_detect_on_a_tiny_real_model_gives_a_plannable_scene():
    """A random-weight 64 px network yields a Scene relgraph.plan accepts."""
    from relgraph_vision import ModelConfig, build_model

    torch.manual_seed(0)
    model = build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=64))
    image = np.random.default_rng(0).integers(0, 255, (64, 80, 3), dtype=np.uint8)
    for threshold in (0.5, 0.0):
        scene = detect(image, model, score_threshold=threshold)
        assert isinstance(scene, relgraph.Scene)
        assert len(set(scene.ids)) == len(scene.ids)
        assert isinstance(relgraph.plan(scene), relgraph.Plan)


@pytest.fixture(scope="module")
def tiny_model():
    from relgraph_vision import ModelConfig, build_model

    torch.manual_seed(0)
    return build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=64)).eval()


@pytest.mark.parametrize("shape", [(10000, 10), (10, 10000), (2, 5000), (63, 4096)])
def test_elongated_images_are_refused_before_the_resize(tiny_model, shape):
    """An image the resize would shrink below one pixel is a ValueError, not torch's crash;
    detect's message names no batch index, detect_batch's names the image."""
    image = np.zeros((*shape, 3), np.uint8)
    with pytest.raises(
        ValueError, match=rf"^image of {shape[1]}x{shape[0]} pixels is too elongated"
    ):
        detect(image, tiny_model)
    with pytest.raises(ValueError, match=r"images\[1\]: image of .* too elongated"):
        detect_batch([np.zeros((64, 64, 3), np.uint8), image], tiny_model)


def test_the_most_elongated_image_the_resize_allows_runs(tiny_model):
    """At the limit (64 x 4096 for max_size 64: one pixel tall after the resize) detect runs."""
    assert isinstance(detect(np.zeros((64, 4096, 3), np.uint8), tiny_model), relgraph.Scene)


@pytest.mark.parametrize(
    ("device", "error", "words"),
    [
        ("bogus", ValueError, "not a torch device name"),
        ("", ValueError, "not a torch device name"),
        ("meta", ValueError, "holds no data"),
        ("cuda:7", ValueError, "cuda"),
        (5, TypeError, "must be a str"),
    ],
)
def test_bad_devices_are_refused_before_the_model_moves(tiny_model, device, error, words):
    """Unknown, meta or absent devices raise ValueError/TypeError; the model stays where it was."""
    if device == "cuda:7" and torch.cuda.device_count() > 7:
        pytest.skip("this machine has a cuda:7")
    image = np.zeros((64, 64, 3), np.uint8)
    before = next(tiny_model.parameters()).clone()
    for call in (
        lambda: detect(image, tiny_model, device=device),
        lambda: detect_batch([image], tiny_model, device=device),
        lambda: vio.load_model("unused.pt", device=device),
    ):
        with pytest.raises(error, match=words):
            call()
    weight = next(tiny_model.parameters())
    assert weight.device.type == "cpu" and torch.equal(weight, before)


def test_decoder_chatter_stays_off_stderr(tmp_path, capfd, monkeypatch):
    """libpng's warnings on a damaged PNG do not reach stderr, unless RELGRAPH_DEBUG=1 asks."""
    import struct
    import zlib

    ok, encoded = cv2.imencode(".png", np.full((8, 8, 3), 50, np.uint8))
    data = encoded.tobytes()
    body = b"bad\x00\x00" + zlib.compress(b"x" * 64)  # an iCCP profile libpng finds too short
    chunk = struct.pack(">I", len(body)) + b"iCCP" + body
    chunk += struct.pack(">I", zlib.crc32(b"iCCP" + body) & 0xFFFFFFFF)
    path = tmp_path / "iccp.png"
    path.write_bytes(data[:33] + chunk + data[33:])  # after the IHDR chunk
    monkeypatch.delenv("RELGRAPH_DEBUG", raising=False)
    assert load_image(path).shape == (8, 8, 3)
    assert capfd.readouterr().err == ""
    monkeypatch.setenv("RELGRAPH_DEBUG", "1")
    load_image(path)
    assert "libpng warning" in capfd.readouterr().err
