"""Tests of relgraph_vision.sim.flat: the flat world's piles, pictures and pick semantics."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import relgraph
from relgraph_vision.datasets import render_scene
from relgraph_vision.sim import FlatWorld, PickResult

SIZE = 128


def _above(scene: relgraph.Scene, target: str) -> set[str]:
    """Every id resting on ``target`` directly or through others, from the on records."""
    on = [(r.subject, r.object) for r in scene.relations if r.kind == "on"]
    found, todo = set(), [target]
    while todo:
        x = todo.pop()
        for a, b in on:
            if b == x and a not in found:
                found.add(a)
                todo.append(a)
    return found


def _leaf(scene: relgraph.Scene) -> relgraph.SceneObject:
    """An object nothing rests on."""
    return next(o for o in scene.objects if not _above(scene, o.id))


def test_it_is_a_world(check_world):
    """FlatWorld keeps the World contract: fresh images, truth in their pixels, picks that
    remove what they take and keep the other ids."""
    for seed in range(3):
        check_world(FlatWorld(seed, size=SIZE))


@pytest.mark.parametrize("under", [None, "tape"])
def test_first_picture_and_truth_are_the_generators(under):
    """A fresh world shows exactly what render_scene draws for the same seed and index."""
    for seed in range(3):
        world = FlatWorld(seed, index=2, under=under, size=SIZE)
        image, truth = render_scene(seed, index=2, size=SIZE, require_under=under)
        assert (world.observe() == image).all()
        assert world.truth() == truth


def test_same_seed_same_pile_other_index_other_pile():
    """The pile is a function of (seed, index): equal for equal arguments, else different."""
    a, b = FlatWorld(5, 1, under="cup", size=SIZE), FlatWorld(5, 1, under="cup", size=SIZE)
    assert (a.observe() == b.observe()).all() and a.truth() == b.truth()
    obj = _leaf(a.truth())
    assert a.pick(obj) == b.pick(obj)
    assert (a.observe() == b.observe()).all() and a.truth() == b.truth()
    c = FlatWorld(5, 2, under="cup", size=SIZE)
    assert not np.array_equal(a.observe(), c.observe())


def test_under_is_a_unique_target_with_something_on_it():
    """With ``under``, exactly one object has the label and something rests on it."""
    for index in range(6):
        world = FlatWorld(7, index, under="knife", size=SIZE)
        truth = world.truth()
        assert [o.id for o in truth.objects if o.label == "knife"] == [world.target]
        assert _above(truth, world.target)


def test_unsafe_pick_reports_what_rested_on_the_object():
    """Picking the covered target removes it and reports every object above it as disturbed."""
    world = FlatWorld(3, under="tape", size=SIZE)
    truth = world.truth()
    target = truth.get(world.target)
    result = world.pick(target)
    assert result.picked == target.id and not result.failed and result.collapse
    assert set(result.disturbed) == _above(truth, target.id)
    after = world.truth()
    assert target.id not in after.ids
    assert set(after.ids) == set(truth.ids) - {target.id}
    assert after.relations == tuple(
        r for r in truth.relations if target.id not in (r.subject, r.object)
    )


def test_safe_pick_disturbs_nothing_and_redraws_only_around_the_object():
    """A leaf pick disturbs nothing; far from it the new picture is the old one, pixel for pixel."""
    world = FlatWorld(4, under="box", size=SIZE)
    before = world.observe()
    truth = world.truth()
    leaf = _leaf(truth)
    assert world.pick(leaf) == PickResult(picked=leaf.id)
    after = world.observe()
    assert not np.array_equal(before, after)
    x1, y1, x2, y2 = (int(v) for v in leaf.bbox)
    near = np.zeros(before.shape[:2], np.uint8)
    near[y1 : y2 + 1, x1 : x2 + 1] = 1
    # the removed object, its shadow and the blur around them; its box bounds its visible part,
    # so widen it generously for the hidden part of a leaf (none) and the shadow
    near = cv2.dilate(near, np.ones((41, 41), np.uint8)).astype(bool)
    assert (before[~near] == after[~near]).all()
    # the other objects keep their ids and labels
    assert [(o.id, o.label) for o in world.truth().objects] == [
        (o.id, o.label) for o in truth.objects if o.id != leaf.id
    ]


def test_a_detection_is_grasped_by_what_lies_under_its_grasp_or_box():
    """A detection (not a truth object) over a leaf grasps that leaf, by its grasp or its box."""
    truth = FlatWorld(6, under="cup", size=SIZE).truth()
    leaf = _leaf(truth)
    with_grasp = leaf.model_copy(update={"id": "det-0"})
    box_only = leaf.model_copy(update={"id": "det-1", "grasps": ()})
    for detection in (with_grasp, box_only):
        world = FlatWorld(6, under="cup", size=SIZE)
        assert world.pick(detection).picked == leaf.id


def test_failed_grasp_on_background_changes_nothing():
    """A grasp over bare table grasps nothing: picked is None and the pile is unchanged."""
    world = FlatWorld(2, under="tape", size=SIZE)
    truth, image = world.truth(), world.observe()
    occupied = np.zeros((SIZE, SIZE), np.uint8)
    for o in truth.objects:
        x1, y1, x2, y2 = (int(v) for v in o.bbox)
        occupied[y1 : y2 + 1, x1 : x2 + 1] = 1
    free = cv2.distanceTransform(1 - occupied, cv2.DIST_L2, 3)
    y, x = np.unravel_index(int(np.argmax(free)), free.shape)
    assert free[y, x] > 8  # a patch of table at least 16 px across
    grasp = relgraph.Grasp(x=float(x), y=float(y), w=10, h=5, theta=0)
    miss = relgraph.SceneObject(id="ghost-0", label="cup", grasps=(grasp,))
    result = world.pick(miss)
    assert result.failed and not result.collapse and result.picked is None
    assert world.truth() == truth and (world.observe() == image).all()
    box_miss = relgraph.SceneObject(id="ghost-1", label="cup", bbox=(x - 4, y - 4, x + 4, y + 4))
    assert world.pick(box_miss).failed


def test_n_objects_asks_for_more_objects():
    """n_objects sets how many objects are tried; the pile never holds more."""
    counts = [len(FlatWorld(s, n_objects=8, size=160).truth().objects) for s in range(3)]
    assert max(counts) <= 8 and max(counts) > 5


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"seed": -1}, "seed"),
        ({"seed": 0, "index": 1.5}, "index"),
        ({"seed": 0, "mode": "tower"}, "mode"),
        ({"seed": 0, "n_objects": 1}, "n_objects"),
        ({"seed": 0, "n_objects": 16}, "n_objects"),
        ({"seed": 0, "under": "sofa"}, "sofa"),
        ({"seed": 0, "size": 32}, "size"),
    ],
)
def test_bad_arguments_are_refused(kwargs, words):
    """Each bad constructor argument raises ValueError naming it."""
    with pytest.raises(ValueError, match=words):
        FlatWorld(**kwargs)


def test_pick_refuses_what_is_not_an_object():
    """pick() takes a SceneObject; anything else, or an object with no grasp and no box, is refused."""
    world = FlatWorld(0, size=SIZE)
    with pytest.raises(TypeError, match="SceneObject"):
        world.pick("1")
    with pytest.raises(ValueError, match="neither a grasp nor a box"):
        world.pick(relgraph.SceneObject(id="x", label="cup"))


def test_the_flat_world_has_no_closer_look():
    """FlatWorld.look raises LookNotSupportedError (a NotImplementedError) naming the physics world."""
    from relgraph_vision.sim import LookNotSupportedError

    with pytest.raises(LookNotSupportedError, match="physics world") as err:
        FlatWorld(3, under="tape", size=96).look(10, 10)
    assert isinstance(err.value, NotImplementedError)


@pytest.mark.parametrize("obj", [None, "1", {"id": "1"}])
def test_flat_pick_of_a_non_object_is_a_type_error(obj):
    """FlatWorld.pick(None | "1" | dict) raises the project's TypeError, as the physics world."""
    from relgraph_vision.sim import WorldTypeError

    with pytest.raises(WorldTypeError, match="relgraph.SceneObject"):
        FlatWorld(3, under="tape", size=96).pick(obj)


