"""Hand-computed cases for relgraph_vision.metrics (relations, VOC07 mAP, grasps)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from relgraph import Grasp, Relation, RelationProbs, Scene, SceneObject
from relgraph_vision.metrics import (
    PROTOCOLS,
    all_point_ap,
    angle_difference,
    box_iou,
    detection_map,
    grasp_correct,
    grasp_metrics,
    match_detections,
    relation_metrics,
    rotated_iou,
    voc07_ap,
)

KIND = {"on": 0, "under": 1, "no_rel": 2}

# tape rests on box, box rests on notebook, tape and notebook do not touch
LABELS = ["tape", "box", "notebook"]
BOXES = [[0, 0, 10, 10], [20, 0, 40, 20], [50, 0, 80, 30]]
RELS = {(0, 1): "on", (1, 2): "on"}


def _probs(n: int, rels: dict) -> np.ndarray:
    """[n, n, 3] mirrored probabilities with 0.9 on each named kind, no_rel elsewhere."""
    p = np.zeros((n, n, 3))
    p[..., 2] = 1.0
    for (i, j), kind in rels.items():
        v = np.full(3, 0.05)
        v[KIND[kind]] = 0.9
        p[i, j] = v
        p[j, i] = v[[1, 0, 2]]
    return p


def _scene(labels=LABELS, boxes=BOXES, rels=RELS, scores=None) -> Scene:
    return Scene.from_matrix(
        list(labels),
        _probs(len(labels), rels),
        boxes=np.asarray(boxes, dtype=float).reshape(-1, 4),
        scores=scores,
    )


def _truth() -> Scene:
    return _scene()


def _pred(**kw) -> Scene:
    kw.setdefault("scores", [0.9, 0.8, 0.7][: len(kw.get("labels", LABELS))])
    return _scene(**kw)


# --------------------------------------------------------------------------- relations


def test_perfect_predictions_score_one():
    """Predictions equal to the ground truth give OR = OP = IA = 1."""
    m = relation_metrics([_pred()], [_truth()])
    assert (m["OR"], m["OP"], m["IA"]) == (1.0, 1.0, 1.0)
    assert (m["tp"], m["fp"], m["gt_pairs"], m["images"]) == (3, 0, 3, 1)
    assert m["IA_by_count"] == {3: 1.0}


def test_wrong_relation_is_one_false_positive():
    """A wrong relation on one of three pairs gives 2 TP and 1 FP."""
    m = relation_metrics([_pred(rels={**RELS, (0, 2): "on"})], [_truth()])
    assert (m["tp"], m["fp"]) == (2, 1)
    assert m["OR"] == pytest.approx(2 / 3) and m["OP"] == pytest.approx(2 / 3)
    assert m["IA"] == 0.0


def test_wrong_class_leaves_detection_unmatched():
    """A misclassified object makes both its pairs false positives."""
    m = relation_metrics([_pred(labels=["tape", "box", "wallet"])], [_truth()])
    assert (m["tp"], m["fp"]) == (1, 2)
    assert m["OR"] == pytest.approx(1 / 3) and m["OP"] == pytest.approx(1 / 3)


def test_extra_detection_adds_false_pairs():
    """A fourth, spurious detection adds three false pairs but loses no true one."""
    pred = _scene(
        labels=LABELS + ["cup"],
        boxes=BOXES + [[90, 0, 100, 10]],
        scores=[0.9, 0.8, 0.7, 0.95],
    )
    m = relation_metrics([pred], [_truth()])
    assert (m["tp"], m["fp"]) == (3, 3)
    assert (m["OR"], m["OP"], m["IA"]) == (1.0, 0.5, 0.0)


def test_low_score_detections_are_ignored():
    """A detection below the score threshold is dropped before scoring."""
    spurious = _scene(
        labels=LABELS + ["cup"],
        boxes=BOXES + [[90, 0, 100, 10]],
        scores=[0.9, 0.8, 0.7, 0.3],
    )
    assert relation_metrics([spurious], [_truth()])["IA"] == 1.0
    dropped = relation_metrics([_pred(scores=[0.9, 0.8, 0.4])], [_truth()])
    assert (dropped["tp"], dropped["fp"]) == (1, 0)
    assert dropped["OR"] == pytest.approx(1 / 3) and dropped["OP"] == 1.0
    kept = relation_metrics([_pred(scores=[0.9, 0.8, 0.4])], [_truth()], score_threshold=0.4)
    assert kept["tp"] == 3


def test_no_detections_at_all():
    """An empty prediction finds nothing: OR = OP = IA = 0, no false positive."""
    m = relation_metrics([Scene(objects=(), relations=())], [_truth()])
    assert (m["OR"], m["OP"], m["IA"], m["tp"], m["fp"], m["gt_pairs"]) == (0, 0, 0, 0, 0, 3)


def test_relation_order_does_not_matter():
    """'tape on box' and 'box under tape' with mirrored probabilities score the same."""
    objects = tuple(
        SceneObject(id=lab, label=lab, score=0.9, bbox=tuple(box))
        for lab, box in zip(LABELS[:2], BOXES[:2], strict=True)
    )
    forward = Scene(
        objects=objects,
        relations=(
            Relation(
                subject="tape", object="box", probs=RelationProbs(on=0.8, under=0.1, no_rel=0.1)
            ),
        ),
    )
    backward = Scene(
        objects=objects,
        relations=(
            Relation(
                subject="box", object="tape", probs=RelationProbs(on=0.1, under=0.8, no_rel=0.1)
            ),
        ),
    )
    truth = _scene(labels=LABELS[:2], boxes=BOXES[:2], rels={(1, 0): "under"})
    assert relation_metrics([forward], [truth]) == relation_metrics([backward], [truth])
    assert relation_metrics([backward], [truth])["IA"] == 1.0


def test_orientation_follows_the_matching():
    """Predicted objects listed in another order than the ground truth still score perfectly."""
    order = [2, 0, 1]
    where = {old: new for new, old in enumerate(order)}
    pred = _scene(
        labels=[LABELS[i] for i in order],
        boxes=[BOXES[i] for i in order],
        rels={(where[i], where[j]): kind for (i, j), kind in RELS.items()},
        scores=[0.9, 0.8, 0.7],
    )
    assert relation_metrics([pred], [_truth()])["IA"] == 1.0
    flipped = _scene(labels=LABELS, boxes=BOXES, rels={(1, 0): "on", (1, 2): "on"})
    assert relation_metrics([flipped], [_truth()])["tp"] == 2


def test_ia_by_count_groups_images_by_ground_truth_objects():
    """IA_by_count reports IA separately for 2- and 3-object images."""
    two = _scene(labels=LABELS[:2], boxes=BOXES[:2], rels={(0, 1): "on"})
    wrong = _pred(rels={(0, 1): "under", (1, 2): "on"})
    m = relation_metrics([two, wrong, _pred()], [two, _truth(), _truth()])
    assert m["IA_by_count"] == {2: 1.0, 3: 0.5}
    assert m["images_by_count"] == {2: 1, 3: 2}
    assert m["IA"] == pytest.approx(2 / 3)
    assert (m["tp"], m["fp"], m["gt_pairs"]) == (1 + 2 + 3, 1, 7)


def test_duplicate_detection_is_unmatched():
    """Two detections of one object: the lower-scoring one makes false pairs."""
    pred = _scene(
        labels=LABELS + ["box"],
        boxes=BOXES + [[21, 0, 40, 20]],
        scores=[0.9, 0.8, 0.7, 0.6],
    )
    m = relation_metrics([pred], [_truth()])
    assert (m["tp"], m["fp"]) == (3, 3)


def test_iou_must_exceed_threshold():
    """A box with IoU exactly 0.5 is not a match; just above it is."""
    assert match_detections(
        [[0, 0, 10, 5]], ["cup"], [1.0], [[0, 0, 10, 10]], ["cup"]
    ).tolist() == [-1]
    assert match_detections(
        [[0, 0, 10, 6]], ["cup"], [1.0], [[0, 0, 10, 10]], ["cup"]
    ).tolist() == [0]


def test_matching_takes_best_unmatched_same_class_box():
    """Greedy matching in descending score picks the best free box of the same class."""
    gt = [[0, 0, 10, 10], [2, 0, 12, 10], [0, 0, 10, 10]]
    match = match_detections(
        [[1, 0, 11, 10], [0, 0, 10, 10]], ["cup", "cup"], [0.5, 0.9], gt, ["cup", "cup", "pen"]
    )
    assert match.tolist() == [1, 0]


def test_bad_inputs_name_the_problem():
    """Mismatched lengths, empty lists and boxless objects raise ValueError."""
    with pytest.raises(ValueError, match="2 predicted scenes for 1"):
        relation_metrics([_pred(), _pred()], [_truth()])
    with pytest.raises(ValueError, match="empty"):
        relation_metrics([], [])
    boxless = Scene.from_matrix(["tape"], _probs(1, {}))
    with pytest.raises(ValueError, match="'tape'.*no bbox"):
        relation_metrics([boxless], [_truth()])


# --------------------------------------------------------------------------- detection


def test_box_iou_values():
    """Axis-aligned IoU of overlapping, disjoint and identical boxes."""
    iou = box_iou([[0, 0, 2, 2]], [[1, 0, 3, 2], [5, 5, 6, 6], [0, 0, 2, 2]])
    np.testing.assert_allclose(iou, [[1 / 3, 0.0, 1.0]])
    assert box_iou(np.zeros((0, 4)), [[0, 0, 1, 1]]).shape == (0, 1)


def test_voc07_ap_hand_case():
    """11-point AP of TP, FP, TP, FP over 3 objects (one duplicate) is 6/11, mAP averages classes."""
    truth = [
        _scene(labels=["cup", "cup"], boxes=[[0, 0, 10, 10], [50, 50, 60, 60]], rels={}),
        _scene(labels=["cup", "pen"], boxes=[[0, 0, 10, 10], [30, 30, 40, 35]], rels={}),
    ]
    pred = [
        _scene(
            labels=["cup", "cup", "cup"],
            boxes=[[0, 0, 10, 10], [100, 100, 110, 110], [0, 0, 10, 9]],
            scores=[0.9, 0.8, 0.6],
            rels={},
        ),
        _scene(
            labels=["cup", "pen"],
            boxes=[[0, 0, 10, 10], [30, 30, 40, 35]],
            scores=[0.7, 0.5],
            rels={},
        ),
    ]
    m = detection_map(pred, truth)
    assert m["AP"]["cup"] == pytest.approx(6 / 11)
    assert m["AP"]["pen"] == 1.0
    assert m["mAP"] == pytest.approx((6 / 11 + 1) / 2)
    assert m["gt_objects"] == {"cup": 3, "pen": 1}
    assert voc07_ap([1 / 3, 1 / 3, 2 / 3, 2 / 3], [1, 0.5, 2 / 3, 0.5]) == pytest.approx(6 / 11)


def test_detection_map_without_detections_is_zero():
    """No detections at all give AP 0 for every ground-truth class."""
    m = detection_map([Scene(objects=(), relations=())], [_truth()])
    assert m["mAP"] == 0.0 and set(m["AP"]) == set(LABELS)


# --------------------------------------------------------------------------- grasps


def test_rotated_iou_known_values():
    """Identical, disjoint, 90-degree-turned and 45-degree-turned rectangles."""
    assert rotated_iou((5, 5, 4, 2, 30), (5, 5, 4, 2, 30)) == pytest.approx(1.0)
    assert rotated_iou((0, 0, 2, 2, 0), (10, 10, 2, 2, 0)) == 0.0
    assert rotated_iou((0, 0, 2, 2, 0), (0, 0, 2, 2, 90)) == pytest.approx(1.0)
    # a 4x2 bar and the same bar turned 90 degrees share a 2x2 square: 4 / (8 + 8 - 4)
    assert rotated_iou((0, 0, 4, 2, 0), (0, 0, 4, 2, 90)) == pytest.approx(1 / 3)
    octagon = 8 * (math.sqrt(2) - 1)
    assert rotated_iou((0, 0, 2, 2, 0), (0, 0, 2, 2, 45)) == pytest.approx(octagon / (8 - octagon))
    assert rotated_iou(Grasp(x=0, y=0, w=2, h=2, theta=0), (1, 0, 2, 2, 0)) == pytest.approx(1 / 3)
    assert rotated_iou((0, 0, 0, 2, 0), (0, 0, 2, 2, 0)) == 0.0


def test_rotated_iou_agrees_with_opencv():
    """Polygon clipping agrees with cv2.rotatedRectangleIntersection on random rectangles."""
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(0)
    for _ in range(50):
        g1 = (*rng.uniform(0, 20, 2), *rng.uniform(2, 15, 2), rng.uniform(-89, 90))
        g2 = (*rng.uniform(0, 20, 2), *rng.uniform(2, 15, 2), rng.uniform(-89, 90))
        flag, pts = cv2.rotatedRectangleIntersection(
            ((g1[0], g1[1]), (g1[2], g1[3]), g1[4]), ((g2[0], g2[1]), (g2[2], g2[3]), g2[4])
        )
        inter = 0.0 if pts is None else cv2.contourArea(cv2.convexHull(pts))
        expected = inter / (g1[2] * g1[3] + g2[2] * g2[3] - inter)
        assert rotated_iou(g1, g2) == pytest.approx(expected, abs=1e-4)


def test_grasp_angle_wraps_mod_180():
    """89 and -89 degrees are 2 degrees apart; 45 and -45 are 90 apart."""
    assert angle_difference(89, -89) == pytest.approx(2.0)
    assert angle_difference(45, -45) == pytest.approx(90.0)
    assert angle_difference(10, 190) == pytest.approx(0.0)
    assert grasp_correct((50, 50, 40, 10, 89), [(50, 50, 40, 10, -89)])
    assert not grasp_correct((50, 50, 40, 10, 45), [(50, 50, 40, 10, -45)])


def test_grasp_correct_needs_jaccard_above_quarter():
    """A same-angle grasp shifted far along its width fails the Jaccard test."""
    gt = [Grasp(x=50, y=50, w=40, h=10, theta=0)]
    assert grasp_correct((60, 50, 40, 10, 0), gt)  # IoU 300 / 500 = 0.6
    assert not grasp_correct((80, 50, 40, 10, 0), gt)  # IoU 100 / 700 < 0.25
    assert not grasp_correct((50, 50, 40, 10, 29), [])
    assert grasp_correct((50, 50, 40, 10, 29), gt)
    assert not grasp_correct((50, 50, 40, 10, 31), gt)


def test_grasp_metrics_counts_top1_grasp():
    """mAP-G: a matched box with a wrong top-1 grasp is a false positive, mAP-G <= mAP."""
    good = Grasp(x=5, y=5, w=8, h=3, theta=0)
    turned = Grasp(x=25, y=5, w=8, h=3, theta=90, score=0.9)
    boxes = [[0, 0, 10, 10], [20, 0, 30, 10]]
    truth = Scene.from_matrix(
        ["pen", "pen"],
        _probs(2, {}),
        boxes=boxes,
        grasps=[[good], [Grasp(x=25, y=5, w=8, h=3, theta=0)]],
    )
    pred = Scene.from_matrix(
        ["pen", "pen"],
        _probs(2, {}),
        boxes=boxes,
        scores=[0.9, 0.8],
        # second detection: its best-scoring grasp is turned 90 degrees, the right one ranks lower
        grasps=[[good], [turned, Grasp(x=25, y=5, w=8, h=3, theta=0, score=0.1)]],
    )
    g = grasp_metrics([pred], [truth])
    assert g["AP_G"]["pen"] == pytest.approx(6 / 11)
    assert (g["matched"], g["grasp_correct"], g["grasp_accuracy"]) == (2, 1, 0.5)
    assert detection_map([pred], [truth])["mAP"] == 1.0


# --------------------------------------------------------------------------- protocol="vmrn"
# Each test pins one difference between the default protocol and the VMRN reference code.


def _cups(boxes, scores=None) -> Scene:
    """Relation-free scene of cups at ``boxes`` (scores given for a prediction)."""
    return _scene(labels=["cup"] * len(boxes), boxes=boxes, rels={}, scores=scores)


def test_vmrn_iou_counts_pixels_inclusively():
    """+1 convention: a 5x3-pixel box in a 5x5 one has IoU 15/25 = 0.6, not 8/16 = 0.5."""
    assert box_iou([[0, 0, 4, 2]], [[0, 0, 4, 4]])[0, 0] == 0.5
    args = ([[0, 0, 4, 2]], ["cup"], [1.0], [[0, 0, 4, 4]], ["cup"])
    assert match_detections(*args).tolist() == [-1]
    assert match_detections(*args, protocol="vmrn").tolist() == [0]
    # the same box decides mAP: a miss by default, a hit under VMRN
    pred, truth = _cups([[0, 0, 4, 2]], scores=[0.9]), _cups([[0, 0, 4, 4]])
    assert detection_map([pred], [truth])["mAP"] == 0.0
    assert detection_map([pred], [truth], protocol="vmrn")["mAP"] == 1.0


def test_vmrn_relations_use_inclusive_iou():
    """A box at IoU 0.5 (continuous) / 0.6 (inclusive) loses both its pairs only by default."""
    boxes = [[0, 0, 4, 4], [10, 0, 14, 4], [20, 0, 24, 4]]
    truth = _scene(boxes=boxes)
    pred = _pred(boxes=[[0, 0, 4, 2], *boxes[1:]])
    default = relation_metrics([pred], [truth])
    vmrn = relation_metrics([pred], [truth], protocol="vmrn")
    assert (default["tp"], default["fp"]) == (1, 2)
    assert (vmrn["tp"], vmrn["fp"], vmrn["IA"]) == (3, 0, 1.0)


def test_vmrn_score_threshold_is_strict():
    """A detection scoring exactly the threshold is kept by default and dropped under VMRN."""
    m = relation_metrics([_pred(scores=[0.9, 0.8, 0.5])], [_truth()])
    assert (m["tp"], m["fp"]) == (3, 0)
    v = relation_metrics([_pred(scores=[0.9, 0.8, 0.5])], [_truth()], protocol="vmrn")
    assert (v["tp"], v["fp"]) == (1, 0)
    pred, truth = _cups([[0, 0, 10, 10]], scores=[0.5]), _cups([[0, 0, 10, 10]])
    kept = detection_map([pred], [truth], score_threshold=0.5)
    assert (kept["mAP"], kept["detections"]) == (1.0, 1)
    dropped = detection_map([pred], [truth], score_threshold=0.5, protocol="vmrn")
    assert (dropped["mAP"], dropped["detections"]) == (0.0, 0)
    assert grasp_metrics([pred], [truth], score_threshold=0.5, protocol="vmrn")["AP_G"] == {
        "cup": 0.0
    }


def test_vmrn_map_skips_difficult_objects():
    """Difficult cup: not a positive, its detection ignored; TP,FP,TP of 2 vs FP,TP of 1."""
    truth = _cups([[0, 0, 10, 10], [50, 0, 60, 10]])  # the second cup is difficult
    pred = _cups([[50, 0, 60, 10], [100, 0, 110, 10], [0, 0, 10, 10]], scores=[0.9, 0.8, 0.7])
    default = detection_map([pred], [truth])
    # recall 1/2, 1/2, 1 at precision 1, 1/2, 2/3: levels 0-0.5 reach 1, 0.6-1 reach 2/3
    assert default["AP"]["cup"] == pytest.approx((6 + 5 * 2 / 3) / 11)
    vmrn = detection_map([pred], [truth], difficult=[[False, True]], protocol="vmrn")
    # the first detection is ignored: FP then TP of one positive, precision 1/2 at recall 1
    assert vmrn["AP"]["cup"] == pytest.approx(0.5)
    assert vmrn["gt_objects"] == {"cup": 1} and default["gt_objects"] == {"cup": 2}
    # without flags VMRN counts the cup like the default (only the +1 IoU differs, not here)
    assert detection_map([pred], [truth], protocol="vmrn")["AP"] == default["AP"]
    # a class whose every object is difficult has no positive: AP 0, as VOC's NaN recall gives
    only = detection_map([pred], [truth], difficult=[[True, True]], protocol="vmrn")
    assert only["AP"] == {"cup": 0.0}


def test_difficult_flags_are_checked():
    """Difficult flags need protocol 'vmrn' and one flag per ground-truth object."""
    pred, truth = _cups([[0, 0, 10, 10]], scores=[0.9]), _cups([[0, 0, 10, 10]])
    with pytest.raises(ValueError, match="counts every object"):
        detection_map([pred], [truth], difficult=[[True]])
    with pytest.raises(ValueError, match="image 0: 2 difficult flags for 1"):
        detection_map([pred], [truth], difficult=[[True, False]], protocol="vmrn")
    with pytest.raises(ValueError, match="2 lists of difficult flags for 1 images"):
        detection_map([pred], [truth], difficult=[[True], [True]], protocol="vmrn")
    assert detection_map([pred], [truth], difficult=[()], protocol="vmrn")["mAP"] == 1.0


def test_vmrn_voc07_levels_are_compared_exactly():
    """3 hits of 10 cups: recall 0.3 reaches the level 0.3 by default (4/11), not in VMRN's (3/11)."""
    boxes = [[20 * i, 0, 20 * i + 10, 10] for i in range(10)]
    pred, truth = _cups(boxes[:3], scores=[0.9, 0.8, 0.7]), _cups(boxes)
    assert detection_map([pred], [truth])["mAP"] == pytest.approx(4 / 11)
    assert detection_map([pred], [truth], protocol="vmrn")["mAP"] == pytest.approx(3 / 11)
    # 6 and 7 of 10 miss their level too; 5 of 10 does not (0.5 is exact in binary)
    for hits, levels in ((5, 6), (6, 6), (7, 7)):
        rec = np.arange(1, hits + 1) / 10
        assert voc07_ap(rec, np.ones(hits), protocol="vmrn") == pytest.approx(levels / 11)
        assert voc07_ap(rec, np.ones(hits)) == pytest.approx((hits + 1) / 11)


