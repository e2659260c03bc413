"""Tests of relgraph_vision.geometry.table_heights: heights above the table from depth."""

from __future__ import annotations

import numpy as np
import pytest

from relgraph_vision.geometry import table_heights


def _tilted_view(size=(6, 8), degrees=30.0, distance=0.8):
    """A camera looking at a flat table ``degrees`` from straight down: the exact depth of each
    pixel's ray on the table, the intrinsics and the table plane in the camera frame."""
    tilt = np.radians(degrees)
    fx = fy = 10.0
    cx, cy = (size[1] - 1) / 2, (size[0] - 1) / 2
    normal = np.array([0.0, -np.sin(tilt), -np.cos(tilt)])  # up, in the camera frame
    d = distance  # the table passes `distance` from the camera along -normal
    v, u = np.mgrid[0 : size[0], 0 : size[1]].astype(np.float64)
    ray = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)  # per metre z
    z = -d / (ray @ normal)  # n . (z ray) + d = 0
    return z, (fx, fy, cx, cy), (*normal, d)


def test_the_table_is_at_zero_and_a_raised_point_at_its_height():
    """Every pixel of a tilted view of the table is at height 0; a point moved 5 cm towards the
    table's normal along its ray reads 0.05; no reading is NaN."""
    z, intrinsics, plane = _tilted_view()
    heights = table_heights(z, intrinsics, plane)
    assert heights.shape == z.shape and np.abs(heights).max() < 1e-12
    raised = z.copy()
    fx, fy, cx, cy = intrinsics
    ray = np.array([(3 - cx) / fx, (2 - cy) / fy, 1.0])
    raised[2, 3] = z[2, 3] + 0.05 / (ray @ np.array(plane[:3]))  # n . ray < 0: nearer
    raised[0, 0], raised[1, 1] = 0.0, np.nan
    heights = table_heights(raised, intrinsics, plane)
    assert heights[2, 3] == pytest.approx(0.05)
    assert np.isnan(heights[0, 0]) and np.isnan(heights[1, 1])
    assert np.isfinite(heights).sum() == z.size - 2


@pytest.mark.parametrize(
    ("depth", "intrinsics", "plane", "message"),
    [
        (np.ones(4), (1, 1, 0, 0), (0, 0, -1, 1), "2-D"),
        (np.ones((2, 2)), (1, 1, 0), (0, 0, -1, 1), "four numbers"),
        (np.ones((2, 2)), (0, 1, 0, 0), (0, 0, -1, 1), "fx, fy != 0"),
        (np.ones((2, 2)), (1, 1, 0, 0), (0, 0, -2, 1), "unit normal"),
        (np.ones((2, 2)), (1, 1, 0, 0), "plane", "four numbers"),
    ],
)
def test_bad_arguments_are_named(depth, intrinsics, plane, message):
    with pytest.raises(ValueError, match=message):
        table_heights(depth, intrinsics, plane)
