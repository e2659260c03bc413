"""Shared checks for the tests of the tabletop worlds."""

from __future__ import annotations

import numpy as np
import pytest

from relgraph_vision.sim import World


def _check_world(world) -> None:
    """Check what the ``World`` protocol promises, by behaviour: observe gives a fresh uint8
    RGB image, truth is in its pixels with unique ids, and picking an object that carries
    nothing removes it alone, keeps the other ids, and changes the picture."""
    assert isinstance(world, World)
    image = world.observe()
    h, w = image.shape[:2]
    assert image.dtype == np.uint8 and image.shape == (h, w, 3)
    image[:] = 0
    assert world.observe().any(), "observe() must return a copy"
    scene = world.truth()
    ids = [o.id for o in scene.objects]
    assert len(ids) == len(set(ids)) >= 2
    for o in scene.objects:
        if o.bbox is not None:
            x1, y1, x2, y2 = o.bbox
            assert 0 <= x1 < x2 <= w and 0 <= y1 < y2 <= h, o
    loaded = {r.object for r in scene.relations}
    top = next(o for o in scene.objects if o.id not in loaded and o.grasps)
    before = world.observe()
    result = world.pick(top)
    assert result.picked == top.id and not result.failed
    after = world.truth()
    left = {o.id for o in after.objects}
    assert left <= set(ids) - {top.id}
    if not result.collapse:
        assert left == set(ids) - {top.id}
    assert not np.array_equal(world.observe(), before)


@pytest.fixture
def check_world():
    """The World contract check, as a function of a world."""
    return _check_world
