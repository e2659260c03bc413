"""Tests of cycle resolution: components, exact DP vs brute force, heuristic, repairs."""

from __future__ import annotations

import itertools
import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from relgraph import Repair, Scene, plan, resolve
from relgraph._probability import A_ON_B, B_ON_A, NONE, log_probs
from relgraph._resolve import best_order, heuristic_order, order_value, strong_components
from relgraph.testing import consistent_scenes, large_scenes, noisy_scenes


def _brute_force_log_likelihood(scene: Scene) -> float:
    """Max over all total orders of the sum over pairs of max(log P(forward on), log P(none))."""
    table = scene._table
    logs = log_probs(table.p)
    best = -math.inf
    for perm in itertools.permutations(range(table.n)):
        pos = np.empty(table.n, dtype=np.int64)
        pos[list(perm)] = np.arange(table.n)
        forward = np.where(pos[table.a] < pos[table.b], A_ON_B, B_ON_A)
        rows = np.arange(len(forward))
        best = max(best, float(np.maximum(logs[rows, forward], logs[:, NONE]).sum()))
    return best


def _cycle_scene(n: int, seed: int) -> Scene:
    """A fully cyclic component: o0 on o1 on ... on o{n-1} on o0, plus random chords."""
    rng = np.random.default_rng(seed)
    m = np.zeros((n, n, 3))
    m[:, :, 2] = 1.0
    for i in range(n):
        j = (i + 1) % n
        on = rng.uniform(0.5, 0.95)
        m[i, j] = (on, 0.0, 1.0 - on)
        m[j, i] = (0.0, on, 1.0 - on)
    for _ in range(n):
        i, j = rng.choice(n, 2, replace=False)
        if (i - j) % n in (1, n - 1):
            continue  # keep the cycle itself intact
        p = rng.dirichlet((2.0, 1.0, 1.0))
        m[i, j] = p
        m[j, i] = p[[1, 0, 2]]
    return Scene.from_matrix([f"c{k}" for k in range(n)], m, ids=[f"c{k:02d}" for k in range(n)])


@given(st.integers(1, 40), st.lists(st.tuples(st.integers(0, 39), st.integers(0, 39)), max_size=80))
def test_strong_components_match_networkx(n, edges):
    """Nodes on a cycle share a label iff networkx puts them in one component."""
    edges = [(u % n, v % n) for u, v in edges if u % n != v % n]
    src = np.array([u for u, _ in edges], dtype=np.int64)
    dst = np.array([v for _, v in edges], dtype=np.int64)
    labels = strong_components(n, src, dst)
    graph = nx.DiGraph(edges)
    graph.add_nodes_from(range(n))
    expected = [c for c in nx.strongly_connected_components(graph) if len(c) > 1]
    got: dict[int, set[int]] = {}
    for node, lab in enumerate(labels.tolist()):
        if lab >= 0:
            got.setdefault(lab, set()).add(node)
    assert sorted(map(sorted, got.values())) == sorted(map(sorted, expected))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
def test_best_order_equals_brute_force(n):
    """The subset DP finds the maximum over all n! orders."""
    rng = np.random.default_rng(n)
    for _ in range(5):
        gain = rng.normal(size=(n, n))
        best = max(order_value(gain, p) for p in itertools.permutations(range(n)))
        assert order_value(gain, best_order(gain)) == pytest.approx(best, abs=1e-9)


def test_best_order_respects_blockers_and_prefers_smaller_index_on_ties():
    """Blockers force precedence; with all values equal, the identity order wins."""
    assert best_order(np.zeros((4, 4))) == [0, 1, 2, 3]
    assert best_order(np.zeros((3, 3)), blockers=np.array([0b100, 0, 0])) == [1, 2, 0]


def test_best_order_waits_for_every_blocker():
    """An item with two blockers goes after both, even when the gains prefer it earlier."""
    gain = np.zeros((3, 3))
    gain[2, 0] = gain[2, 1] = 5.0  # item 2 would rather go first
    gain[0, 1] = 1.0
    assert best_order(gain, blockers=np.array([0, 0, 0b011])) == [0, 1, 2]
    assert best_order(gain, blockers=np.array([0, 0, 0b001])) == [0, 2, 1]


def test_strong_components_leave_a_node_between_two_cycles_out():
    """A node on a path from one cycle to another is on no cycle: label -1."""
    src = np.array([0, 1, 2, 2, 3, 4, 5])
    dst = np.array([1, 2, 0, 3, 4, 5, 4])
    labels = strong_components(6, src, dst).tolist()
    assert labels[3] == -1 and labels[0] == labels[1] == labels[2] >= 0
    assert labels[4] == labels[5] >= 0 and labels[4] != labels[0]


