"""Box geometry shared by the vision heads: union and intersection boxes of pairs.

Also rotated-rectangle corners, rotated IoU and the rotated NMS of the grasp head.

Axis-aligned boxes follow the project's one convention (docs/formats.md, "Boxes"): a box
``(x1, y1, x2, y2)`` holds the pixels ``x1..x2`` and ``y1..y2``, both ends included (VOC's
1-based pixels minus 1), so it is ``x2 - x1 + 1`` pixels wide. Two boxes overlap when they
share a pixel: ``min(x2) - max(x1) + 1 > 0`` on both axes. ``OVERLAP_MARGIN`` is that 1.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

#: Pixels added to ``min(x2) - max(x1)`` before the overlap test: boxes include their last
#: pixel, so boxes that share one pixel column (``x2 == x1'``) overlap by one pixel.
OVERLAP_MARGIN = 1.0

__all__ = [
    "OVERLAP_MARGIN",
    "boxes_intersect",
    "intersection_boxes",
    "rotated_corners",
    "rotated_iou",
    "rotated_iou_pairs",
    "rotated_nms",
    "union_boxes",
]


def union_boxes(boxes_a: Tensor, boxes_b: Tensor) -> Tensor:
    """Smallest axis-aligned box holding both boxes of each pair.

    Parameters
    ----------
    boxes_a, boxes_b : Tensor
        float [M, 4] boxes (x1, y1, x2, y2), paired row by row.

    Returns
    -------
    Tensor
        float [M, 4] union boxes (x1, y1, x2, y2).

    Examples
    --------
    >>> union_boxes(torch.tensor([[0.0, 0, 2, 2]]), torch.tensor([[1.0, 1, 3, 4]])).tolist()
    [[0.0, 0.0, 3.0, 4.0]]
    """
    top_left = torch.minimum(boxes_a[:, :2], boxes_b[:, :2])
    bottom_right = torch.maximum(boxes_a[:, 2:], boxes_b[:, 2:])
    return torch.cat([top_left, bottom_right], dim=1)


def intersection_boxes(boxes_a: Tensor, boxes_b: Tensor) -> tuple[Tensor, Tensor]:
    """Overlap box of each pair and whether the pair overlaps at all.

    Boxes include their last pixel (module docstring): a pair overlaps when it shares a pixel,
    so boxes that share only their edge column or row (``x2 == x1'``, e.g. an object resting
    on another whose visible box ends where the upper one starts) overlap, one pixel wide.

    Parameters
    ----------
    boxes_a, boxes_b : Tensor
        float [M, 4] boxes (x1, y1, x2, y2), paired row by row.

    Returns
    -------
    boxes : Tensor
        float [M, 4] intersection boxes (x1, y1, x2, y2), in the same convention (a shared
        edge column gives ``x1 == x2``). A disjoint pair gets the zero box (0, 0, 0, 0).
    valid : Tensor
        bool [M], True where the boxes share a pixel: ``min(x2) - max(x1) + 1 > 0`` on both
        axes.

    Examples
    --------
    >>> boxes, valid = intersection_boxes(
    ...     torch.tensor([[0.0, 0, 2, 2], [0.0, 0, 1, 1], [0.0, 0, 2, 2]]),
    ...     torch.tensor([[1.0, 1, 3, 4], [5.0, 5, 6, 6], [2.0, 0, 4, 2]]),
    ... )
    >>> boxes.tolist(), valid.tolist()
    ([[1.0, 1.0, 2.0, 2.0], [0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 2.0, 2.0]], [True, False, True])
    """
    top_left = torch.maximum(boxes_a[:, :2], boxes_b[:, :2])
    bottom_right = torch.minimum(boxes_a[:, 2:], boxes_b[:, 2:])
    valid = (bottom_right - top_left + OVERLAP_MARGIN > 0).all(dim=1)
    # Fractional boxes may share less than a pixel (x2 < x1' < x2 + 1): keep x2 >= x1.
    boxes = torch.cat([top_left, torch.maximum(bottom_right, top_left)], dim=1)
    # The zero box keeps downstream roi_align away from inverted coordinates.
    return torch.where(valid[:, None], boxes, torch.zeros_like(boxes)), valid


def boxes_intersect(boxes: Tensor) -> Tensor:
    """Pairwise overlap matrix of a set of boxes (the test of ``intersection_boxes``).

    Parameters
    ----------
    boxes : Tensor
        float [K, 4] boxes (x1, y1, x2, y2), last pixel included.

    Returns
    -------
    Tensor
        bool [K, K], True where boxes i and j share a pixel (diagonal True).

    Examples
    --------
    >>> boxes_intersect(torch.tensor([[0.0, 0, 2, 2], [2.0, 1, 3, 3], [5.0, 5, 6, 6]])).int().tolist()
    [[1, 1, 0], [1, 1, 0], [0, 0, 1]]
    """
    top_left = torch.maximum(boxes[:, None, :2], boxes[None, :, :2])
    bottom_right = torch.minimum(boxes[:, None, 2:], boxes[None, :, 2:])
    return (bottom_right - top_left + OVERLAP_MARGIN > 0).all(dim=2)


def rotated_corners(rects: Tensor) -> Tensor:
    """Corners of rotated rectangles, in order around the rectangle.

    Parameters
    ----------
    rects : Tensor
        float [N, 5] rectangles (x, y, w, h, theta): centre, width along the direction
        theta (degrees, image coordinates with y down), height across it.

    Returns
    -------
    Tensor
        float [N, 4, 2] corners (x, y).

    Examples
    --------
    >>> rotated_corners(torch.tensor([[0.0, 0.0, 2.0, 2.0, 0.0]])).tolist()
    [[[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]]
    """
    theta = torch.deg2rad(rects[:, 4])
    cos, sin = torch.cos(theta), torch.sin(theta)
    half_w, half_h = rects[:, 2] / 2, rects[:, 3] / 2
    # Unit corners of an axis-aligned rectangle, then rotate and scale.
    sx = torch.tensor([-1.0, 1.0, 1.0, -1.0], dtype=rects.dtype, device=rects.device)
    sy = torch.tensor([-1.0, -1.0, 1.0, 1.0], dtype=rects.dtype, device=rects.device)
    dx = sx[None] * half_w[:, None]
    dy = sy[None] * half_h[:, None]
    x = rects[:, 0:1] + dx * cos[:, None] - dy * sin[:, None]
    y = rects[:, 1:2] + dx * sin[:, None] + dy * cos[:, None]
    return torch.stack([x, y], dim=2)


def _inside(points: Tensor, poly: Tensor, eps: Tensor) -> Tensor:
    """Whether points [P, Q, 2] lie in convex quads poly [P, 4, 2] (either winding)."""
    edge_start = poly[:, None, :, :]
    edge = (torch.roll(poly, -1, dims=1) - poly)[:, None]
    rel = points[:, :, None, :] - edge_start
    cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]
    tol = eps[:, None, None]
    return (cross >= -tol).all(dim=2) | (cross <= tol).all(dim=2)


def _intersection_area(a: Tensor, b: Tensor) -> Tensor:
    """Overlap area of paired convex quads a, b [P, 4, 2].

    The overlap is convex; its vertices are the corners of each quad inside the other plus
    the edge crossings. They are ordered by angle around their centroid and measured with
    the shoelace formula.
    """
    p_count = a.shape[0]
    # Work relative to a's centre: float32 then keeps sub-pixel precision at any image size.
    origin = a.mean(dim=1, keepdim=True)
    a, b = a - origin, b - origin
    scale = torch.maximum(a.abs().amax(dim=(1, 2)), b.abs().amax(dim=(1, 2))).clamp(min=1.0)
    eps = 1e-6 * scale * scale

    a_in_b = _inside(a, b, eps)
    b_in_a = _inside(b, a, eps)
    # Every edge of a against every edge of b: 16 candidate crossings.
    p = a[:, :, None, :]
    r = (torch.roll(a, -1, dims=1) - a)[:, :, None, :]
    q = b[:, None, :, :]
    s = (torch.roll(b, -1, dims=1) - b)[:, None, :, :]
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    parallel = denom.abs() <= eps[:, None, None]
    safe = torch.where(parallel, torch.ones_like(denom), denom)
    qp = q - p
    t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / safe
    u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / safe
    crossing_ok = ~parallel & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    crossings = (p + t[..., None] * r).reshape(p_count, 16, 2)

    points = torch.cat([a, b, crossings], dim=1)
    valid = torch.cat([a_in_b, b_in_a, crossing_ok.reshape(p_count, 16)], dim=1)
    count = valid.sum(dim=1)
    weights = valid.to(points.dtype)
    centroid = (points * weights[..., None]).sum(dim=1) / count.clamp(min=1)[:, None]
    rel = points - centroid[:, None]
    angle = torch.atan2(rel[..., 1], rel[..., 0])
    # Invalid points sort last, then are replaced by the first valid point: they add no area.
    angle = torch.where(valid, angle, torch.full_like(angle, 10.0))
    order = angle.argsort(dim=1)
    points = torch.gather(points, 1, order[..., None].expand(-1, -1, 2))
    valid = torch.gather(valid, 1, order)
    points = torch.where(valid[..., None], points, points[:, :1])
    nxt = torch.roll(points, -1, dims=1)
    area = 0.5 * (points[..., 0] * nxt[..., 1] - points[..., 1] * nxt[..., 0]).sum(dim=1).abs()
    return torch.where(count >= 3, area, torch.zeros_like(area))


def rotated_iou_pairs(rects_a: Tensor, rects_b: Tensor) -> Tensor:
    """Intersection over union of rotated rectangles paired row by row.

    Parameters
    ----------
    rects_a, rects_b : Tensor
        float [P, 5] rectangles (x, y, w, h, theta degrees).

    Returns
    -------
    Tensor
        float [P] IoU in [0, 1].

    Examples
    --------
    >>> a = torch.tensor([[0.0, 0.0, 2.0, 2.0, 0.0], [0.0, 0.0, 2.0, 2.0, 0.0]])
    >>> b = torch.tensor([[1.0, 0.0, 2.0, 2.0, 0.0], [0.0, 0.0, 2.0, 2.0, 90.0]])
    >>> [round(v, 4) for v in rotated_iou_pairs(a, b).tolist()]
    [0.3333, 1.0]
    """
    if rects_a.shape[0] == 0:
        return rects_a.new_zeros(0)
    inter = _intersection_area(rotated_corners(rects_a), rotated_corners(rects_b))
    area_a = (rects_a[:, 2] * rects_a[:, 3]).abs()
    area_b = (rects_b[:, 2] * rects_b[:, 3]).abs()
    union = area_a + area_b - inter
    iou = torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))
    return iou.clamp(0.0, 1.0)


def _may_overlap(rects_a: Tensor, rects_b: Tensor) -> Tensor:
    """[N, M] True where the circumscribed circles of two rectangles meet."""
    radius_a = 0.5 * torch.hypot(rects_a[:, 2], rects_a[:, 3])
    radius_b = 0.5 * torch.hypot(rects_b[:, 2], rects_b[:, 3])
    distance = torch.cdist(rects_a[:, :2], rects_b[:, :2])
    return distance < radius_a[:, None] + radius_b[None, :]


def rotated_iou(rects_a: Tensor, rects_b: Tensor) -> Tensor:
    """Pairwise intersection over union of rotated rectangles.

    Only pairs whose circumscribed circles meet are measured (see ``rotated_iou_pairs``); the
    others are 0 without computation.

    Parameters
    ----------
    rects_a : Tensor
        float [N, 5] rectangles (x, y, w, h, theta degrees).
    rects_b : Tensor
        float [M, 5] rectangles (x, y, w, h, theta degrees).

    Returns
    -------
    Tensor
        float [N, M] IoU in [0, 1].

    Examples
    --------
    >>> a = torch.tensor([[0.0, 0.0, 4.0, 1.0, 0.0]])
    >>> b = torch.tensor([[0.0, 0.0, 4.0, 1.0, 90.0], [10.0, 0.0, 4.0, 1.0, 0.0]])
    >>> [round(v, 4) for v in rotated_iou(a, b)[0].tolist()]
    [0.1429, 0.0]
    """
    out = rects_a.new_zeros((rects_a.shape[0], rects_b.shape[0]))
    if out.numel() == 0:
        return out
    i, j = torch.nonzero(_may_overlap(rects_a, rects_b), as_tuple=True)
    out[i, j] = rotated_iou_pairs(rects_a[i], rects_b[j])
    return out


def rotated_nms(
    rects: Tensor, scores: Tensor, iou_threshold: float, labels: Tensor | None = None
) -> Tensor:
    """Greedy non-maximum suppression of rotated rectangles.

    Parameters
    ----------
    rects : Tensor
        float [N, 5] rectangles (x, y, w, h, theta degrees).
    scores : Tensor
        float [N].
    iou_threshold : float
        A rectangle is dropped when its rotated IoU with a kept, higher-scoring one exceeds this.
    labels : Tensor, optional
        int64 [N]; when given, only rectangles of the same label suppress each other.

    Returns
    -------
    Tensor
        int64 indices of the kept rectangles, by decreasing score.

    Examples
    --------
    >>> rects = torch.tensor([[0.0, 0, 4, 2, 0], [0.2, 0, 4, 2, 5], [20.0, 0, 4, 2, 0]])
    >>> rotated_nms(rects, torch.tensor([0.9, 0.8, 0.7]), 0.5).tolist()
    [0, 2]
    """
    if rects.shape[0] == 0:
        return torch.zeros(0, dtype=torch.int64, device=rects.device)
    order = scores.argsort(descending=True)
    rects = rects[order]
    # Only later (lower-scoring) rectangles of the same label can be suppressed.
    candidate = torch.triu(_may_overlap(rects, rects), diagonal=1)
    if labels is not None:
        sorted_labels = labels[order]
        candidate &= sorted_labels[:, None] == sorted_labels[None, :]
    i, j = torch.nonzero(candidate, as_tuple=True)
    overlaps = torch.zeros_like(candidate)
    overlaps[i, j] = rotated_iou_pairs(rects[i], rects[j]) > iou_threshold
    overlaps = overlaps.cpu().numpy()
    removed = np.zeros(overlaps.shape[0], dtype=bool)
    keep = []
    for k in range(overlaps.shape[0]):
        if not removed[k]:
            keep.append(k)
            removed |= overlaps[k]
    return order[torch.tensor(keep, dtype=torch.int64, device=order.device)]