def test_vmrn_equal_iou_ties_go_to_the_last_box():
    """Two identical free boxes: the default takes the first, VMRN's sort the last."""
    args = ([[0, 0, 10, 10]], ["cup"], [1.0], [[0, 0, 10, 10], [0, 0, 10, 10]], ["cup", "cup"])
    assert match_detections(*args).tolist() == [0]
    assert match_detections(*args, protocol="vmrn").tolist() == [1]


def test_vmrn_precision_without_predicted_pairs_is_zero():
    """One object, one detection: no pair either way; OP is 1.0 by default and 0.0 in VMRN."""
    truth, pred = _cups([[0, 0, 10, 10]]), _cups([[0, 0, 10, 10]], scores=[0.9])
    default = relation_metrics([pred], [truth])
    vmrn = relation_metrics([pred], [truth], protocol="vmrn")
    assert (default["OR"], default["OP"], default["IA"]) == (1.0, 1.0, 1.0)
    assert (vmrn["OR"], vmrn["OP"], vmrn["IA"]) == (1.0, 0.0, 1.0)


def _pens(boxes, grasps, scores=None) -> Scene:
    return Scene.from_matrix(
        ["pen"] * len(boxes), _probs(len(boxes), {}), boxes=boxes, grasps=grasps, scores=scores
    )


