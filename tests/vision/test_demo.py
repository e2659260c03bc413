"""Tests of relgraph_vision.demo: one closed-loop episode, printed step by step, with pictures."""

from __future__ import annotations

import argparse
import importlib.util

import numpy as np
import pytest

import relgraph
import relgraph_vision.api
from relgraph_vision import demo as demo_module
from relgraph_vision.cli import main
from relgraph_vision.commands import demo as demo_command
from relgraph_vision.sim import FlatWorld, PickResult


@pytest.fixture
def truthful_detect(monkeypatch):
    """detect() answers with the last built world's truth under new ids (a perfect detector)."""
    worlds = []

    def detect(image, model=None, **kwargs):
        truth = worlds[-1].truth()
        return relgraph.Scene.from_matrix(
            [o.label for o in truth.objects],
            truth.to_matrix(),
            ids=[f"d{o.id}" for o in truth.objects],
            scores=[0.9] * len(truth.objects),
            boxes=[o.bbox for o in truth.objects],
        )

    monkeypatch.setattr(relgraph_vision.api, "detect", detect)
    return worlds


def _recording(worlds, constructor):
    def make(*args, **kwargs):
        worlds.append(constructor(*args, **kwargs))
        return worlds[-1]

    make.__name__ = constructor.__name__
    return make


class CollapsingWorld:
    """A box on a tape with a cup beside them; every pick takes the box and knocks the cup."""

    def __init__(self, seed, index=0, *, n_objects=None, mode="stack", under=None, size=320):
        self.scene = relgraph.Scene(
            objects=[
                {"id": "1", "label": "tape", "bbox": (0, 0, 10, 10)},
                {"id": "2", "label": "box", "bbox": (2, 2, 8, 8)},
                {"id": "3", "label": "cup", "bbox": (20, 20, 30, 30)},
            ],
            relations=[{"subject": "2", "object": "1", "kind": "on"}],
        )
        self.closed = False

    def observe(self):
        return np.zeros((64, 64, 3), np.uint8)

    def truth(self):
        return self.scene

    def pick(self, obj):
        return PickResult("2", disturbed=("3",), moved={"1": (0.0004, 1.0), "3": (0.031, 22.0)})

    def close(self):
        self.closed = True


def test_flat_episode_with_a_perfect_detector_retrieves_the_target_safely(
    truthful_detect, tmp_path
):
    """With a perfect detector the closed policy takes what the oracle's plan takes, safely,
    and the strip and the animation are written."""
    result = demo_module.demo(
        world=_recording(truthful_detect, FlatWorld), size=96, out=tmp_path, model=object()
    )
    episode = result.episode
    assert episode.outcome == "target" and episode.success and not episode.collapse
    taken = [s["picked"] for s in episode.steps]
    assert sorted(taken) == sorted(s.object_id for s in result.truth_plan.steps)
    assert len(taken) >= 2 and taken[-1] == episode.target_id  # the tape was covered
    assert result.image.shape == (96, 96, 3)
    assert (tmp_path / "episode.png").stat().st_size > 0
    if importlib.util.find_spec("PIL") is not None:
        from PIL import Image

        with Image.open(tmp_path / "episode.gif") as gif:
            assert gif.n_frames == episode.picks + 1
    report = demo_module.demo_report(result)
    assert any(line.startswith("outcome: target retrieved safely") for line in report)
    assert any("(the same objects)" in line for line in report)


def test_a_pick_that_disturbs_an_object_is_reported_as_a_collapse(truthful_detect, tmp_path):
    """A pick that moves another object ends the episode, and the report names it with how far."""
    result = demo_module.demo(
        world=_recording(truthful_detect, CollapsingWorld),
        out=tmp_path,
        model=object(),
        min_success=0.9,
    )
    assert truthful_detect[-1].closed
    assert result.episode.outcome == "collapse" and not result.episode.success
    report = "\n".join(demo_module.demo_report(result))
    assert "plan to the tape: box [d2] (risk 0.00) -> tape [d1] (risk 0.00)" in report
    assert "success probability 1.00; floor 0.90 met" in report
    assert "MOVED: cup #3 3.1 cm, 22°" in report
    assert "outcome: COLLAPSE at pick 1: taking the box moved cup #3" in report
    assert "the tape was not retrieved" in report
    assert "ground truth: the oracle's plan at the start was box [2] (risk 0.00)" in report


def test_a_target_never_detected_is_said_plainly(monkeypatch, tmp_path):
    """A detector that sees nothing ends the episode with 'target never detected'."""
    monkeypatch.setattr(
        relgraph_vision.api, "detect", lambda image, model=None, **kw: relgraph.Scene(objects=[])
    )
    result = demo_module.demo(world=CollapsingWorld, out=tmp_path, model=object(), gif=False)
    assert result.episode.outcome == "gave_up" and result.episode.picks == 0
    report = demo_module.demo_report(result)
    assert "outcome: target never detected" in report[-3]
    assert list(result.files) == ["strip"]


