"""Tests of relgraph._export: networkx round trip, Graphviz DOT text and STRIPS PDDL."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

import relgraph
import relgraph._export as export
from relgraph import Scene, SceneError, TargetNotFoundError, plan
from relgraph._export import from_networkx, to_dot, to_networkx, to_pddl
from relgraph.testing import consistent_scenes, noisy_scenes

pyperplan_planner = pytest.importorskip("pyperplan.planner")

ROOT = Path(__file__).resolve().parents[1]


def _tape() -> Scene:
    return Scene.model_validate(json.loads((ROOT / "examples" / "tape.json").read_text()))


def _cyclic() -> Scene:
    """a on b, b on c, c on a (the weakest), and d on a: a contradiction to repair."""
    objects = [{"id": x, "label": x} for x in "abcd"]
    relations = [
        {"subject": "a", "object": "b", "probs": {"on": 0.9, "under": 0.05, "no_rel": 0.05}},
        {"subject": "b", "object": "c", "probs": {"on": 0.8, "under": 0.1, "no_rel": 0.1}},
        {"subject": "c", "object": "a", "probs": {"on": 0.55, "under": 0.05, "no_rel": 0.4}},
        {"subject": "d", "object": "a", "kind": "on", "confidence": 0.9},
    ]
    return Scene.model_validate({"objects": objects, "relations": relations})


def _random_scene(seed: int, n: int, noise: float = 0.0) -> Scene:
    """A random pile: forward edges of a random order, then optionally some reversed (cycles)."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(n)
    probs = np.zeros((n, n, 3))
    probs[..., 2] = 1.0
    for a in range(n):
        for b in range(a + 1, n):
            i, j = order[a], order[b]
            if rng.random() < 0.4:
                p = rng.uniform(0.6, 0.95)
                if rng.random() < noise:
                    probs[i, j] = (1 - p, p, 0.0)  # a contradiction: j on i instead
                else:
                    probs[i, j] = (p, 1 - p, 0.0)
                probs[j, i] = probs[i, j][[1, 0, 2]]
    labels = [f"obj{k % max(2, n // 2)}" for k in range(n)]
    return Scene.from_matrix(labels, probs)


def _optimal_length(tmp_path: Path, domain: str, problem: str) -> int:
    """Length of an optimal pyperplan plan (breadth-first search, unit costs)."""
    from pyperplan.search import breadth_first_search

    domain_file = tmp_path / "domain.pddl"
    problem_file = tmp_path / "problem.pddl"
    domain_file.write_text(domain)
    problem_file.write_text(problem)
    logging.getLogger().setLevel(logging.WARNING)
    solution = pyperplan_planner.search_plan(
        str(domain_file), str(problem_file), breadth_first_search, None
    )
    assert solution is not None, "pyperplan found no plan"
    return len(solution)


def test_to_networkx_nodes_and_edge_direction() -> None:
    """Nodes carry label/score/bbox/grasps; an edge (s, o) carries P(s on o) as `on`."""
    graph = to_networkx(_tape())
    assert list(graph.nodes) == ["box", "toothpaste", "tape"]
    assert graph.nodes["box"]["bbox"] == (40, 30, 220, 150)
    assert graph.nodes["tape"]["label"] == "tape"
    assert graph.nodes["tape"]["score"] == 1.0
    assert graph.nodes["tape"]["grasps"] == ()
    edge = graph.edges["tape", "toothpaste"]
    assert edge["on"] == pytest.approx(0.07)
    assert edge["under"] == pytest.approx(0.81)
    assert edge["no_rel"] == pytest.approx(0.12)
    assert not graph.has_edge("toothpaste", "tape")


def test_to_networkx_kind_record_probabilities() -> None:
    """A kind + confidence record gives c to its state and (1 - c) / 2 to the others."""
    edge = to_networkx(_cyclic()).edges["d", "a"]
    assert (edge["on"], edge["under"], edge["no_rel"]) == pytest.approx((0.9, 0.05, 0.05))


@pytest.mark.parametrize("seed", range(4))
def test_networkx_round_trip(seed: int) -> None:
    """from_networkx(to_networkx(scene)) gives back the same scene and matrix."""
    scene = _random_scene(seed, 6)
    back = from_networkx(to_networkx(scene))
    assert back == scene
    np.testing.assert_allclose(back.to_matrix(), scene.to_matrix())