def test_vmrn_grasp_map_takes_the_object_for_a_correct_grasp():
    """A wrong-grasp detection does not use the pen up: the next detection's right grasp counts."""
    good, turned = Grasp(x=5, y=5, w=8, h=3, theta=0), Grasp(x=5, y=5, w=8, h=3, theta=90)
    truth = _pens([[0, 0, 10, 10]], [[good]])
    pred = _pens([[0, 0, 10, 10], [0, 0, 10, 9]], [[turned], [good]], scores=[0.9, 0.8])
    # default: the first claims the pen with a wrong grasp, the second is a duplicate
    assert grasp_metrics([pred], [truth])["AP_G"] == {"pen": 0.0}
    # VMRN: hits F, T of one positive; all-point AP = (1 - 0) * 1/2
    vmrn = grasp_metrics([pred], [truth], protocol="vmrn")
    assert vmrn["AP_G"] == {"pen": pytest.approx(0.5)}
    # the diagnostic counts stay those of the mAP claim in both protocols
    assert (vmrn["matched"], vmrn["grasp_correct"]) == (1, 0)


def test_vmrn_grasp_map_is_all_point():
    """Hit then miss of two pens: 11-point AP 6/11 by default, all-point AP 1/2 in VMRN."""
    good = Grasp(x=5, y=5, w=8, h=3, theta=0)
    gt2 = Grasp(x=25, y=5, w=8, h=3, theta=0)
    turned = Grasp(x=25, y=5, w=8, h=3, theta=90)
    boxes = [[0, 0, 10, 10], [20, 0, 30, 10]]
    truth = _pens(boxes, [[good], [gt2]])
    pred = _pens(boxes, [[good], [turned]], scores=[0.9, 0.8])
    assert grasp_metrics([pred], [truth])["AP_G"]["pen"] == pytest.approx(6 / 11)
    assert grasp_metrics([pred], [truth], protocol="vmrn")["AP_G"]["pen"] == pytest.approx(0.5)
    assert all_point_ap([0.5, 0.5], [1.0, 0.5]) == pytest.approx(0.5)


