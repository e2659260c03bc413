"""Single-stage grasp detector on the shared backbone map, with its pure encode/decode functions.

Each cell has anchors of a few sizes and predicts offsets, confidence, angle class and object class.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ._boxes import rotated_nms

__all__ = [
    "GraspHead",
    "angle_to_bin",
    "attach_grasps",
    "bin_to_angle",
    "decode_grasps",
    "encode_grasps",
    "grasp_anchors",
    "grasp_targets",
    "wrap_angle",
]

# exp() of a width or height offset is capped, as torchvision caps box deltas.
_MAX_LOG_SCALE = math.log(1000.0 / 16)


def wrap_angle(theta: Tensor) -> Tensor:
    """Map angles in degrees to (-90, 90]: grasp rectangles are symmetric under 180 degrees.

    Examples
    --------
    >>> wrap_angle(torch.tensor([-90.0, 90.0, 135.0, -100.0, 270.0])).tolist()
    [90.0, 90.0, -45.0, 80.0, 90.0]
    """
    wrapped = torch.remainder(theta + 90.0, 180.0) - 90.0
    return torch.where(wrapped <= -90.0, wrapped + 180.0, wrapped)


def angle_to_bin(theta: Tensor, bins: int = 19) -> Tensor:
    """Index of the angle class of each angle (degrees).

    The ``bins`` classes split [-90, 90) into equal intervals; since -90 and 90 are the same
    grasp, 90 falls in class 0 together with -90.

    Parameters
    ----------
    theta : Tensor
        float [N] angles in degrees (any range; they are wrapped mod 180).
    bins : int
        Number of classes (the paper: 19).

    Returns
    -------
    Tensor
        int64 [N] class indices in [0, bins).

    Examples
    --------
    >>> angle_to_bin(torch.tensor([-90.0, -80.0, 0.0, 75.0, 89.99, 90.0])).tolist()
    [0, 1, 9, 17, 18, 0]
    """
    shifted = torch.remainder(theta + 90.0, 180.0)
    index = torch.floor(shifted * bins / 180.0).long()
    return index.clamp(0, bins - 1)


def bin_to_angle(index: Tensor, bins: int = 19) -> Tensor:
    """Centre angle (degrees) of each angle class; the inverse of ``angle_to_bin`` up to half a bin.

    Examples
    --------
    >>> [round(v, 2) for v in bin_to_angle(torch.tensor([0, 9, 18])).tolist()]
    [-85.26, 0.0, 85.26]
    """
    return -90.0 + (index.to(torch.float32) + 0.5) * (180.0 / bins)


def grasp_anchors(
    feature_size: tuple[int, int], stride: tuple[float, float], sizes: Sequence[float], device=None
) -> Tensor:
    """Square grasp anchors centred on each feature-map cell.

    Parameters
    ----------
    feature_size : (int, int)
        Height and width of the feature map.
    stride : (float, float)
        Image pixels per cell vertically and horizontally.
    sizes : sequence of float
        Anchor side lengths in pixels; each cell has one anchor per size.
    device : torch.device, optional

    Returns
    -------
    Tensor
        float [H * W * A, 3] anchors (cx, cy, size), ordered by row, column, then size.

    Examples
    --------
    >>> grasp_anchors((1, 2), (16.0, 16.0), (10.0, 20.0)).tolist()
    [[8.0, 8.0, 10.0], [8.0, 8.0, 20.0], [24.0, 8.0, 10.0], [24.0, 8.0, 20.0]]
    """
    height, width = feature_size
    ys = (torch.arange(height, dtype=torch.float32, device=device) + 0.5) * stride[0]
    xs = (torch.arange(width, dtype=torch.float32, device=device) + 0.5) * stride[1]
    size = torch.as_tensor(sizes, dtype=torch.float32, device=device)
    cy, cx, s = torch.meshgrid(ys, xs, size, indexing="ij")
    return torch.stack([cx, cy, s], dim=-1).reshape(-1, 3)


def encode_grasps(grasps: Tensor, anchors: Tensor, bins: int = 19) -> tuple[Tensor, Tensor]:
    """Regression targets and angle classes of grasps relative to their anchors.

    Parameters
    ----------
    grasps : Tensor
        float [N, 5] grasps (x, y, w, h, theta degrees).
    anchors : Tensor
        float [N, 3] anchors (cx, cy, size), one per grasp.
    bins : int
        Number of angle classes.

    Returns
    -------
    offsets : Tensor
        float [N, 4] ((x - cx) / size, (y - cy) / size, log(w / size), log(h / size)).
    angle_bins : Tensor
        int64 [N] angle classes (see ``angle_to_bin``).

    Examples
    --------
    >>> offsets, angle = encode_grasps(torch.tensor([[12.0, 8, 32, 8, 45]]), torch.tensor([[8.0, 8, 16]]))
    >>> [round(v, 3) for v in offsets[0].tolist()], angle.tolist()
    ([0.25, 0.0, 0.693, -0.693], [14])
    """
    size = anchors[:, 2:3]
    centre = (grasps[:, 0:2] - anchors[:, 0:2]) / size
    scale = torch.log(grasps[:, 2:4].clamp(min=1e-3) / size)
    return torch.cat([centre, scale], dim=1), angle_to_bin(grasps[:, 4], bins)


def decode_grasps(offsets: Tensor, angle_bins: Tensor, anchors: Tensor, bins: int = 19) -> Tensor:
    """Grasps from offsets and angle classes; the inverse of ``encode_grasps``.

    Parameters
    ----------
    offsets : Tensor
        float [N, 4] as returned by ``encode_grasps``.
    angle_bins : Tensor
        int64 [N] angle classes.
    anchors : Tensor
        float [N, 3] anchors (cx, cy, size).
    bins : int
        Number of angle classes.

    Returns
    -------
    Tensor
        float [N, 5] grasps (x, y, w, h, theta degrees in (-90, 90)), theta the class centre.

    Examples
    --------
    >>> anchors = torch.tensor([[8.0, 8, 16]])
    >>> decode_grasps(torch.tensor([[0.25, 0.0, 0.0, 0.0]]), torch.tensor([9]), anchors).tolist()
    [[12.0, 8.0, 16.0, 16.0, 0.0]]
    """
    size = anchors[:, 2:3]
    centre = anchors[:, 0:2] + offsets[:, 0:2] * size
    wh = torch.exp(offsets[:, 2:4].clamp(max=_MAX_LOG_SCALE)) * size
    theta = bin_to_angle(angle_bins, bins).to(offsets.dtype)[:, None]
    return torch.cat([centre, wh, theta], dim=1)


def grasp_targets(
    grasps: Tensor,
    grasp_labels: Tensor,
    feature_size: tuple[int, int],
    stride: tuple[float, float],
    sizes: Sequence[float],
    bins: int = 19,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Assign each ground-truth grasp to one anchor: its centre's cell, the best-fitting size.

    The size is the one whose square, centred on the grasp, has the highest IoU with the
    grasp's axis-aligned w x h extent. When two grasps land on the same anchor the later one
    wins.

    Parameters
    ----------
    grasps : Tensor
        float [G, 5] grasps (x, y, w, h, theta degrees) in the network input's pixels.
    grasp_labels : Tensor
        int64 [G] object class of each grasp (1-based).
    feature_size, stride, sizes, bins
        As for ``grasp_anchors`` and ``encode_grasps``.

    Returns
    -------
    index : Tensor
        int64 [P] positive anchor indices into ``grasp_anchors(feature_size, stride, sizes)``.
    offsets : Tensor
        float [P, 4] regression targets.
    angle_bins : Tensor
        int64 [P] angle classes.
    classes : Tensor
        int64 [P] object classes, 0-based (label - 1).

    Examples
    --------
    >>> index, offsets, angle, cls = grasp_targets(
    ...     torch.tensor([[20.0, 4, 30, 10, 0]]), torch.tensor([3]), (2, 2), (16.0, 16.0), (8.0, 24.0))
    >>> index.tolist(), angle.tolist(), cls.tolist()
    ([3], [9], [2])
    """
    device = grasps.device
    height, width = feature_size
    num_sizes = len(sizes)
    if grasps.shape[0] == 0:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return empty, grasps.new_zeros((0, 4)), empty, empty
    col = torch.floor(grasps[:, 0] / stride[1]).long().clamp(0, width - 1)
    row = torch.floor(grasps[:, 1] / stride[0]).long().clamp(0, height - 1)
    size = torch.as_tensor(sizes, dtype=grasps.dtype, device=device)
    w, h = grasps[:, 2:3].abs(), grasps[:, 3:4].abs()
    overlap = torch.minimum(w, size) * torch.minimum(h, size)
    fit = overlap / (w * h + size * size - overlap).clamp(min=1e-6)
    best = fit.argmax(dim=1)
    index = (row * width + col) * num_sizes + best
    unique, inverse = torch.unique(index, return_inverse=True)
    last = torch.full((unique.shape[0],), -1, dtype=torch.int64, device=device)
    last = last.scatter_reduce(0, inverse, torch.arange(index.shape[0], device=device), "amax")
    cy = (row[last].to(grasps.dtype) + 0.5) * stride[0]
    cx = (col[last].to(grasps.dtype) + 0.5) * stride[1]
    anchors = torch.stack([cx, cy, size[best[last]]], dim=1)
    offsets, angle_bins = encode_grasps(grasps[last], anchors, bins)
    return index[last], offsets, angle_bins, grasp_labels[last] - 1


