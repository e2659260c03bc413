"""Tests of relgraph_vision._boxes: union/intersection boxes, rotated IoU and rotated NMS."""

import cv2
import numpy as np
import pytest
import torch

from relgraph_vision._boxes import (
    boxes_intersect,
    intersection_boxes,
    rotated_corners,
    rotated_iou,
    rotated_nms,
    union_boxes,
)


def test_union_boxes_cover_both():
    """The union box is the smallest box holding both boxes."""
    a = torch.tensor([[0.0, 0, 2, 2], [5.0, 5, 6, 6]])
    b = torch.tensor([[1.0, -1, 3, 1], [0.0, 0, 1, 1]])
    assert union_boxes(a, b).tolist() == [[0, -1, 3, 2], [0, 0, 6, 6]]


def test_intersection_boxes_overlap_disjoint_and_edge_sharing():
    """Overlapping pairs give their overlap, disjoint ones a zero box; a shared edge column overlaps."""
    a = torch.tensor([[0.0, 0, 4, 4], [0.0, 0, 1, 1], [0.0, 0, 2, 2], [0.0, 0, 4, 4]])
    b = torch.tensor([[2.0, 1, 6, 3], [3.0, 3, 4, 4], [2.0, 0, 3, 2], [1.0, 1, 2, 2]])
    boxes, valid = intersection_boxes(a, b)
    assert valid.tolist() == [True, False, True, True]
    assert boxes.tolist() == [[2, 1, 4, 3], [0, 0, 0, 0], [2, 0, 2, 2], [1, 1, 2, 2]]


def test_edge_adjacent_boxes_share_a_pixel():
    """Boxes include their last pixel: x2 == x1' (or y2 == y1') is a one-pixel overlap, x2 + 1 == x1' is not."""
    lower = torch.tensor([[10.0, 40, 60, 80]])
    # The upper object's box ends on the row where the lower one's starts (edge-adjacent).
    upper = torch.tensor([[20.0, 5, 50, 40]])
    boxes, valid = intersection_boxes(upper, lower)
    assert valid.tolist() == [True]
    assert boxes.tolist() == [[20.0, 40.0, 50.0, 40.0]]
    gap = torch.tensor([[20.0, 5, 50, 39]])  # ends one row above: no shared pixel
    assert intersection_boxes(gap, lower)[1].tolist() == [False]
    assert boxes_intersect(torch.cat([lower, upper, gap])).int().tolist() == [
        [1, 1, 0],
        [1, 1, 1],
        [0, 1, 1],
    ]
    # A fractional (predicted) box sharing less than a pixel keeps a non-inverted overlap box.
    boxes, valid = intersection_boxes(torch.tensor([[20.0, 5, 50, 39.5]]), lower)
    assert valid.tolist() == [True] and boxes.tolist() == [[20.0, 40.0, 50.0, 40.0]]


def test_intersection_is_symmetric():
    """Swapping the boxes of a pair gives the same intersection."""
    a = torch.rand(20, 2) * 10
    a = torch.cat([a, a + torch.rand(20, 2) * 5 + 0.1], 1)
    b = a.flip(0)
    assert torch.equal(intersection_boxes(a, b)[0], intersection_boxes(b, a)[0])


def test_boxes_intersect_matrix_matches_pairwise():
    """The pairwise overlap matrix agrees with intersection_boxes on every pair."""
    boxes = torch.tensor([[0.0, 0, 2, 2], [1.0, 1, 3, 3], [5.0, 5, 6, 6], [2.0, 0, 4, 1]])
    m = boxes_intersect(boxes)
    i, j = torch.meshgrid(torch.arange(4), torch.arange(4), indexing="ij")
    _, valid = intersection_boxes(boxes[i.flatten()], boxes[j.flatten()])
    assert torch.equal(m.flatten(), valid)


