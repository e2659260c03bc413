"""Tests of plans: leaf-first, sub-plans, risk and success, exact order, targets, layers, validation."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from unittest import mock

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from relgraph import (
    Plan,
    Scene,
    SceneError,
    TargetNotFoundError,
    _plan,
    layers,
    plan,
    resolve,
    validate_plan,
)
from relgraph.testing import (
    consistent_scenes,
    large_scenes,
    noisy_scenes,
    scored_scenes,
    unsure_scenes,
)

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tape.json"
any_scene = st.one_of(consistent_scenes(max_objects=9), noisy_scenes(max_objects=9))
small_scene = st.one_of(
    unsure_scenes(max_objects=6), consistent_scenes(max_objects=6), noisy_scenes(max_objects=6)
)
floors = st.one_of(st.floats(0.0, 1.0), st.sampled_from([0.5, 0.9, 0.95, 0.99, 1.0]))
# Above the exact limits: greedy orders (> 12 objects), heuristic resolution (> 14 in a cycle).
large_scene = st.one_of(
    large_scenes(), large_scenes(min_objects=15, max_objects=30, cycle_objects=(15, 20))
)


def _risks(scene: Scene, order: list[str], exists: bool = False) -> list[float]:
    """Risk of each step from the issue's formula, on to_matrix (independent of the planner);
    with ``exists``, each object k weighted by its score: 1 − Π (1 − score_k · P(k on x))."""
    m = scene.to_matrix()
    index = {i: k for k, i in enumerate(scene.ids)}
    score = {o.id: o.score if exists else 1.0 for o in scene.objects}
    left = set(scene.ids)
    out = []
    for x in order:
        left.discard(x)
        survive = 1.0
        for k in left:
            survive *= 1.0 - score[k] * m[index[k], index[x], 0]
        out.append(1.0 - survive)
    return out


def _leaf_first_orders(graph: nx.DiGraph, nodes: list[str]):
    sub = graph.subgraph(nodes)
    return list(nx.all_topological_sorts(sub))


@given(any_scene)
def test_full_plan_is_a_permutation_and_leaf_first(scene):
    """target=None: every object once, never one with an unpicked object on it."""
    p = plan(scene)
    assert sorted(p.order) == sorted(scene.ids)
    assert validate_plan(scene, p.order) == []
    graph = p.to_networkx()
    assert nx.is_directed_acyclic_graph(graph)
    pos = {x: t for t, x in enumerate(p.order)}
    assert all(pos[u] < pos[v] for u, v in graph.edges)


@given(any_scene, st.data())
def test_sub_plan_is_the_ancestors_then_the_target(scene, data):
    """A sub-plan holds exactly the objects resting on the target, transitively, then it."""
    target = data.draw(st.sampled_from(scene.ids))
    p = plan(scene, target)
    graph = p.to_networkx()
    assert p.target == target and p.order[-1] == target
    assert set(p.order[:-1]) == nx.ancestors(graph, target)
    assert len(set(p.order)) == len(p.order)
    assert validate_plan(scene, p.order) == []


@given(any_scene, st.data())
def test_risk_and_success_follow_the_formulas(scene, data):
    """risk = 1 - prod(1 - P(k on x)) over the unpicked k; success = prod(1 - risk)."""
    target = data.draw(st.one_of(st.none(), st.sampled_from(scene.ids)))
    p = plan(scene, target)
    expected = _risks(scene, list(p.order))
    assert [s.risk for s in p.steps] == pytest.approx(expected, abs=1e-12)
    assert p.success_probability == pytest.approx(
        float(np.prod([1 - r for r in expected])), abs=1e-12
    )


@given(st.one_of(consistent_scenes(max_objects=6), noisy_scenes(max_objects=6)))
def test_order_is_the_best_leaf_first_order(scene):
    """For small scenes no leaf-first order has a higher success probability."""
    p = plan(scene)
    best = max(
        float(np.prod([1 - r for r in _risks(scene, order)]))
        for order in _leaf_first_orders(p.to_networkx(), list(scene.ids))
    )
    assert p.success_probability == pytest.approx(best, rel=1e-9, abs=1e-300)


def test_greedy_above_twelve_objects_is_lowest_risk_first():
    """With 16 objects each step picks a lowest-risk pickable object, ties by id."""
    rng = np.random.default_rng(7)
    n = 16
    m = np.zeros((n, n, 3))
    m[:, :, 2] = 1.0
    for i in range(n):
        for j in range(i + 1, n):
            if rng.random() < 0.3:
                on = rng.uniform(0.5, 0.9)
                back = rng.uniform(0, 1 - on)
                m[i, j] = (on, back, 1 - on - back)
                m[j, i] = (back, on, 1 - on - back)
    ids = [f"o{k:02d}" for k in range(n)]
    scene = Scene.from_matrix(ids, m, ids=ids)
    p = plan(scene)
    graph = p.to_networkx()
    left = set(ids)
    for step in p.steps:
        pickable = [x for x in sorted(left) if not any(u in left for u in graph.predecessors(x))]
        risks = {x: _risks(scene.remove(*(set(ids) - left)), [x])[0] for x in pickable}
        lowest = min(risks.values())
        assert step.object_id == min(x for x in pickable if risks[x] <= lowest + 1e-12)
        left.discard(step.object_id)


def test_paper_example_plans_box_toothpaste_tape():
    """Box on toothpaste, tape under toothpaste: to get the tape, box, toothpaste, tape."""
    scene = Scene.model_validate_json(EXAMPLE.read_text())
    p = plan(scene, target="tape")
    assert p.order == ("box", "toothpaste", "tape")
    assert p.steps[1].blocked_by == ("box",) and p.steps[2].blocked_by == ("toothpaste",)
    assert p.repairs == () and p.exact
    assert plan(json.loads(EXAMPLE.read_text()), target="tape") == p


@given(any_scene)
def test_plan_is_deterministic(scene):
    """The same input gives the same plan, also after a JSON round trip."""
    again = Scene.model_validate_json(scene.model_dump_json())
    assert plan(scene) == plan(scene)
    assert plan(again).model_dump() == plan(scene).model_dump()


@given(any_scene, st.data())
def test_relabelling_invariance(scene, data):
    """Reordering objects and records, or renaming ids in order, leaves the plan alike."""
    objects = data.draw(st.permutations(scene.objects))
    relations = data.draw(st.permutations(scene.relations))
    shuffled = Scene(objects=objects, relations=relations)
    assert plan(shuffled).order == plan(scene).order
    assert [s.risk for s in plan(shuffled).steps] == pytest.approx(
        [s.risk for s in plan(scene).steps]
    )
    rename = {i: f"z{i}" for i in scene.ids}  # order-preserving
    renamed = Scene.model_validate_json(
        json.dumps(
            {
                "objects": [{**o.model_dump(), "id": rename[o.id]} for o in scene.objects],
                "relations": [
                    {**r.model_dump(), "subject": rename[r.subject], "object": rename[r.object]}
                    for r in scene.relations
                ],
            }
        )
    )
    assert plan(renamed).order == tuple(rename[x] for x in plan(scene).order)


@given(any_scene, st.data())
def test_isolated_object_leaves_sub_plan_unchanged(scene, data):
    """Adding an object with no relation changes no sub-plan."""
    target = data.draw(st.sampled_from(scene.ids))
    bigger = Scene(
        objects=(*scene.objects, {"id": "lonely", "label": "lonely"}), relations=scene.relations
    )
    a, b = plan(scene, target), plan(bigger, target)
    assert a.order == b.order
    assert [s.risk for s in a.steps] == pytest.approx([s.risk for s in b.steps])


@given(consistent_scenes(max_objects=15, deterministic=True), st.data())
def test_removing_the_first_steps_of_a_deterministic_scene_leaves_the_rest(scene, data):
    """After picking the first k steps, planning the rest gives the remaining steps."""
    p = plan(scene)
    k = data.draw(st.integers(0, len(p.steps)))
    assert plan(scene.remove(*p.order[:k])).order == p.order[k:]


def test_target_id_wins_over_label():
    """A target that is an id picks that object, even if it is also a label."""
    scene = Scene(objects=[{"id": "cup", "label": "box"}, {"id": "b", "label": "cup"}])
    assert plan(scene, "cup").target == "cup"


def test_target_label_prefers_fewest_steps_then_success_then_score_then_id():
    """Among objects with the label: fewest steps, higher success, higher score, smaller id."""
    objs = [
        {"id": "t1", "label": "tape", "score": 0.9},
        {"id": "t2", "label": "tape", "score": 0.5},
        {"id": "t3", "label": "tape", "score": 0.9},
        {"id": "t4", "label": "tape", "score": 0.9},
        {"id": "box", "label": "box"},
        {"id": "cup", "label": "cup"},
    ]
    rels = [
        {"subject": "box", "object": "t1", "kind": "on"},  # t1 needs two steps
        {"subject": "cup", "object": "t4", "kind": "no_rel", "confidence": 0.8},  # t4 risk > 0
    ]
    scene = Scene(objects=objs, relations=rels)
    assert plan(scene, "tape").target == "t3"  # t2 lower score, t3 < t4 by success
    assert plan(scene.remove("t3"), "tape").target == "t2"  # t2 success 1, t4 below
    assert plan(scene.remove("t3", "t2"), "tape").target == "t4"
    tied = Scene(objects=[{"id": "b", "label": "x"}, {"id": "a", "label": "x"}])
    assert plan(tied, "x").target == "a"


def test_unknown_target_lists_labels():
    """An unknown target raises TargetNotFoundError (a LookupError) listing the labels."""
    scene = Scene.model_validate_json(EXAMPLE.read_text())
    with pytest.raises(TargetNotFoundError, match="labels present: box, tape, toothpaste"):
        plan(scene, "hammer")
    with pytest.raises(LookupError):
        plan(scene, "hammer")


@pytest.mark.parametrize("bad", [42, None, [1, 2], {"objects": [{"id": 1, "label": "x"}]}, {}])
def test_bad_scene_input_raises_scene_error(bad):
    """plan of a non-scene or an invalid mapping raises SceneError."""
    with pytest.raises(SceneError):
        plan(bad)  # type: ignore[arg-type]


def test_non_string_target_raises_scene_error():
    """A target must be a string."""
    with pytest.raises(SceneError, match="target must be a str"):
        plan(Scene(objects=[{"id": "a", "label": "x"}]), 3)  # type: ignore[arg-type]


@given(any_scene)
def test_plan_json_round_trip_and_networkx(scene):
    """A Plan serialises to JSON and back; to_networkx has every object with its label."""
    p = plan(scene)
    assert Plan.model_validate_json(p.model_dump_json()) == p
    graph = p.to_networkx()
    assert list(graph.nodes) == list(scene.ids)
    assert all(graph.nodes[o.id]["label"] == o.label for o in scene.objects)
    assert set(graph.edges) == set(p.on_edges)


@given(any_scene)
def test_layers_are_leaf_first_waves(scene):
    """Every object is in one wave; any order within the waves is leaf-first."""
    waves = layers(scene)
    flat = [x for wave in waves for x in wave]
    assert sorted(flat) == sorted(scene.ids)
    assert all(wave == sorted(wave) and wave for wave in waves)
    assert validate_plan(scene, flat) == []
    assert validate_plan(scene, [x for wave in waves for x in reversed(wave)]) == []


def test_layers_of_the_example():
    """The example is one stack: three waves."""
    assert layers(Scene.model_validate_json(EXAMPLE.read_text())) == [
        ["box"],
        ["toothpaste"],
        ["tape"],
    ]


def test_validate_plan_reports_each_kind_of_violation():
    """Unknown, duplicate and blocked picks are reported with their step and blockers."""
    scene = Scene.model_validate_json(EXAMPLE.read_text())
    found = validate_plan(scene, ["toothpaste", "ghost", "box", "box", "tape"])
    assert [(v.index, v.object_id, v.kind, v.blocked_by) for v in found] == [
        (0, "toothpaste", "blocked", ("box",)),
        (1, "ghost", "unknown_object", ()),
        (3, "box", "duplicate", ()),
    ]
    assert str(found[0]) == "step 0 picks 'toothpaste' while box still rests on it"
    assert validate_plan(scene, []) == []


def test_exact_order_matches_brute_force_on_a_dense_scene():
    """On a dense 7-object scene the order is the best over all leaf-first orders."""
    rng = np.random.default_rng(3)
    n = 7
    m = rng.dirichlet((1.0, 1.0, 2.0), size=(n, n))
    scene = Scene.from_matrix([f"l{k}" for k in range(n)], m)
    p = plan(scene)
    best = max(
        float(np.prod([1 - r for r in _risks(scene, list(order))]))
        for order in itertools.permutations(scene.ids)
        if validate_plan(scene, order) == []
    )
    assert p.success_probability == pytest.approx(best, rel=1e-9)


# -- success floors -------------------------------------------------------------------------
def _success(scene: Scene, order, exists: bool = False) -> float:
    return float(np.prod([1 - r for r in _risks(scene, list(order), exists)]))


def _floor_candidates(
    scene: Scene, target: str, exists: bool = False
) -> dict[frozenset[str], float]:
    """Brute force: every set the issue allows (the target plus a set of other objects holding
    everything resting on its members, the target last) with its best success probability."""
    graph = plan(scene).to_networkx()
    others = [i for i in scene.ids if i != target]
    best: dict[frozenset[str], float] = {}
    for size in range(len(others) + 1):
        for extra in itertools.combinations(others, size):
            members = {*extra, target}
            if any(u not in members for x in members for u in graph.predecessors(x)):
                continue
            sub = graph.subgraph(members).copy()
            sub.add_edges_from((x, target) for x in extra)  # the target goes last
            if not nx.is_directed_acyclic_graph(sub):
                continue
            best[frozenset(members)] = max(
                _success(scene, order, exists) for order in nx.all_topological_sorts(sub)
            )
    return best


@given(st.one_of(any_scene, unsure_scenes(max_objects=9)), st.data(), floors)
def test_floor_plans_are_leaf_first_and_end_with_the_target(scene, data, floor):
    """With min_success a target plan is leaf-first, ends with the target, holds its plain plan."""
    target = data.draw(st.sampled_from(scene.ids))
    p = plan(scene, target, min_success=floor)
    plain = plan(scene, target)
    assert p.order[-1] == target and len(set(p.order)) == len(p.order)
    assert validate_plan(scene, p.order) == []
    assert set(plain.order) <= set(p.order)
    assert set(p.added) == set(p.order) - set(plain.order)
    assert p.success_probability >= plain.success_probability - 1e-12
    assert p.min_success == floor and p.min_success_met == (p.success_probability >= floor)


@settings(max_examples=150)
@given(st.one_of(unsure_scenes(min_objects=3, max_objects=6), small_scene), st.data())
def test_floor_plan_matches_brute_force_on_small_scenes(scene, data):
    """Up to 6 objects: the floor is met whenever some plan meets it, with no more steps than the
    fewest that brute force needs (then its best success); else the best success of them all."""
    _check_floor_against_brute_force(scene, data, None)


def _check_floor_against_brute_force(scene: Scene, data: st.DataObject, existence) -> None:
    target = data.draw(st.sampled_from(scene.ids))
    exists = existence is not None
    candidates = _floor_candidates(scene, target, exists)
    plain = plan(scene, target, existence=existence).success_probability
    top = max(candidates.values())
    # Floors between the plain plan and the best plan are where the search has work to do.
    # (just below the best, since the two compute its success in a different order)
    reach = top * (1 - 1e-9)
    between = st.floats(plain, reach) if reach > plain else st.just(reach)
    floor = data.draw(st.one_of(floors, between, between))
    p = plan(scene, target, min_success=floor, existence=existence)
    assert p.exact
    assert p.success_probability == pytest.approx(_success(scene, p.order, exists), rel=1e-9)
    meeting = {s: v for s, v in candidates.items() if v >= floor}
    if meeting:
        fewest = min(len(s) for s in meeting)
        assert p.min_success_met
        assert len(p.steps) <= fewest
        best = max(v for s, v in meeting.items() if len(s) == fewest)
        assert p.success_probability >= best * (1 - 1e-9)
    else:
        assert not p.min_success_met
        assert p.success_probability >= max(candidates.values()) * (1 - 1e-9)


@given(st.one_of(any_scene, unsure_scenes(max_objects=9)), st.data())
def test_floor_zero_and_none_give_todays_plan(scene, data):
    """min_success=None is today's plan; min_success=0 has the same steps and success."""
    target = data.draw(
        st.one_of(st.none(), st.sampled_from(scene.ids + tuple(o.label for o in scene.objects)))
    )
    today = plan(scene, target)
    assert plan(scene, target, min_success=None) == today
    assert today.min_success is None and today.min_success_met is None
    assert not any(s.added or s.risk_removed for s in today.steps)
    zero = plan(scene, target, min_success=0)
    assert zero.steps == today.steps and zero.target == today.target
    assert zero.success_probability == today.success_probability and zero.exact == today.exact
    assert zero.min_success == 0.0 and zero.min_success_met