def test_round_trip_keeps_duplicate_and_mirrored_records() -> None:
    """Two records of one ordered pair and one of its mirror all survive the round trip."""
    scene = Scene.model_validate(
        {
            "objects": [{"id": "a", "label": "x", "score": 0.5}, {"id": "b", "label": "y"}],
            "relations": [
                {"subject": "a", "object": "b", "kind": "on", "confidence": 0.8},
                {"subject": "a", "object": "b", "probs": {"on": 0.6, "under": 0.2, "no_rel": 0.2}},
                {"subject": "b", "object": "a", "kind": "under"},
            ],
        }
    )
    graph = to_networkx(scene)
    assert graph.edges["a", "b"]["on"] == pytest.approx((0.8 + 0.6) / 2)
    back = from_networkx(graph)
    assert back == scene
    np.testing.assert_allclose(back.to_matrix(), scene.to_matrix())


def test_from_networkx_hand_built_graph() -> None:
    """Edges given by kind or by probabilities, labels defaulting to ids, plan as expected."""
    graph = nx.DiGraph()
    graph.add_node("tape", label="tape")
    graph.add_edge("box", "toothpaste", kind="on")
    graph.add_edge("tape", "toothpaste", on=0.1, under=0.8, no_rel=0.1)
    scene = from_networkx(graph)
    assert scene.get("box").label == "box"
    assert [s.object_id for s in plan(scene, "tape").steps] == ["box", "toothpaste", "tape"]


def test_from_networkx_rejects_edge_without_relation() -> None:
    """An edge with no relation attributes is a SceneError naming the edge."""
    graph = nx.DiGraph()
    graph.add_edge("a", "b", weight=3)
    with pytest.raises(SceneError, match=r"edge \('a', 'b'\)"):
        from_networkx(graph)


def test_from_networkx_rejects_non_string_node() -> None:
    """Object ids must be strings; the error names the node."""
    graph = nx.DiGraph()
    graph.add_edge(1, 2, kind="on")
    with pytest.raises(SceneError, match="node 1"):
        from_networkx(graph)


def test_from_networkx_rejects_misplaced_record() -> None:
    """A `relations` record of another pair is rejected."""
    scene = _tape()
    graph = to_networkx(scene)
    graph.edges["box", "tape"]["relations"] = graph.edges["box", "toothpaste"]["relations"]
    with pytest.raises(SceneError, match="belongs to pair"):
        from_networkx(graph)


def test_to_dot_tape_example() -> None:
    """The DOT text numbers the pick order and draws u -> v for u resting on v."""
    text = to_dot(_tape(), target="tape")
    assert text.startswith("digraph relgraph {") and text.rstrip().endswith("}")
    assert '"box" [label="1. box"];' in text
    assert '"toothpaste" [label="2. toothpaste"];' in text
    assert '"tape" [label="3. tape", penwidth=2];' in text
    assert '"box" -> "toothpaste";' in text
    assert '"toothpaste" -> "tape";' in text
    edges = [line for line in text.splitlines() if "->" in line and "//" not in line]
    assert len(edges) == 2


def test_to_dot_plan_argument_used_directly() -> None:
    """A Plan is drawn as it is; the same as planning the scene for that target."""
    the_plan = plan(_tape(), "toothpaste")
    assert to_dot(the_plan) == to_dot(_tape(), target="toothpaste")
    assert "tape" in to_dot(the_plan) and "color=gray" in to_dot(the_plan)
    with pytest.raises(SceneError, match="target"):
        to_dot(the_plan, target="tape")


def test_to_dot_marks_repairs() -> None:
    """Dropped predictions appear dotted with their probability; edges follow on_edges."""
    the_plan = plan(_cyclic())
    assert the_plan.repairs
    text = to_dot(the_plan)
    assert "dropped p = " in text
    for u, v in the_plan.on_edges:
        assert f'"{u}" -> "{v}"' in text


