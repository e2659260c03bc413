"""Tests of relgraph_vision.train: two-stage runs, exact resume, torchrun DDP, CLI and ablation."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

pytest.importorskip("torchvision")

from relgraph_vision import train as train_module  # noqa: E402
from relgraph_vision.commands.train import config_from_args, configure_train  # noqa: E402
from relgraph_vision.config import ModelConfig, build_model  # noqa: E402
from relgraph_vision.datasets import generate_synthetic  # noqa: E402
from relgraph_vision.io import load_weights  # noqa: E402
from relgraph_vision.train import (  # noqa: E402
    TrainConfig,
    ablation,
    format_ablation,
    train,
)
from relgraph_vision.train import _utils as tu  # noqa: E402
from relgraph_vision.train import config as config_module  # noqa: E402
from relgraph_vision.train import trainer as trainer_module  # noqa: E402

TINY_MODEL = ModelConfig.preset("cpu", min_size=64, max_size=96)
DETECTOR = ("backbone.", "rpn.", "roi_heads.")
HEADS = ("msfa.", "grasp_head.", "relation_head.")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four 96 px synthetic scenes: three to train on, one held out."""
    root = tmp_path_factory.mktemp("synth") / "data"
    return generate_synthetic(root, 4, seed=0, size=96, test_fraction=0.25, progress=False)


@pytest.fixture(scope="module")
def config(data_dir: Path) -> TrainConfig:
    """Two iterations of each stage of a tiny model, one thread, an evaluation every 3."""
    return TrainConfig.preset(
        "cpu",
        data=data_dir,
        model=TINY_MODEL,
        stage1_iters=2,
        stage2_iters=2,
        eval_every=3,
        eval_max_images=1,
        log_every=1,
        checkpoint_every=100,
        progress=False,
        threads=1,
    )


@pytest.fixture(scope="module")
def full_run(tmp_path_factory: pytest.TempPathFactory, config: TrainConfig):
    """An uninterrupted run: its directory and train()'s result."""
    out = tmp_path_factory.mktemp("full") / "run"
    return out, train(config, out)


@pytest.fixture(scope="module")
def chunked_run(tmp_path_factory: pytest.TempPathFactory, config: TrainConfig):
    """The same run in three calls: a zero time limit, until the stage boundary, the rest."""
    out = tmp_path_factory.mktemp("chunked") / "run"
    first = train(config, out, time_limit=0.0)
    second = train(config, out, resume=True, until=2)
    boundary = torch.load(out / "checkpoint.pt", weights_only=True)["model"]
    third = train(config, out, resume=True)
    return out, (first, second, third), boundary


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def _comparable(records: list[dict]) -> list[dict]:
    """metrics.jsonl records without their timings."""
    out = []
    for record in records:
        record = {k: v for k, v in record.items() if k != "s_per_iter"}
        if "metrics" in record:
            record["metrics"] = {k: v for k, v in record["metrics"].items() if k != "ms_per_image"}
        out.append(record)
    return out


def test_gpu_presets_share_the_paper_schedule() -> None:
    """vgg16 and resnet101 train on one schedule, the paper's; only their models differ."""
    presets = train_module.PRESETS
    assert presets["vgg16"] == presets["resnet101"] == train_module.PAPER_SCHEDULE
    vgg = TrainConfig.preset("vgg16", data="d").model_dump(exclude={"model"})
    assert vgg == TrainConfig.preset("resnet101", data="d").model_dump(exclude={"model"})
    assert (vgg["batch_size"], vgg["stage1_iters"], vgg["stage2_iters"]) == (8, 52900, 105800)