@given(st.one_of(any_scene, unsure_scenes(max_objects=9)), floors)
def test_floor_without_target_changes_nothing(scene, floor):
    """Without a target the floor only reports whether the full plan reaches it."""
    today, floored = plan(scene), plan(scene, min_success=floor)
    assert floored.steps == today.steps
    assert floored.min_success_met == (today.success_probability >= floor)


@given(unsure_scenes(max_objects=9), st.data(), floors)
def test_floor_risks_and_risk_removed_follow_the_formulas(scene, data, floor):
    """Risks follow the usual formula; an added step's risk_removed is 1 - prod(1 - P(x on y))
    over the steps y after it, and the other steps have none."""
    target = data.draw(st.sampled_from(scene.ids))
    p = plan(scene, target, min_success=floor)
    expected = _risks(scene, list(p.order))
    assert [s.risk for s in p.steps] == pytest.approx(expected, abs=1e-12)
    assert p.success_probability == pytest.approx(float(np.prod([1 - r for r in expected])))
    m = scene.to_matrix()
    index = {i: k for k, i in enumerate(scene.ids)}
    for t, step in enumerate(p.steps):
        if not step.added:
            assert step.risk_removed == 0.0
            continue
        later = [index[s.object_id] for s in p.steps[t + 1 :]]
        survive = np.prod([1 - m[index[step.object_id], y, 0] for y in later])
        assert step.risk_removed == pytest.approx(1 - survive, abs=1e-12)