def _two_contradictions() -> Scene:
    """Two 3-cycles: in a-b-c the weak pair is reversed (a on c), in x-y-z it is dropped.

    "a on b" is recorded from b's side (``b under a``) so that both record orientations are met.
    """
    objects = [{"id": x, "label": x} for x in "abcxyz"]
    relations = [
        {"subject": "b", "object": "a", "kind": "under", "confidence": 0.9},
        {"subject": "b", "object": "c", "kind": "on", "confidence": 0.9},
        {"subject": "c", "object": "a", "probs": {"on": 0.5, "under": 0.45, "no_rel": 0.05}},
        {"subject": "x", "object": "y", "kind": "on", "confidence": 0.9},
        {"subject": "y", "object": "z", "kind": "on", "confidence": 0.9},
        {"subject": "z", "object": "x", "probs": {"on": 0.6, "under": 0.0, "no_rel": 0.4}},
    ]
    return Scene.model_validate({"objects": objects, "relations": relations})


_DOT_ARROW = re.compile(r'^  "([^"]+)" -> "([^"]+)"(?: \[(.*)\])?;$')


def _dot_arrows(text: str) -> list[tuple[str, str, str]]:
    """Every arrow of DOT text, sorted: (tail, head, "plain" / "repaired p = P" / "dropped p = P")."""
    arrows = []
    for line in text.splitlines():
        match = _DOT_ARROW.match(line)
        if match is None:
            assert " -> " not in line or line.lstrip().startswith("//"), line
            continue
        tail, head, attrs = match.groups()
        label = re.search(r'label="([^"]*)"', attrs or "")
        kind = label.group(1) if label else "plain"
        if kind.startswith("repaired"):
            assert "color=red" in attrs and "style=dashed" in attrs, line
        if kind.startswith("dropped"):
            assert "style=dotted" in attrs and "constraint=false" in attrs, line
        arrows.append((tail, head, kind))
    return sorted(arrows)


def test_to_dot_arrow_directions_with_dropped_and_repaired_relations() -> None:
    """Every arrow of a known scene points from the upper object to the lower: resolved edges
    plain, the reversed pair red from a to c, the predictions given up dotted and grey in the
    direction they were predicted (c on a, z on x)."""
    the_plan = plan(_two_contradictions())
    assert the_plan.on_edges == (("a", "b"), ("a", "c"), ("b", "c"), ("x", "y"), ("y", "z"))
    assert _dot_arrows(to_dot(the_plan)) == [
        ("a", "b", "plain"),
        ("a", "c", "repaired p = 0.45"),
        ("b", "c", "plain"),
        ("c", "a", "dropped p = 0.50"),
        ("x", "y", "plain"),
        ("y", "z", "plain"),
        ("z", "x", "dropped p = 0.60"),
    ]


def test_to_dot_quotes_odd_ids() -> None:
    """Ids and labels with quotes or backslashes are escaped."""
    scene = Scene.model_validate({"objects": [{"id": 'a"b', "label": "x\\y"}], "relations": []})
    text = to_dot(scene)
    assert '"a\\"b" [label="1. x\\\\y [a\\"b]"];' in text


def test_to_dot_unknown_target() -> None:
    """An unknown target raises TargetNotFoundError."""
    with pytest.raises(TargetNotFoundError):
        to_dot(_tape(), target="hammer")


def test_to_pddl_structure() -> None:
    """The domain is :strips only with pick / pick-K; the problem lists on, clear, blocked-by."""
    domain, problem = to_pddl(_tape())
    assert "(:requirements :strips)" in domain
    assert "(:action pick\n" in domain and "(:action pick-1\n" in domain
    assert "(on box toothpaste)" in problem and "(on toothpaste tape)" in problem
    assert "(clear box)" in problem
    assert "(blocked-by-1 toothpaste box)" in problem
    # the transitive reduction: tape waits for toothpaste only
    assert "(blocked-by-1 tape toothpaste)" in problem
    assert "(:goal (and (picked box) (picked toothpaste) (picked tape)))" in problem