def test_run_writes_its_files(full_run) -> None:
    """A tiny two-stage run writes config, checkpoint, metrics log, curves and a loadable model."""
    out, result = full_run
    assert result["finished"] and result["iteration"] == 4 and result["stage"] == 2
    assert {p.name for p in out.iterdir()} >= {
        "config.json",
        "checkpoint.pt",
        "metrics.jsonl",
        "curves.png",
        "model.pt",
    }
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = TrainConfig.model_validate_json((out / "config.json").read_text())
    assert saved.model == TINY_MODEL and saved.stage1_iters == 2
    records = tu.read_jsonl(out / "metrics.jsonl")
    train_records = [r for r in records if r["kind"] == "train"]
    assert [(r["iteration"], r["stage"]) for r in train_records] == [(1, 1), (2, 1), (3, 2), (4, 2)]
    assert set(train_records[0]["losses"]) == set(train_module.DETECTOR_LOSSES)
    assert set(train_records[-1]["losses"]) == set(train_module.HEAD_LOSSES)
    # every 3 iterations and at the end of each stage
    assert [r["iteration"] for r in records if r["kind"] == "eval"] == [2, 3, 4]
    assert 0.0 <= result["metrics"]["mAP"] <= 1.0

    from relgraph_vision.io import load_model

    model = load_model(out / "model.pt")
    assert model.config == TINY_MODEL
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert (ckpt["stage"], ckpt["stage_iteration"], ckpt["iteration"]) == (2, 2, 4)
    assert {"optimizer", "scheduler", "rng", "batches"} <= set(ckpt)


def test_resume_continues_exactly(full_run, chunked_run) -> None:
    """Stopping and resuming twice gives the same weights and log as an uninterrupted run."""
    full_out, _ = full_run
    out, (first, second, third), _ = chunked_run
    assert (first["iteration"], first["finished"]) == (1, False)
    assert (second["iteration"], second["stage"], second["finished"]) == (2, 1, False)
    assert (third["iteration"], third["finished"]) == (4, True)
    full, chunked = _weights(full_out / "model.pt"), _weights(out / "model.pt")
    assert full.keys() == chunked.keys()
    assert all(torch.equal(full[k], chunked[k]) for k in full)
    assert _comparable(tu.read_jsonl(out / "metrics.jsonl")) == _comparable(
        tu.read_jsonl(full_out / "metrics.jsonl")
    )


def test_stages_train_only_their_modules(config: TrainConfig, chunked_run) -> None:
    """Stage 1 leaves the heads at their initial weights; stage 2 leaves backbone and detector."""
    out, _, boundary = chunked_run
    tu.seed_everything(config.seed)
    initial = build_model(TINY_MODEL).state_dict()
    final = _weights(out / "model.pt")

    def same(a, b, prefixes):
        names = [k for k in a if k.startswith(prefixes) and a[k].is_floating_point()]
        assert names
        return [k for k in names if not torch.equal(a[k], b[k])]

    assert same(initial, boundary, HEADS) == []
    assert same(initial, boundary, DETECTOR)  # stage 1 changed the detector
    assert same(boundary, final, DETECTOR) == []
    assert same(boundary, final, HEADS)  # stage 2 changed the heads


def test_init_fine_tunes_from_a_model_file(full_run, config: TrainConfig, tmp_path: Path) -> None:
    """init starts from a model file: stage 2 alone (AdamW) keeps its detector, changes heads."""
    out, _ = full_run
    start = _weights(out / "model.pt")
    tuned = config.model_copy(
        update={
            "init": str(out / "model.pt"),
            "stage1_iters": 0,
            "stage2_iters": 2,
            "stage2_optimizer": "adamw",
            "stage2_lr": 1e-2,
            "eval_every": 0,
        }
    )
    result = train(tuned, tmp_path / "tuned")
    final = _weights(tmp_path / "tuned" / "model.pt")
    assert result["finished"] and result["iteration"] == 2
    detector = [k for k in start if k.startswith(DETECTOR)]
    assert all(torch.equal(start[k], final[k]) for k in detector)
    assert any(not torch.equal(start[k], final[k]) for k in start if k.startswith(HEADS))
    init = [r for r in tu.read_jsonl(tmp_path / "tuned" / "metrics.jsonl") if r["kind"] == "init"]
    assert init == [{"kind": "init", "iteration": 0, "from": str(out / "model.pt"), "fresh": []}]

    # a narrower relation FC layer: its weights start fresh and are listed
    hidden = TINY_MODEL.relation_hidden // 2
    other = tuned.model_copy(
        update={
            "model": TINY_MODEL.model_copy(update={"relation_hidden": hidden}),
            "stage2_iters": 1,
        }
    )
    train(other, tmp_path / "other")
    (record,) = [
        r for r in tu.read_jsonl(tmp_path / "other" / "metrics.jsonl") if r["kind"] == "init"
    ]
    assert set(record["fresh"]) == {
        "relation_head.fc.0.weight",
        "relation_head.fc.0.bias",
        "relation_head.fc.2.weight",
    }