@given(st.one_of(unsure_scenes(min_objects=4, max_objects=9), any_scene), st.data(), floors)
def test_greedy_floor_search_is_sound(scene, data, floor):
    """Forced to the greedy search, a floor plan is still leaf-first, ends with the target, is at
    least as safe as the plain plan and says it is not exact when it had to search."""
    target = data.draw(st.sampled_from(scene.ids))
    with mock.patch.object(_plan, "FLOOR_EXACT_LIMIT", -1):
        p = plan(Scene.model_validate(scene.model_dump()), target, min_success=floor)
    plain = plan(scene, target)
    assert p.order[-1] == target and validate_plan(scene, p.order) == []
    assert set(plain.order) <= set(p.order)
    assert p.success_probability >= plain.success_probability - 1e-12
    assert p.min_success_met == (p.success_probability >= floor)
    if p.added:
        assert not p.exact


def test_floor_adds_the_object_the_plain_plan_pulls_the_target_from_under():
    """A cup 30 % likely on the tape: the plain plan takes the tape alone, a 0.9 floor the cup first."""
    scene = Scene(
        objects=[{"id": "cup", "label": "cup"}, {"id": "tape", "label": "tape"}],
        relations=[
            {"subject": "cup", "object": "tape", "probs": {"on": 0.3, "under": 0.0, "no_rel": 0.7}}
        ],
    )
    assert plan(scene, "tape").order == ("tape",)
    p = plan(scene, "tape", min_success=0.9)
    assert p.order == ("cup", "tape") and p.added == ("cup",) and p.min_success_met
    assert p.steps[0].added and p.steps[0].risk_removed == pytest.approx(0.3)
    assert not p.steps[1].added
    assert plan(scene, "tape", min_success=0.7).order == ("tape",)  # 0.7 is met already