def test_to_pddl_blocked_by_facts_are_the_transitive_reduction() -> None:
    """A chain with shortcut edges (a on b on c on e, a on c, a on e, d on e): each object is
    blocked by exactly the objects resting on it in the transitive reduction, no more."""
    objects = [{"id": x, "label": x} for x in "abcde"]
    pairs = [("a", "b"), ("b", "c"), ("a", "c"), ("c", "e"), ("d", "e"), ("a", "e")]
    relations = [{"subject": u, "object": v, "kind": "on"} for u, v in pairs]
    scene = Scene.model_validate({"objects": objects, "relations": relations})
    assert plan(scene).on_edges == tuple(sorted(pairs))
    domain, problem = to_pddl(scene)
    facts = re.findall(r"\((?:blocked-by-\d+|clear)[^()]*\)", problem.split("(:init", 1)[1])
    assert sorted(facts) == [
        "(blocked-by-1 b a)",
        "(blocked-by-1 c b)",
        "(blocked-by-2 e c d)",
        "(clear a)",
        "(clear d)",
    ]
    assert re.findall(r"\(:action (pick\S*)", domain) == ["pick", "pick-1", "pick-2"]
    for u, v in pairs:  # the readers' (on ...) facts keep every resolved edge
        assert f"(on {u} {v})" in problem


def test_to_pddl_names_are_safe_and_unique() -> None:
    """Ids that are not PDDL names are renamed uniquely and mapped in a comment."""
    scene = Scene.model_validate(
        {
            "objects": [
                {"id": "0", "label": "a"},
                {"id": "My Box", "label": "b"},
                {"id": "my_box", "label": "c"},
                {"id": "and", "label": "d"},
            ],
            "relations": [],
        }
    )
    _, problem = to_pddl(scene)
    objects_line = next(line for line in problem.splitlines() if "(:objects" in line)
    names = objects_line.strip()[len("(:objects ") : -1].split()
    assert len(set(names)) == 4
    assert all(name[0].isalpha() and name != "and" for name in names)
    assert "; o-0 = '0'" in problem


def test_pyperplan_tape_example(tmp_path: Path) -> None:
    """pyperplan parses the tape example; its optimal plan has len(plan.steps) actions."""
    scene = _tape()
    for target in (None, "tape", "toothpaste", "box"):
        domain, problem = to_pddl(scene, target)
        assert _optimal_length(tmp_path, domain, problem) == len(plan(scene, target).steps)


def test_pyperplan_scene_with_repairs(tmp_path: Path) -> None:
    """A contradictory scene is exported resolved; the optimal length still matches."""
    scene = _cyclic()
    assert plan(scene).repairs
    for target in (None, "a", "b", "c"):
        domain, problem = to_pddl(scene, target)
        assert _optimal_length(tmp_path, domain, problem) == len(plan(scene, target).steps)


@pytest.mark.parametrize("seed", range(5))
def test_pyperplan_random_scenes(tmp_path: Path, seed: int) -> None:
    """Random piles (some with contradictions): optimal lengths match for the scene and targets."""
    scene = _random_scene(seed, 6, noise=0.3 if seed % 2 else 0.0)
    targets = [None, *scene.ids[:2]]
    for target in targets:
        domain, problem = to_pddl(scene, target)
        assert _optimal_length(tmp_path, domain, problem) == len(plan(scene, target).steps)


def test_pddl_optimal_plan_is_safe(tmp_path: Path) -> None:
    """Every pyperplan plan picks an object only after all objects resting on it."""
    from pyperplan.search import breadth_first_search

    scene = _random_scene(11, 7, noise=0.3)
    the_plan = plan(scene)
    domain, problem = to_pddl(the_plan)
    (tmp_path / "d.pddl").write_text(domain)
    (tmp_path / "p.pddl").write_text(problem)
    solution = pyperplan_planner.search_plan(
        str(tmp_path / "d.pddl"), str(tmp_path / "p.pddl"), breadth_first_search, None
    )
    names = {name: object_id for object_id, name in export._pddl_names(scene.ids).items()}
    order = [names[op.name.strip("()").split()[1]] for op in solution]
    assert sorted(order) == sorted(scene.ids)
    assert relgraph.validate_plan(scene, order) == []


# The profile's number of examples (40 in ci): pyperplan's search on <= 6 objects takes under
# 0.1 s an example (3 s for 40 on a loaded 2-core machine); the 15 it once had saved little.
@settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scene=noisy_scenes(min_objects=3, max_objects=6) | consistent_scenes(max_objects=6))
def test_pddl_optimal_length_property(tmp_path: Path, scene: Scene) -> None:
    """On random consistent and contradictory scenes the optimal PDDL plan has len(steps) actions."""
    for target in (None, scene.ids[0]):
        domain, problem = to_pddl(scene, target)
        assert _optimal_length(tmp_path, domain, problem) == len(plan(scene, target).steps)