def test_vmrn_grasp_map_counts_objects_only_where_their_class_was_detected():
    """A pen in an image without pen detections is no positive (VMRN), a miss by default."""
    good = Grasp(x=5, y=5, w=8, h=3, theta=0)
    truth = [_pens([[0, 0, 10, 10]], [[good]]), _pens([[0, 0, 10, 10]], [[good]])]
    pred = [_pens([[0, 0, 10, 10]], [[good]], scores=[0.9]), Scene(objects=(), relations=())]
    assert grasp_metrics(pred, truth)["AP_G"]["pen"] == pytest.approx(6 / 11)
    assert grasp_metrics(pred, truth, protocol="vmrn")["AP_G"]["pen"] == 1.0


def test_vmrn_grasp_map_leaves_out_classes_without_positives():
    """Pens detected only where there is none: AP-G NaN, left out of VMRN's mean; 0 by default."""
    good = Grasp(x=5, y=5, w=8, h=3, theta=0)
    cup = Scene.from_matrix(["cup"], _probs(1, {}), boxes=[[0, 0, 10, 10]], grasps=[[good]])
    found = Scene.from_matrix(
        ["cup"], _probs(1, {}), boxes=[[0, 0, 10, 10]], grasps=[[good]], scores=[0.9]
    )
    truth = [cup, _pens([[0, 0, 10, 10]], [[good]])]
    pred = [
        Scene.from_matrix(
            ["cup", "pen"],
            _probs(2, {}),
            boxes=[[0, 0, 10, 10], [40, 0, 50, 10]],
            grasps=[[good], [good]],
            scores=[0.9, 0.8],
        ),
        Scene(objects=(), relations=()),
    ]
    assert grasp_metrics([found, pred[1]], truth)["AP_G"] == {"cup": 1.0, "pen": 0.0}
    default = grasp_metrics(pred, truth)
    assert default["AP_G"] == {"cup": 1.0, "pen": 0.0} and default["mAP_G"] == 0.5
    vmrn = grasp_metrics(pred, truth, protocol="vmrn")
    assert vmrn["AP_G"]["cup"] == 1.0 and math.isnan(vmrn["AP_G"]["pen"])
    assert vmrn["mAP_G"] == 1.0
    # no pen detected anywhere: AP 0 (not NaN) in VMRN too
    assert grasp_metrics([found, pred[1]], truth, protocol="vmrn")["AP_G"] == {
        "cup": 1.0,
        "pen": 0.0,
    }


def test_unknown_protocol_is_named():
    """An unknown protocol is a ValueError (and RelGraphError) listing the known ones."""
    from relgraph import RelGraphError

    for call in (
        lambda: relation_metrics([_pred()], [_truth()], protocol="voc"),
        lambda: detection_map([_pred()], [_truth()], protocol="voc"),
        lambda: grasp_metrics([_pred()], [_truth()], protocol="voc"),
        lambda: voc07_ap([1.0], [1.0], protocol="voc"),
    ):
        with pytest.raises(ValueError, match="'voc'; known: default, vmrn") as info:
            call()
        assert isinstance(info.value, RelGraphError)
    assert sorted(PROTOCOLS) == ["default", "vmrn"]


def test_vmrn_agrees_with_default_away_from_the_boundaries():
    """Well-separated boxes, scores off the threshold, no ties: both protocols give the same."""
    pred = _pred(rels={**RELS, (0, 2): "on"}, scores=[0.95, 0.85, 0.75])
    assert relation_metrics([pred], [_truth()], protocol="vmrn") == relation_metrics(
        [pred], [_truth()]
    )
    assert detection_map([pred], [_truth()], protocol="vmrn") == detection_map([pred], [_truth()])
