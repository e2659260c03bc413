"""Tests of the public hypothesis strategies in relgraph.testing."""

from __future__ import annotations

import pytest
from hypothesis import given

from relgraph import Scene, resolve
from relgraph.testing import consistent_scenes, noisy_scenes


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
