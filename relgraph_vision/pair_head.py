"""Pair network of the relation head: the occlusion edge seen on crops of each pair's union box.

Crops carry the two visible masks (and depth when given) at a resolution of their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.ops import roi_align

from ._boxes import union_boxes

__all__ = [
    "DEPTH_SCALE",
    "DEPTH_STEP",
    "NUM_EVIDENCE",
    "PairHead",
    "PairInputs",
    "crop_channels",
    "depth_planes",
    "masks_touch",
    "pair_crops",
    "pair_evidence",
    "pair_log_probs",
]

#: Metres of relative depth that make one unit of the crops' depth channel (2 cm: a stacked
#: object is one to a few units nearer than its support).
DEPTH_SCALE = 0.02
#: Metres of depth step across the shared mask boundary that count as a full vote (3 mm, the
#: step of the diagnosis' depth vote).
DEPTH_STEP = 0.003
#: Explicit evidence features per pair (:func:`pair_evidence`).
NUM_EVIDENCE = 6
#: Fraction of the union box added on each side of the crop, so the shared boundary and its
#: surroundings are inside it.
CROP_MARGIN = 0.1


@dataclass
class PairInputs:
    """What the pair network reads beside the relation map, in the batch's pixels.

    Attributes
    ----------
    image : Tensor
        float [B, 3, H, W] the normalised image batch (the transform's output).
    box_masks : list of Tensor
        Per image float [K_b, M, M] visible-mask probabilities over each of its boxes (in
        [0, 1]; ground truth or predicted).
    depth : Tensor or None
        float [B, 2, H, W] :func:`depth_planes` (depth times validity, validity); None when no
        image of the batch has depth.
    """

    image: Tensor
    box_masks: list[Tensor]
    depth: Tensor | None = None


def crop_channels(use_depth: bool) -> int:
    """Input channels of the crops: RGB, box a, box b, mask a, mask b (+ depth, depth valid)."""
    return 9 if use_depth else 7


def depth_planes(
    depths: list[Tensor | None], image_sizes: list[tuple[int, int]], batch_shape: tuple[int, int]
) -> Tensor | None:
    """Depth maps resized and padded as the transform did the images, with their validity.

    A reading is valid when finite and above 0 (0 = no reading, the sensor's convention).
    Depth times validity and validity are resized separately (bilinear), so the crops can
    divide one by the other and a missing reading never blends into its neighbours as 0 m.

    Parameters
    ----------
    depths : list of Tensor or None
        Per image float [1, H, W] (or [H, W]) depth in metres aligned with the input image, or
        None for an image without depth.
    image_sizes : list of (int, int)
        Each image's size in the batch (after resizing).
    batch_shape : (int, int)
        (height, width) of the padded batch.

    Returns
    -------
    Tensor or None
        float [B, 2, H, W]; an image without depth gives zeros. None when no image has depth.

    Examples
    --------
    >>> d = torch.tensor([[[0.5, 0.0], [0.5, 0.5]]])
    >>> planes = depth_planes([d, None], [(2, 2), (2, 2)], (2, 3))
    >>> planes[0, 1].tolist(), planes[1].abs().sum().item()
    ([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]], 0.0)
    """
    if all(d is None for d in depths):
        return None
    present = next(d for d in depths if d is not None)
    out = present.new_zeros((len(depths), 2, *batch_shape), dtype=torch.float32)
    for k, (depth, (h, w)) in enumerate(zip(depths, image_sizes, strict=True)):
        if depth is None:
            continue
        d = depth.to(torch.float32).reshape(1, 1, *depth.shape[-2:])
        valid = torch.isfinite(d) & (d > 0)
        planes = torch.cat([torch.where(valid, d, torch.zeros_like(d)), valid.to(d.dtype)], 1)
        if planes.shape[-2:] != (h, w):
            planes = F.interpolate(planes, size=(h, w), mode="bilinear", align_corners=False)
        out[k, :, :h, :w] = planes[0]
    return out


def _crop_boxes(union: Tensor) -> Tensor:
    """The union boxes with ``CROP_MARGIN`` of their size added on each side."""
    size = (union[:, 2:] - union[:, :2]).clamp(min=1.0)
    return torch.cat([union[:, :2] - CROP_MARGIN * size, union[:, 2:] + CROP_MARGIN * size], 1)


def _grid(crop: Tensor, box: Tensor, size: int) -> Tensor:
    """grid_sample coordinates of each crop's pixel centres in ``box``'s frame ([-1, 1] = box)."""
    steps = (torch.arange(size, device=crop.device, dtype=crop.dtype) + 0.5) / size
    xs = crop[:, 0:1] + steps[None] * (crop[:, 2:3] - crop[:, 0:1])
    ys = crop[:, 1:2] + steps[None] * (crop[:, 3:4] - crop[:, 1:2])
    width = (box[:, 2:3] - box[:, 0:1]).clamp(min=1e-3)
    height = (box[:, 3:4] - box[:, 1:2]).clamp(min=1e-3)
    u = 2 * (xs - box[:, 0:1]) / width - 1  # [M, S]
    v = 2 * (ys - box[:, 1:2]) / height - 1
    return torch.stack(torch.broadcast_tensors(u[:, None, :], v[:, :, None]), dim=-1)


def _box_and_mask(crop: Tensor, box: Tensor, mask: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """A box's rectangle and its box mask, both sampled on the crop's grid: [M, S, S] each."""
    grid = _grid(crop, box, size)
    inside = (grid.abs() <= 1).all(dim=-1).to(crop.dtype)
    sampled = F.grid_sample(mask[:, None].to(crop.dtype), grid, align_corners=False)[:, 0]
    return inside, sampled


def pair_crops(
    boxes_a: Tensor,
    boxes_b: Tensor,
    masks_a: Tensor,
    masks_b: Tensor,
    batch_index: Tensor,
    image: Tensor,
    depth: Tensor | None,
    size: int,
    use_depth: bool,
) -> Tensor:
    """Crops of each pair's union box (plus a margin), ``size`` pixels square.

    Parameters
    ----------
    boxes_a, boxes_b : Tensor
        float [M, 4] the two boxes of each pair (x1, y1, x2, y2), batch pixels.
    masks_a, masks_b : Tensor
        float [M, R, R] their box masks (probabilities over each box).
    batch_index : Tensor
        [M] image of each pair in the batch.
    image : Tensor
        float [B, 3, H, W] normalised image batch.
    depth : Tensor or None
        float [B, 2, H, W] :func:`depth_planes`, or None (no depth: the depth channels are 0).
    size : int
        Crop side.
    use_depth : bool
        Add the two depth channels: depth relative to the pair's visible pixels (in
        ``DEPTH_SCALE`` units, 0 where invalid) and validity.

    Returns
    -------
    Tensor
        float [M, C, size, size], channels RGB, box a, box b, mask a, mask b
        (+ relative depth, depth valid); ``C = crop_channels(use_depth)``.
    """
    dtype = image.dtype
    crop = _crop_boxes(union_boxes(boxes_a, boxes_b).to(dtype))
    rois = torch.cat([batch_index.to(dtype)[:, None], crop], dim=1)
    rgb = roi_align(image, rois, size, 1.0, sampling_ratio=1, aligned=True)
    box_a, mask_a = _box_and_mask(crop, boxes_a.to(dtype), masks_a, size)
    box_b, mask_b = _box_and_mask(crop, boxes_b.to(dtype), masks_b, size)
    parts = [rgb, box_a[:, None], box_b[:, None], mask_a[:, None], mask_b[:, None]]
    if use_depth:
        if depth is None:
            parts.append(rgb.new_zeros((rgb.shape[0], 2, size, size)))
        else:
            planes = roi_align(depth.to(dtype), rois, size, 1.0, sampling_ratio=1, aligned=True)
            valid = planes[:, 1:2] > 0.5
            d = torch.where(valid, planes[:, 0:1] / planes[:, 1:2].clamp(min=1e-6), 0.0)
            weight = (mask_a + mask_b).clamp(max=1.0)[:, None] * valid
            ref = (d * weight).sum((2, 3), keepdim=True) / weight.sum((2, 3), keepdim=True).clamp(
                min=1e-6
            )
            rel = torch.where(valid, ((d - ref) / DEPTH_SCALE).clamp(-5.0, 5.0), 0.0)
            parts += [rel, valid.to(dtype)]
    return torch.cat(parts, dim=1)


def pair_evidence(crops: Tensor, use_depth: bool) -> Tensor:
    """Explicit occlusion-edge evidence of each crop's pair (a, b).

    Computed on the crop's grid: the shared boundary is the set of pixels of one mask next to
    (3x3) a pixel of the other. Features:

    0. contact: log(1 + boundary pixels per crop side);
    1. overlap: the two masks' common area as a fraction of the smaller (visible masks of two
       objects should not overlap; two boxes of one object do);
    2. depth vote: over the shared boundary, the mean of tanh(step / ``DEPTH_STEP``) where the
       step is how much farther b's side is than a's: +1 says a is nearer the camera (on b);
    3. depth evidence: log(1 + boundary pixels with valid depth on both sides per crop side);
    4. depth contact: the fraction of the boundary where the two surfaces meet (|step| below
       ``DEPTH_STEP``), a support's contact seen from the side;
    5. depth valid: the fraction of the crop with a reading.

    Without depth (``use_depth`` False, or no reading) features 2 to 5 are 0.

    Parameters
    ----------
    crops : Tensor
        float [M, C, S, S] from :func:`pair_crops`.
    use_depth : bool
        Whether the crops carry the depth channels.

    Returns
    -------
    Tensor
        float [M, NUM_EVIDENCE].

    Examples
    --------
    >>> crops = torch.zeros(1, 9, 8, 8)
    >>> crops[:, 5, :, :4] = 1  # mask a: left half, nearer by 1 cm
    >>> crops[:, 6, :, 4:] = 1  # mask b: right half
    >>> crops[:, 7, :, :4], crops[:, 8] = -0.5, 1.0
    >>> e = pair_evidence(crops, use_depth=True)[0]
    >>> e[0].item() > 0, e[1].item(), round(e[2].item(), 2), e[5].item()
    (True, 0.0, 1.0, 1.0)
    """
    size = crops.shape[-1]
    mask_a, mask_b = crops[:, 5:6], crops[:, 6:7]
    near_a = F.max_pool2d(mask_a, 3, 1, 1)
    near_b = F.max_pool2d(mask_b, 3, 1, 1)
    edge_b = mask_b * near_a  # b's pixels next to a
    edge_a = mask_a * near_b
    boundary = (edge_a + edge_b).sum((1, 2, 3))
    contact = torch.log1p(boundary / size)
    smaller = torch.minimum(mask_a.sum((1, 2, 3)), mask_b.sum((1, 2, 3))).clamp(min=1.0)
    overlap = (mask_a * mask_b).sum((1, 2, 3)) / smaller
    zeros = torch.zeros_like(contact)
    if not use_depth:
        return torch.stack([contact, overlap, zeros, zeros, zeros, zeros], dim=1)
    d, valid = crops[:, 7:8] * DEPTH_SCALE, crops[:, 8:9]

    def side_depth(mask: Tensor) -> tuple[Tensor, Tensor]:
        """Mean depth of ``mask``'s valid pixels in each 3x3 neighbourhood, and its weight."""
        w = F.avg_pool2d(mask * valid, 3, 1, 1, count_include_pad=False)
        return F.avg_pool2d(d * mask * valid, 3, 1, 1, count_include_pad=False) / w.clamp(
            min=1e-6
        ), w

    depth_a, weight_a = side_depth(mask_a)
    depth_b, weight_b = side_depth(mask_b)
    # at b's boundary pixels: b minus a's neighbours; at a's: b's neighbours minus a
    w_b = edge_b * valid * (weight_a > 1e-3)
    w_a = edge_a * valid * (weight_b > 1e-3)
    step_b, step_a = d - depth_a, depth_b - d
    weight = (w_a + w_b).sum((1, 2, 3))
    votes = (w_b * torch.tanh(step_b / DEPTH_STEP) + w_a * torch.tanh(step_a / DEPTH_STEP)).sum(
        (1, 2, 3)
    )
    meet = (w_b * (step_b.abs() < DEPTH_STEP) + w_a * (step_a.abs() < DEPTH_STEP)).sum((1, 2, 3))
    vote = votes / weight.clamp(min=1e-6)
    meets = meet / weight.clamp(min=1e-6)
    evidence = torch.log1p(weight / size)
    coverage = valid.mean((1, 2, 3))
    return torch.stack([contact, overlap, vote, evidence, meets, coverage], dim=1)


