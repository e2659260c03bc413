"""Tests of relgraph_vision.pair_head: crops, depth planes, occlusion-edge evidence, the pair network."""

import pytest
import torch

from relgraph_vision.pair_head import (
    DEPTH_SCALE,
    NUM_EVIDENCE,
    PairHead,
    crop_channels,
    depth_planes,
    pair_crops,
    pair_evidence,
    pair_log_probs,
)

#: Box a on top (rows 0-20), box b below it (rows 20-40), side by side in x.
BOX_A = torch.tensor([[0.0, 0, 40, 20]])
BOX_B = torch.tensor([[0.0, 20, 40, 40]])
FULL = torch.ones(1, 8, 8)


def _depth(near_a: bool) -> torch.Tensor:
    """Depth planes of one 40x40 image: a's rows 2 cm nearer (or farther) than b's."""
    d = torch.full((1, 40, 40), 0.60)
    d[:, :20] = 0.58 if near_a else 0.62
    return depth_planes([d], [(40, 40)], (40, 40))


def _crops(depth, size=16, use_depth=True, masks=(FULL, FULL)):
    image = torch.zeros(1, 3, 40, 40)
    return pair_crops(
        BOX_A, BOX_B, masks[0], masks[1], torch.tensor([0]), image, depth, size, use_depth
    )


def test_crops_carry_each_box_and_mask_where_it_lies():
    """Channel 3/5 (box/mask a) cover the crop's top, 4/6 (b) its bottom; depth adds two channels."""
    crops = _crops(_depth(True))
    assert crops.shape == (1, crop_channels(True), 16, 16) == (1, 9, 16, 16)
    # the crop is the union box plus 10 % a side: the outer columns lie beyond both boxes
    assert crops[0, 5, 3, 2:14].min() == 1.0 and crops[0, 5, 12].max() == 0.0
    assert crops[0, 6, 12, 2:14].min() == 1.0 and crops[0, 6, 3].max() == 0.0
    assert crops[0, 5, :, 0].max() == 0.0
    assert torch.equal(crops[0, 3] > 0, crops[0, 5] > 0)
    assert _crops(None, use_depth=False).shape == (1, 7, 16, 16)


def test_relative_depth_is_negative_on_the_nearer_object_and_zero_without_readings():
    """The depth channel is depth minus the pair's mean in DEPTH_SCALE units; no reading gives 0 and invalid."""
    crops = _crops(_depth(True))
    assert crops[0, 7, 4, 4].item() == pytest.approx(-0.01 / DEPTH_SCALE, abs=1e-3)
    assert crops[0, 7, 11, 4].item() == pytest.approx(0.01 / DEPTH_SCALE, abs=1e-3)
    no_reading = depth_planes([torch.zeros(1, 40, 40)], [(40, 40)], (40, 40))
    blank = _crops(no_reading)
    assert blank[0, 7:].abs().max() == 0.0
    assert torch.equal(_crops(None), blank)


def test_depth_planes_resize_validity_apart_from_depth():
    """Resized, a missing reading lowers validity but never drags the depth toward 0 m."""
    d = torch.full((1, 4, 4), 0.5)
    d[:, :, :2] = 0.0  # no reading on the left half
    planes = depth_planes([d], [(8, 8)], (8, 10))[0]
    assert planes.shape == (2, 8, 10) and planes[:, :, 8:].abs().max() == 0.0
    valid = planes[1, :, :8] > 0.5
    assert torch.allclose(planes[0, :, :8][valid] / planes[1, :, :8][valid], torch.tensor(0.5))
    assert depth_planes([None, None], [(8, 8)] * 2, (8, 8)) is None
    nan = torch.full((1, 4, 4), float("nan"))
    assert depth_planes([nan], [(4, 4)], (4, 4)).abs().max() == 0.0


def test_depth_vote_says_which_object_is_nearer():
    """Across the shared boundary the vote is near +1 when a is nearer, near -1 when b is."""
    near = pair_evidence(_crops(_depth(True)), use_depth=True)[0]
    far = pair_evidence(_crops(_depth(False)), use_depth=True)[0]
    assert near.shape == (NUM_EVIDENCE,)
    assert near[2] > 0.9 and far[2] < -0.9
    assert near[0] > 0 and near[3] > 0 and near[4] == 0.0
    assert 0.5 < near[5] < 1.0  # the crop's margin reaches past the image: no reading there
    assert pair_evidence(_crops(None, use_depth=False), use_depth=False)[0, 2:].abs().max() == 0.0


def test_masks_that_do_not_touch_give_no_contact():
    """Visible masks with a gap between them: contact 0 and no depth vote, whatever the boxes."""
    top = torch.zeros(1, 8, 8)
    top[:, :4] = 1  # a's upper half only: 10 px above b
    evidence = pair_evidence(_crops(_depth(True), masks=(top, FULL)), use_depth=True)[0]
    assert evidence[0] == 0.0 and evidence[2] == 0.0 and evidence[3] == 0.0


def test_pair_log_probs_decide_relatedness_first():
    """r sets P(no_rel) alone; d splits the rest between on and under."""
    p = pair_log_probs(torch.tensor([-10.0, 10.0, 10.0]), torch.tensor([5.0, 5.0, -5.0])).exp()
    assert torch.allclose(p.sum(1), torch.ones(3))
    assert p[0, 2] > 0.99 and p[1, 0] > 0.98 and p[2, 1] > 0.98


def test_pair_head_is_order_consistent_and_starts_without_opinion():
    """Swapping a and b keeps r and negates d; a new head answers r = d = 0; bad sizes are refused."""
    torch.manual_seed(0)
    head = PairHead(use_depth=True, crop_size=16, channels=(4, 8), hidden=8)
    crops = _crops(_depth(True))
    r, d = head(crops)
    assert r.tolist() == [0.0] and d.tolist() == [0.0]
    torch.nn.init.normal_(head.fc[-1].weight)
    r, d = head(crops)
    swapped = crops[:, [0, 1, 2, 4, 3, 6, 5, 7, 8]]
    r2, d2 = head(swapped)
    assert d.abs().item() > 0
    assert torch.allclose(r, r2, atol=1e-6) and torch.allclose(d, -d2, atol=1e-6)
    with pytest.raises(ValueError, match="multiple of"):
        PairHead(use_depth=False, crop_size=20, channels=(4, 8, 16))