def test_floor_not_met_returns_the_safest_plan():
    """When no plan reaches the floor the safest one is returned and min_success_met is False."""
    scene = Scene(
        objects=[{"id": i, "label": i} for i in ("cup", "box", "tape")],
        relations=[
            {"subject": "box", "object": "tape", "probs": {"on": 0.3, "under": 0.1, "no_rel": 0.6}},
            {
                "subject": "cup",
                "object": "tape",
                "probs": {"on": 0.1, "under": 0.05, "no_rel": 0.85},
            },
        ],
    )
    p = plan(scene, "tape", min_success=0.9)
    assert not p.min_success_met and set(p.added) == {"box", "cup"}
    assert p.success_probability == pytest.approx(0.9 * 0.95)
    assert plan(scene, "tape", min_success=0.8).order == ("box", "tape")  # 0.81, 2 steps


def test_floor_label_target_prefers_candidates_that_meet_it():
    """For a label, an object whose plan reaches the floor wins over one with fewer steps."""
    scene = Scene(
        objects=[
            {"id": "t1", "label": "tape"},
            {"id": "t2", "label": "tape"},
            {"id": "box", "label": "box"},
            {"id": "cup", "label": "cup"},
        ],
        relations=[
            {"subject": "cup", "object": "t1", "probs": {"on": 0.4, "under": 0.0, "no_rel": 0.6}},
            {"subject": "cup", "object": "t1", "kind": "no_rel"},  # averaged: P(on) = 0.2
            {"subject": "box", "object": "t2", "kind": "on"},
            {"subject": "cup", "object": "t2", "probs": {"on": 0.0, "under": 0.0, "no_rel": 1.0}},
            {"subject": "box", "object": "t2", "kind": "on", "confidence": 0.9},
        ],
    )
    assert plan(scene, "tape").target == "t1"  # one step, success 0.8
    assert plan(scene, "tape", min_success=0.99).target == "t1"  # t1 with the cup first: 1.0
    assert plan(scene, "tape", min_success=0.99).order == ("cup", "t1")


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "0.9", True, [0.5]])
def test_bad_min_success_raises_scene_error(bad):
    """min_success must be a number in [0, 1]."""
    with pytest.raises(SceneError, match="min_success must be a probability"):
        plan({"objects": [{"id": "a", "label": "x"}]}, "a", min_success=bad)


