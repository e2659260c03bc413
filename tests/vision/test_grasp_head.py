"""Tests of relgraph_vision.grasp_head: angle classes, encode/decode, targets, attachment, head."""

import pytest
import torch

from relgraph_vision.grasp_head import (
    GraspHead,
    angle_to_bin,
    attach_grasps,
    bin_to_angle,
    decode_grasps,
    encode_grasps,
    grasp_anchors,
    grasp_targets,
    wrap_angle,
)


def _angle_gap(a, b):
    """Distance between angles mod 180 degrees."""
    d = torch.remainder(a - b, 180.0)
    return torch.minimum(d, 180.0 - d)


def test_angle_bins_span_the_half_turn_evenly():
    """19 classes of 180/19 degrees: class centres are evenly spaced and symmetric about 0."""
    centres = bin_to_angle(torch.arange(19))
    steps = centres[1:] - centres[:-1]
    assert torch.allclose(steps, torch.full_like(steps, 180 / 19))
    assert torch.allclose(centres, -centres.flip(0), atol=1e-5)
    assert torch.equal(angle_to_bin(centres), torch.arange(19))


def test_angle_wrap_at_plus_minus_90():
    """-90 and 90 are one grasp: same class; angles outside the range wrap mod 180."""
    assert angle_to_bin(torch.tensor([-90.0, 90.0, 270.0, -270.0])).tolist() == [0, 0, 0, 0]
    assert angle_to_bin(torch.tensor([89.9, -89.9])).tolist() == [18, 0]
    assert (
        angle_to_bin(torch.tensor([100.0])).tolist() == angle_to_bin(torch.tensor([-80.0])).tolist()
    )
    assert wrap_angle(torch.tensor([-90.0, 90.0, 91.0])).tolist() == [90.0, 90.0, -89.0]


def test_encode_decode_round_trip():
    """Decoding encoded grasps restores x, y, w, h exactly and theta to within half a class."""
    gen = torch.Generator().manual_seed(1)
    n = 200
    grasps = torch.cat(
        [
            torch.rand(n, 2, generator=gen) * 100,
            torch.rand(n, 2, generator=gen) * 60 + 2,
            torch.rand(n, 1, generator=gen) * 180 - 90,
        ],
        1,
    )
    grasps[:4, 4] = torch.tensor([90.0, -90.0, 89.999, -89.999])
    anchors = torch.cat(
        [torch.rand(n, 2, generator=gen) * 100, torch.rand(n, 1, generator=gen) * 50 + 8], 1
    )
    offsets, bins = encode_grasps(grasps, anchors)
    decoded = decode_grasps(offsets, bins, anchors)
    assert torch.allclose(decoded[:, :4], grasps[:, :4], atol=1e-3)
    assert (_angle_gap(decoded[:, 4], grasps[:, 4]) <= 90 / 19 + 1e-4).all()
    assert ((decoded[:, 4] > -90) & (decoded[:, 4] < 90)).all()


def test_grasp_anchors_order_and_positions():
    """Anchors run over rows, then columns, then sizes, centred on cells."""
    anchors = grasp_anchors((2, 3), (8.0, 10.0), (4.0, 6.0, 9.0))
    assert anchors.shape == (18, 3)
    # cell (row 1, column 2), size index 1
    assert anchors[(1 * 3 + 2) * 3 + 1].tolist() == [25.0, 12.0, 6.0]


def test_grasp_targets_pick_cell_and_size():
    """Each grasp goes to its centre's cell and the best-fitting anchor size; encoding decodes back."""
    sizes = (8.0, 16.0, 32.0)
    grasps = torch.tensor([[5.0, 5.0, 30.0, 30.0, 10.0], [40.0, 20.0, 7.0, 9.0, -45.0]])
    index, offsets, bins, classes = grasp_targets(
        grasps, torch.tensor([2, 7]), (4, 4), (16.0, 16.0), sizes
    )
    assert index.tolist() == [2, (1 * 4 + 2) * 3 + 0]
    assert classes.tolist() == [1, 6]
    anchors = grasp_anchors((4, 4), (16.0, 16.0), sizes)[index]
    assert torch.allclose(decode_grasps(offsets, bins, anchors)[:, :4], grasps[:, :4], atol=1e-4)


def test_grasp_targets_same_anchor_keeps_one_and_empty():
    """Two grasps on one anchor give one target; no grasps give empty targets."""
    grasps = torch.tensor([[5.0, 5.0, 10.0, 10.0, 0.0], [6.0, 6.0, 10.0, 10.0, 45.0]])
    index, _, bins, _ = grasp_targets(grasps, torch.tensor([1, 1]), (2, 2), (16.0, 16.0), (10.0,))
    assert index.tolist() == [0] and bins.tolist() == [angle_to_bin(torch.tensor([45.0])).item()]
    index, offsets, _, _ = grasp_targets(
        torch.zeros(0, 5), torch.zeros(0, dtype=torch.int64), (2, 2), (16.0, 16.0), (10.0,)
    )
    assert index.shape == (0,) and offsets.shape == (0, 4)


def test_attach_grasps_to_best_containing_same_class():
    """A grasp attaches to the highest-scoring same-class box containing its centre, else -1."""
    boxes = torch.tensor([[0.0, 0, 10, 10], [0.0, 0, 20, 20], [0.0, 0, 30, 30]])
    labels = torch.tensor([1, 1, 2])
    scores = torch.tensor([0.9, 0.5, 0.99])
    grasps = torch.tensor(
        [[5.0, 5, 4, 2, 0], [15.0, 15, 4, 2, 0], [25.0, 25, 4, 2, 0], [5.0, 5, 4, 2, 0]]
    )
    owner = attach_grasps(grasps, torch.tensor([1, 1, 1, 2]), boxes, labels, scores)
    assert owner.tolist() == [0, 1, -1, 2]
    assert (
        attach_grasps(
            grasps, torch.tensor([1, 1, 1, 2]), boxes[:0], labels[:0], scores[:0]
        ).tolist()
        == [-1] * 4
    )


def test_head_forward_and_postprocess_shapes():
    """The head predicts per anchor; postprocess returns bounded, typed grasps."""
    torch.manual_seed(0)
    head = GraspHead(8, num_classes=4, hidden_channels=8, score_thresh=0.0, detections_per_img=5)
    pred = head(torch.rand(2, 8, 3, 5))
    assert pred.shape == (2, 3 * 5 * 3, 5 + 19 + 4)
    out = head.postprocess(pred, head.anchors((3, 5), (16.0, 16.0)))
    assert len(out) == 2
    for r in out:
        assert r["grasps"].shape[1] == 5 and r["grasps"].shape[0] <= 5
        assert r["grasp_labels"].dtype == torch.int64
        assert ((r["grasp_labels"] >= 1) & (r["grasp_labels"] <= 4)).all()
        assert (r["grasp_scores"][:-1] >= r["grasp_scores"][1:]).all()


def test_head_rejects_too_few_bins():
    """Fewer than two angle classes is an error naming the value."""
    with pytest.raises(ValueError, match="got 1"):
        GraspHead(8, num_classes=2, angle_bins=1)