def test_trainable_backbone_layers_freezes_the_shallow_stages(
    full_run, config: TrainConfig, tmp_path: Path
) -> None:
    """Stage 1 with trainable_backbone_layers=k changes only the backbone's last k stages
    (0: none, so the heads' features stay); more layers than stages is refused by name."""
    out, _ = full_run
    start = _weights(out / "model.pt")
    stages = ("stem", "layer1", "layer2", "layer3")

    def changed(run: Path) -> set[str]:
        """The backbone stages whose weights the run changed."""
        final = _weights(run / "model.pt")
        backbone = [k for k in start if k.startswith("backbone.")]
        return {k.split(".")[2] for k in backbone if not torch.equal(start[k], final[k])}

    for layers, trained in ((0, set()), (1, {"layer3"})):
        tuned = config.model_copy(
            update={
                "init": str(out / "model.pt"),
                "stage1_iters": 2,
                "stage2_iters": 0,
                "eval_every": 0,
                "trainable_backbone_layers": layers,
            }
        )
        run = tmp_path / f"layers{layers}"
        train(tuned, run)
        assert changed(run) == trained
        final = _weights(run / "model.pt")
        assert any(not torch.equal(start[k], final[k]) for k in start if k.startswith("rpn."))
        heads = [k for k in start if k.startswith(HEADS)]
        assert all(torch.equal(start[k], final[k]) for k in heads)
    assert set(stages) == {k.split(".")[2] for k in start if k.startswith("backbone.")}

    too_many = config.model_copy(update={"trainable_backbone_layers": 5, "eval_every": 0})
    with pytest.raises(ValueError, match="trainable_backbone_layers is 5, but the backbone has 4"):
        train(too_many, tmp_path / "too-many")
    with pytest.raises(ValueError, match="trainable_backbone_layers"):
        TrainConfig.preset("cpu", data="d", trainable_backbone_layers=-1)
    args = _train_args(["--data", "d", "--out", "o", "--trainable-backbone-layers", "0"])
    assert config_from_args(args).trainable_backbone_layers == 0


def test_joint_stage_trains_everything_and_resumes_exactly(full_run, config, tmp_path) -> None:
    """Stage 3 trains detector and heads on all losses; a run stopped at stage 2's end resumes."""
    out, _ = full_run
    joint = config.model_copy(
        update={
            "init": str(out / "model.pt"),
            "stage1_iters": 0,
            "stage2_iters": 1,
            "stage3_iters": 2,
            "stage3_lr": 1e-3,
            "eval_every": 0,
        }
    )
    whole = train(joint, tmp_path / "whole")
    assert whole["finished"] and (whole["iteration"], whole["stage"]) == (3, 3)
    assert set(whole["seconds_per_iter"]) == {2, 3}
    records = [r for r in tu.read_jsonl(tmp_path / "whole" / "metrics.jsonl")]
    train_records = [r for r in records if r["kind"] == "train"]
    assert [r["stage"] for r in train_records] == [2, 3, 3]
    paper_losses = set(config_module.STAGE_LOSSES[3]) - set(config_module.MASK_LOSSES)
    assert set(train_records[-1]["losses"]) == paper_losses  # a model without mask branch
    assert train_records[-1]["lr"] == 1e-3
    assert [r["stage"] for r in records if r["kind"] == "eval"] == [2, 3]

    start, final = _weights(out / "model.pt"), _weights(tmp_path / "whole" / "model.pt")
    for prefixes in (DETECTOR, HEADS):
        assert any(not torch.equal(start[k], final[k]) for k in start if k.startswith(prefixes))

    # stopped at the end of stage 2, the resumed run starts stage 3 and ends where one run does
    first = train(joint, tmp_path / "chunked", until=1)
    assert (first["finished"], first["stage"], first["model"]) == (False, 2, None)
    second = train(joint, tmp_path / "chunked", resume=True)
    assert second["finished"] and second["iteration"] == 3
    chunked = _weights(tmp_path / "chunked" / "model.pt")
    assert all(torch.equal(final[k], chunked[k]) for k in final)


