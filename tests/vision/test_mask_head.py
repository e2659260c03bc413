"""Tests of relgraph_vision.mask_head: shapes, training boxes, ground-truth box masks, pasting."""

import pytest
import torch

from relgraph_vision.mask_head import (
    MaskHead,
    box_masks_from_targets,
    mask_training_boxes,
    paste_box_masks,
)


def test_mask_head_gives_one_square_map_per_box_of_every_image():
    """Boxes of several images give [sum K, 2P, 2P] logits; no box at all gives an empty tensor."""
    torch.manual_seed(0)
    head = MaskHead(8, layers=(4, 4), pool_size=7).eval()
    feature = {"0": torch.rand(2, 8, 10, 12)}
    boxes = [torch.tensor([[0.0, 0, 40, 40], [20, 20, 70, 60]]), torch.tensor([[5.0, 5, 30, 30]])]
    with torch.no_grad():
        assert head(feature, boxes, [(80, 96), (80, 96)]).shape == (3, 14, 14)
        assert head(feature, [boxes[0][:0], boxes[1][:0]], [(80, 96)] * 2).shape == (0, 14, 14)
    assert head.resolution == 14
    with pytest.raises(ValueError, match="at least one"):
        MaskHead(8, layers=())


def test_training_boxes_are_the_truth_then_matched_proposals():
    """Ground-truth boxes first, then proposals with IoU >= 0.5 (at most max_proposals), each with its object."""
    gt = torch.tensor([[0.0, 0, 10, 10], [20.0, 20, 40, 40]])
    props = torch.tensor([[21.0, 20, 40, 40], [0.0, 0, 10, 9], [100.0, 100, 110, 110]])
    boxes, owners = mask_training_boxes([props], [gt])
    assert owners[0].tolist() == [0, 1, 1, 0]
    assert torch.equal(boxes[0][:2], gt)
    _, owners = mask_training_boxes([props], [gt], max_proposals=1)
    assert owners[0].tolist() == [0, 1, 1]
    boxes, owners = mask_training_boxes([props], [gt[:0]])
    assert boxes[0].shape == (0, 4) and owners[0].shape == (0,)


def test_ground_truth_box_masks_follow_their_owner():
    """A box's mask is its owner's visible mask cut to the box: two objects, two different cuts."""
    masks = torch.zeros(2, 20, 20, dtype=torch.uint8)
    masks[0, :10] = 1  # object 0: the top half
    masks[1, :, 10:] = 1  # object 1: the right half
    box = torch.tensor([[0.0, 0, 20, 20]])
    top = box_masks_from_targets(masks, box, torch.tensor([0]), 4)[0]
    right = box_masks_from_targets(masks, box, torch.tensor([1]), 4)[0]
    assert top[0].tolist() == [1.0] * 4 and top[3].tolist() == [0.0] * 4
    assert right[:, 3].tolist() == [1.0] * 4 and right[:, 0].tolist() == [0.0] * 4
    assert box_masks_from_targets(masks, box[:0], torch.zeros(0, dtype=torch.int64), 4).shape == (
        0,
        4,
        4,
    )


def test_pasted_masks_lie_inside_their_boxes():
    """Pasted into the image, a full box mask covers its box and nothing far outside it."""
    boxes = torch.tensor([[10.0, 5, 30, 15], [0.0, 0, 4, 4]])
    out = paste_box_masks(torch.ones(2, 8, 8), boxes, (20, 40))
    assert out.shape == (2, 1, 20, 40) and out.dtype == torch.float32
    assert out[0, 0, 6:14, 11:29].min() > 0.999
    assert out[0, 0, :, 32:].max() == 0.0 and out[0, 0, 17:].max() == 0.0
    assert paste_box_masks(torch.ones(0, 8, 8), boxes[:0], (20, 40)).shape == (0, 1, 20, 40)
