"""Box geometry shared by the vision heads: union and intersection boxes of pairs.

Also rotated-rectangle corners, rotated IoU and rotated NMS used by the grasp head and metrics.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "boxes_intersect",
    "intersection_boxes",
    "rotated_corners",
    "rotated_iou",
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

    Parameters
    ----------
    boxes_a, boxes_b : Tensor
        float [M, 4] boxes (x1, y1, x2, y2), paired row by row.

    Returns
    -------
    boxes : Tensor
        float [M, 4] intersection boxes (x1, y1, x2, y2). A disjoint pair (or one that only
        touches along an edge) gets the zero box (0, 0, 0, 0).
    valid : Tensor
        bool [M], True where the intersection has positive area.

    Examples
    --------
    >>> boxes, valid = intersection_boxes(
    ...     torch.tensor([[0.0, 0, 2, 2], [0.0, 0, 1, 1]]),
    ...     torch.tensor([[1.0, 1, 3, 4], [5.0, 5, 6, 6]]),
    ... )
    >>> boxes.tolist(), valid.tolist()
    ([[1.0, 1.0, 2.0, 2.0], [0.0, 0.0, 0.0, 0.0]], [True, False])
    """
    top_left = torch.maximum(boxes_a[:, :2], boxes_b[:, :2])
    bottom_right = torch.minimum(boxes_a[:, 2:], boxes_b[:, 2:])
    valid = (bottom_right > top_left).all(dim=1)
    boxes = torch.cat([top_left, bottom_right], dim=1)
    # The zero box keeps downstream roi_align away from inverted coordinates.
    return torch.where(valid[:, None], boxes, torch.zeros_like(boxes)), valid


def boxes_intersect(boxes: Tensor) -> Tensor:
    """Pairwise overlap matrix of a set of boxes.

    Parameters
    ----------
    boxes : Tensor
        float [K, 4] boxes (x1, y1, x2, y2).

    Returns
    -------
    Tensor
        bool [K, K], True where boxes i and j overlap with positive area (diagonal True for
        non-empty boxes).

    Examples
    --------
    >>> boxes_intersect(torch.tensor([[0.0, 0, 2, 2], [1.0, 1, 3, 3], [5.0, 5, 6, 6]])).int().tolist()
    [[1, 1, 0], [1, 1, 0], [0, 0, 1]]
    """
    top_left = torch.maximum(boxes[:, None, :2], boxes[None, :, :2])
    bottom_right = torch.minimum(boxes[:, None, 2:], boxes[None, :, 2:])
    return (bottom_right > top_left).all(dim=2)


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


def _inside(points: Tensor, poly: Tensor, eps: float) -> Tensor:
    """Whether points [N, M, P, 2] lie in convex quads poly [N, M, 4, 2] (either winding)."""
    edge_start = poly[:, :, None, :, :]
    edge = torch.roll(poly, -1, dims=2)[:, :, None] - edge_start
    rel = points[:, :, :, None, :] - edge_start
    cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]
    return (cross >= -eps).all(dim=3) | (cross <= eps).all(dim=3)


def rotated_iou(rects_a: Tensor, rects_b: Tensor) -> Tensor:
    """Pairwise intersection over union of rotated rectangles.

    The overlap of two convex quadrilaterals is convex; its vertices are the corners of each
    rectangle inside the other plus the edge crossings. They are ordered by angle around
    their centroid and measured with the shoelace formula, all vectorised.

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
    n, m = rects_a.shape[0], rects_b.shape[0]
    if n == 0 or m == 0:
        return rects_a.new_zeros((n, m))
    dtype = rects_a.dtype
    # float64 keeps the crossing points exact enough for near-parallel edges.
    a = rotated_corners(rects_a.double())[:, None].expand(n, m, 4, 2)
    b = rotated_corners(rects_b.double())[None].expand(n, m, 4, 2)
    scale = torch.cat([rects_a[:, 2:4].flatten(), rects_b[:, 2:4].flatten()]).abs().max()
    eps = 1e-9 * float(max(scale.item(), 1.0)) ** 2

    a_in_b = _inside(a, b, eps)
    b_in_a = _inside(b, a, eps)

    # Every edge of a against every edge of b: 16 candidate crossings.
    p = a[:, :, :, None, :]
    r = (torch.roll(a, -1, dims=2) - a)[:, :, :, None, :]
    q = b[:, :, None, :, :]
    s = (torch.roll(b, -1, dims=2) - b)[:, :, None, :, :]
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    qp = q - p
    safe = torch.where(denom.abs() > 1e-12, denom, torch.ones_like(denom))
    t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / safe
    u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / safe
    crossing_ok = (denom.abs() > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    crossings = (p + t[..., None] * r).reshape(n, m, 16, 2)

    points = torch.cat([a, b, crossings], dim=2)
    valid = torch.cat([a_in_b, b_in_a, crossing_ok.reshape(n, m, 16)], dim=2)
    count = valid.sum(dim=2)
    weights = valid.to(points.dtype)
    centroid = (points * weights[..., None]).sum(dim=2) / count.clamp(min=1)[..., None]
    rel = points - centroid[:, :, None]
    angle = torch.atan2(rel[..., 1], rel[..., 0])
    # Invalid points sort last, then are replaced by the first valid point: they add no area.
    angle = torch.where(valid, angle, torch.full_like(angle, 10.0))
    order = angle.argsort(dim=2)
    points = torch.gather(points, 2, order[..., None].expand(-1, -1, -1, 2))
    valid = torch.gather(valid, 2, order)
    points = torch.where(valid[..., None], points, points[:, :, :1])
    nxt = torch.roll(points, -1, dims=2)
    area = 0.5 * (points[..., 0] * nxt[..., 1] - points[..., 1] * nxt[..., 0]).sum(dim=2).abs()
    area = torch.where(count >= 3, area, torch.zeros_like(area))

    area_a = (rects_a[:, 2] * rects_a[:, 3]).double().abs()[:, None]
    area_b = (rects_b[:, 2] * rects_b[:, 3]).double().abs()[None]
    union = area_a + area_b - area
    iou = torch.where(union > 0, area / union.clamp(min=1e-12), torch.zeros_like(area))
    return iou.clamp(0.0, 1.0).to(dtype)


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
    iou = rotated_iou(rects[order], rects[order])
    if labels is not None:
        sorted_labels = labels[order]
        iou = iou * (sorted_labels[:, None] == sorted_labels[None, :])
    overlaps = (iou > iou_threshold).cpu()
    n = overlaps.shape[0]
    removed = torch.zeros(n, dtype=torch.bool)
    keep = []
    for i in range(n):
        if removed[i]:
            continue
        keep.append(i)
        removed |= overlaps[i]
    return order[torch.tensor(keep, dtype=torch.int64, device=order.device)]
