"""Scores of the VMRN evaluation protocol: relations (OR, OP, IA), VOC07 mAP and grasps.

Computed over lists of :class:`relgraph.Scene`, so any detector's output can be scored. Every
metric takes ``protocol``: ``"default"`` (the project's conventions) or ``"vmrn"`` (those of
the VMRN reference code; docs/evaluation.md lists the differences).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from relgraph import Scene
from relgraph_vision._boxes import rotated_iou_pairs
from relgraph_vision.protocol import PROTOCOLS, Protocol, resolve_protocol

__all__ = [
    "PROTOCOLS",
    "Protocol",
    "all_point_ap",
    "angle_difference",
    "box_iou",
    "detection_map",
    "grasp_correct",
    "grasp_metrics",
    "match_detections",
    "relation_metrics",
    "rotated_iou",
    "voc07_ap",
]

# --------------------------------------------------------------------------- boxes


def box_iou(boxes1: Any, boxes2: Any) -> np.ndarray:
    """Intersection over union of every pair of axis-aligned boxes.

    Parameters
    ----------
    boxes1 : array-like, float, shape [A, 4]
        Boxes as (x1, y1, x2, y2) in continuous pixel coordinates (no +1 convention).
    boxes2 : array-like, float, shape [B, 4]
        Boxes in the same format.

    Returns
    -------
    numpy.ndarray
        float64 [A, B]; a pair with zero union has IoU 0.

    Examples
    --------
    >>> box_iou([[0, 0, 2, 2]], [[1, 0, 3, 2], [5, 5, 6, 6]]).round(3).tolist()
    [[0.333, 0.0]]
    """
    a = np.asarray(boxes1, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes2, dtype=np.float64).reshape(-1, 4)
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = np.clip(rb - lt, 0, None)
    inter = wh[..., 0] * wh[..., 1]
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def _overlaps(protocol: Protocol, boxes1: Any, boxes2: Any) -> np.ndarray:
    # One IoU for both protocols: the +1 convention is box_iou of boxes grown by one pixel.
    return box_iou(protocol.extend(boxes1), protocol.extend(boxes2))


def match_detections(
    boxes: Any,
    labels: Sequence[str],
    scores: Any,
    gt_boxes: Any,
    gt_labels: Sequence[str],
    *,
    iou_threshold: float = 0.5,
    protocol: str | Protocol = "default",
) -> np.ndarray:
    """Greedy one-to-one matching of detections to ground truth, the relation protocol's rule.

    Detections are visited in descending score (ties keep their input order). Each takes,
    among the ground-truth boxes of its class not yet taken, the one of highest IoU, provided
    that IoU is strictly above ``iou_threshold``; otherwise it stays unmatched. Under
    ``protocol="vmrn"`` the IoU counts integer boxes' pixels inclusively (the "+1") and, of
    equally overlapping boxes, the last is taken (the first by default).

    Parameters
    ----------
    boxes : array-like, float, shape [K, 4]
        Detected boxes (x1, y1, x2, y2).
    labels : sequence of K str
        Detected class names.
    scores : array-like, float, shape [K]
        Detection scores.
    gt_boxes : array-like, float, shape [N, 4]
        Ground-truth boxes (x1, y1, x2, y2).
    gt_labels : sequence of N str
        Ground-truth class names.
    iou_threshold : float
        A match needs IoU strictly greater than this.
    protocol : {"default", "vmrn"} or Protocol
        The evaluation protocol.

    Returns
    -------
    numpy.ndarray
        int64 [K]: index of the matched ground-truth box, or -1.

    Examples
    --------
    Two detections of one cup: the higher-scoring one takes it, the other stays unmatched.

    >>> match_detections([[0, 0, 10, 10], [1, 1, 10, 10]], ["cup", "cup"], [0.6, 0.9],
    ...                  [[0, 0, 10, 10]], ["cup"]).tolist()
    [-1, 0]
    """
    proto = resolve_protocol(protocol)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(labels) != len(scores):
        raise ValueError(f"{len(labels)} labels for {len(scores)} scores")
    iou = _overlaps(proto, boxes, gt_boxes)
    if iou.shape != (len(scores), len(gt_labels)):
        raise ValueError(
            f"box arrays of shapes {iou.shape} do not fit {len(scores)} detections "
            f"and {len(gt_labels)} ground-truth objects"
        )
    same_class = np.array([[lab == g for g in gt_labels] for lab in labels], dtype=bool).reshape(
        iou.shape
    )
    candidates = np.where(same_class, iou, -1.0)
    match = np.full(len(scores), -1, dtype=np.int64)
    for d in np.argsort(-scores, kind="stable"):
        row = candidates[d]
        if row.size == 0:
            continue
        best = (
            len(row) - 1 - int(np.argmax(row[::-1]))
            if proto.last_of_iou_ties
            else int(np.argmax(row))
        )
        if row[best] > iou_threshold:
            match[d] = best
            candidates[:, best] = -1.0  # taken: no later detection may claim it
    return match


# --------------------------------------------------------------------------- scenes


def _paired(predictions: Sequence[Scene], ground_truths: Sequence[Scene]) -> list:
    preds, gts = list(predictions), list(ground_truths)
    if len(preds) != len(gts):
        raise ValueError(f"{len(preds)} predicted scenes for {len(gts)} ground-truth scenes")
    if not gts:
        raise ValueError("no images to evaluate: both scene lists are empty")
    for k, (p, g) in enumerate(zip(preds, gts, strict=True)):
        for scene, what in ((p, "prediction"), (g, "ground truth")):
            if not isinstance(scene, Scene):
                raise ValueError(f"image {k}: {what} is a {type(scene).__name__}, not a Scene")
    return list(zip(preds, gts, strict=True))


def _arrays(scene: Scene, image: int, what: str) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Labels, scores and boxes of a scene; every object needs a box to be matched."""
    labels, scores, boxes = [], [], []
    for obj in scene.objects:
        if obj.bbox is None:
            raise ValueError(
                f"image {image}: {what} object {obj.id!r} ({obj.label!r}) has no bbox; "
                "boxes are needed to match detections to ground truth"
            )
        labels.append(obj.label)
        scores.append(obj.score)
        boxes.append(obj.bbox)
    return (
        labels,
        np.asarray(scores, dtype=np.float64).reshape(-1),
        np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
    )