def test_stage_optimizers() -> None:
    """Stage 2 may use another optimizer and learning rate; None falls back to stage 1's."""
    params = [torch.nn.Parameter(torch.zeros(2))]
    base = TrainConfig(data="d", lr=0.1)
    assert isinstance(trainer_module.make_optimizer(params, 2, base), torch.optim.SGD)
    mixed = base.model_copy(update={"stage2_optimizer": "adamw", "stage2_lr": 1e-3})
    first, second = (
        trainer_module.make_optimizer(params, 1, mixed),
        trainer_module.make_optimizer(params, 2, mixed),
    )
    assert isinstance(first, torch.optim.SGD) and first.param_groups[0]["lr"] == 0.1
    assert isinstance(second, torch.optim.AdamW) and second.param_groups[0]["lr"] == 1e-3
    # stage 3 takes stage 2's optimizer, and its own lr when given
    joint = trainer_module.make_optimizer(params, 3, mixed)
    assert isinstance(joint, torch.optim.AdamW) and joint.param_groups[0]["lr"] == 1e-3
    own = trainer_module.make_optimizer(params, 3, mixed.model_copy(update={"stage3_lr": 1e-4}))
    assert own.param_groups[0]["lr"] == 1e-4
    assert trainer_module.make_optimizer(params, 3, base).param_groups[0]["lr"] == 0.1
    with pytest.raises(ValueError, match="optimizer"):
        TrainConfig(data="d", optimizer="adam")


def test_existing_run_is_not_overwritten(full_run, config: TrainConfig) -> None:
    """Training into a run directory without resume raises FileExistsError."""
    out, _ = full_run
    with pytest.raises(FileExistsError, match="resume"):
        train(config, out)


def test_finished_run_without_its_checkpoint_is_not_overwritten(full_run, config, tmp_path):
    """A finished run whose checkpoint.pt was deleted (it is large) is refused, naming the files
    found, and keeps every file (its metrics.jsonl was once deleted, model.pt rewritten)."""
    out, _ = full_run
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    (copy / "checkpoint.pt").unlink()
    before = {p.name: p.read_bytes() for p in copy.iterdir()}
    with pytest.raises(FileExistsError, match=r"already holds a run \(config.json, .*model.pt"):
        train(config, copy)
    assert {p.name: p.read_bytes() for p in copy.iterdir()} == before


def test_a_resumed_run_follows_a_new_lr_step(config: TrainConfig, tmp_path: Path) -> None:
    """Resumed with another lr_step, the learning rate drops where the new one says (the
    scheduler's saved state used to keep the old step size)."""
    first = config.model_copy(update={"stage1_iters": 4, "stage2_iters": 0, "eval_every": 0})
    train(first, tmp_path / "run", until=2)
    train(first.model_copy(update={"lr_step": 3}), tmp_path / "run", resume=True)
    records = tu.read_jsonl(tmp_path / "run" / "metrics.jsonl")
    lrs = {r["iteration"]: r["lr"] for r in records if r["kind"] == "train"}
    assert lrs[2] == lrs[3] == config.lr and lrs[4] == pytest.approx(config.lr / 10)