@given(unsure_scenes(max_objects=7), st.data(), floors)
def test_floor_plan_json_round_trip(scene, data, floor):
    """A floor plan serialises to JSON and back, with its floor and added steps."""
    p = plan(scene, data.draw(st.sampled_from(scene.ids)), min_success=floor)
    assert Plan.model_validate_json(p.model_dump_json()) == p


@given(unsure_scenes(max_objects=8), st.data(), floors)
def test_floor_plan_depends_only_on_ids(scene, data, floor):
    """Shuffling objects and records, or renaming ids in order, leaves the floor plan alike."""
    target = data.draw(st.sampled_from(scene.ids))
    p = plan(scene, target, min_success=floor)
    shuffled = Scene(
        objects=data.draw(st.permutations(scene.objects)),
        relations=data.draw(st.permutations(scene.relations)),
    )
    assert plan(shuffled, target, min_success=floor).order == p.order
    rename = {i: f"z{i}" for i in scene.ids}  # order-preserving
    renamed = Scene(
        objects=[{**o.model_dump(), "id": rename[o.id]} for o in scene.objects],
        relations=[
            {**r.model_dump(), "subject": rename[r.subject], "object": rename[r.object]}
            for r in scene.relations
        ],
    )
    again = plan(renamed, rename[target], min_success=floor)
    assert again.order == tuple(rename[x] for x in p.order)
    assert again.added == tuple(rename[x] for x in p.added)