def attach_grasps(
    grasps: Tensor, grasp_labels: Tensor, boxes: Tensor, labels: Tensor, scores: Tensor
) -> Tensor:
    """Owner of each grasp: the highest-scoring detection of its class containing its centre.

    Parameters
    ----------
    grasps : Tensor
        float [G, 5] grasps (x, y, w, h, theta).
    grasp_labels : Tensor
        int64 [G] object class of each grasp.
    boxes : Tensor
        float [K, 4] detections (x1, y1, x2, y2).
    labels : Tensor
        int64 [K] detection classes.
    scores : Tensor
        float [K] detection scores.

    Returns
    -------
    Tensor
        int64 [G] index into the K detections, -1 where no detection qualifies.

    Examples
    --------
    >>> boxes = torch.tensor([[0.0, 0, 10, 10], [0.0, 0, 20, 20], [0.0, 0, 30, 30]])
    >>> attach_grasps(torch.tensor([[5.0, 5, 4, 2, 0], [25.0, 25, 4, 2, 0], [5.0, 5, 4, 2, 0]]),
    ...               torch.tensor([1, 1, 3]), boxes, torch.tensor([1, 1, 2]),
    ...               torch.tensor([0.5, 0.9, 0.99])).tolist()
    [1, -1, -1]
    """
    if grasps.shape[0] == 0 or boxes.shape[0] == 0:
        return torch.full((grasps.shape[0],), -1, dtype=torch.int64, device=grasps.device)
    x, y = grasps[:, 0:1], grasps[:, 1:2]
    inside = (
        (x >= boxes[None, :, 0])
        & (x <= boxes[None, :, 2])
        & (y >= boxes[None, :, 1])
        & (y <= boxes[None, :, 3])
    )
    ok = inside & (grasp_labels[:, None] == labels[None, :])
    ranked = torch.where(
        ok, scores[None, :].expand_as(ok), torch.full_like(ok, -1.0, dtype=scores.dtype)
    )
    best = ranked.argmax(dim=1)
    return torch.where(ok.any(dim=1), best, torch.full_like(best, -1))


