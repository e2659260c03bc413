"""Tests of relgraph_vision.demo: the end-to-end demo on a synthetic pile."""

from __future__ import annotations

import argparse
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

import relgraph
from relgraph_vision import demo as demo_module
from relgraph_vision.cli import main
from relgraph_vision.config import VMRD_CLASSES
from relgraph_vision.datasets import render_scene


class _Oracle(nn.Module):
    """Answers every image with a fixed scene, as RelGraphNet's eval output."""

    def __init__(self, truth: relgraph.Scene, size: int) -> None:
        super().__init__()
        self.config = SimpleNamespace(classes=VMRD_CLASSES, min_size=size)
        self.weight = nn.Parameter(torch.zeros(1))
        self.truth = truth

    def forward(self, images, targets=None):
        objects = self.truth.objects
        grasps = [(i, g) for i, o in enumerate(objects) for g in o.grasps]
        return [
            {
                "boxes": torch.tensor([o.bbox for o in objects], dtype=torch.float32),
                "labels": torch.tensor([VMRD_CLASSES.index(o.label) + 1 for o in objects]),
                "scores": torch.full((len(objects),), 0.99),
                "relations": torch.tensor(self.truth.to_matrix(), dtype=torch.float32),
                "grasps": torch.tensor([[g.x, g.y, g.w, g.h, g.theta] for _, g in grasps]),
                "grasp_scores": torch.ones(len(grasps)),
                "grasp_labels": torch.tensor(
                    [VMRD_CLASSES.index(objects[i].label) + 1 for i, _ in grasps]
                ),
                "grasp_object": torch.tensor([i for i, _ in grasps]),
            }
            for _ in images
        ]


def test_demo_with_a_perfect_detector_plans_the_ground_truth(tmp_path):
    """With a detector that sees the truth, the plan reaches the tape as the truth's plan does."""
    _, truth = render_scene(0, size=128, require_under="tape")
    result = demo_module.demo(target="tape", seed=0, out=tmp_path, model=_Oracle(truth, 128))
    assert result.image.shape == (128, 128, 3) and result.image.dtype == np.uint8
    labels = [step.label for step in result.plan.steps]
    assert sorted(labels) == sorted(step.label for step in result.truth_plan.steps)
    assert labels[-1] == "tape" and len(labels) >= 2  # the tape lies under something
    for path in result.files.values():
        assert path.stat().st_size > 0


def test_demo_without_the_target_says_to_try_another_seed(tmp_path):
    """A detector that misses the target gives TargetNotFoundError naming what it saw."""
    _, truth = render_scene(0, size=128, require_under="tape")
    others = truth.remove(*[o.id for o in truth.objects if o.label == "tape"])
    with pytest.raises(relgraph.TargetNotFoundError, match="another --seed"):
        demo_module.demo(target="tape", seed=0, out=tmp_path, model=_Oracle(others, 128))


def test_demo_rejects_a_class_the_generator_never_draws(tmp_path):
    """An unknown target is a ValueError listing the drawable classes, before any model load."""
    with pytest.raises(ValueError, match="choose one of .*tape"):
        demo_module.demo(target="elephant", out=tmp_path, model=object())


def test_demo_out_must_be_a_folder(tmp_path):
    """--out naming a file is an error, not an overwrite."""
    (tmp_path / "file").write_text("x")
    _, truth = render_scene(0, size=128, require_under="tape")
    with pytest.raises(NotADirectoryError, match="not a folder"):
        demo_module.demo(out=tmp_path / "file", model=_Oracle(truth, 128))


def test_run_demo_prints_the_plan_and_the_files(tmp_path, monkeypatch, capsys):
    """The CLI body prints the detections, the plan with risks, the truth check and the files."""
    _, truth = render_scene(5, size=128, require_under="tape")
    monkeypatch.setattr("relgraph_vision.io.load_model", lambda path=None: _Oracle(truth, 128))
    parser = argparse.ArgumentParser()
    demo_module.configure_demo(parser)
    args = parser.parse_args(["--seed", "5", "--out", str(tmp_path)])
    assert demo_module.run_demo(args) == 0
    out = capsys.readouterr().out
    assert "plan for tape" in out and "risk" in out and "(the plan picks the same objects)" in out
    assert str(tmp_path / "annotated.png") in out and str(tmp_path / "tree.png") in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["demo", "--target", "elephant"], "not drawn by the synthetic generator"),
        (["demo", "--score-threshold", "2"], "must be in [0, 1]"),
    ],
)
def test_cli_demo_bad_input_exits_2_with_one_line(argv, message, capsys):
    """Bad demo arguments give exit status 2 and one line on stderr."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