def test_rotated_corners_of_rotated_square():
    """A square turned by 90 degrees has the same corner set."""
    c0 = rotated_corners(torch.tensor([[5.0, 5.0, 2.0, 2.0, 0.0]]))[0]
    c90 = rotated_corners(torch.tensor([[5.0, 5.0, 2.0, 2.0, 90.0]]))[0]
    key = lambda c: sorted(map(tuple, c.round(decimals=5).tolist()))  # noqa: E731
    assert key(c0) == key(c90)


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        ((0, 0, 4, 2, 0), (0, 0, 4, 2, 0), 1.0),  # identical
        ((0, 0, 4, 2, 30), (0, 0, 4, 2, -150), 1.0),  # same rectangle, 180 degrees apart
        ((0, 0, 4, 1, 0), (0, 0, 4, 1, 90), 1 / 7),  # a cross
        ((0, 0, 2, 2, 0), (1, 0, 2, 2, 0), 1 / 3),  # shifted by half
        ((0, 0, 2, 2, 0), (10, 0, 2, 2, 0), 0.0),  # disjoint
        ((0, 0, 4, 4, 0), (0, 0, 2, 2, 0), 0.25),  # nested
        # An octagon of area 8 (sqrt 2 - 1) inside a union of 8 minus that.
        ((0, 0, 2, 2, 0), (0, 0, 2, 2, 45), 8 * (2**0.5 - 1) / (8 - 8 * (2**0.5 - 1))),
    ],
)
def test_rotated_iou_known_cases(a, b, expected):
    """Rotated IoU matches hand-computed values."""
    iou = rotated_iou(
        torch.tensor([a], dtype=torch.float32), torch.tensor([b], dtype=torch.float32)
    )
    assert iou.item() == pytest.approx(expected, abs=1e-4)


def test_rotated_iou_agrees_with_opencv():
    """Random rectangles: the vectorised IoU equals OpenCV's rotated intersection."""
    gen = torch.Generator().manual_seed(0)

    def rects(n):
        return torch.cat(
            [
                torch.rand(n, 2, generator=gen) * 20,
                torch.rand(n, 2, generator=gen) * 15 + 1,
                torch.rand(n, 1, generator=gen) * 180 - 90,
            ],
            1,
        )

    a, b = rects(12), rects(10)
    ours = rotated_iou(a, b).numpy()
    ref = np.zeros_like(ours)
    for i, r1 in enumerate(a.tolist()):
        for j, r2 in enumerate(b.tolist()):
            _, pts = cv2.rotatedRectangleIntersection(
                ((r1[0], r1[1]), (r1[2], r1[3]), r1[4]), ((r2[0], r2[1]), (r2[2], r2[3]), r2[4])
            )
            inter = 0.0 if pts is None else cv2.contourArea(cv2.convexHull(pts))
            ref[i, j] = inter / (r1[2] * r1[3] + r2[2] * r2[3] - inter)
    assert (ref > 0).any()
    np.testing.assert_allclose(ours, ref, atol=1e-3)


def test_rotated_iou_empty_inputs():
    """Empty inputs give an empty matrix of the right shape."""
    assert rotated_iou(torch.zeros(0, 5), torch.zeros(3, 5)).shape == (0, 3)


def test_rotated_nms_suppresses_overlaps_within_label():
    """NMS drops the lower-scoring of two overlapping rectangles only when labels agree."""
    rects = torch.tensor([[0.0, 0, 4, 2, 0], [0.2, 0, 4, 2, 5], [20.0, 0, 4, 2, 0]])
    scores = torch.tensor([0.8, 0.9, 0.7])
    assert rotated_nms(rects, scores, 0.5).tolist() == [1, 2]
    assert rotated_nms(rects, scores, 0.5, labels=torch.tensor([1, 2, 1])).tolist() == [1, 0, 2]
    assert rotated_nms(torch.zeros(0, 5), torch.zeros(0), 0.5).tolist() == []
