"""Grasp and relation losses as pure functions (the detector's losses are torchvision's own).

Each returns unweighted terms; the model multiplies them by alpha and beta.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["grasp_loss", "relation_loss"]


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