@settings(deadline=None)  # the profile's number of examples: a round trip takes milliseconds
@given(scene=noisy_scenes(max_objects=7) | consistent_scenes(max_objects=7))
def test_networkx_round_trip_property(scene: Scene) -> None:
    """from_networkx(to_networkx(s)) == s for random scenes."""
    assert from_networkx(to_networkx(scene)) == scene


# -- hardening: the wrong type is a documented error, never an AttributeError from inside -------

_WRONG = [None, 5, "scene.json", [1, 2], b"{}", object(), nx.Graph()]


@pytest.mark.parametrize("value", _WRONG, ids=lambda v: type(v).__name__)
@pytest.mark.parametrize(
    "function",
    [to_networkx, to_dot, lambda v: to_pddl(v), relgraph.plan, relgraph.resolve, relgraph.layers],
    ids=["to_networkx", "to_dot", "to_pddl", "plan", "resolve", "layers"],
)
def test_scene_functions_refuse_wrong_types_with_scene_error(function, value):
    """A value that is neither a Scene nor a mapping raises SceneError naming its type."""
    with pytest.raises(SceneError, match=type(value).__name__):
        function(value)


def test_to_networkx_refuses_a_plan_and_takes_a_mapping():
    """to_networkx of a Plan says to use Plan.to_networkx; a scene mapping is validated."""
    scene = {"objects": [{"id": "a", "label": "a"}], "relations": []}
    with pytest.raises(SceneError, match="plan.to_networkx"):
        to_networkx(relgraph.plan(scene))
    assert list(to_networkx(scene).nodes) == ["a"]


@pytest.mark.parametrize(
    "value", [None, 5, {"a": 1}, nx.Graph([("a", "b")]), [("a", "b")]], ids=repr
)
def test_from_networkx_refuses_what_is_not_a_digraph(value):
    """from_networkx of anything but a networkx.DiGraph raises SceneError naming the type."""
    with pytest.raises(SceneError, match="expected a networkx.DiGraph"):
        from_networkx(value)


def test_from_networkx_bad_attributes_are_scene_errors():
    """A bad node attribute, a record that is no mapping, odd positions: SceneError or ignored."""
    graph = nx.DiGraph()
    graph.add_node("a", label=5)
    with pytest.raises(SceneError, match="node 'a': label"):
        from_networkx(graph)
    graph = nx.DiGraph()
    graph.add_edge("a", "b", relations=[5])
    with pytest.raises(SceneError, match="not a Relation or a mapping"):
        from_networkx(graph)
    graph = nx.DiGraph()
    graph.add_edge("a", "b", relations=5)
    with pytest.raises(SceneError, match="'relations' must be a sequence"):
        from_networkx(graph)
    graph = nx.DiGraph()
    graph.add_edge("a", "b", kind="on", positions=5)  # not positions as to_networkx writes them
    assert from_networkx(graph).relations[0].kind == "on"
    graph = nx.DiGraph()
    graph.add_edge("a", "b\n", kind="on")
    with pytest.raises(SceneError, match="control character"):
        from_networkx(graph)


def test_lookups_and_orders_refuse_wrong_types():
    """get/remove of a non-str is TargetNotFoundError; a bad order or labels is SceneError."""
    scene = relgraph.Scene(objects=[{"id": "a", "label": "a"}])
    for bad in ([1], {"a": 1}, 5, None):
        with pytest.raises(relgraph.TargetNotFoundError):
            scene.get(bad)
        with pytest.raises(relgraph.TargetNotFoundError):
            scene.remove(bad)
    for order, words in (
        (None, "NoneType"),
        (5, "int"),
        ("a", "wrap one id"),
        ([["a"]], r"order\[0\]"),
    ):
        with pytest.raises(SceneError, match=words):
            relgraph.validate_plan(scene, order)
    for labels in (None, 5, "ab"):
        with pytest.raises(SceneError, match="labels: expected a sequence of str"):
            relgraph.Scene.from_matrix(labels, [[[0, 0, 1.0]]])
    with pytest.raises(SceneError, match="target must be a str"):
        relgraph.plan(scene, target=["a"])
