"""Tests of the public hypothesis strategies in relgraph.testing."""

from __future__ import annotations

import networkx as nx
import pytest
from hypothesis import given

from relgraph import Scene, resolve
from relgraph.testing import consistent_scenes, large_scenes, noisy_scenes


@given(consistent_scenes(min_objects=2, max_objects=5))
def test_consistent_scenes_need_no_repair(scene):
    """Consistent scenes are valid, within the size bounds, and resolve with no repair."""
    assert isinstance(scene, Scene)
    assert 2 <= len(scene.objects) <= 5
    assert resolve(scene).repairs == ()


@given(consistent_scenes(max_objects=6, deterministic=True))
def test_deterministic_scenes_have_certain_records(scene):
    """deterministic=True gives only records with a certain state."""
    for r in scene.relations:
        assert max(r.triple()) == 1.0


@given(noisy_scenes(min_objects=4, max_objects=7, max_cycles=3))
def test_noisy_scenes_contain_a_contradiction(scene):
    """Noisy scenes have a cycle in their most likely graph, so resolution repairs something."""
    assert 4 <= len(scene.objects) <= 7
    assert resolve(scene).repairs


def test_strategies_take_keyword_arguments_only():
    """Parameters are keyword-only; noisy_scenes needs room for a cycle."""
    with pytest.raises(TypeError):
        consistent_scenes(1, 3)  # type: ignore[misc]
    with pytest.raises(ValueError, match="min_objects >= 3"):
        noisy_scenes(min_objects=2)


@given(large_scenes(min_objects=15, max_objects=22, cycle_objects=(15, 20)))
def test_large_scenes_with_a_cycle_are_above_the_exact_limits(scene):
    """large_scenes with a cycle: within the size bounds, a strongly connected component of at
    least 15 objects in the most likely graph, so resolution is heuristic."""
    assert 15 <= len(scene.objects) <= 22
    likely = nx.DiGraph()
    for r in scene.relations:
        on, under, none = r.triple()
        if on > max(under, none):
            likely.add_edge(r.subject, r.object)
        elif under > max(on, none):
            likely.add_edge(r.object, r.subject)
    assert max(len(c) for c in nx.strongly_connected_components(likely)) >= 15
    assert not resolve(scene).exact


@given(large_scenes(min_objects=13, max_objects=16))
def test_large_scenes_without_a_cycle_are_consistent(scene):
    """Without cycle_objects the scene needs no repair, and has more than 12 objects to order."""
    assert 13 <= len(scene.objects) <= 16
    assert resolve(scene).repairs == ()


def test_large_scenes_check_their_bounds():
    """A cycle longer than the smallest scene, or shorter than 3, is refused."""
    with pytest.raises(ValueError, match="cycle_objects"):
        large_scenes(min_objects=13, cycle_objects=(15, 20))
    with pytest.raises(ValueError, match="cycle_objects"):
        large_scenes(cycle_objects=(2, 5))