def _ratio(num: int, den: int, vacuous: bool) -> float:
    # 0/0 means nothing was asked: perfect if nothing went wrong either, else 0.
    if den == 0:
        return 1.0 if vacuous else 0.0
    return num / den


def _image_relation_counts(
    pred: Scene,
    gt: Scene,
    image: int,
    score_threshold: float,
    iou_threshold: float,
    protocol: Protocol,
) -> tuple[int, int, int]:
    """(TP, FP, ground-truth pairs) of one image."""
    p_labels, p_scores, p_boxes = _arrays(pred, image, "prediction")
    g_labels, _, g_boxes = _arrays(gt, image, "ground truth")
    n = len(g_labels)
    gt_pairs = n * (n - 1) // 2
    keep = np.flatnonzero(protocol.keep(p_scores, score_threshold))
    if len(keep) < 2:
        return 0, 0, gt_pairs
    match = match_detections(
        p_boxes[keep],
        [p_labels[i] for i in keep],
        p_scores[keep],
        g_boxes,
        g_labels,
        iou_threshold=iou_threshold,
        protocol=protocol,
    )
    # argmax of the core's averaged, mirrored probabilities; ties break as on, under, no_rel
    pred_rel = pred.to_matrix()[np.ix_(keep, keep)].argmax(axis=-1)
    first, second = np.triu_indices(len(keep), k=1)
    both = (match[first] >= 0) & (match[second] >= 0)
    correct = np.zeros(len(first), dtype=bool)
    if both.any():
        gt_rel = gt.to_matrix().argmax(axis=-1)
        f, s = first[both], second[both]
        # (f, s) maps to the ordered GT pair (match[f], match[s]): same orientation
        correct[both] = pred_rel[f, s] == gt_rel[match[f], match[s]]
    tp = int(correct.sum())
    return tp, len(first) - tp, gt_pairs