def _check_lowest_risk_first(scene: Scene, p: Plan) -> None:
    """Each step's risk is the formula's, and no object pickable then had a lower risk.

    The formula on to_matrix, independent of the planner: risk(x) = 1 - prod(1 - P(k on x))
    over the objects k of the scene not yet picked; pickable: in the plan, not yet picked, and
    nothing not yet picked resting on it in the resolved scene.
    """
    on = scene.to_matrix()[:, :, 0]
    index = {i: k for k, i in enumerate(scene.ids)}
    above = {x: list(p.to_networkx().predecessors(x)) for x in scene.ids}
    left = np.ones(len(scene.ids), dtype=bool)
    members = set(p.order)

    def risk(x: str) -> float:
        column = on[:, index[x]] * left
        column[index[x]] = 0.0
        return float(1.0 - np.prod(1.0 - column))

    for step in p.steps:
        pickable = [
            x for x in members if left[index[x]] and not any(left[index[u]] for u in above[x])
        ]
        assert step.object_id in pickable
        assert step.risk == pytest.approx(risk(step.object_id), abs=1e-12)
        assert step.risk <= min(risk(x) for x in pickable) + 1e-9
        left[index[step.object_id]] = False
    assert p.success_probability == pytest.approx(
        float(np.prod([1.0 - s.risk for s in p.steps])), rel=1e-9, abs=1e-300
    )


def _deepest(p: Plan) -> str:
    """The object with the most objects resting on it, transitively (ties to the smaller id)."""
    graph = p.to_networkx()
    return max(sorted(graph), key=lambda x: len(nx.ancestors(graph, x)))


