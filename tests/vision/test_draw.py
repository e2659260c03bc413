"""Tests of relgraph_vision.draw: the annotated image and the relationship tree picture."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

import relgraph
from relgraph_vision.draw import draw, draw_tree, grasp_corners

RED = (230, 30, 30)  # draw's target colour


def _scene(grasps=True):
    """box-0 on tape-0, cup-0 unrelated; box-0 has one grasp (if ``grasps``)."""
    m = np.tile(np.array([0.0, 0.0, 1.0]), (3, 3, 1))
    m[0, 1], m[1, 0] = (0.9, 0.05, 0.05), (0.05, 0.9, 0.05)
    grasp = relgraph.Grasp(x=35, y=30, w=30, h=10, theta=30, score=0.8)
    return relgraph.Scene.from_matrix(
        ["box", "tape", "cup"],
        m,
        ids=["box-0", "tape-0", "cup-0"],
        scores=[0.9, 0.8, 0.7],
        boxes=[(10, 10, 60, 50), (30, 30, 110, 90), (130, 10, 150, 40)],
        grasps=[[grasp] if grasps else [], [], []],
    )


def _has_colour(image, colour, tolerance=0):
    distance = np.abs(image.astype(int) - np.array(colour)).sum(axis=2)
    return bool((distance <= tolerance).any())


def test_draw_returns_an_annotated_copy_of_the_same_size():
    """draw gives uint8 RGB of the input's size, changes pixels, leaves the input alone."""
    image = np.full((100, 160, 3), 40, np.uint8)
    picture = draw(image, _scene())
    assert picture.shape == image.shape and picture.dtype == np.uint8
    assert (image == 40).all()
    assert (picture != 40).any(axis=2).mean() > 0.02


def test_draw_marks_grasps_and_relations():
    """Grasps add white gripper plates; a likely "on" pair adds a gold arrow."""
    image = np.zeros((100, 160, 3), np.uint8)
    scene = _scene()
    bare = _scene(grasps=False)
    with_grasps, without = draw(image, scene), draw(image, bare)
    changed = (with_grasps != without).any(axis=2)
    assert changed.any() and (with_grasps[changed].min(axis=1) > 200).any()
    unrelated = relgraph.Scene.from_matrix(
        ["box", "tape", "cup"],
        np.tile([0.0, 0.0, 1.0], (3, 3, 1)),
        boxes=[o.bbox for o in bare.objects],
    )
    gold = (255, 215, 0)
    assert _has_colour(without, gold, 40) and not _has_colour(draw(image, unrelated), gold, 40)


def test_draw_with_plan_shows_target_and_pick_numbers():
    """A plan adds the red target outline; without a plan there is no red."""
    scene = _scene()
    image = np.zeros((100, 160, 3), np.uint8)
    assert not _has_colour(draw(image, scene), RED)
    assert _has_colour(draw(image, scene, relgraph.plan(scene, target="tape-0")), RED)


def test_draw_accepts_paths_grayscale_and_empty_scenes(tmp_path):
    """A path or a grayscale array works; an empty scene returns the image unchanged."""
    gray = np.full((30, 40), 7, np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), gray)
    empty = relgraph.Scene.from_matrix([], np.zeros((0, 0, 3)))
    for image in (gray, tmp_path / "g.png"):
        picture = draw(image, empty)
        assert picture.shape == (30, 40, 3) and (picture == 7).all()
    with pytest.raises(TypeError, match="float64"):
        draw(np.zeros((4, 4, 3)), empty)


def test_grasp_corners_follow_width_along_theta():
    """Edge p1 -> p2 has length w in direction theta; p2 -> p3 has length h."""
    p = grasp_corners(50, 40, 20, 6, 30)
    d = p[1] - p[0]
    assert math.hypot(*d) == pytest.approx(20)
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(30)
    assert math.hypot(*(p[2] - p[1])) == pytest.approx(6)
    assert p.mean(axis=0) == pytest.approx([50, 40])


def test_draw_tree_renders_rows_and_highlights_the_target():
    """The tree is a non-blank RGB image; a plan's target is outlined in red."""
    scene = _scene()
    tree = draw_tree(scene)
    assert tree.dtype == np.uint8 and tree.ndim == 3 and tree.shape[2] == 3
    assert (tree < 128).any() and not _has_colour(tree, RED)
    planned = draw_tree(relgraph.plan(scene, target="tape-0"))
    assert _has_colour(planned, RED)


def test_draw_tree_puts_supports_below():
    """box-0 rests on tape-0, so tape-0's row is lower: the picture is two rows tall."""
    one_row = relgraph.Scene.from_matrix(["a", "b"], np.tile([0.0, 0.0, 1.0], (2, 2, 1)))
    assert draw_tree(_scene()).shape[0] > draw_tree(one_row).shape[0]


def test_draw_tree_edge_cases():
    """An empty scene still gives a picture; anything else is a TypeError."""
    empty = relgraph.Scene.from_matrix([], np.zeros((0, 0, 3)))
    assert draw_tree(empty).shape[2] == 3
    with pytest.raises(TypeError, match="dict"):
        draw_tree({"objects": []})