def masks_touch(crops: Tensor, threshold: float = 0.5) -> Tensor:
    """Whether each crop's two visible masks, cut at ``threshold``, touch (3x3 neighbours).

    Parameters
    ----------
    crops : Tensor
        float [M, C, S, S] from :func:`pair_crops` (masks in channels 5 and 6).
    threshold : float
        Mask probability above which a pixel is the object's.

    Returns
    -------
    Tensor
        bool [M].

    Examples
    --------
    >>> crops = torch.zeros(2, 7, 8, 8)
    >>> crops[:, 5, :, :3] = 1  # mask a: columns 0-2
    >>> crops[0, 6, :, 3:] = 1  # b from column 3: touching
    >>> crops[1, 6, :, 5:] = 1  # b from column 5: a gap of two columns
    >>> masks_touch(crops).tolist()
    [True, False]
    """
    a = (crops[:, 5:6] > threshold).to(crops.dtype)
    b = (crops[:, 6:7] > threshold).to(crops.dtype)
    return (F.max_pool2d(a, 3, 1, 1) * b).flatten(1).amax(1) > 0


def pair_log_probs(related: Tensor, direction: Tensor) -> Tensor:
    """(on, under, no_rel) log-probabilities from a relatedness and a direction logit.

    P(no_rel) = 1 - sigmoid(r); P(on) = sigmoid(r) sigmoid(d); P(under) = sigmoid(r)
    sigmoid(-d): whether the pair is related is decided on its own, and the direction only
    among related pairs.

    Examples
    --------
    >>> pair_log_probs(torch.tensor([0.0]), torch.tensor([0.0])).exp().tolist()
    [[0.25, 0.25, 0.5]]
    """
    lr, lnr = F.logsigmoid(related), F.logsigmoid(-related)
    return torch.stack([lr + F.logsigmoid(direction), lr + F.logsigmoid(-direction), lnr], 1)