@given(large_scene, st.data())
def test_large_scenes_are_planned_leaf_first_and_lowest_risk_first(scene, data):
    """13-40 objects: the full plan and a target plan are leaf-first over the right objects,
    and (more than 12 to order) each step takes a lowest-risk pickable object."""
    whole = plan(scene)
    assert sorted(whole.order) == sorted(scene.ids) and validate_plan(scene, whole.order) == []
    assert whole.exact == resolve(scene).exact
    _check_lowest_risk_first(scene, whole)
    graph = whole.to_networkx()
    for target in (_deepest(whole), data.draw(st.sampled_from(scene.ids))):
        part = plan(scene, target)
        assert part.order[-1] == target and validate_plan(scene, part.order) == []
        assert set(part.order[:-1]) == nx.ancestors(graph, target)
        if len(part.order) > _plan.ORDER_EXACT_LIMIT:
            _check_lowest_risk_first(scene, part)
        else:
            assert part.success_probability == pytest.approx(
                float(np.prod([1 - r for r in _risks(scene, list(part.order))])), abs=1e-12
            )


@given(large_scenes(unsure=True), st.data(), floors)
def test_large_floor_plans_are_sound(scene, data, floor):
    """13-40 objects with weak 'maybe on' records, a floor on a deep or a drawn target: the plan
    ends with the target, is leaf-first, holds the plain plan, is never less safe than it,
    marks exactly the objects it added, and says truly whether it meets the floor."""
    plain_whole = plan(scene)
    target = data.draw(st.sampled_from([_deepest(plain_whole), *scene.ids]))
    p = plan(scene, target, min_success=floor)
    plain = plan(scene, target)
    assert p.order[-1] == target and validate_plan(scene, p.order) == []
    assert set(plain.order) <= set(p.order)
    assert set(p.added) == set(p.order) - set(plain.order)
    assert p.success_probability >= plain.success_probability - 1e-12
    assert p.min_success_met == (p.success_probability >= floor)
    if plain.success_probability >= floor:
        assert p.order == plain.order
    expected = _risks(scene, list(p.order))
    assert [s.risk for s in p.steps] == pytest.approx(expected, abs=1e-12)


def test_floor_rank_prefers_fewest_steps_reaching_the_floor_then_the_safest():
    """Plans reaching the floor rank first, by fewest steps, then success; below it by success."""
    from relgraph._floor import floor_rank
    from relgraph._order import Choice

    def choice(steps: int, success: float) -> Choice:
        return Choice(0, list(range(steps)), np.zeros(steps), success, frozenset(), True)

    short, long_safe = choice(2, 0.91), choice(4, 0.99)
    unsafe_short, unsafe_safer = choice(1, 0.5), choice(3, 0.8)
    ranked = sorted(
        [unsafe_short, long_safe, unsafe_safer, short], key=lambda c: floor_rank(c, 0.9)
    )
    assert ranked == [short, long_safe, unsafe_safer, unsafe_short]
    assert floor_rank(choice(2, 0.95), 0.9) < floor_rank(short, 0.9)


# -- object existence -------------------------------------------------------------------------
scored_small = scored_scenes(scenes=small_scene)


def _same_plan(a: Plan, b: Plan) -> None:
    """Two plans with the same objects, order and floats (bit for bit)."""
    assert a.order == b.order and a.added == b.added and a.on_edges == b.on_edges
    assert [s.risk for s in a.steps] == [s.risk for s in b.steps]
    assert [s.risk_removed for s in a.steps] == [s.risk_removed for s in b.steps]
    assert a.success_probability == b.success_probability
    assert (a.exact, a.min_success_met, a.repairs) == (b.exact, b.min_success_met, b.repairs)


@settings(max_examples=150)
@given(scored_small, st.data())
def test_existence_plan_is_the_best_order_by_brute_force(scene, data):
    """Up to 6 objects, existence="score": the plain plan's objects, risks from the weighted
    formula, and the highest weighted success over every leaf-first order of them."""
    target = data.draw(st.one_of(st.none(), st.sampled_from(scene.ids)))
    p = plan(scene, target, existence="score")
    assert set(p.order) == set(plan(scene, target).order)
    assert validate_plan(scene, p.order) == []
    expected = _risks(scene, list(p.order), exists=True)
    assert [s.risk for s in p.steps] == pytest.approx(expected, abs=1e-12)
    assert p.success_probability == pytest.approx(float(np.prod([1 - r for r in expected])))
    best = max(
        _success(scene, order, exists=True)
        for order in _leaf_first_orders(p.to_networkx(), list(p.order))
    )
    assert p.success_probability == pytest.approx(best, rel=1e-9)


@settings(max_examples=150)
@given(
    scored_scenes(scenes=st.one_of(unsure_scenes(min_objects=3, max_objects=6), small_scene)),
    st.data(),
)
def test_existence_floor_plan_matches_brute_force_on_small_scenes(scene, data):
    """Up to 6 objects, existence="score": the floor search against brute force over every
    allowed set, success from the weighted formula."""
    _check_floor_against_brute_force(scene, data, "score")


