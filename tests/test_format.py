"""Tests of relgraph.format_plan: the block and one-line texts of a plan, and their options."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from relgraph import format_plan, plan
from relgraph.cli import main

TAPE = Path(__file__).resolve().parents[1] / "examples" / "tape.json"
CYCLE = {
    "objects": [{"id": x, "label": x} for x in "abc"] + [{"id": "d-0", "label": "dish"}],
    "relations": [
        {"subject": "a", "object": "b", "kind": "on", "confidence": 0.9},
        {"subject": "b", "object": "c", "kind": "on", "confidence": 0.9},
        {"subject": "c", "object": "a", "kind": "on", "confidence": 0.6},
        {"subject": "d-0", "object": "c", "probs": {"on": 0.2, "under": 0.0, "no_rel": 0.8}},
    ],
}


def test_relgraph_plan_prints_format_plan(capsys: pytest.CaptureFixture[str]) -> None:
    """`relgraph plan` prints exactly format_plan of the plan, with or without a floor."""
    for extra in ([], ["--min-success", "0.9"]):
        assert main(["plan", str(TAPE), "--target", "tape", *extra]) == 0
        floor = 0.9 if extra else None
        expected = format_plan(plan(json.loads(TAPE.read_text()), "tape", min_success=floor))
        assert capsys.readouterr().out == expected


def test_block_names_steps_and_lists_repairs() -> None:
    """Label [id] when they differ, 'after' the objects resting on a step, one line per repair."""
    p = plan(CYCLE, "c", min_success=0.3)
    text = format_plan(p)
    assert text == (
        "plan for 'c': 4 steps, success probability 0.361 (exact), floor 0.300 met\n"
        "  1. a           risk 0.620\n"
        "  2. b           risk 0.050  after a\n"
        "  3. dish [d-0]  risk 0.000  added: removes risk 0.200\n"
        "  4. c           risk 0.000  after b\n"
        "repairs: 1\n"
        "  dropped 'c on a' (p = 0.60)\n"
    )
    lines = text.splitlines()
    assert format_plan(p, repairs=False).splitlines() == lines[:5]
    assert format_plan(p, summary=False).splitlines() == lines[1:]


def test_oneline_and_digits() -> None:
    """One line: steps by arrows with risks, the summary and the repair count; digits apply to all."""
    p = plan(CYCLE, "c", min_success=0.3)
    assert format_plan(p, digits=1, oneline=True) == (
        "a (risk 0.6) -> b (risk 0.1) -> dish [d-0] (risk 0.0, added: removes risk 0.2) -> "
        "c (risk 0.0); success probability 0.4 (exact), floor 0.3 met; 1 repair"
    )
    assert format_plan(p, oneline=True, summary=False, repairs=False) == (
        "a (risk 0.620) -> b (risk 0.050) -> dish [d-0] (risk 0.000, added: removes risk 0.200)"
        " -> c (risk 0.000)"
    )
    assert format_plan(plan({"objects": []}), oneline=True) == (
        "no steps; success probability 1.000 (exact)"
    )
    assert format_plan(plan({"objects": []})).startswith("clear the scene: 0 steps, ")


def test_floor_not_met_is_said() -> None:
    """A floor not reached says so, in both layouts."""
    unsure = {
        "objects": [{"id": "cup", "label": "cup"}, {"id": "tape", "label": "tape"}],
        "relations": [
            {"subject": "cup", "object": "tape", "probs": {"on": 0.5, "under": 0.5, "no_rel": 0.0}}
        ],
    }
    p = plan(unsure, "tape", min_success=0.99)
    assert not p.min_success_met
    assert "floor 0.990 not met (the safest plan found)" in format_plan(p).splitlines()[0]
    assert "floor 0.99 not met" in format_plan(p, digits=2, oneline=True)


def test_unsure_objects_are_marked_with_their_existence() -> None:
    """With existence="score" a step of score below 1 shows "exists p = ..." (both layouts, with
    the floor's note first); a score of 1, or a plan without existence, shows nothing."""
    scene = {
        "objects": [
            {"id": "card", "label": "card", "score": 0.4},
            {"id": "cup", "label": "cup", "score": 0.5},
            {"id": "tape", "label": "tape"},
        ],
        "relations": [
            {"subject": "card", "object": "tape", "kind": "on"},
            {"subject": "cup", "object": "tape", "probs": {"on": 0.4, "under": 0.0, "no_rel": 0.6}},
        ],
    }
    seen = plan(scene, "tape", min_success=0.95, existence="score")
    assert format_plan(seen, digits=2, oneline=True, summary=False) == (
        "card (risk 0.00, exists p = 0.40) -> cup (risk 0.00, added: removes risk 0.20,"
        " exists p = 0.50) -> tape (risk 0.00)"
    )
    lines = format_plan(seen).splitlines()
    assert lines[1].endswith("risk 0.000  exists p = 0.400")
    assert lines[2].endswith("added: removes risk 0.200  exists p = 0.500")
    assert "exists" not in lines[3]
    assert "exists" not in format_plan(plan(scene, "tape", min_success=0.95))


@pytest.mark.parametrize("digits", [-1, 1.5, True, "2"])
def test_bad_arguments_are_refused(digits: object) -> None:
    """digits must be a non-negative int; the plan must be a Plan."""
    p = plan(json.loads(TAPE.read_text()))
    with pytest.raises(ValueError, match="digits"):
        format_plan(p, digits=digits)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="Plan"):
        format_plan(json.loads(TAPE.read_text()))  # type: ignore[arg-type]