def test_a_run_trains_on_several_folders_as_one(
    config: TrainConfig, data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """data=(a, b): the run reads both folders' trainval to train and both test splits to
    evaluate, and its config.json keeps both; one folder in a list is that folder."""
    other = generate_synthetic(tmp_path / "other", 2, seed=5, size=96, progress=False)
    import relgraph_vision.datasets as datasets

    read = []
    real = datasets.VMRD

    def spy(root, *args, **kwargs):
        read.append((tuple(map(str, root)), kwargs.get("split", args[0] if args else None)))
        return real(root, *args, **kwargs)

    monkeypatch.setattr(datasets, "VMRD", spy)
    both = config.model_copy(update={"data": (str(data_dir), str(other))})
    both = TrainConfig.model_validate(both.model_dump())
    update = {"stage1_iters": 1, "stage2_iters": 0, "eval_every": 0}
    train(both.model_copy(update=update), tmp_path / "run")
    folders = (str(data_dir), str(other))
    assert read == [(folders, "trainval"), (folders, "test")]
    saved = TrainConfig.model_validate_json((tmp_path / "run" / "config.json").read_text())
    assert saved.data == folders and saved.data_folders == folders
    assert TrainConfig.preset("cpu", data=[data_dir]).data == str(data_dir)
    for bad, message in (([], "no dataset folder"), (["d", "d"], "given twice: d")):
        with pytest.raises(ValueError, match=message):
            TrainConfig.preset("cpu", data=bad)
    args = _train_args(["--data", "a", "--data", "b", "--out", "o"])
    assert config_from_args(args).data == ("a", "b")
    assert config_from_args(_train_args(["--data", "a", "--out", "o"])).data == "a"


def test_torn_last_metrics_line_is_dropped_on_resume(config, tmp_path):
    """A half-written last line of metrics.jsonl (a crash, a full disk) is dropped with a
    warning naming the file, and the run resumes from its checkpoint."""
    out = tmp_path / "run"
    train(config, out, until=1)
    with (out / "metrics.jsonl").open("a", encoding="utf-8") as fh:
        fh.write('{"kind": "train", "iteration": 2, "loss": 0.')
    with pytest.warns(UserWarning, match=r"metrics.jsonl: dropped its last line"):
        result = train(config, out, resume=True, until=2)
    assert result["iteration"] == 2
    records = tu.read_jsonl(out / "metrics.jsonl")  # whole again: no warning, no error
    assert [r["iteration"] for r in records if r["kind"] == "train"] == [1, 2]


def test_bad_metrics_line_before_the_end_names_file_and_line(tmp_path):
    """A bad line that is not the last is not a torn append: a ValueError naming file and line."""
    log = tmp_path / "metrics.jsonl"
    log.write_text('{"iteration": 1}\nnot json\n{"iteration": 2}\n')
    with pytest.raises(ValueError, match=r"metrics.jsonl: line 2 is not a JSON record"):
        tu.read_jsonl(log)


def test_ablation_without_resume_refuses_an_existing_ablation(config, tmp_path):
    """ablation into a folder that holds a trained variant, without resume, is refused before
    any training (it once skipped training and printed Table I from the old files)."""
    out = tmp_path / "abl"
    (out / "baseline").mkdir(parents=True)
    (out / "baseline" / "model.pt").write_bytes(b"old")
    with pytest.raises(FileExistsError, match=r"already holds an ablation \(baseline\)"):
        ablation(config, out)
    assert sorted(p.name for p in out.iterdir()) == ["baseline"]


def test_resume_needs_a_checkpoint(tmp_path: Path, config: TrainConfig) -> None:
    """Resuming where no checkpoint exists raises FileNotFoundError naming the path."""
    with pytest.raises(FileNotFoundError, match="checkpoint.pt"):
        train(config, tmp_path / "empty", resume=True)


def test_resume_rejects_another_model(full_run, config: TrainConfig) -> None:
    """Resuming with a different model config raises ValueError naming the changed field."""
    out, _ = full_run
    other = config.model_copy(update={"model": TINY_MODEL.model_copy(update={"msfa": False})})
    with pytest.raises(ValueError, match="msfa"):
        train(other, out, resume=True)


def test_sampler_resumes_mid_epoch() -> None:
    """A sampler started at position k yields the tail of the same epoch, with the same seeds."""
    data = list(range(10))
    full = tu.ResumableSampler(data, num_replicas=2, rank=1, seed=3)
    full.set_position(4, 0)
    tail = tu.ResumableSampler(data, num_replicas=2, rank=1, seed=3)
    tail.set_position(4, 2)
    assert list(tail) == list(full)[2:] and len(tail) == 3
    other = tu.ResumableSampler(data, num_replicas=2, rank=0, seed=3)
    other.set_position(4, 0)
    assert {i for i, _ in full} | {i for i, _ in other} == set(data)


def test_batch_stream_starts_at_any_batch() -> None:
    """The batch stream started at batch b continues exactly as the stream from batch 0."""
    data = tu.SeededDataset(list(range(7)))
    sampler = tu.ResumableSampler(data, num_replicas=1, rank=0, seed=0)
    loader = torch.utils.data.DataLoader(data, batch_size=2, sampler=sampler, drop_last=True)
    stream = tu.BatchStream(loader, sampler)
    assert stream.batches_per_epoch == 3
    whole = [b.tolist() for b, _ in zip(stream(0), range(8), strict=False)]
    resumed = [b.tolist() for b, _ in zip(stream(5), range(3), strict=False)]
    assert resumed == whole[5:8]
    assert len(set(sum(whole[:3], []))) == 6  # an epoch draws each sample at most once


def test_seeded_dataset_is_repeatable_and_leaves_rng() -> None:
    """A seeded item is the same each time and does not move the global torch RNG."""

    def noisy(image, target):
        return image + torch.rand(1), target

    data = tu.SeededDataset([(torch.zeros(1), {})], noisy)
    torch.manual_seed(0)
    before = torch.get_rng_state()
    a, b = data[(0, 7)][0], data[(0, 7)][0]
    assert torch.equal(a, b) and not torch.equal(a, data[(0, 8)][0])
    assert torch.equal(torch.get_rng_state(), before)


def test_preset_and_validation() -> None:
    """Presets fill the fields; unknown presets and bad values are errors naming them."""
    cpu = TrainConfig.preset("cpu", data="d")
    assert (cpu.model, cpu.batch_size, cpu.lr, cpu.num_workers) == ("cpu", 2, 1e-3, 0)
    assert cpu.resolved_model() == ModelConfig.preset("cpu")
    assert TrainConfig.preset("resnet101", data="d").batch_size == 8
    with pytest.raises(ValueError, match="'tiny'"):
        TrainConfig.preset("tiny", data="d")
    with pytest.raises(ValueError, match="gpu0"):
        TrainConfig(data="d", device="gpu0")
    assert TrainConfig(data=Path("x")).data == "x"


def _train_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure_train(parser)
    return parser.parse_args(argv)


def test_cli_config_resolution(full_run, tmp_path: Path) -> None:
    """Flags override the preset or --config file; --resume alone reuses the run's config.json."""
    out, _ = full_run
    args = _train_args(["--out", str(out), "--resume", "--stage2-iters", "5", "--no-augment"])
    resumed = config_from_args(args, out)
    saved = TrainConfig.model_validate_json((out / "config.json").read_text())
    assert resumed == saved.model_copy(update={"stage2_iters": 5, "augment": False})
    args = _train_args(["--data", "d", "--out", "o", "--preset", "vgg16", "--batch-size", "4"])
    assert config_from_args(args).model_dump() == {
        **TrainConfig.preset("vgg16", data="d").model_dump(),
        "batch_size": 4,
    }
    (tmp_path / "cfg.json").write_text(json.dumps({"data": "d", "lr": 0.01}))
    args = _train_args(["--config", str(tmp_path / "cfg.json"), "--out", "o"])
    assert config_from_args(args).lr == 0.01
    args = _train_args(
        ["--data", "d", "--out", "o", "--preset", "vgg16", "--backbone-weights", "w.pth"]
    )
    assert config_from_args(args).model == ModelConfig.preset("vgg16", weights_path="w.pth")
    with pytest.raises(ValueError, match="--data"):
        config_from_args(_train_args(["--out", "o"]))


def test_cli_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """relgraph-vision train with a missing dataset or a bad value prints one line, exits 2."""
    from relgraph_vision.cli import main

    missing = str(tmp_path / "nowhere")
    assert main(["train", "--data", missing, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "nowhere" in err and len(err.strip().splitlines()) == 1
    assert main(["train", "--data", missing, "--out", "o", "--batch-size", "0"]) == 2
    assert "batch_size" in capsys.readouterr().err


@pytest.mark.slow
def test_torchrun_two_processes_gloo(tmp_path: Path, config: TrainConfig) -> None:
    """Two CPU processes under torchrun (gloo) train one model; only rank 0 writes the files."""
    cfg = tmp_path / "cfg.json"
    cfg.write_text(config.model_copy(update={"eval_every": 0}).model_dump_json())
    out = tmp_path / "run"
    # TMPDIR: torchrun's agent leaves its torchelastic_* folder behind; here pytest removes it
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TMPDIR": str(tmp_path)}
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "relgraph_vision", "train", "--config", str(cfg), "--out", str(out),
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("trained 4 iterations") == 1  # rank 0 alone reports
    records = tu.read_jsonl(out / "metrics.jsonl")
    assert [r["iteration"] for r in records if r["kind"] == "train"] == [1, 2, 3, 4]
    assert (out / "model.pt").exists()
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert len(ckpt["rng"]) == 2  # each rank's random state, for an exact resume


@pytest.mark.slow
def test_ablation_runs_four_variants(tmp_path: Path, config: TrainConfig) -> None:
    """The ablation trains one stage 1 and the four MSFA × intersection stage-2 variants."""
    short = config.model_copy(update={"stage1_iters": 1, "stage2_iters": 1, "eval_every": 0})
    rows = ablation(short, tmp_path / "abl", eval_max_images=1)
    assert [(r["msfa"], r["intersection"]) for r in rows] == [
        (False, False),
        (True, False),
        (False, True),
        (True, True),
    ]
    assert all(0.0 <= r["OR"] <= 1.0 for r in rows)
    # one shared stage 1: every variant has the same detector, its own heads
    weights = [_weights(tmp_path / "abl" / r["variant"] / "model.pt") for r in rows]
    detector = [k for k in weights[0] if k.startswith(DETECTOR)]
    assert all(torch.equal(w[k], weights[0][k]) for w in weights for k in detector)
    tu.seed_everything(config.seed)
    initial = build_model(TINY_MODEL).state_dict()
    assert any(not torch.equal(weights[0][k], initial[k]) for k in detector)  # it was trained
    assert json.loads((tmp_path / "abl" / "ablation.json").read_text()) == rows
    table = format_ablation(rows).splitlines()
    assert len(table) == 5 and table[0].split() == ["MSFA", "Intersection", "mAP", "OR", "OP", "IA"]
    # a second call finds every variant trained and only evaluates
    model = tmp_path / "abl" / "baseline" / "model.pt"
    stamp = model.stat().st_mtime_ns
    again = ablation(short, tmp_path / "abl", resume=True, eval_max_images=1)
    assert [r["OR"] for r in again] == [r["OR"] for r in rows]
    assert model.stat().st_mtime_ns == stamp


@pytest.mark.slow
def test_ablation_inputs_table_trains_three_relation_inputs(tmp_path: Path, config: TrainConfig):
    """table="inputs": one stage 1, then the relation head reading the paper's features, + the
    masks, + masks and depth, each with the mask branch; a dataset without masks is refused
    before any training, and the CLI prints the table."""
    from relgraph_vision.cli import main

    with pytest.raises(ValueError, match="needs visible masks"):
        ablation(config, tmp_path / "none", table="inputs")
    assert not (tmp_path / "none").exists()
    data = _add_masks_and_depth(shutil.copytree(config.data, tmp_path / "rgbd"))
    short = config.model_copy(
        update={"data": str(data), "stage1_iters": 1, "stage2_iters": 1, "eval_every": 0}
    )
    rows = ablation(short, tmp_path / "abl", eval_max_images=1, table="inputs")
    assert [(r["variant"], r["relation_input"], r["mask_head"]) for r in rows] == [
        ("paper", "paper", True),
        ("masks", "masks", True),
        ("masks+depth", "masks+depth", True),
    ]
    weights = [_weights(tmp_path / "abl" / r["variant"] / "model.pt") for r in rows]
    detector = [k for k in weights[0] if k.startswith(DETECTOR)]
    assert all(torch.equal(w[k], weights[0][k]) for w in weights for k in detector)
    assert "relation_head.pair_head.convs.0.weight" not in weights[0]
    assert [w["relation_head.pair_head.convs.0.weight"].shape[1] for w in weights[1:]] == [7, 9]
    table = format_ablation(rows).splitlines()
    assert table[0].split()[:2] == ["Relation", "input"] and table[3].split()[0] == "masks+depth"
    with pytest.raises(ValueError, match="unknown ablation table 'paper'"):
        ablation(short, tmp_path / "x", table="paper")
    argv = ["ablation", "--data", str(data), "--out", str(tmp_path / "abl"), "--resume"]
    assert main([*argv, "--table", "inputs", "--eval-images", "1", "--stage1-iters", "1"]) == 0


def _add_masks_and_depth(root: Path) -> Path:
    """Give every scene of a synthetic dataset masks/ (its boxes, drawn in order) and depth/."""
    import numpy as np

    from relgraph_vision.datasets import VMRD, records

    data = VMRD(root, split="all")
    for i in range(len(data)):
        rec = data.record(i)
        instance = np.zeros((rec.height, rec.width), np.uint16)
        depth = np.full((rec.height, rec.width), 0.8)
        for k, box in enumerate(rec.boxes.tolist()):
            x1, y1, x2, y2 = (int(round(v)) for v in box)
            instance[y1:y2, x1:x2] = k + 1
            depth[y1:y2, x1:x2] -= 0.02
        records.write_masks(root, rec.image_id, instance)
        records.write_depth(root, rec.image_id, depth)
    return root


def test_rgbd_stage2_trains_the_mask_branch_and_pair_network_on_depth(
    full_run, config: TrainConfig, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A cpu-rgbd model initialised from an RGB file: the new parts start fresh, stage 2 trains
    them on the mask and pair losses with the dataset's depth as the model's input, and the
    detector stays as the file had it."""
    import shutil

    from relgraph_vision.model import MASK_LOSS_KEY, PAIR_LOSS_KEY, RelGraphNet

    out, _ = full_run
    data = _add_masks_and_depth(shutil.copytree(config.data, tmp_path / "rgbd"))
    rgbd = TINY_MODEL.model_copy(update={"mask_head": True, "relation_input": "masks+depth"})
    seen: list[list] = []
    forward = RelGraphNet.forward

    def spy(self, images, targets=None, **kwargs):
        if self.training:
            seen.append([d is not None for d in kwargs.get("depths") or [None]])
            assert all("depth" not in t for t in targets)  # an input, not a target
        return forward(self, images, targets, **kwargs)

    monkeypatch.setattr(RelGraphNet, "forward", spy)
    tuned = config.model_copy(
        update={
            "data": str(data),
            "model": rgbd,
            "init": str(out / "model.pt"),
            "stage1_iters": 0,
            "stage2_iters": 2,
            "eval_every": 0,
        }
    )
    result = train(tuned, tmp_path / "run")
    assert result["finished"] and seen and all(all(s) for s in seen)
    records = tu.read_jsonl(tmp_path / "run" / "metrics.jsonl")
    (init,) = [r for r in records if r["kind"] == "init"]
    assert {k.split(".")[0] for k in init["fresh"]} == {"mask_head", "relation_head"}
    assert all(".pair_head." in k for k in init["fresh"] if k.startswith("relation_head"))
    losses = [r["losses"] for r in records if r["kind"] == "train"]
    assert all({MASK_LOSS_KEY, PAIR_LOSS_KEY} <= set(parts) for parts in losses)
    start, final = _weights(out / "model.pt"), _weights(tmp_path / "run" / "model.pt")
    assert all(torch.equal(start[k], final[k]) for k in start if k.startswith(DETECTOR))
    tu.seed_everything(tuned.seed)  # the run's initial network: seeded, built, then init
    initial = build_model(rgbd)
    load_weights(initial, out / "model.pt", strict=False)
    initial = initial.state_dict()
    for part in ("mask_head.", "relation_head.pair_head."):
        assert any(not torch.equal(initial[k], final[k]) for k in initial if k.startswith(part))


def test_rgbd_preset_trains_on_the_cpu_schedule() -> None:
    """TrainConfig's cpu-rgbd preset: the cpu schedule for ModelConfig's cpu-rgbd network."""
    rgbd = TrainConfig.preset("cpu-rgbd", data="d")
    cpu = TrainConfig.preset("cpu", data="d")
    assert rgbd.model_dump(exclude={"model"}) == cpu.model_dump(exclude={"model"})
    assert rgbd.resolved_model() == ModelConfig.preset("cpu-rgbd")