class GraspHead(nn.Module):
    """Per-cell grasp predictor: a 3x3 conv then a 1x1 conv giving, per anchor, 4 offsets,
    1 confidence logit, ``angle_bins`` angle logits and ``num_classes`` object-class logits.

    Parameters
    ----------
    in_channels : int
        Channels of the backbone map.
    num_classes : int
        Object classes without background.
    anchor_sizes : sequence of float
        Anchor side lengths in network-input pixels (the paper: 3 per cell).
    angle_bins : int
        Angle classes spanning (-90, 90) evenly.
    hidden_channels : int
        Channels of the 3x3 conv.
    score_thresh, nms_thresh : float
        Inference: minimum confidence; rotated-IoU threshold of the per-class NMS.
    pre_nms_top_n, detections_per_img : int
        Inference: candidates kept before NMS and grasps kept after it, per image.

    Examples
    --------
    >>> head = GraspHead(16, num_classes=5)
    >>> tuple(head(torch.rand(2, 16, 4, 6)).shape)  # 4 * 6 cells * 3 anchors, 4 + 1 + 19 + 5
    (2, 72, 29)
    """

    def __init__(
        self,
        in_channels: int,
        num_classes: int,
        *,
        anchor_sizes: Sequence[float] = (24.0, 48.0, 96.0),
        angle_bins: int = 19,
        hidden_channels: int = 256,
        score_thresh: float = 0.1,
        nms_thresh: float = 0.3,
        pre_nms_top_n: int = 300,
        detections_per_img: int = 50,
    ) -> None:
        super().__init__()
        if angle_bins < 2:
            raise ValueError(f"angle_bins must be at least 2, got {angle_bins}")
        self.num_classes = num_classes
        self.anchor_sizes = tuple(float(s) for s in anchor_sizes)
        self.angle_bins = angle_bins
        self.score_thresh = score_thresh
        self.nms_thresh = nms_thresh
        self.pre_nms_top_n = pre_nms_top_n
        self.detections_per_img = detections_per_img
        self.channels_per_anchor = 5 + angle_bins + num_classes
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, hidden_channels, 3, padding=1), nn.ReLU(inplace=True)
        )
        self.predictor = nn.Conv2d(
            hidden_channels, len(self.anchor_sizes) * self.channels_per_anchor, 1
        )
        for layer in (self.conv[0], self.predictor):
            nn.init.normal_(layer.weight, std=0.01)
            nn.init.zeros_(layer.bias)
        # Start confidences low (about 1%), as focal-loss detectors do, so that early training
        # is not dominated by thousands of confident negatives.
        with torch.no_grad():
            bias = self.predictor.bias.view(len(self.anchor_sizes), self.channels_per_anchor)
            bias[:, 4] = -math.log(99.0)

    def forward(self, feature: Tensor) -> Tensor:
        """Raw predictions [B, H * W * A, 5 + angle_bins + num_classes] for a map [B, C, H, W]."""
        out = self.predictor(self.conv(feature))
        b, _, h, w = out.shape
        out = out.view(b, len(self.anchor_sizes), self.channels_per_anchor, h, w)
        return out.permute(0, 3, 4, 1, 2).reshape(
            b, h * w * len(self.anchor_sizes), self.channels_per_anchor
        )

    def anchors(
        self, feature_size: tuple[int, int], stride: tuple[float, float], device=None
    ) -> Tensor:
        """Anchors (cx, cy, size) [H * W * A, 3] matching ``forward``'s order."""
        return grasp_anchors(feature_size, stride, self.anchor_sizes, device)

    def targets(self, grasps: Tensor, grasp_labels: Tensor, feature_size, stride):
        """Training targets for one image; see ``grasp_targets``."""
        return grasp_targets(
            grasps, grasp_labels, feature_size, stride, self.anchor_sizes, self.angle_bins
        )

    def postprocess(self, predictions: Tensor, anchors: Tensor) -> list[dict[str, Tensor]]:
        """Decode, threshold and rotated-NMS the grasps of each image.

        Parameters
        ----------
        predictions : Tensor
            float [B, N, D] from ``forward``.
        anchors : Tensor
            float [N, 3] from ``anchors``.

        Returns
        -------
        list of dict
            Per image ``grasps`` float [G, 5] (x, y, w, h, theta), ``grasp_scores`` float [G]
            (confidence), ``grasp_labels`` int64 [G] (1-based object class).
        """
        results = []
        bins = self.angle_bins
        # Decode and NMS in float32 even under autocast: pixel coordinates need the precision.
        anchors = anchors.float()
        for pred in predictions.float():
            conf = torch.sigmoid(pred[:, 4])
            keep = torch.nonzero(conf > self.score_thresh).squeeze(1)
            if keep.numel() > self.pre_nms_top_n:
                keep = keep[conf[keep].topk(self.pre_nms_top_n).indices]
            sel = pred[keep]
            angle = sel[:, 5 : 5 + bins].argmax(dim=1)
            labels = sel[:, 5 + bins :].argmax(dim=1) + 1
            grasps = decode_grasps(sel[:, :4], angle, anchors[keep], bins)
            scores = conf[keep]
            kept = rotated_nms(grasps, scores, self.nms_thresh, labels)[: self.detections_per_img]
            results.append(
                {"grasps": grasps[kept], "grasp_scores": scores[kept], "grasp_labels": labels[kept]}
            )
        return results