def _conv(in_channels: int, out_channels: int, stride: int) -> list[nn.Module]:
    return [
        nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False),
        nn.GroupNorm(math.gcd(8, out_channels), out_channels),
        nn.ReLU(inplace=True),
    ]


class PairHead(nn.Module):
    """Relatedness and direction logits of each pair from its crops and explicit evidence.

    A small conv net (per width: a 3x3 conv, then a stride-2 3x3 conv) over the crop, flattened,
    with the :func:`pair_evidence` features beside it, into a hidden FC layer and two logits:
    r (related) and d (a on b rather than b on a). It runs on both orders of each pair (the
    masks' channels swapped) and averages them so that r is symmetric and d antisymmetric
    in the pair's order by construction.

    Parameters
    ----------
    use_depth : bool
        The crops carry depth (``"masks+depth"``); off, RGB, boxes and masks only.
    crop_size : int
        Crop side; a multiple of ``2 ** len(channels)``.
    channels : sequence of int
        Conv widths, one stride-2 stage each.
    hidden : int
        Width of the hidden FC layer.

    Examples
    --------
    >>> head = PairHead(use_depth=True, crop_size=16, channels=(4, 8), hidden=8).eval()
    >>> crops = torch.rand(3, 9, 16, 16)
    >>> r, d = head(crops)
    >>> r_swapped, d_swapped = head(crops[:, [0, 1, 2, 4, 3, 6, 5, 7, 8]])
    >>> torch.allclose(r, r_swapped, atol=1e-6), torch.allclose(d, -d_swapped, atol=1e-6)
    (True, True)
    """

    def __init__(
        self,
        *,
        use_depth: bool,
        crop_size: int = 32,
        channels: tuple[int, ...] = (8, 16, 32),
        hidden: int = 64,
    ) -> None:
        super().__init__()
        stride = 2 ** len(channels)
        if not channels or crop_size % stride:
            raise ValueError(
                f"crop_size {crop_size} must be a multiple of 2 ** len(channels) = {stride}"
            )
        self.use_depth = use_depth
        self.crop_size = crop_size
        layers: list[nn.Module] = []
        previous = crop_channels(use_depth)
        for width in channels:
            layers += _conv(previous, width, 1) + _conv(width, width, 2)
            previous = width
        self.convs = nn.Sequential(*layers, nn.Flatten())
        flat = previous * (crop_size // stride) ** 2
        self.fc = nn.Sequential(
            nn.Linear(flat + NUM_EVIDENCE, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 2)
        )
        # Start as "no opinion" (r = d = 0), so a head loaded from a paper-head model starts
        # from that model's answers shifted by a constant.
        nn.init.zeros_(self.fc[-1].weight)
        nn.init.zeros_(self.fc[-1].bias)

    def _swap(self) -> list[int]:
        order = [0, 1, 2, 4, 3, 6, 5]
        return order + [7, 8] if self.use_depth else order

    def forward(self, crops: Tensor) -> tuple[Tensor, Tensor]:
        """r, d float [M] of the pairs whose crops (channels as :func:`pair_crops`) are given."""
        m = crops.shape[0]
        both = torch.cat([crops, crops[:, self._swap()]])
        evidence = pair_evidence(both, self.use_depth)
        out = self.fc(torch.cat([self.convs(both), evidence], dim=1))
        ab, ba = out[:m], out[m:]
        return (ab[:, 0] + ba[:, 0]) / 2, (ab[:, 1] - ba[:, 1]) / 2
