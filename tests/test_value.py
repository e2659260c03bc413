"""Tests of uncertain_pairs: the value of knowing a pair's state before planning."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from relgraph import Scene, SceneError, TargetNotFoundError, plan, uncertain_pairs
from relgraph.testing import consistent_scenes, noisy_scenes, scored_scenes, unsure_scenes

small_scene = st.one_of(
    unsure_scenes(max_objects=5), consistent_scenes(max_objects=5), noisy_scenes(max_objects=5)
)
floors = st.one_of(st.none(), st.sampled_from([0.0, 0.5, 0.9, 0.95]))
KINDS = ("on", "under", "no_rel")


def _success(scene: Scene, order, existence=None) -> float:
    """Success probability of ``order`` from the risk formula on to_matrix (planner-free); with
    ``existence="score"`` each object k weighted by its score."""
    m = scene.to_matrix()
    index = {i: k for k, i in enumerate(scene.ids)}
    score = {o.id: 1.0 if existence is None else o.score for o in scene.objects}
    left = set(scene.ids)
    out = 1.0
    for x in order:
        left.discard(x)
        for k in left:
            out *= 1.0 - score[k] * m[index[k], index[x], 0]
    return out


def _fix(scene: Scene, a: str, b: str, kind: str) -> Scene:
    """The scene with every record of {a, b} replaced by one certain record ``a kind b``."""
    kept = [r for r in scene.relations if {r.subject, r.object} != {a, b}]
    return Scene(
        objects=scene.objects,
        relations=(*kept, {"subject": a, "object": b, "kind": kind}),
    )


@given(st.one_of(small_scene, scored_scenes(scenes=small_scene)), st.data(), floors)
def test_value_follows_its_definition(scene, data, floor):
    """value = sum over states s of P(s) (S_s(plan knowing s) - S_s(plan not knowing)), with S_s
    the success on the scene whose records of the pair say s for certain (with existence="score"
    the success weighs each object by its score)."""
    target = data.draw(st.one_of(st.none(), st.sampled_from(scene.ids)))
    existence = data.draw(st.sampled_from([None, "score"]))
    pairs = uncertain_pairs(scene, target, min_success=floor, existence=existence)
    base = plan(scene, target, min_success=floor, existence=existence)
    m = scene.to_matrix()
    index = {i: k for k, i in enumerate(scene.ids)}
    assert len(pairs) == len({frozenset((r.subject, r.object)) for r in scene.relations})
    for pair in pairs:
        assert pair.subject < pair.object
        probs = m[index[pair.subject], index[pair.object]]
        assert [pair.probs.on, pair.probs.under, pair.probs.no_rel] == pytest.approx(probs)
        expected, known = 0.0, 0.0
        for kind, weight in zip(KINDS, probs, strict=True):
            if weight == 0.0:
                continue
            fixed = _fix(scene, pair.subject, pair.object, kind)
            knowing = plan(fixed, target, min_success=floor, existence=existence)
            after = _success(fixed, knowing.order, existence)
            expected += weight * (after - _success(fixed, base.order, existence))
            known += weight * after
        assert pair.value == pytest.approx(expected, abs=1e-9)
        assert pair.success_if_known == pytest.approx(known, abs=1e-9)
        assert pair.success == pytest.approx(base.success_probability)
    values = [p.value for p in pairs]
    assert values == sorted(values, reverse=True)


@given(unsure_scenes(max_objects=8), st.data(), floors)
def test_certain_pairs_score_zero(scene, data, floor):
    """A pair whose state is certain is worth exactly nothing."""
    target = data.draw(st.one_of(st.none(), st.sampled_from(scene.ids)))
    m = scene.to_matrix()
    index = {i: k for k, i in enumerate(scene.ids)}
    for pair in uncertain_pairs(scene, target, min_success=floor):
        if m[index[pair.subject], index[pair.object]].max() == 1.0:
            assert pair.value == 0.0


@given(unsure_scenes(max_objects=7), st.data(), floors)
def test_a_pair_that_cannot_change_the_plan_scores_zero(scene, data, floor):
    """Two extra objects, unsure only about each other, never matter to a target elsewhere."""
    target = data.draw(st.sampled_from(scene.ids))
    bigger = Scene(
        objects=(*scene.objects, {"id": "zz1", "label": "far"}, {"id": "zz2", "label": "far"}),
        relations=(
            *scene.relations,
            {"subject": "zz1", "object": "zz2", "probs": {"on": 0.4, "under": 0.3, "no_rel": 0.3}},
        ),
    )
    (far,) = [p for p in uncertain_pairs(bigger, target, min_success=floor) if p.subject == "zz1"]
    assert far.value == 0.0


def test_worked_example_values():
    """The docstring's scene: knowing 'box on tape' is worth 0.27, 'cup on tape' 0.07."""
    scene = {
        "objects": [{"id": i, "label": i} for i in ("box", "cup", "tape")],
        "relations": [
            {"subject": "box", "object": "tape", "probs": {"on": 0.3, "under": 0.1, "no_rel": 0.6}},
            {
                "subject": "cup",
                "object": "tape",
                "probs": {"on": 0.1, "under": 0.05, "no_rel": 0.85},
            },
            {"subject": "box", "object": "cup", "kind": "no_rel"},
        ],
    }
    pairs = uncertain_pairs(scene, "tape")
    assert [(p.subject, p.object) for p in pairs] == [
        ("box", "tape"),
        ("cup", "tape"),
        ("box", "cup"),
    ]
    assert [p.value for p in pairs] == pytest.approx([0.27, 0.07, 0.0])
    assert pairs[0].success == pytest.approx(0.63) and pairs[0].success_if_known == pytest.approx(
        0.9
    )
    assert [p.subject for p in uncertain_pairs(scene, "tape", top=1)] == ["box"]
    floored = uncertain_pairs(scene, "tape", min_success=0.8)  # plan: box, tape (0.81)
    assert floored[0].success == pytest.approx(0.81)
    assert {(p.subject, p.object): round(p.value, 6) for p in floored} == {
        ("box", "tape"): 0.09,
        ("cup", "tape"): 0.09,
        ("box", "cup"): 0.0,
    }