@given(
    scored_scenes(scenes=st.one_of(any_scene, unsure_scenes(max_objects=9)), certain=True),
    st.data(),
)
def test_existence_with_scores_of_one_is_todays_plan(scene, data):
    """Every score 1: existence="score" gives today's plan bit for bit, floor or not."""
    target = data.draw(
        st.one_of(st.none(), st.sampled_from([*scene.ids, *(o.label for o in scene.objects)]))
    )
    floor = data.draw(st.one_of(st.none(), floors))
    today = plan(scene, target, min_success=floor)
    seen = plan(scene, target, min_success=floor, existence="score")
    _same_plan(seen, today)
    assert seen.existence == "score" and today.existence is None
    assert [s.exists for s in seen.steps] == [1.0] * len(seen.steps)
    assert [s.exists for s in today.steps] == [None] * len(today.steps)


@settings(max_examples=20)
@given(scored_scenes(scenes=large_scene, certain=True), st.data())
def test_existence_with_scores_of_one_is_todays_plan_above_the_exact_limits(scene, data):
    """The greedy order and the greedy floor search also give today's plan with scores of 1."""
    target = data.draw(st.sampled_from(scene.ids))
    for floor in (None, 0.95):
        today = plan(scene, target, min_success=floor)
        _same_plan(plan(scene, target, min_success=floor, existence="score"), today)
    _same_plan(plan(scene, existence="score"), plan(scene))


@given(scored_scenes(scenes=st.one_of(any_scene, unsure_scenes(max_objects=9))), st.data())
def test_existence_none_ignores_the_scores(scene, data):
    """existence=None plans as if every object existed, whatever the scores say."""
    target = data.draw(st.one_of(st.none(), st.sampled_from(scene.ids)))
    floor = data.draw(st.one_of(st.none(), floors))
    ones = Scene.model_validate(
        {**scene.model_dump(), "objects": [{**o.model_dump(), "score": 1.0} for o in scene.objects]}
    )
    _same_plan(plan(scene, target, min_success=floor), plan(ones, target, min_success=floor))


@given(scored_scenes(scenes=st.one_of(any_scene, unsure_scenes(max_objects=9))), st.data())
def test_existence_marks_steps_and_never_lowers_success(scene, data):
    """Each step carries its object's score; the plain plan's objects stay, and its success
    (exact order, at most 12 objects) is at least today's."""
    target = data.draw(st.one_of(st.none(), st.sampled_from(scene.ids)))
    seen = plan(scene, target, existence="score")
    score = {o.id: o.score for o in scene.objects}
    assert [s.exists for s in seen.steps] == [score[i] for i in seen.order]
    assert set(seen.order) == set(plan(scene, target).order)
    assert seen.success_probability >= plan(scene, target).success_probability - 1e-12


def test_an_absent_blocker_is_still_picked_but_adds_no_risk():
    """A blocker of score 0 stays a step (its grasp may fail, nothing collapses); a maybe-on
    object of score 0 adds no risk, so a floor no longer needs to add it."""
    scene = {
        "objects": [
            {"id": "card", "label": "card", "score": 0.0},
            {"id": "cup", "label": "cup", "score": 0.0},
            {"id": "tape", "label": "tape"},
        ],
        "relations": [
            {"subject": "card", "object": "tape", "kind": "on"},
            {"subject": "cup", "object": "tape", "probs": {"on": 0.3, "under": 0.0, "no_rel": 0.7}},
        ],
    }
    today = plan(scene, "tape", min_success=0.9)
    assert today.order == ("card", "cup", "tape") and today.added == ("cup",)
    seen = plan(scene, "tape", min_success=0.9, existence="score")
    assert seen.order == ("card", "tape") and seen.success_probability == 1.0
    assert [s.exists for s in seen.steps] == [0.0, 1.0]


@pytest.mark.parametrize("bad", ["scores", "Score", "", 1, True, ["score"]])
def test_bad_existence_raises_scene_error_naming_the_choices(bad):
    """existence other than None or "score" is refused, naming what is allowed."""
    scene = {"objects": [{"id": "a", "label": "x"}]}
    with pytest.raises(SceneError, match=r"existence must be None or 'score'"):
        plan(scene, existence=bad)
    with pytest.raises(ValueError, match="existence"):
        plan(scene, "a", min_success=0.5, existence=bad)
