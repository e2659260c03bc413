"""Mask branch: each box's visible instance mask, from torchvision's Mask R-CNN parts.

Class-agnostic (one mask per box), so boxes without a label (ground truth, proposals) get masks too.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.detection.roi_heads import paste_masks_in_image, project_masks_on_boxes
from torchvision.ops import MultiScaleRoIAlign, box_iou

__all__ = ["MaskHead", "box_masks_from_targets", "mask_training_boxes", "paste_box_masks"]


class MaskHead(nn.Module):
    """RoI-align, Mask R-CNN's conv head and its predictor on the detector map.

    torchvision's ``MaskRCNNHeads`` (3x3 convs) and ``MaskRCNNPredictor`` (a 2x transposed
    conv and a 1x1 conv to one logit map), fed by ``MultiScaleRoIAlign`` on the map named
    ``"0"``, as ``roi_heads.py`` wires them; one output channel: the mask is the box's object,
    whatever its class.

    Parameters
    ----------
    in_channels : int
        Channels of the detector map.
    layers : sequence of int
        Widths of the conv layers (Mask R-CNN: four of 256 on a 14-cell pool). The default,
        two of 32 on a 7-cell pool (14 x 14 masks), costs about a third of (64, 64) on 14
        cells per box on one CPU thread.
    pool_size : int
        RoI-align output side; the masks are ``2 * pool_size`` square.
    sampling_ratio : int
        roi_align sampling points per bin side.

    Examples
    --------
    >>> head = MaskHead(8, layers=(4,), pool_size=7).eval()
    >>> feature = {"0": torch.rand(1, 8, 10, 10)}
    >>> boxes = [torch.tensor([[0.0, 0, 40, 40], [20, 20, 70, 60]])]
    >>> tuple(head(feature, boxes, [(80, 80)]).shape)
    (2, 14, 14)
    """

    def __init__(
        self,
        in_channels: int,
        *,
        layers: Sequence[int] = (32, 32),
        pool_size: int = 7,
        sampling_ratio: int = 2,
    ) -> None:
        super().__init__()
        if not layers:
            raise ValueError("the mask head needs at least one conv layer")
        self.roi_pool = MultiScaleRoIAlign(["0"], pool_size, sampling_ratio=sampling_ratio)
        self.head = MaskRCNNHeads(in_channels, list(layers), dilation=1)
        self.predictor = MaskRCNNPredictor(layers[-1], layers[-1], 1)

    @property
    def resolution(self) -> int:
        """Side of the predicted masks (twice the pooled side)."""
        size = self.roi_pool.output_size
        return 2 * (size[0] if isinstance(size, (tuple, list)) else size)

    def forward(
        self,
        features: dict[str, Tensor],
        boxes: Sequence[Tensor],
        image_sizes: Sequence[tuple[int, int]],
    ) -> Tensor:
        """Mask logits of the given boxes.

        Parameters
        ----------
        features : dict of Tensor
            ``{"0": float [B, C, H, W]}``, the detector map.
        boxes : sequence of Tensor
            Per image float [K_b, 4] boxes (x1, y1, x2, y2) in the batch's pixels.
        image_sizes : sequence of (int, int)
            Each image's (height, width) in the batch.

        Returns
        -------
        Tensor
            float [sum K_b, M, M] logits over each box (``M = resolution``).
        """
        if sum(len(b) for b in boxes) == 0:
            m = self.resolution
            return features["0"].new_zeros((0, m, m))
        pooled = self.roi_pool(features, list(boxes), list(image_sizes))
        return self.predictor(self.head(pooled))[:, 0]


def mask_training_boxes(
    proposals: Sequence[Tensor],
    gt_boxes: Sequence[Tensor],
    *,
    iou: float = 0.5,
    max_proposals: int = 16,
) -> tuple[list[Tensor], list[Tensor]]:
    """Boxes the mask loss is taken on and the ground-truth object each stands for.

    Each image's ground-truth boxes, then up to ``max_proposals`` of its proposals (in their
    order, the RPN's by objectness) whose IoU with a ground-truth box is at least ``iou``
    (Mask R-CNN trains on positive RoIs only).

    Parameters
    ----------
    proposals, gt_boxes : sequence of Tensor
        Per image float [P, 4] and [N, 4] boxes (x1, y1, x2, y2).
    iou : float
        Matching threshold.
    max_proposals : int
        Matched proposals per image at most.

    Returns
    -------
    boxes, owners : list of Tensor
        Per image float [N + P', 4] boxes and int64 [N + P'] indices into its ground truth.

    Examples
    --------
    >>> gt = torch.tensor([[0.0, 0, 10, 10]])
    >>> props = torch.tensor([[1.0, 0, 10, 10], [50.0, 50, 60, 60]])
    >>> boxes, owners = mask_training_boxes([props], [gt])
    >>> boxes[0].tolist(), owners[0].tolist()
    ([[0.0, 0.0, 10.0, 10.0], [1.0, 0.0, 10.0, 10.0]], [0, 0])
    """
    boxes_out, owners_out = [], []
    for props, gt in zip(proposals, gt_boxes, strict=True):
        owner = torch.arange(gt.shape[0], device=gt.device)
        boxes = gt
        if gt.shape[0] and props.shape[0] and max_proposals > 0:
            best, index = box_iou(props, gt).max(dim=1)
            chosen = torch.nonzero(best >= iou).squeeze(1)[:max_proposals]
            boxes = torch.cat([gt, props[chosen].detach()])
            owner = torch.cat([owner, index[chosen]])
        boxes_out.append(boxes)
        owners_out.append(owner)
    return boxes_out, owners_out


def box_masks_from_targets(masks: Tensor, boxes: Tensor, owners: Tensor, size: int) -> Tensor:
    """Each box's ground-truth mask, cut from its owner's image mask and resized to the box.

    The targets of the mask loss (torchvision's ``project_masks_on_boxes``) and the relation
    head's ground-truth masks.

    Parameters
    ----------
    masks : Tensor
        uint8 or float [N, H, W] visible masks of the image's N objects.
    boxes : Tensor
        float [K, 4] boxes (x1, y1, x2, y2) in the masks' pixels.
    owners : Tensor
        int64 [K] object of each box.
    size : int
        Side of the output.

    Returns
    -------
    Tensor
        float [K, size, size] in [0, 1].

    Examples
    --------
    >>> masks = torch.zeros(1, 8, 8, dtype=torch.uint8)
    >>> masks[0, :, :4] = 1  # the left half
    >>> m = box_masks_from_targets(masks, torch.tensor([[0.0, 0, 8, 8]]), torch.tensor([0]), 4)
    >>> m[0, 0].tolist()  # torchvision's sampling (aligned=False) blends the edge column
    [1.0, 0.75, 0.0, 0.0]
    """
    if boxes.shape[0] == 0:
        return boxes.new_zeros((0, size, size))
    return project_masks_on_boxes(masks, boxes.float(), owners, size)


def paste_box_masks(
    probs: Tensor, boxes: Tensor, image_size: tuple[int, int], padding: int = 1
) -> Tensor:
    """Box masks pasted into the image, torchvision's form of Mask R-CNN's output.

    Parameters
    ----------
    probs : Tensor
        float [K, M, M] mask probabilities over each box.
    boxes : Tensor
        float [K, 4] boxes (x1, y1, x2, y2) in the image's pixels.
    image_size : (int, int)
        (height, width) of the image.
    padding : int
        torchvision's ``paste_masks_in_image`` padding.

    Returns
    -------
    Tensor
        float [K, 1, H, W] probabilities in the image's pixels.

    Examples
    --------
    >>> out = paste_box_masks(torch.ones(1, 4, 4), torch.tensor([[2.0, 2, 5, 5]]), (8, 8))
    >>> tuple(out.shape), out[0, 0, 3, 3].item(), out[0, 0, 7, 7].item()
    ((1, 1, 8, 8), 1.0, 0.0)
    """
    h, w = image_size
    if boxes.shape[0] == 0:
        return probs.new_zeros((0, 1, h, w))
    return paste_masks_in_image(probs[:, None].float(), boxes.float(), (h, w), padding)