@pytest.mark.parametrize("n", [8, 10, 12])
def test_exact_is_at_least_heuristic_on_mid_size_components(n):
    """On mid-size random components the exact value is >= the heuristic one."""
    rng = np.random.default_rng(100 + n)
    for _ in range(3):
        gain = rng.normal(size=(n, n))
        exact = order_value(gain, best_order(gain))
        heuristic_value = order_value(gain, heuristic_order(gain))
        assert exact >= heuristic_value - 1e-9
        assert heuristic_value >= order_value(gain, list(range(n))) - 1e-9 or n < 2


def test_heuristic_order_is_a_permutation_that_follows_a_dag():
    """On an acyclic preference the heuristic returns a topological order."""
    n = 20
    gain = np.triu(np.ones((n, n)), k=1)[::-1, ::-1]  # prefer higher index first
    assert heuristic_order(gain) == list(range(n))[::-1]


def _value(gain: np.ndarray, order: list[int]) -> float:
    """Sum of gain[u, v] over the pairs with u before v, written out (independent of order_value)."""
    return float(sum(gain[u, v] for i, u in enumerate(order) for v in order[i + 1 :]))


def _best_insertion_gain(gain: np.ndarray, order: list[int]) -> float:
    """The largest rise of the order's value that moving one item to another place gives."""
    base = _value(gain, order)
    best = 0.0
    for i, x in enumerate(order):
        rest = order[:i] + order[i + 1 :]
        for place in range(len(order)):
            if place != i:
                best = max(best, _value(gain, rest[:place] + [x] + rest[place:]) - base)
    return best


@st.composite
def gain_matrices(draw: st.DrawFn, *, min_size: int = 8, max_size: int = 20) -> np.ndarray:
    """A random n x n gain matrix: normal, log-probability-like (<= 0), or integers with ties."""
    n = draw(st.integers(min_size, max_size))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["normal", "log", "ties", "sparse"]))
    if kind == "normal":
        return rng.normal(size=(n, n))
    if kind == "log":  # as resolve_table builds it: max(log P(on), log P(none)) per ordered pair
        return np.log(rng.uniform(1e-3, 1.0, size=(n, n)))
    if kind == "ties":
        return rng.integers(-2, 3, size=(n, n)).astype(float)
    return rng.normal(size=(n, n)) * (rng.uniform(size=(n, n)) < 0.2)


@given(gain_matrices())
def test_heuristic_order_leaves_no_improving_insertion_move(gain):
    """On random 8-20-item instances the heuristic's local search ends in a local optimum: no
    single item moved to another place raises the order's value."""
    order = heuristic_order(gain)
    assert sorted(order) == list(range(len(gain)))
    value = _value(gain, order)
    assert _best_insertion_gain(gain, order) <= 1e-9 * (1.0 + abs(value))
    # hence (moving each item to the back) it is worth at least its reverse, i.e. at least the
    # average value of a random order
    assert value >= _value(gain, order[::-1]) - 1e-9 * (1.0 + abs(value))


@given(consistent_scenes(max_objects=8))
def test_consistent_scene_is_never_changed(scene):
    """A consistent scene resolves to its most likely states, with no repairs."""
    res = resolve(scene)
    assert res.repairs == () and res.exact
    table = scene._table
    logs = log_probs(table.p)
    assert res.log_likelihood == pytest.approx(float(logs.max(axis=1).sum()))


@given(noisy_scenes(max_objects=8))
def test_resolved_graph_is_acyclic_and_repairs_explain_changes(scene):
    """The resolved on-edges form a DAG; each repair names a changed pair with its cost."""
    res = resolve(scene)
    graph = nx.DiGraph(res.on_edges)
    assert nx.is_directed_acyclic_graph(graph)
    assert res.repairs
    for rep in res.repairs:
        assert rep.cost >= 0
        assert rep.cost == pytest.approx(
            math.log(max(rep.likely_probability, 1e-6))
            - math.log(max(rep.chosen_probability, 1e-6))
        )
        if rep.chosen_kind == "no_rel":
            assert not graph.has_edge(rep.subject, rep.object)
            assert not graph.has_edge(rep.object, rep.subject)
        elif rep.chosen_kind == "under":
            assert graph.has_edge(rep.object, rep.subject)


@given(st.one_of(noisy_scenes(max_objects=7), consistent_scenes(max_objects=7)))
def test_exact_resolution_equals_brute_force_over_all_orders(scene):
    """For n <= 7 the resolution's log-likelihood is the best over every total order."""
    assert resolve(scene).log_likelihood == pytest.approx(_brute_force_log_likelihood(scene))


def test_paper_style_triangle_drops_the_weakest_edge():
    """A on B, B on C, C on A: the least confident edge is dropped, with its probability."""
    scene = Scene(
        objects=[{"id": i, "label": i} for i in ("box", "tape", "cup")],
        relations=[
            {"subject": "box", "object": "tape", "kind": "on", "confidence": 0.9},
            {"subject": "tape", "object": "cup", "kind": "on", "confidence": 0.8},
            {"subject": "cup", "object": "box", "kind": "on", "confidence": 0.41},
        ],
    )
    res = resolve(scene)
    assert res.on_edges == (("box", "tape"), ("tape", "cup"))
    (rep,) = res.repairs
    assert str(rep) == "dropped 'cup on box' (p = 0.41)"
    assert rep.chosen_kind == "no_rel" and rep.chosen_probability == pytest.approx(0.295)