@pytest.mark.parametrize("bad", [-1, 1.5, "2", True])
def test_bad_top_raises_scene_error(bad):
    """top must be a non-negative int."""
    with pytest.raises(SceneError, match="top must be"):
        uncertain_pairs({"objects": [{"id": "a", "label": "x"}]}, top=bad)


def test_bad_target_and_floor_raise():
    """An unknown target and a bad floor raise as they do for plan."""
    scene = {"objects": [{"id": "a", "label": "x"}]}
    with pytest.raises(TargetNotFoundError):
        uncertain_pairs(scene, "nope")
    with pytest.raises(SceneError, match="min_success"):
        uncertain_pairs(scene, min_success=2)
    assert uncertain_pairs(scene) == []


def test_label_target_and_numpy_top():
    """A label target and a numpy integer top work."""
    scene = Scene.from_matrix(
        ["tape", "box"], np.array([[[0, 0, 1], [0.2, 0.3, 0.5]], [[0.3, 0.2, 0.5], [0, 0, 1]]])
    )
    (pair,) = uncertain_pairs(scene, "tape", top=np.int64(5))
    assert pair.value > 0


@given(scored_scenes(scenes=small_scene, certain=True), st.data(), floors)
def test_existence_with_scores_of_one_gives_todays_values(scene, data, floor):
    """Every score 1: existence="score" gives today's pairs and values bit for bit."""
    target = data.draw(st.one_of(st.none(), st.sampled_from(scene.ids)))
    today = uncertain_pairs(scene, target, min_success=floor)
    assert uncertain_pairs(scene, target, min_success=floor, existence="score") == today


def test_bad_existence_raises_scene_error():
    """existence other than None or "score" is refused, naming what is allowed."""
    with pytest.raises(SceneError, match=r"existence must be None or 'score', got 'yes'"):
        uncertain_pairs({"objects": [{"id": "a", "label": "x"}]}, existence="yes")
