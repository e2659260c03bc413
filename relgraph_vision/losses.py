"""Grasp, relation and mask losses as pure functions (the detector's losses are torchvision's own).

Each returns unweighted terms; the model multiplies them by alpha and beta.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor
from torchvision.models.detection.roi_heads import maskrcnn_loss

__all__ = ["grasp_loss", "mask_loss", "relation_loss", "relation_pair_loss"]


def grasp_loss(
    predictions: Tensor,
    targets: Sequence[tuple[Tensor, Tensor, Tensor, Tensor] | None],
    angle_bins: int,
) -> dict[str, Tensor]:
    """Losses of the single-stage grasp head.

    Confidence: binary cross-entropy, the mean over positive anchors plus the mean over
    negative ones (so the few positives are not drowned by thousands of negatives). Offsets:
    smooth L1 (beta 1/9, as torchvision's box losses) summed over positives and divided by
    their number. Angle and class: cross-entropy over positives. Without positives the three
    positive-only terms are exact zeros that still reach every prediction in the graph.

    Parameters
    ----------
    predictions : Tensor
        float [B, N, 5 + angle_bins + C] raw grasp head output.
    targets : sequence of tuple or None
        Per image ``(index, offsets, angle_bins, classes)`` from ``grasp_targets``; None for an
        image without grasp annotations, which then adds nothing (not even negatives).
    angle_bins : int
        Number of angle classes.

    Returns
    -------
    dict of Tensor
        ``conf``, ``angle``, ``class``, ``offset`` scalar losses.

    Examples
    --------
    >>> pred = torch.zeros(1, 6, 5 + 19 + 2)
    >>> empty = torch.zeros(0, dtype=torch.int64)
    >>> losses = grasp_loss(pred, [(empty, torch.zeros(0, 4), empty, empty)], 19)
    >>> {k: round(v.item(), 4) for k, v in losses.items()}
    {'conf': 0.6931, 'angle': 0.0, 'class': 0.0, 'offset': 0.0}
    """
    # abs() turns the -0.0 of a negative sum into 0.0; the zero still reaches every prediction.
    zero = (predictions.sum() * 0.0).abs()
    conf_target = torch.zeros(
        predictions.shape[:2], dtype=predictions.dtype, device=predictions.device
    )
    used = torch.zeros(predictions.shape[:2], dtype=torch.bool, device=predictions.device)
    pos_pred, pos_offsets, pos_angles, pos_classes = [], [], [], []
    for b, target in enumerate(targets):
        if target is None:
            continue
        index, offsets, angles, classes = target
        used[b] = True
        conf_target[b, index] = 1.0
        pos_pred.append(predictions[b, index])
        pos_offsets.append(offsets)
        pos_angles.append(angles)
        pos_classes.append(classes)
    if not used.any():
        return {"conf": zero, "angle": zero, "class": zero, "offset": zero}
    conf_logits = predictions[..., 4]
    bce = F.binary_cross_entropy_with_logits(conf_logits, conf_target, reduction="none")
    positive = used & (conf_target > 0)
    negative = used & (conf_target == 0)
    conf = zero
    if positive.any():
        conf = conf + bce[positive].mean()
    if negative.any():
        conf = conf + bce[negative].mean()
    pred = torch.cat(pos_pred)
    if pred.shape[0] == 0:
        return {"conf": conf, "angle": zero, "class": zero, "offset": zero}
    offset = (
        F.smooth_l1_loss(pred[:, :4], torch.cat(pos_offsets), beta=1 / 9, reduction="sum")
        / pred.shape[0]
    )
    angle = F.cross_entropy(pred[:, 5 : 5 + angle_bins], torch.cat(pos_angles))
    cls = F.cross_entropy(pred[:, 5 + angle_bins :], torch.cat(pos_classes))
    return {"conf": conf, "angle": angle, "class": cls, "offset": offset}


def relation_loss(
    logits: Tensor, targets: Tensor, class_weights: Sequence[float] | None = None
) -> Tensor:
    """Three-way cross-entropy over ordered pairs; an exact, graph-connected zero without pairs.

    Parameters
    ----------
    logits : Tensor
        float [M, 3] (on, under, no_rel) logits of ordered pairs.
    targets : Tensor
        int64 [M] classes: 0 = i on j, 1 = i under j, 2 = none.
    class_weights : sequence of 3 floats, optional
        Weights of on, under and no_rel; the mean is then weighted (PyTorch's ``weight`` of
        ``cross_entropy``: divided by the summed weights of the targets). None: all equal.

    Returns
    -------
    Tensor
        Scalar mean loss.

    Examples
    --------
    >>> round(relation_loss(torch.zeros(2, 3), torch.tensor([0, 2])).item(), 4)
    1.0986
    >>> relation_loss(torch.zeros(0, 3), torch.zeros(0, dtype=torch.int64)).item()
    0.0
    >>> logits = torch.tensor([[2.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    >>> plain = relation_loss(logits, torch.tensor([1, 2]))
    >>> weighted = relation_loss(logits, torch.tensor([1, 2]), (3.0, 3.0, 1.0))
    >>> bool(weighted > plain)  # the missed "under" counts three times the right no_rel
    True
    """
    if logits.shape[0] == 0:
        return (logits.sum() * 0.0).abs()
    weight = (
        None
        if class_weights is None
        else torch.as_tensor(class_weights, dtype=logits.dtype, device=logits.device)
    )
    return F.cross_entropy(logits, targets, weight=weight)


def relation_pair_loss(
    related: Tensor, direction: Tensor, targets: Tensor, related_weight: float | None = None
) -> Tensor:
    """The pair network's own terms: related or not for every pair, direction for related ones.

    Binary cross-entropy of the relatedness logit r against "the pair is related" (on or
    under), plus binary cross-entropy of the direction logit d against "i on j" over the
    related pairs only, so the many unrelated pairs do not teach the direction and a missed
    support costs the relatedness term in full.

    Parameters
    ----------
    related, direction : Tensor
        float [M] logits of ordered pairs (i, j).
    targets : Tensor
        int64 [M] classes: 0 = i on j, 1 = i under j, 2 = none.
    related_weight : float, optional
        Weight of the related pairs in the relatedness term (``pos_weight`` of
        ``binary_cross_entropy_with_logits``): above 1 a missed support costs more than a
        false one. None: 1.

    Returns
    -------
    Tensor
        Scalar; an exact, graph-connected zero without pairs.

    Examples
    --------
    >>> r, d = torch.tensor([0.0, 0.0]), torch.tensor([0.0, 5.0])
    >>> round(relation_pair_loss(r, d, torch.tensor([2, 0])).item(), 4)  # ln 2 + BCE(5, 1)
    0.6999
    >>> relation_pair_loss(r[:0], d[:0], torch.zeros(0, dtype=torch.int64)).item()
    0.0
    """
    zero = ((related.sum() + direction.sum()) * 0.0).abs()
    if related.shape[0] == 0:
        return zero
    is_related = targets != 2
    weight = None if related_weight is None else related.new_tensor(related_weight)
    loss = F.binary_cross_entropy_with_logits(
        related, is_related.to(related.dtype), pos_weight=weight
    )
    if is_related.any():
        on = (targets[is_related] == 0).to(direction.dtype)
        loss = loss + F.binary_cross_entropy_with_logits(direction[is_related], on)
    return loss + zero


def mask_loss(
    mask_logits: Tensor, boxes: Sequence[Tensor], masks: Sequence[Tensor], owners: Sequence[Tensor]
) -> Tensor:
    """Mask R-CNN's mask loss (torchvision's ``maskrcnn_loss``) for class-agnostic masks.

    Per-pixel binary cross-entropy between each box's logits and its owner's ground-truth
    mask cut to the box, averaged over all pixels of all boxes.

    Parameters
    ----------
    mask_logits : Tensor
        float [sum K_b, M, M] logits of the boxes of the images that have masks, in order.
    boxes : sequence of Tensor
        Per such image float [K_b, 4] boxes (x1, y1, x2, y2).
    masks : sequence of Tensor
        Per such image uint8 [N_b, H, W] visible masks of its objects.
    owners : sequence of Tensor
        Per such image int64 [K_b] object of each box.

    Returns
    -------
    Tensor
        Scalar; an exact, graph-connected zero without boxes (no image with masks).

    Examples
    --------
    >>> masks = [torch.ones(1, 8, 8, dtype=torch.uint8)]
    >>> boxes, owners = [torch.tensor([[0.0, 0, 8, 8]])], [torch.tensor([0])]
    >>> round(mask_loss(torch.zeros(1, 4, 4), boxes, masks, owners).item(), 4)
    0.6931
    >>> mask_loss(torch.zeros(0, 4, 4), [], [], []).item()
    0.0
    """
    if mask_logits.shape[0] == 0:
        return (mask_logits.sum() * 0.0).abs()
    labels = [torch.zeros(len(m), dtype=torch.int64, device=mask_logits.device) for m in masks]
    return maskrcnn_loss(mask_logits[:, None], list(boxes), list(masks), labels, list(owners))