def test_reversal_is_reported_as_reversed():
    """A pair whose reverse is nearly as likely gets reversed, not dropped."""
    scene = Scene(
        objects=[{"id": i, "label": i} for i in "abc"],
        relations=[
            {"subject": "a", "object": "b", "kind": "on", "confidence": 0.9},
            {"subject": "b", "object": "c", "kind": "on", "confidence": 0.9},
            {"subject": "c", "object": "a", "probs": {"on": 0.5, "under": 0.45, "no_rel": 0.05}},
        ],
    )
    (rep,) = resolve(scene).repairs
    assert (rep.subject, rep.object, rep.likely_kind, rep.chosen_kind) == ("c", "a", "on", "under")
    assert str(rep) == "reversed 'c on a' (p = 0.50) to 'a on c' (p = 0.45)"


def test_repair_str_for_each_kind():
    """str(Repair) reads as dropped / reversed / added."""
    common = {"subject": "tape", "object": "box", "cost": 0.1}
    dropped = Repair(
        likely_kind="on",
        likely_probability=0.41,
        chosen_kind="no_rel",
        chosen_probability=0.3,
        **common,
    )
    added = Repair(
        likely_kind="no_rel",
        likely_probability=0.5,
        chosen_kind="on",
        chosen_probability=0.4,
        **common,
    )
    assert str(dropped) == "dropped 'tape on box' (p = 0.41)"
    assert str(added).startswith("added 'tape on box' (p = 0.40)")


def test_large_component_is_heuristic_and_still_acyclic():
    """A 20-object cycle is solved heuristically: exact is False, the result a DAG."""
    scene = _cycle_scene(20, seed=5)
    res = resolve(scene)
    assert not res.exact and res.repairs
    assert nx.is_directed_acyclic_graph(nx.DiGraph(res.on_edges))
    assert plan(scene).exact is False


def test_fourteen_object_cycle_is_exact():
    """A fully cyclic 14-object component is solved exactly."""
    scene = _cycle_scene(14, seed=3)
    res = resolve(scene)
    assert res.exact and res.repairs
    assert nx.is_directed_acyclic_graph(nx.DiGraph(res.on_edges))


def test_cross_component_pairs_keep_their_most_likely_state():
    """Edges between a cycle and the rest of the scene are never repaired."""
    scene = Scene(
        objects=[{"id": i, "label": i} for i in "abcd"],
        relations=[
            {"subject": "a", "object": "b", "kind": "on", "confidence": 0.9},
            {"subject": "b", "object": "c", "kind": "on", "confidence": 0.9},
            {"subject": "c", "object": "a", "kind": "on", "confidence": 0.6},
            {"subject": "c", "object": "d", "kind": "on", "confidence": 0.5},
        ],
    )
    res = resolve(scene)
    assert ("c", "d") in res.on_edges
    assert [(r.subject, r.object) for r in res.repairs] == [("c", "a")]


def test_resolve_accepts_a_mapping():
    """resolve validates a mapping as a Scene."""
    res = resolve({"objects": [{"id": "a", "label": "x"}]})
    assert res.on_edges == () and res.repairs == () and res.log_likelihood == 0.0


@given(large_scenes(min_objects=15, max_objects=30, cycle_objects=(15, 20)))
def test_large_cyclic_components_resolve_soundly(scene):
    """A cycle of 15-20 objects is resolved heuristically (exact is False) into a DAG whose
    states give the reported log-likelihood, with one repair per changed pair, and no worse
    than a random order on average (what a local optimum of the order guarantees)."""
    res = resolve(scene)
    assert not res.exact
    edges = set(res.on_edges)
    assert nx.is_directed_acyclic_graph(nx.DiGraph(res.on_edges))
    table = scene._table
    ids = table.ids
    logs = np.log(np.maximum(table.p, 1e-6))
    chosen = [
        A_ON_B if (ids[a], ids[b]) in edges else B_ON_A if (ids[b], ids[a]) in edges else NONE
        for a, b in zip(table.a.tolist(), table.b.tolist(), strict=True)
    ]
    rows = np.arange(len(chosen))
    assert res.log_likelihood == pytest.approx(float(logs[rows, chosen].sum()), abs=1e-9)
    assert len(res.repairs) == int((np.argmax(table.p, axis=1) != np.array(chosen)).sum())
    forward = np.maximum(logs[:, A_ON_B], logs[:, NONE])
    backward = np.maximum(logs[:, B_ON_A], logs[:, NONE])
    average = float((forward + backward).sum()) / 2
    assert res.log_likelihood >= average - 1e-9 * (1.0 + abs(average))
