"""Scores of the VMRN evaluation protocol: relations (OR, OP, IA), VOC07 mAP and grasps.

Computed over lists of :class:`relgraph.Scene`, so any detector's output can be scored.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from relgraph import Scene
from relgraph_vision._boxes import rotated_iou_pairs

__all__ = [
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


def match_detections(
    boxes: Any,
    labels: Sequence[str],
    scores: Any,
    gt_boxes: Any,
    gt_labels: Sequence[str],
    *,
    iou_threshold: float = 0.5,
) -> np.ndarray:
    """Greedy one-to-one matching of detections to ground truth, the relation protocol's rule.

    Detections are visited in descending score (ties keep their input order). Each takes,
    among the ground-truth boxes of its class not yet taken, the one of highest IoU, provided
    that IoU is strictly above ``iou_threshold``; otherwise it stays unmatched.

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
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(labels) != len(scores):
        raise ValueError(f"{len(labels)} labels for {len(scores)} scores")
    iou = box_iou(boxes, gt_boxes)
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
        best = int(np.argmax(row))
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
    pred: Scene, gt: Scene, image: int, score_threshold: float, iou_threshold: float
) -> tuple[int, int, int]:
    """(TP, FP, ground-truth pairs) of one image."""
    p_labels, p_scores, p_boxes = _arrays(pred, image, "prediction")
    g_labels, _, g_boxes = _arrays(gt, image, "ground truth")
    n = len(g_labels)
    gt_pairs = n * (n - 1) // 2
    keep = np.flatnonzero(p_scores >= score_threshold)
    if len(keep) < 2:
        return 0, 0, gt_pairs
    match = match_detections(
        p_boxes[keep],
        [p_labels[i] for i in keep],
        p_scores[keep],
        g_boxes,
        g_labels,
        iou_threshold=iou_threshold,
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
) -> dict[str, Any]:
    """Object-based recall and precision and image accuracy of manipulation relations.

    The VMRN protocol, per image: keep the predicted objects with score
    ``>= score_threshold``; match them to ground truth with :func:`match_detections`
    (descending score, same class, IoU ``> iou_threshold``, each ground-truth box once);
    score every unordered pair of kept objects once. The predicted relation of the pair
    is the argmax over (on, under, no_rel) of ``prediction.to_matrix()`` (the core's averaged
    probability model) and the ground-truth relation is the argmax of
    ``ground_truth.to_matrix()`` at the matched ordered pair, so the orientation is carried
    through the matching and the order in which a relation record names its objects does not
    matter. The pair is a true positive when both objects are matched and the two relations
    are equal; every other pair (wrong relation, an unmatched or misclassified object) is a
    false positive. An image with N ground-truth objects has N(N-1)/2 ground-truth pairs.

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

    Returns
    -------
    dict
        ``OR`` = tp / gt_pairs, ``OP`` = tp / (tp + fp), ``IA`` = share of images whose
        ground-truth pairs are all true positives with no false positive, all in [0, 1];
        ``IA_by_count`` {number of ground-truth objects: IA of those images}, ``images_by_count``
        {number of ground-truth objects: images}, and the raw counts ``tp``, ``fp``,
        ``gt_pairs``, ``images``, ``images_correct``. A ratio with a zero denominator is 1.0
        when nothing was to be found and nothing false was found (gt_pairs = fp = 0), else 0.0.

    Raises
    ------
    ValueError
        If the lists differ in length or are empty, or an object has no bbox.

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
    tp = fp = gt_pairs = 0
    per_count: dict[int, list[int]] = {}  # objects -> [correct images, images]
    for k, (pred, gt) in enumerate(_paired(predictions, ground_truths)):
        t, f, g = _image_relation_counts(pred, gt, k, score_threshold, iou_threshold)
        tp, fp, gt_pairs = tp + t, fp + f, gt_pairs + g
        tally = per_count.setdefault(len(gt.objects), [0, 0])
        tally[0] += int(t == g and f == 0)
        tally[1] += 1
    images = sum(n for _, n in per_count.values())
    images_correct = sum(c for c, _ in per_count.values())
    vacuous = gt_pairs == 0 and fp == 0
    return {
        "OR": _ratio(tp, gt_pairs, vacuous),
        "OP": _ratio(tp, tp + fp, vacuous),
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


def voc07_ap(recall: Any, precision: Any) -> float:
    """PASCAL VOC 2007 11-point interpolated average precision.

    The mean, over recall levels t = 0, 0.1, ..., 1, of the highest precision reached at a
    recall ``>= t`` (0 where none is).

    Parameters
    ----------
    recall : array-like, float, shape [D]
        Cumulative recall after each detection, in descending-score order.
    precision : array-like, float, shape [D]
        Cumulative precision after each detection.

    Returns
    -------
    float
        AP in [0, 1].

    Examples
    --------
    One detection, a hit, out of two objects: precision 1 up to recall 0.5.

    >>> round(voc07_ap([0.5], [1.0]), 4)
    0.5455
    """
    rec = np.asarray(recall, dtype=np.float64).reshape(-1)
    prec = np.asarray(precision, dtype=np.float64).reshape(-1)
    total = 0.0
    for t in np.linspace(0.0, 1.0, 11):
        reached = prec[rec >= t - 1e-12]  # tolerate 0.30000000000000004-style levels
        total += reached.max() if reached.size else 0.0
    return float(total / 11.0)  # one division, so a perfect detector gets exactly 1.0


def _voc_assignments(
    pairs: list, iou_threshold: float
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """Per class: image, detection and claimed ground-truth index of each detection, and npos.

    Detections of a class are ranked by score over the whole set (stable). Each is compared
    with the ground-truth boxes of its class in its image; the one of highest IoU is claimed
    when IoU > threshold and no higher-ranked detection claimed it. Otherwise -1 (as VOC07:
    a duplicate is a false positive even if another object of the class overlaps it).
    """
    dets: dict[str, list[tuple[float, int, int]]] = {}
    gts: dict[str, dict[int, list[int]]] = {}
    arrays = []
    for k, (pred, gt) in enumerate(pairs):
        p_labels, p_scores, p_boxes = _arrays(pred, k, "prediction")
        g_labels, _, g_boxes = _arrays(gt, k, "ground truth")
        arrays.append((p_boxes, g_boxes))
        for i, lab in enumerate(p_labels):
            dets.setdefault(lab, []).append((float(p_scores[i]), k, i))
        for j, lab in enumerate(g_labels):
            gts.setdefault(lab, {}).setdefault(k, []).append(j)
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
            iou = box_iou(arrays[k][0][i], arrays[k][1][candidates])[0]
            best = int(np.argmax(iou))
            j = candidates[best]
            if iou[best] > iou_threshold and (int(k), j) not in taken:
                taken.add((int(k), j))
                claimed[r] = j
        npos = sum(len(v) for v in gts[label].values())
        out[label] = (images, indices, claimed, npos)
    return out


def _ap_from_hits(hits: np.ndarray, npos: int) -> float:
    tp = np.cumsum(hits.astype(np.float64))
    fp = np.cumsum((~hits).astype(np.float64))
    if not len(hits):
        return 0.0
    return voc07_ap(tp / npos, tp / np.maximum(tp + fp, np.finfo(np.float64).eps))


def detection_map(
    predictions: Sequence[Scene],
    ground_truths: Sequence[Scene],
    *,
    iou_threshold: float = 0.5,
) -> dict[str, Any]:
    """Object detection mean average precision, VOC07 11-point metric.

    Every predicted object counts (filter by score beforehand if wanted); it is ranked by
    ``score`` among the detections of its class over all images. A detection is a true
    positive when the ground-truth box of its class with which it has the highest IoU in its
    image has IoU ``> iou_threshold`` and was not claimed by a higher-ranked detection.
    AP per class by :func:`voc07_ap`; classes are those present in the ground truth.

    Parameters
    ----------
    predictions : sequence of relgraph.Scene
        Predicted scenes, one per image, objects with ``bbox`` and ``score``.
    ground_truths : sequence of relgraph.Scene
        Ground-truth scenes, objects with ``bbox``.
    iou_threshold : float
        A hit needs IoU strictly greater than this.

    Returns
    -------
    dict
        ``mAP`` (mean of the per-class APs, 0.0 when the ground truth has no object),
        ``AP`` {class: AP}, ``gt_objects`` {class: count}, ``detections`` (total predicted
        objects).

    Examples
    --------
    >>> from relgraph import Scene
    >>> truth = Scene.from_matrix(["cup"], [[[0, 0, 1]]], boxes=[[0, 0, 10, 10]])
    >>> hit = Scene.from_matrix(["cup"], [[[0, 0, 1]]], boxes=[[0, 0, 10, 9]], scores=[0.7])
    >>> detection_map([hit], [truth])["mAP"]
    1.0
    """
    pairs = _paired(predictions, ground_truths)
    assigned = _voc_assignments(pairs, iou_threshold)
    ap = {
        label: _ap_from_hits(claimed >= 0, npos)
        for label, (_, _, claimed, npos) in assigned.items()
    }
    return {
        "mAP": float(np.mean(list(ap.values()))) if ap else 0.0,
        "AP": ap,
        "gt_objects": {label: a[3] for label, a in assigned.items()},
        "detections": sum(len(p.objects) for p, _ in pairs),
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


def grasp_metrics(
    predictions: Sequence[Scene],
    ground_truths: Sequence[Scene],
    *,
    iou_threshold: float = 0.5,
    jaccard_threshold: float = 0.25,
    angle_threshold: float = 30.0,
) -> dict[str, Any]:
    """mAP-G: detection AP in which a hit must also carry a correct top-1 grasp.

    Detections are ranked and assigned to ground truth exactly as in :func:`detection_map`
    (VOC07, IoU ``> iou_threshold``, same class, one claim per object). A claimed detection
    is a true positive of mAP-G only when its top-1 grasp (highest ``Grasp.score`` among the
    grasps attached to the predicted object) is :func:`grasp_correct` against the grasps of
    the ground-truth object it claimed; otherwise, and for a detection without grasps, it is
    a false positive (and the object stays claimed, so mAP-G <= mAP class by class). Every
    ground-truth object counts as a positive, with or without annotated grasps.

    Parameters
    ----------
    predictions : sequence of relgraph.Scene
        Predicted scenes with ``bbox``, ``score`` and ``grasps`` on each object.
    ground_truths : sequence of relgraph.Scene
        Ground-truth scenes with ``bbox`` and ``grasps`` on each object.
    iou_threshold, jaccard_threshold, angle_threshold : float
        Box match and rectangle-metric thresholds.

    Returns
    -------
    dict
        ``mAP_G`` (mean over ground-truth classes), ``AP_G`` {class: AP}, ``matched``
        (detections that claimed an object), ``grasp_correct`` (of those, with a correct top-1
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
    """
    pairs = _paired(predictions, ground_truths)
    assigned = _voc_assignments(pairs, iou_threshold)
    ap: dict[str, float] = {}
    matched = correct = 0
    for label, (images, indices, claimed, npos) in assigned.items():
        hits = np.zeros(len(claimed), dtype=bool)
        for r in np.flatnonzero(claimed >= 0):
            pred, gt = pairs[images[r]]
            top = _top_grasp(pred.objects[indices[r]])
            gt_grasps = gt.objects[claimed[r]].grasps
            hits[r] = top is not None and grasp_correct(
                top, gt_grasps, jaccard_threshold=jaccard_threshold, angle_threshold=angle_threshold
            )
        matched += int((claimed >= 0).sum())
        correct += int(hits.sum())
        ap[label] = _ap_from_hits(hits, npos)
    return {
        "mAP_G": float(np.mean(list(ap.values()))) if ap else 0.0,
        "AP_G": ap,
        "matched": matched,
        "grasp_correct": correct,
        "grasp_accuracy": correct / matched if matched else 0.0,
    }
