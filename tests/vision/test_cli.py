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


def test_docstring_examples_run():
    """The Examples in relgraph_vision.cli's docstrings pass as doctests."""
    import doctest
    import importlib

    result = doctest.testmod(
        importlib.import_module("relgraph_vision.cli"), optionflags=doctest.ELLIPSIS
    )
    assert result.attempted > 0 and result.failed == 0