def test_flat_pick_has_one_view_and_bounds_huge_grasps():
    """Only view 0 exists; a grasp 10^12 px wide is clipped to the image, not drawn whole."""
    from relgraph_vision.sim import WorldValueError

    world = FlatWorld(3, under="tape", size=96)
    tape = world.truth().get(world.target)
    with pytest.raises(WorldValueError, match="one view"):
        world.pick(tape, view=1)
    huge = relgraph.Grasp(x=48.0, y=48.0, w=1e12, h=1e12, theta=30.0)
    assert isinstance(
        world.pick(relgraph.SceneObject(id="d", label="box", grasps=(huge,))), PickResult
    )
    far = relgraph.Grasp(x=1e12, y=-1e12, w=10.0, h=10.0, theta=0.0)
    assert world.pick(relgraph.SceneObject(id="d", label="box", grasps=(far,))).failed


def test_clipping_keeps_the_pixels_of_a_grasp_inside_the_image():
    """A rectangle near the image is filled as it is; one reaching 10^6-10^12 px beyond it is
    cut first and fills the pixels whose centres it covers (off only within 1.5 px of an edge)."""
    from relgraph_vision.geometry import grasps_to_corners
    from relgraph_vision.sim.flat import _clip_polygon

    rng = np.random.default_rng(2)
    near = grasps_to_corners(np.array([[20.0, 30.0, 50.0, 10.0, 30.0]])).reshape(4, 2)
    assert _clip_polygon(near, 40, 40) is near
    v, u = np.mgrid[0:40, 0:40].astype(np.float64)
    for _ in range(200):
        x, y, theta = rng.uniform(-20, 60), rng.uniform(-20, 60), rng.uniform(-90, 90)
        w, h = 10.0 ** rng.uniform(6, 12), rng.uniform(4, 30)
        corners = grasps_to_corners(np.array([[x, y, w, h, theta]])).reshape(4, 2)
        cut = np.zeros((40, 40), np.uint8)
        inside = _clip_polygon(corners, 40, 40)
        if len(inside) >= 3:
            cv2.fillConvexPoly(cut, np.round(inside).astype(np.int32), 1)
        t = np.radians(theta)
        along = (u - x) * np.cos(t) + (v - y) * np.sin(t)
        across = -(u - x) * np.sin(t) + (v - y) * np.cos(t)
        exact = (np.abs(along) <= w / 2) & (np.abs(across) <= h / 2)
        edge = np.abs(np.abs(across) - h / 2) < 1.5
        assert not ((cut.astype(bool) != exact) & ~edge).any()


@pytest.mark.parametrize("size", ["64", 64.9, True])
def test_flat_sizes_that_are_not_ints_are_refused(size):
    """FlatWorld(size="64" | 64.9 | True) is refused, not converted."""
    from relgraph_vision.sim import WorldTypeError

    with pytest.raises(WorldTypeError, match="size"):
        FlatWorld(0, size=size)
