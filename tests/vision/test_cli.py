"""Tests of relgraph_vision.cli and the detect subcommand: exit codes, one-line errors, outputs."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch import nn

from relgraph_vision import cli
from relgraph_vision import io as vio
from relgraph_vision.cli import main


class FakeNet(nn.Module):
    """Stands in for RelGraphNet: a box (0.9) lying on a tape (0.8), whatever the image."""

    def __init__(self):
        super().__init__()
        self.config = SimpleNamespace(classes=["box", "tape"])
        self.weight = nn.Parameter(torch.zeros(1))

    def forward(self, images, targets=None):
        relations = torch.tensor([[[0, 0, 1.0], [0.8, 0.1, 0.1]], [[0.1, 0.8, 0.1], [0, 0, 1.0]]])
        return [
            {
                "boxes": torch.tensor([[4.0, 4, 30, 20], [10, 12, 40, 36]]),
                "labels": torch.tensor([1, 2]),
                "scores": torch.tensor([0.9, 0.8]),
                "relations": relations,
                "grasps": torch.tensor([[16.0, 12, 10, 4, 0]]),
                "grasp_scores": torch.tensor([0.7]),
                "grasp_object": torch.tensor([0]),
            }
            for _ in images
        ]


@pytest.fixture
def image_path(tmp_path):
    path = tmp_path / "pile.png"
    cv2.imwrite(str(path), np.full((48, 64, 3), 90, np.uint8))
    return path


@pytest.fixture
def fake_model(monkeypatch):
    monkeypatch.setattr(vio, "load_model", lambda path=None, device="cpu": FakeNet())


def _one_line_error(capsys, *words):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, err
    return err


def test_module_entry_point_reports_bad_input_in_one_line(tmp_path):
    """`python -m relgraph_vision detect missing.png` exits 2 with one stderr line."""
    missing = tmp_path / "missing.png"
    proc = subprocess.run(
        [sys.executable, "-m", "relgraph_vision", "detect", str(missing)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and str(missing) in proc.stderr, proc.stderr
    assert proc.stdout == ""


def test_help_lists_every_subcommand(capsys):
    """--help exits 0 and names all six subcommands without importing their modules."""
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["no-such-command"], ["no-such-command"]),
        ([], ["missing COMMAND"]),
        (["detect"], ["IMAGE"]),
        (["detect", "x.png", "--bogus"], ["--bogus"]),
        (["detect", "x.png", "--score-threshold", "high"], ["high"]),
    ],
)
def test_usage_errors_are_one_line_exit_2(argv, words, capsys):
    """argparse errors print one line (no usage block) and return 2."""
    assert main(argv) == 2
    _one_line_error(capsys, *words)


def test_unavailable_subcommand_is_a_clear_error(monkeypatch, capsys):
    """A subcommand whose module cannot be imported gives one line naming it, exit 2."""
    monkeypatch.setitem(cli.COMMANDS, "ghost", ("relgraph_vision.no_such_module", "haunts"))
    assert main(["ghost"]) == 2
    _one_line_error(capsys, "'ghost' is not available", "relgraph_vision.no_such_module")
    monkeypatch.setitem(cli.COMMANDS, "ghost", ("relgraph_vision.cli", "haunts"))
    assert main(["ghost"]) == 2
    _one_line_error(capsys, "configure_ghost")


def test_detect_bad_files_exit_2(image_path, tmp_path, capsys):
    """A non-image IMAGE or a corrupt --model file: one line naming the file, exit 2."""
    text = tmp_path / "notes.png"
    text.write_text("hello")
    assert main(["detect", str(text)]) == 2
    _one_line_error(capsys, str(text))
    bad_model = tmp_path / "model.pt"
    bad_model.write_bytes(b"\x00garbage")
    assert main(["detect", str(image_path), "--model", str(bad_model)]) == 2
    _one_line_error(capsys, str(bad_model))


def test_detect_bad_device_exit_2(image_path, fake_model, capsys):
    """An unknown --device is a one-line error naming it."""
    assert main(["detect", str(image_path), "--device", "toaster"]) == 2
    _one_line_error(capsys, "toaster")


def test_detect_without_default_model_explains_training(image_path, tmp_path, monkeypatch, capsys):
    """No --model and no shipped model: exit 2 with the how-to-train hint."""
    monkeypatch.setattr(vio, "DEFAULT_MODEL_PATH", tmp_path / "absent.pt")
    assert main(["detect", str(image_path)]) == 2
    _one_line_error(capsys, "relgraph-vision train")


def test_detect_prints_scene_and_writes_pictures(image_path, tmp_path, fake_model, capsys):
    """detect prints objects and relations and writes the annotated image and the tree."""
    out, tree = tmp_path / "annotated.png", tmp_path / "tree.png"
    assert main(["detect", str(image_path), "--out", str(out), "--tree", str(tree)]) == 0
    stdout = capsys.readouterr().out
    assert "box-0" in stdout and "tape-0" in stdout and "box-0 on tape-0" in stdout
    assert cv2.imread(str(out)).shape == (48, 64, 3)
    assert cv2.imread(str(tree)) is not None


def test_detect_target_json(image_path, fake_model, capsys):
    """--target --json prints the scene and a plan that removes the box before the tape."""
    assert main(["detect", str(image_path), "--target", "tape-0", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert [o["id"] for o in payload["scene"]["objects"]] == ["box-0", "tape-0"]
    assert [s["object_id"] for s in payload["plan"]["steps"]] == ["box-0", "tape-0"]
    assert payload["plan"]["target"] == "tape-0"


def test_detect_unknown_target_and_bad_out_folder(image_path, tmp_path, fake_model, capsys):
    """An unknown --target exits 1 (as `relgraph plan`), a missing --out folder 2; one line each."""
    assert main(["detect", str(image_path), "--target", "unicorn"]) == 1
    _one_line_error(capsys, "unicorn")
    assert main(["detect", str(image_path), "--out", str(tmp_path / "no" / "a.png")]) == 2
    _one_line_error(capsys, "does not exist")


# --- hardening: output paths first, train inputs, the last resort, fuzzed arguments -----------


@pytest.fixture
def counted_model(monkeypatch):
    """A FakeNet loader that counts its calls: a check 'before any work' leaves it at zero."""
    calls = []

    def load(path=None, device="cpu"):
        calls.append(path)
        return FakeNet()

    monkeypatch.setattr(vio, "load_model", load)
    return calls


@pytest.mark.parametrize(
    ("option", "name", "words"),
    [
        ("--out", "annotated.svg", "no writer for '.svg'"),
        ("--tree", "tree", "no writer for a name without an extension"),
        ("--out", "missing/annotated.png", "does not exist"),
        ("--tree", "file.txt/tree.png", "is not a folder"),
        ("--out", ".", "is a folder"),
    ],
)
def test_detect_output_paths_rejected_before_the_model_loads(
    image_path, tmp_path, counted_model, capsys, option, name, words
):
    """An --out/--tree no writer supports, or with no folder to go in: exit 2, nothing loaded."""
    (tmp_path / "file.txt").write_text("x")
    assert main(["detect", str(image_path), option, str(tmp_path / name)]) == 2
    _one_line_error(capsys, option, words)
    assert counted_model == []


def test_eval_json_output_checked_before_the_dataset(tmp_path, capsys):
    """eval --json under a file (not a folder) is refused before the dataset or model is read."""
    (tmp_path / "file.txt").write_text("x")
    argv = [
        "eval",
        "--data",
        str(tmp_path / "no-data"),
        "--json",
        str(tmp_path / "file.txt" / "m.json"),
    ]
    assert main(argv) == 2
    _one_line_error(capsys, "--json", "is not a folder")


@pytest.mark.parametrize("device", ["bogus", "meta", "cuda:7"])
def test_eval_and_train_bad_devices_exit_2(tmp_path, capsys, device):
    """eval and train refuse a bogus, meta or absent --device with one line."""
    if device == "cuda:7" and torch.cuda.device_count() > 7:
        pytest.skip("this machine has a cuda:7")
    assert main(["eval", "--data", str(tmp_path), "--device", device]) == 2
    _one_line_error(capsys, device)
    assert (
        main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "run"), "--device", device])
        == 2
    )
    _one_line_error(capsys, device)


@pytest.mark.parametrize(
    ("content", "words"),
    [
        ("[1, 2]", "expected a JSON object of TrainConfig fields"),
        ('"cpu"', "got str"),
        ("[" * 5000, "not JSON: recursion limit"),
        ('{"lr": ' + "9" * 5000 + "}", "not JSON: number out of range"),
        ("", "empty file"),
    ],
)
def test_train_config_not_an_object_exit_2(tmp_path, capsys, content, words):
    """train --config with a file that is not a JSON object: exit 2, one line naming the file."""
    config = tmp_path / "cfg.json"
    config.write_text(content)
    argv = [
        "train",
        "--data",
        str(tmp_path),
        "--out",
        str(tmp_path / "run"),
        "--config",
        str(config),
    ]
    assert main(argv) == 2
    _one_line_error(capsys, str(config), words)


def _checkpoint_run(tmp_path, name, content):
    run = tmp_path / name
    run.mkdir()
    if isinstance(content, bytes):
        (run / "checkpoint.pt").write_bytes(content)
    else:
        torch.save(content, run / "checkpoint.pt")
    return run


def test_train_resume_bad_checkpoints_exit_2(tmp_path, capsys):
    """--resume from a truncated, foreign, incomplete or ill-typed checkpoint: exit 2, one line."""
    from relgraph_vision import ModelConfig

    whole = {
        "format": "relgraph-vision-checkpoint",
        "model_config": ModelConfig.preset("cpu").model_dump_json(),
        "model": {},
        "optimizer": None,
        "scheduler": None,
        "scaler": {},
        "stage": 1,
        "stage_iteration": 0,
        "iteration": 0,
        "batches": 0,
        "rng": [],
    }
    torch.save(whole, tmp_path / "whole.pt")
    cases = {
        "truncated": ((tmp_path / "whole.pt").read_bytes()[:300], "not a readable checkpoint"),
        "garbage": (b"\x00" * 64, "not a readable checkpoint"),
        "foreign": ({"state_dict": {}}, "not a relgraph-vision training checkpoint"),
        "model-file": (
            {"format": "relgraph-vision-model"},
            "not a relgraph-vision training checkpoint",
        ),
        "list": ([1, 2], "it holds a list"),
        "incomplete": (
            {"format": "relgraph-vision-checkpoint", "model": {}},
            "incomplete checkpoint: no model_config",
        ),
        "ill-typed": ({**whole, "iteration": "3"}, "field 'iteration' must be int"),
        "bad-config": ({**whole, "model_config": '{"backbone": 5}'}, "model config is not valid"),
    }
    for name, (content, words) in cases.items():
        run = _checkpoint_run(tmp_path, name, content)
        argv = ["train", "--data", str(tmp_path), "--out", str(run), "--resume", "--preset", "cpu"]
        assert main(argv) == 2, name
        _one_line_error(capsys, str(run / "checkpoint.pt"), words)


def test_unexpected_exception_exits_70(image_path, monkeypatch, capsys):
    """A bug in any subcommand exits 70 with one line; --debug shows the traceback."""
    from relgraph_vision import api

    def broken(path=None, device="cpu"):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(vio, "load_model", broken)
    monkeypatch.delenv("RELGRAPH_DEBUG", raising=False)
    assert main(["detect", str(image_path)]) == 70
    err = _one_line_error(
        capsys, "internal error (a bug)", "ZeroDivisionError", "--debug", "RELGRAPH_DEBUG=1"
    )
    assert err.startswith("relgraph-vision detect: ")
    for argv in (["--debug", "detect", str(image_path)], ["detect", str(image_path), "--debug"]):
        assert main(argv) == 70
        assert "Traceback (most recent call last)" in capsys.readouterr().err
    assert "RELGRAPH_DEBUG" not in __import__("os").environ  # --debug does not leak
    monkeypatch.setitem(cli.COMMANDS, "ghost", ("relgraph_vision.cli", "haunts"))
    monkeypatch.setattr(cli, "configure_ghost", lambda parser: None, raising=False)
    monkeypatch.setattr(cli, "run_ghost", lambda args: 1 / 0, raising=False)
    assert main(["ghost"]) == 70  # a future subcommand gets the same last resort
    _one_line_error(capsys, "relgraph-vision ghost: internal error (a bug)")
    del api


_VISION_TOKENS = st.sampled_from(
    [
        "detect",
        "eval",
        "train",
        "demo",
        "synth",
        "ablation",
        "IMAGE",
        "WIDE",
        "TEXT",
        "MODEL",
        "DIR",
        "MISSING",
        "--model",
        "--device",
        "cpu",
        "meta",
        "bogus",
        "cuda:7",
        "--out",
        "--tree",
        "PNG",
        "SVG",
        "--json",
        "--target",
        "tape-0",
        "unicorn",
        "--score-threshold",
        "0.5",
        "nan",
        "-1",
        "2",
        "--data",
        "--split",
        "test",
        "--config",
        "LIST",
        "--resume",
        "--preset",
        "vgg16",
        "--seed",
        "--debug",
        "--help",
        "--version",
        "--n",
        "0",
        "",
    ]
)


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argv=st.lists(_VISION_TOKENS | st.text(max_size=6), max_size=6))
def test_fuzz_vision_arguments_give_documented_exit_codes(argv, tmp_path_factory, monkeypatch):
    """Any argument list exits 0, 1 or 2 (never 70 or a raise); a failure is one stderr line.

    Unless ``--debug`` is among the arguments: it prints tracebacks of bad input as well.
    """
    import contextlib
    import io

    root = tmp_path_factory.getbasetemp() / "fuzz-vision"
    root.mkdir(exist_ok=True)
    image = root / "pile.png"
    if not image.exists():
        cv2.imwrite(str(image), np.full((48, 64, 3), 90, np.uint8))
        cv2.imwrite(str(root / "wide.png"), np.zeros((4, 2000, 3), np.uint8))
        (root / "notes.png").write_text("hello")
        (root / "list.json").write_text("[1]")
        (root / "model.pt").write_bytes(b"\x00garbage")
    files = {
        "IMAGE": image,
        "WIDE": root / "wide.png",
        "TEXT": root / "notes.png",
        "MODEL": root / "model.pt",
        "DIR": root,
        "MISSING": root / "missing",
        "PNG": root / "out.png",
        "SVG": root / "out.svg",
        "LIST": root / "list.json",
    }
    argv = [str(files.get(token, token)) for token in argv]
    if "synth" in argv or "demo" in argv:
        argv.append("--help")  # parse only: their real work is seconds long
    monkeypatch.setattr(vio, "load_model", lambda path=None, device="cpu": FakeNet())
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(argv)
    assert status in (0, 1, 2), (argv, err.getvalue())
    if "--debug" not in argv:  # --debug asks for tracebacks, of bad input too
        if status != 0:
            assert err.getvalue().count("\n") == 1, (argv, err.getvalue())
        assert "Traceback" not in err.getvalue()


_INTERRUPT_ON_IMPORT = """
import runpy, sys
class Interrupt:
    def find_spec(self, name, path=None, target=None):
        if name == sys.argv[2]:
            raise KeyboardInterrupt
sys.meta_path.insert(0, Interrupt())
runpy.run_module(sys.argv[1], run_name="__main__", alter_sys=True)
"""


@pytest.mark.parametrize(
    ("package", "module"),
    [("relgraph_vision", "relgraph_vision.cli"), ("relgraph", "relgraph.cli")],
)
def test_ctrl_c_while_the_command_line_loads_is_one_line_and_130(package, module):
    """Ctrl-C while ``python -m`` imports the command line (before main runs) exits 130 with
    one line, not a traceback."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    result = subprocess.run(
        [sys.executable, "-c", _INTERRUPT_ON_IMPORT, package, module],
        capture_output=True,
        text=True,
        cwd=root,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
        timeout=120,
    )
    assert result.returncode == 130, result.stderr
    assert result.stderr == f"{package.replace('_', '-')}: interrupted\n"