@pytest.mark.skipif(importlib.util.find_spec("pybullet") is None, reason="needs pybullet")
def test_physics_episode_runs_and_closes_its_world(truthful_detect, tmp_path):
    """A small physics pile: the episode runs to an outcome and every pick reports movements."""
    from relgraph_vision.sim import PhysicsWorld

    result = demo_module.demo(
        world=_recording(truthful_detect, PhysicsWorld), size=96, out=tmp_path, model=object()
    )
    assert result.world == "PhysicsWorld" and result.episode.picks >= 1
    assert result.episode.outcome in ("target", "collapse", "failed_grasps")
    assert truthful_detect[-1]._client is None  # closed: its PyBullet client is gone
    moved = [pick.moved for _, _, pick in result.episode.frames if pick is not None]
    assert all(isinstance(m, dict) for m in moved)


def _flat_demo_args(worlds, monkeypatch, *argv):
    """Parsed ``demo --world flat ...`` arguments, with no model loaded and the flat worlds built
    recorded in ``worlds``."""
    monkeypatch.setattr("relgraph_vision.io.load_model", lambda path=None: object())
    monkeypatch.setattr(
        "relgraph_vision.sim.episodes.world_factory",
        lambda world: ("flat", _recording(worlds, FlatWorld)),
    )
    parser = argparse.ArgumentParser()
    demo_command.configure_demo(parser)
    return parser.parse_args(["--world", "flat", *argv])


def test_run_demo_prints_the_steps_the_outcome_and_the_files(
    truthful_detect, monkeypatch, tmp_path, capsys
):
    """The CLI body prints each step's plan with risks and what moved, the outcome, the truth's
    plan and the files, on the flat world."""
    args = _flat_demo_args(truthful_detect, monkeypatch, "--seed", "2", "--out", str(tmp_path))
    assert demo_command.run_demo(args) == 0
    out = capsys.readouterr().out
    assert out.startswith("flat pile, seed 2:") and "step 1: detected:" in out
    assert "plan to the tape:" in out and "(risk " in out and "nothing else moved" in out
    assert "outcome: target retrieved safely" in out and "ground truth: the oracle's plan" in out
    assert f"wrote {tmp_path / 'episode.png'} (picture strip)" in out


def test_run_demo_takes_the_careful_policy(truthful_detect, monkeypatch, tmp_path, capsys):
    """`demo --policy careful` tells its episode; with a perfect detector it retrieves the tape."""
    args = _flat_demo_args(
        truthful_detect, monkeypatch, "--policy", "careful", "--out", str(tmp_path)
    )
    assert args.score_threshold is None  # the policy's own: 0.05
    assert demo_command.run_demo(args) == 0
    out = capsys.readouterr().out
    assert "policy careful: look, detect, plan, pick (closer looks when unsure)" in out
    assert "outcome: target retrieved safely" in out


def test_demo_rejects_a_class_the_generator_never_draws(tmp_path):
    """An unknown target is a ValueError listing the drawable classes, before any model load."""
    with pytest.raises(ValueError, match="choose one of .*tape"):
        demo_module.demo(target="elephant", out=tmp_path, model=object())


def test_demo_out_must_be_a_folder(tmp_path):
    """--out naming a file is an error, not an overwrite."""
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError, match="not a folder"):
        demo_module.demo(out=tmp_path / "file", world="flat", model=object())


@pytest.mark.parametrize(
    "argv, message",
    [
        (["demo", "--target", "elephant"], "not drawn by the synthetic generator"),
        (["demo", "--score-threshold", "2"], "--score-threshold 2.0: must be in [0, 1]"),
        (["demo", "--min-success", "1.5"], "--min-success 1.5: must be in [0, 1]"),
        (["demo", "--seed", "-1"], "--seed -1: must be 0 or more"),
        (["demo", "--world", "moon"], "invalid choice: 'moon'"),
        (["demo", "--policy", "greedy"], "invalid choice: 'greedy'"),
        (["demo", "--model", "no-such.pt"], "--model no-such.pt: no such file"),
        (["demo", "--out", "{file}"], "exists and is not a folder"),
    ],
)
def test_cli_demo_bad_input_exits_2_with_one_line(argv, message, tmp_path, capsys):
    """Bad demo arguments give exit status 2 and one line on stderr, before any work."""
    (tmp_path / "file").write_text("x")
    argv = [a.replace("{file}", str(tmp_path / "file")) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_cli_demo_physics_without_pybullet_points_to_the_flat_world(monkeypatch, capsys):
    """Without PyBullet, --world physics (the default) exits 2 naming the sim extra and --world flat."""
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "pybullet" else real(name, *a)
    )
    assert main(["demo"]) == 2
    err = capsys.readouterr().err
    assert "--world physics:" in err and "sim" in err and "--world flat" in err
    assert err.count("\n") == 1