def relation_metrics(
    predictions: Sequence[Scene],
    ground_truths: Sequence[Scene],
    *,
    score_threshold: float = 0.5,
    iou_threshold: float = 0.5,
    protocol: str | Protocol = "default",
) -> dict[str, Any]:
    """Object-based recall and precision and image accuracy of manipulation relations.

    The VMRN protocol, per image: keep the predicted objects with score
    ``>= score_threshold`` (``protocol="vmrn"``: ``>``); match them to ground truth with
    :func:`match_detections` (descending score, same class, IoU ``> iou_threshold``, each
    ground-truth box once); score every unordered pair of kept objects once. The predicted
    relation of the pair is the argmax over (on, under, no_rel) of ``prediction.to_matrix()``
    (the core's averaged probability model) and the ground-truth relation is the argmax of
    ``ground_truth.to_matrix()`` at the matched ordered pair, so the orientation is carried
    through the matching and the order in which a relation record names its objects does not
    matter. The pair is a true positive when both objects are matched and the two relations
    are equal; every other pair (wrong relation, an unmatched or misclassified object) is a
    false positive. An image with N ground-truth objects has N(N-1)/2 ground-truth pairs.
    Every ground-truth object counts, difficult or not, under both protocols.

    Parameters
    ----------
    predictions : sequence of relgraph.Scene
        One predicted scene per image; every object needs ``bbox`` and ``score``.
    ground_truths : sequence of relgraph.Scene
        The ground-truth scenes, same order and length; every object needs ``bbox``.
    score_threshold : float
        Predicted objects below this score are dropped before matching.
    iou_threshold : float
        A match needs IoU strictly greater than this.
    protocol : {"default", "vmrn"} or Protocol
        ``"vmrn"``: scores strictly above the threshold, IoU with the "+1" pixel convention,
        equal-IoU ties to the last box, and OP = 0 whenever no pair was predicted.

    Returns
    -------
    dict
        ``OR`` = tp / gt_pairs, ``OP`` = tp / (tp + fp), ``IA`` = share of images whose
        ground-truth pairs are all true positives with no false positive, all in [0, 1];
        ``IA_by_count`` {number of ground-truth objects: IA of those images}, ``images_by_count``
        {number of ground-truth objects: images}, and the raw counts ``tp``, ``fp``,
        ``gt_pairs``, ``images``, ``images_correct``. A ratio with a zero denominator is 1.0
        when nothing was to be found and nothing false was found (gt_pairs = fp = 0), else 0.0
        (``"vmrn"``: OP is then 0.0 as well).

    Raises
    ------
    ValueError
        If the lists differ in length or are empty, an object has no bbox or the protocol
        is unknown.

    Examples
    --------
    >>> from relgraph import Scene
    >>> boxes = [[0, 0, 10, 10], [0, 10, 10, 20]]
    >>> probs = [[[0, 0, 1], [0.9, 0.05, 0.05]], [[0.05, 0.9, 0.05], [0, 0, 1]]]
    >>> truth = Scene.from_matrix(["tape", "box"], probs, boxes=boxes)
    >>> pred = Scene.from_matrix(["tape", "box"], probs, boxes=boxes, scores=[0.9, 0.8])
    >>> m = relation_metrics([pred], [truth])
    >>> m["OR"], m["OP"], m["IA"], m["IA_by_count"]
    (1.0, 1.0, 1.0, {2: 1.0})
    """
    proto = resolve_protocol(protocol)
    tp = fp = gt_pairs = 0
    per_count: dict[int, list[int]] = {}  # objects -> [correct images, images]
    for k, (pred, gt) in enumerate(_paired(predictions, ground_truths)):
        t, f, g = _image_relation_counts(pred, gt, k, score_threshold, iou_threshold, proto)
        tp, fp, gt_pairs = tp + t, fp + f, gt_pairs + g
        tally = per_count.setdefault(len(gt.objects), [0, 0])
        tally[0] += int(t == g and f == 0)
        tally[1] += 1
    images = sum(n for _, n in per_count.values())
    images_correct = sum(c for c, _ in per_count.values())
    vacuous = gt_pairs == 0 and fp == 0
    return {
        "OR": _ratio(tp, gt_pairs, vacuous),
        "OP": _ratio(tp, tp + fp, vacuous and proto.vacuous_precision),
        "IA": images_correct / images,
        "IA_by_count": {n: c / m for n, (c, m) in sorted(per_count.items())},
        "images_by_count": {n: m for n, (_, m) in sorted(per_count.items())},
        "tp": tp,
        "fp": fp,
        "gt_pairs": gt_pairs,
        "images": images,
        "images_correct": images_correct,
    }


# --------------------------------------------------------------------------- VOC07 AP


def voc07_ap(recall: Any, precision: Any, *, protocol: str | Protocol = "default") -> float:
    """PASCAL VOC 2007 11-point interpolated average precision.

    The mean, over recall levels t = 0, 0.1, ..., 1, of the highest precision reached at a
    recall ``>= t`` (0 where none is).

    Parameters
    ----------
    recall : array-like, float, shape [D]
        Cumulative recall after each detection, in descending-score order.
    precision : array-like, float, shape [D]
        Cumulative precision after each detection.
    protocol : {"default", "vmrn"} or Protocol
        ``"default"`` tolerates 1e-12 at each level; ``"vmrn"`` compares recall with the
        levels of ``numpy.arange(0, 1.1, 0.1)`` exactly, as the VOC devkit's Python port does,
        so a recall of exactly 0.3, 0.6 or 0.7 misses that level (0.30000000000000004, ...).

    Returns
    -------
    float
        AP in [0, 1].

    Examples
    --------
    One detection, a hit, out of two objects: precision 1 up to recall 0.5.

    >>> round(voc07_ap([0.5], [1.0]), 4)
    0.5455

    Three hits out of ten objects reach the level 0.3 only under the default protocol:

    >>> rec, prec = [0.1, 0.2, 0.3], [1.0, 1.0, 1.0]
    >>> voc07_ap(rec, prec) * 11, voc07_ap(rec, prec, protocol="vmrn") * 11
    (4.0, 3.0)
    """
    proto = resolve_protocol(protocol)
    rec = np.asarray(recall, dtype=np.float64).reshape(-1)
    prec = np.asarray(precision, dtype=np.float64).reshape(-1)
    if proto.exact_ap_levels:
        levels, tolerance = np.arange(0.0, 1.1, 0.1), 0.0
    else:  # tolerate 0.30000000000000004-style levels
        levels, tolerance = np.linspace(0.0, 1.0, 11), 1e-12
    total = 0.0
    for t in levels:
        reached = prec[rec >= t - tolerance]
        total += reached.max() if reached.size else 0.0
    return float(total / 11.0)  # one division, so a perfect detector gets exactly 1.0


def all_point_ap(recall: Any, precision: Any) -> float:
    """All-point average precision (VOC 2010 on): the area under the precision envelope.

    Recall is extended by 0 and 1, precision by 0 and 0; each precision is raised to the
    highest precision at any higher recall, and the area is summed over the recall steps.
    This is the AP of VMRN's mAP-G.

    Parameters
    ----------
    recall, precision : array-like, float, shape [D]
        Cumulative recall and precision after each detection, in descending-score order.

    Returns
    -------
    float
        AP in [0, 1]; NaN where recall is NaN (no positive to find), as in the reference.

    Examples
    --------
    A hit, a miss, a hit out of two objects: 0.5 * 1 + 0.5 * 2/3.

    >>> round(all_point_ap([0.5, 0.5, 1.0], [1.0, 0.5, 2 / 3]), 4)
    0.8333
    >>> all_point_ap([], [])
    0.0
    """
    mrec = np.concatenate(([0.0], np.asarray(recall, dtype=np.float64).reshape(-1), [1.0]))
    mpre = np.concatenate(([0.0], np.asarray(precision, dtype=np.float64).reshape(-1), [0.0]))
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    step = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[step + 1] - mrec[step]) * mpre[step + 1]))


def _difficult_flags(difficult: Sequence[Any] | None, pairs: list, protocol: Protocol) -> list:
    """Per image, bool [N] of the ground-truth objects to skip (all False when not given)."""
    if difficult is None:
        return [np.zeros(len(gt.objects), dtype=bool) for _, gt in pairs]
    if not protocol.skip_difficult:
        raise ValueError(
            f"difficult flags are used only by a protocol that skips them ('vmrn'); "
            f"protocol {protocol.name!r} counts every object"
        )
    flags = list(difficult)
    if len(flags) != len(pairs):
        raise ValueError(f"{len(flags)} lists of difficult flags for {len(pairs)} images")
    out = []
    for k, ((_, gt), f) in enumerate(zip(pairs, flags, strict=True)):
        arr = np.asarray(f if len(f) else np.zeros(len(gt.objects)), dtype=bool).reshape(-1)
        if len(arr) != len(gt.objects):
            raise ValueError(
                f"image {k}: {len(arr)} difficult flags for {len(gt.objects)} ground-truth objects"
            )
        out.append(arr)
    return out


def _class_detections(
    pairs: list, score_threshold: float | None, protocol: Protocol
) -> tuple[dict[str, list[tuple[float, int, int]]], dict[str, dict[int, list[int]]], list]:
    """Kept detections (score, image, index) and ground-truth indices per class, and boxes."""
    dets: dict[str, list[tuple[float, int, int]]] = {}
    gts: dict[str, dict[int, list[int]]] = {}
    arrays = []
    for k, (pred, gt) in enumerate(pairs):
        p_labels, p_scores, p_boxes = _arrays(pred, k, "prediction")
        g_labels, _, g_boxes = _arrays(gt, k, "ground truth")
        arrays.append((p_boxes, g_boxes))
        kept = protocol.keep(p_scores, score_threshold)
        for i, lab in enumerate(p_labels):
            if kept[i]:
                dets.setdefault(lab, []).append((float(p_scores[i]), k, i))
        for j, lab in enumerate(g_labels):
            gts.setdefault(lab, {}).setdefault(k, []).append(j)
    return dets, gts, arrays


def _voc_assignments(
    pairs: list,
    iou_threshold: float,
    protocol: Protocol,
    score_threshold: float | None = None,
    difficult: list | None = None,
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """Per class: image, detection and claimed ground-truth index of each detection, and npos.

    Detections of a class are ranked by score over the whole set (stable). Each is compared
    with the ground-truth boxes of its class in its image; the one of highest IoU is claimed
    when IoU > threshold and no higher-ranked detection claimed it. Otherwise -1 (as VOC07:
    a duplicate is a false positive even if another object of the class overlaps it). When
    that box is difficult (``difficult`` given) the detection is -2, neither hit nor miss,
    and difficult objects are not counted in npos.
    """
    dets, gts, arrays = _class_detections(pairs, score_threshold, protocol)
    out = {}
    for label in sorted(gts):
        found = dets.get(label, [])
        order = sorted(range(len(found)), key=lambda d: -found[d][0])  # sorted() is stable
        images = np.array([found[d][1] for d in order], dtype=np.int64)
        indices = np.array([found[d][2] for d in order], dtype=np.int64)
        claimed = np.full(len(order), -1, dtype=np.int64)
        taken: set[tuple[int, int]] = set()
        for r, (k, i) in enumerate(zip(images, indices, strict=True)):
            candidates = gts[label].get(int(k), [])
            if not candidates:
                continue
            iou = _overlaps(protocol, arrays[k][0][i], arrays[k][1][candidates])[0]
            best = int(np.argmax(iou))
            j = candidates[best]
            if iou[best] <= iou_threshold:
                continue
            if difficult is not None and difficult[k][j]:
                claimed[r] = -2
            elif (int(k), j) not in taken:
                taken.add((int(k), j))
                claimed[r] = j
        npos = sum(
            len(v) if difficult is None else int((~difficult[k][v]).sum())
            for k, v in gts[label].items()
        )
        out[label] = (images, indices, claimed, npos)
    return out


def _ap_from_hits(hits: np.ndarray, npos: int, protocol: Protocol) -> float:
    tp = np.cumsum(hits.astype(np.float64))
    fp = np.cumsum((~hits).astype(np.float64))
    if not len(hits) or npos == 0:  # npos 0: every object difficult; VOC's rec is NaN, AP 0
        return 0.0
    return voc07_ap(
        tp / npos, tp / np.maximum(tp + fp, np.finfo(np.float64).eps), protocol=protocol
    )


def detection_map(
    predictions: Sequence[Scene],
    ground_truths: Sequence[Scene],
    *,
    iou_threshold: float = 0.5,
    score_threshold: float | None = None,
    difficult: Sequence[Sequence[bool]] | None = None,
    protocol: str | Protocol = "default",
) -> dict[str, Any]:
    """Object detection mean average precision, VOC07 11-point metric.

    Every predicted object counts (or those passing ``score_threshold``); it is ranked by
    ``score`` among the detections of its class over all images. A detection is a true
    positive when the ground-truth box of its class with which it has the highest IoU in its
    image has IoU ``> iou_threshold`` and was not claimed by a higher-ranked detection.
    AP per class by :func:`voc07_ap`; classes are those present in the ground truth.

    Under ``protocol="vmrn"`` (the VOC devkit's Python port that VMRN evaluates with): the
    IoU counts pixels inclusively (the "+1"), ``score_threshold`` keeps scores strictly
    above it, objects flagged in ``difficult`` are not positives and a detection whose best
    box is one is ignored (neither hit nor miss), and the 11 recall levels are compared
    exactly (see :func:`voc07_ap`).

    Parameters
    ----------
    predictions : sequence of relgraph.Scene
        Predicted scenes, one per image, objects with ``bbox`` and ``score``.
    ground_truths : sequence of relgraph.Scene
        Ground-truth scenes, objects with ``bbox``.
    iou_threshold : float
        A hit needs IoU strictly greater than this.
    score_threshold : float, optional
        Drop detections scoring below it (``"vmrn"``: at or below it) first; None keeps all.
    difficult : sequence of sequences of bool, optional
        Per image, one flag per ground-truth object (e.g. ``VMRD.record(i).difficult``; an
        empty sequence means none is difficult). Only ``protocol="vmrn"`` takes them.
    protocol : {"default", "vmrn"} or Protocol
        The evaluation protocol.

    Returns
    -------
    dict
        ``mAP`` (mean of the per-class APs, 0.0 when the ground truth has no object),
        ``AP`` {class: AP}, ``gt_objects`` {class: positives, i.e. objects not difficult},
        ``detections`` (predicted objects that passed ``score_threshold``).

    Raises
    ------
    ValueError
        On mismatched or empty scene lists, a boxless object, ``difficult`` flags that do
        not fit the ground truth or given to the default protocol, or an unknown protocol.

    Examples
    --------
    >>> from relgraph import Scene
    >>> truth = Scene.from_matrix(["cup"], [[[0, 0, 1]]], boxes=[[0, 0, 10, 10]])
    >>> hit = Scene.from_matrix(["cup"], [[[0, 0, 1]]], boxes=[[0, 0, 10, 9]], scores=[0.7])
    >>> detection_map([hit], [truth])["mAP"]
    1.0
    >>> detection_map([hit], [truth], difficult=[[True]], protocol="vmrn")["AP"]
    {'cup': 0.0}
    """
    proto = resolve_protocol(protocol)
    pairs = _paired(predictions, ground_truths)
    flags = None if difficult is None else _difficult_flags(difficult, pairs, proto)
    assigned = _voc_assignments(pairs, iou_threshold, proto, score_threshold, flags)
    ap = {
        label: _ap_from_hits(claimed[claimed != -2] >= 0, npos, proto)
        for label, (_, _, claimed, npos) in assigned.items()
    }
    return {
        "mAP": float(np.mean(list(ap.values()))) if ap else 0.0,
        "AP": ap,
        "gt_objects": {label: a[3] for label, a in assigned.items()},
        "detections": sum(
            int(proto.keep([o.score for o in p.objects], score_threshold).sum()) for p, _ in pairs
        ),
    }


# --------------------------------------------------------------------------- grasps


def _grasp_array(grasp: Any) -> np.ndarray:
    if hasattr(grasp, "theta"):
        return np.array([grasp.x, grasp.y, grasp.w, grasp.h, grasp.theta], dtype=np.float64)
    arr = np.asarray(grasp, dtype=np.float64).reshape(-1)
    if arr.shape != (5,):
        raise ValueError(f"a grasp is (x, y, w, h, theta), got {grasp!r}")
    return arr


def rotated_iou(grasp1: Any, grasp2: Any) -> float:
    """Jaccard index (intersection over union) of two rotated rectangles.

    Parameters
    ----------
    grasp1, grasp2 : relgraph.Grasp or sequence of 5 float
        (x, y, w, h, theta): centre, width along the direction theta (degrees), height across.

    Returns
    -------
    float
        Area of intersection over area of union, in [0, 1]; 0 for degenerate rectangles.

    Examples
    --------
    A square and the same square turned by 45 degrees:

    >>> round(rotated_iou((0, 0, 2, 2, 0), (0, 0, 2, 2, 45)), 4)
    0.7071
    """
    # One implementation serves the metric and the grasp head's rotated NMS.
    pair = torch.from_numpy(np.stack([_grasp_array(grasp1), _grasp_array(grasp2)]))
    return float(rotated_iou_pairs(pair[:1], pair[1:])[0])


def angle_difference(theta1: float, theta2: float) -> float:
    """Difference of two grasp angles in degrees, symmetric mod 180 (a grasp has no head).

    Examples
    --------
    >>> angle_difference(89.0, -89.0)
    2.0
    """
    d = abs(float(theta1) - float(theta2)) % 180.0
    return min(d, 180.0 - d)


def grasp_correct(
    pred: Any,
    gts: Sequence[Any],
    *,
    jaccard_threshold: float = 0.25,
    angle_threshold: float = 30.0,
) -> bool:
    """The rectangle metric: does a predicted grasp match any ground-truth grasp?

    Correct when, for some ground-truth grasp, the rotated Jaccard index is
    ``> jaccard_threshold`` and the angle difference (mod 180 degrees) is ``< angle_threshold``.

    Parameters
    ----------
    pred : relgraph.Grasp or sequence of 5 float
        (x, y, w, h, theta) of the predicted grasp, theta in degrees.
    gts : sequence of relgraph.Grasp or of 5-sequences
        Ground-truth grasps of the object; none means incorrect.
    jaccard_threshold, angle_threshold : float
        The metric's thresholds (VMRN / Cornell: 0.25 and 30 degrees).

    Returns
    -------
    bool

    Examples
    --------
    >>> grasp_correct((50, 50, 40, 10, 89), [(50, 50, 40, 10, -89)])
    True
    >>> grasp_correct((50, 50, 40, 10, 45), [(50, 50, 40, 10, -45)])
    False
    """
    p = _grasp_array(pred)
    for gt in gts:
        g = _grasp_array(gt)
        if angle_difference(p[4], g[4]) < angle_threshold and rotated_iou(p, g) > jaccard_threshold:
            return True
    return False


def _top_grasp(obj: Any) -> Any:
    grasps = tuple(obj.grasps)
    if not grasps:
        return None
    return max(grasps, key=lambda g: g.score)  # max() keeps the first of equal scores


def _per_object_grasp_ap(
    pairs: list,
    iou_threshold: float,
    protocol: Protocol,
    score_threshold: float | None,
    correct: Any,
) -> dict[str, float]:
    """AP-G per class as VMRN's ``evaluate_multigrasp_MRFPPI`` computes it.

    Per image holding detections of the class: each ground-truth object of the class, in
    scene order, takes the highest-scoring detection not yet taken whose IoU with it is
    above the threshold and whose top-1 grasp is correct for it; a detection with a wrong
    grasp stays free for the next object. Positives are the objects of the class in the
    images with at least one detection of it (objects in other images are not counted as
    missed). All-point AP over the detections ranked across images; a class with no
    positive gets NaN if it has detections, else 0.
    """
    dets, gts, arrays = _class_detections(pairs, score_threshold, protocol)
    ap: dict[str, float] = {}
    for label in sorted(gts):
        found = sorted(dets.get(label, []), key=lambda f: -f[0])  # stable
        hit: dict[tuple[int, int], bool] = {}
        positives = 0
        for k in sorted({f[1] for f in found}):
            objects = gts[label].get(k, [])
            if not objects:
                continue
            positives += len(objects)
            ranked = [i for _, kk, i in found if kk == k]
            iou = _overlaps(protocol, arrays[k][1][objects], arrays[k][0][ranked])
            taken = np.zeros(len(ranked), dtype=bool)
            for g, j in enumerate(objects):
                for d, i in enumerate(ranked):
                    if taken[d] or iou[g, d] <= iou_threshold:
                        continue
                    if correct(pairs[k][0].objects[i], pairs[k][1].objects[j]):
                        taken[d] = True
                        break
            hit.update({(k, i): bool(t) for i, t in zip(ranked, taken, strict=True)})
        hits = np.array([hit.get((k, i), False) for _, k, i in found], dtype=bool)
        if positives == 0:
            ap[label] = float("nan") if len(hits) else 0.0
            continue
        tp = np.cumsum(hits.astype(np.float64))
        fp = np.cumsum((~hits).astype(np.float64))
        ap[label] = all_point_ap(tp / positives, tp / np.maximum(tp + fp, 1.0))
    return ap


def grasp_metrics(
    predictions: Sequence[Scene],
    ground_truths: Sequence[Scene],
    *,
    iou_threshold: float = 0.5,
    jaccard_threshold: float = 0.25,
    angle_threshold: float = 30.0,
    score_threshold: float | None = None,
    protocol: str | Protocol = "default",
) -> dict[str, Any]:
    """mAP-G: detection AP in which a hit must also carry a correct top-1 grasp.

    Detections are ranked and assigned to ground truth exactly as in :func:`detection_map`
    (VOC07, IoU ``> iou_threshold``, same class, one claim per object). A claimed detection
    is a true positive of mAP-G only when its top-1 grasp (highest ``Grasp.score`` among the
    grasps attached to the predicted object) is :func:`grasp_correct` against the grasps of
    the ground-truth object it claimed; otherwise, and for a detection without grasps, it is
    a false positive (and the object stays claimed, so mAP-G <= mAP class by class). Every
    ground-truth object counts as a positive, with or without annotated grasps.

    ``protocol="vmrn"`` computes mAP-G as VMRN's ``evaluate_multigrasp_MRFPPI``: per image,
    each ground-truth object in turn takes the highest-scoring free detection of its class
    that overlaps it (IoU with the "+1" convention above ``iou_threshold``) *and* carries a
    correct top-1 grasp, so a detection with a wrong grasp does not use the object up; only
    the objects of images holding a detection of their class are positives; AP is all-point
    (:func:`all_point_ap`); a class with no such positive but with detections has AP NaN and
    is left out of the mean. Difficult objects count, as in the reference.

    Parameters
    ----------
    predictions : sequence of relgraph.Scene
        Predicted scenes with ``bbox``, ``score`` and ``grasps`` on each object.
    ground_truths : sequence of relgraph.Scene
        Ground-truth scenes with ``bbox`` and ``grasps`` on each object.
    iou_threshold, jaccard_threshold, angle_threshold : float
        Box match and rectangle-metric thresholds.
    score_threshold : float, optional
        Drop detections scoring below it (``"vmrn"``: at or below it) first; None keeps all.
    protocol : {"default", "vmrn"} or Protocol
        The evaluation protocol.

    Returns
    -------
    dict
        ``mAP_G`` (mean over ground-truth classes, NaN ones left out; 0.0 when none is
        left), ``AP_G`` {class: AP}, ``matched`` (detections that claimed an object as in
        mAP, under the protocol's IoU), ``grasp_correct`` (of those, with a correct top-1
        grasp) and ``grasp_accuracy`` = grasp_correct / matched (0.0 when none matched).

    Examples
    --------
    >>> from relgraph import Grasp, Scene
    >>> grasp = Grasp(x=5, y=5, w=8, h=3, theta=0)
    >>> truth = Scene.from_matrix(["pen"], [[[0, 0, 1]]], boxes=[[0, 0, 10, 10]], grasps=[[grasp]])
    >>> turned = Grasp(x=5, y=5, w=8, h=3, theta=90)
    >>> pred = Scene.from_matrix(["pen"], [[[0, 0, 1]]], boxes=[[0, 0, 10, 10]], grasps=[[turned]])
    >>> grasp_metrics([pred], [truth])["mAP_G"]
    0.0

    Under ``"vmrn"`` a second, lower-scoring detection with the right grasp still finds the pen:

    >>> both = Scene.from_matrix(["pen", "pen"], [[[0, 0, 1]] * 2] * 2,
    ...                          boxes=[[0, 0, 10, 10]] * 2, scores=[0.9, 0.8],
    ...                          grasps=[[turned], [grasp]])
    >>> grasp_metrics([both], [truth])["mAP_G"]
    0.0
    >>> grasp_metrics([both], [truth], protocol="vmrn")["mAP_G"]
    0.5
    """
    proto = resolve_protocol(protocol)
    pairs = _paired(predictions, ground_truths)

    def correct(pred_obj: Any, gt_obj: Any) -> bool:
        top = _top_grasp(pred_obj)
        return top is not None and grasp_correct(
            top, gt_obj.grasps, jaccard_threshold=jaccard_threshold, angle_threshold=angle_threshold
        )

    assigned = _voc_assignments(pairs, iou_threshold, proto, score_threshold)
    ap: dict[str, float] = {}
    matched = n_correct = 0
    for label, (images, indices, claimed, npos) in assigned.items():
        hits = np.zeros(len(claimed), dtype=bool)
        for r in np.flatnonzero(claimed >= 0):
            pred, gt = pairs[images[r]]
            hits[r] = correct(pred.objects[indices[r]], gt.objects[claimed[r]])
        matched += int((claimed >= 0).sum())
        n_correct += int(hits.sum())
        ap[label] = _ap_from_hits(hits, npos, proto)
    if proto.grasp_map == "per_object":
        ap = _per_object_grasp_ap(pairs, iou_threshold, proto, score_threshold, correct)
    finite = [v for v in ap.values() if not np.isnan(v)]
    return {
        "mAP_G": float(np.mean(finite)) if finite else 0.0,
        "AP_G": ap,
        "matched": matched,
        "grasp_correct": n_correct,
        "grasp_accuracy": n_correct / matched if matched else 0.0,
    }
