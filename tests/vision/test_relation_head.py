"""Tests of relgraph_vision.relation_head: order convention, mirror consistency, disjoint skipping."""

import pytest
import torch

from relgraph_vision.relation_head import RelationHead, average_orders, relation_matrix

BOXES = torch.tensor([[0.0, 0, 30, 30], [20.0, 20, 50, 60], [25.0, 0, 60, 25], [70.0, 70, 90, 90]])


@pytest.fixture(scope="module")
def feature():
    torch.manual_seed(0)
    return torch.rand(1, 16, 12, 12)


def _head(**kwargs):
    torch.manual_seed(1)
    return RelationHead(16, channels=8, hidden=16, **kwargs).eval()


def test_average_orders_swaps_on_and_under():
    """P(i on j) combines p_ij[on] and p_ji[under]; the result still sums to one."""
    p_ij = torch.tensor([[0.7, 0.2, 0.1]])
    p_ji = torch.tensor([[0.1, 0.5, 0.4]])
    out = average_orders(p_ij, p_ji)
    assert torch.allclose(out, torch.tensor([[0.6, 0.15, 0.25]]))
    assert torch.allclose(average_orders(p_ji, p_ij), out[:, [1, 0, 2]])


def test_relation_matrix_mirrors_and_defaults():
    """[j, i] mirrors [i, j]; unlisted pairs and the diagonal are no_rel 1.0."""
    m = relation_matrix(3, torch.tensor([[0, 1]]), torch.tensor([[0.6, 0.3, 0.1]]))
    assert torch.allclose(m[1, 0], torch.tensor([0.3, 0.6, 0.1]))
    assert m[0, 0].tolist() == [0.0, 0.0, 1.0] and m[1, 2].tolist() == [0.0, 0.0, 1.0]


def test_output_is_mirror_consistent(feature):
    """Every [i, j] is the mirror of [j, i], rows sum to one, the diagonal is (0, 0, 1)."""
    with torch.no_grad():
        m = _head(skip_disjoint=False)(feature, [BOXES], 1 / 8)[0]
    assert m.shape == (4, 4, 3)
    assert torch.allclose(m, m.transpose(0, 1)[..., [1, 0, 2]])
    assert torch.allclose(m.sum(-1), torch.ones(4, 4))
    assert torch.equal(m.diagonal(dim1=0, dim2=1).T, torch.tensor([[0.0, 0, 1]] * 4))


def test_swapping_objects_swaps_on_and_under(feature):
    """Listing the objects in another order permutes the matrix: "i on j" stays "i on j"."""
    head = _head(skip_disjoint=False)
    perm = torch.tensor([2, 0, 3, 1])
    with torch.no_grad():
        m = head(feature, [BOXES], 1 / 8)[0]
        mp = head(feature, [BOXES[perm]], 1 / 8)[0]
    assert torch.allclose(mp, m[perm][:, perm], atol=1e-6)
    # In particular with two objects, swapping them swaps on and under of the pair.
    with torch.no_grad():
        ab = head(feature, [BOXES[[0, 1]]], 1 / 8)[0][0, 1]
        ba = head(feature, [BOXES[[1, 0]]], 1 / 8)[0][0, 1]
    assert torch.allclose(ba, ab[[1, 0, 2]], atol=1e-6)


def test_skip_disjoint_pairs(feature):
    """With skipping on, disjoint pairs are exactly no_rel; overlapping pairs are predicted."""
    with torch.no_grad():
        skipped = _head(skip_disjoint=True)(feature, [BOXES], 1 / 8)[0]
        full = _head(skip_disjoint=False)(feature, [BOXES], 1 / 8)[0]
    assert skipped[0, 3].tolist() == [0.0, 0.0, 1.0]
    assert full[0, 3].tolist() != [0.0, 0.0, 1.0]
    assert torch.allclose(skipped[0, 1], full[0, 1])
    assert _head().candidate_pairs(BOXES).tolist() == [[0, 1], [0, 2], [1, 2]]


def test_skip_keeps_edge_adjacent_supports(feature):
    """The hard skip runs the head on boxes sharing only an edge row (a resting object), not on boxes one row apart."""
    # Inclusive pixel boxes: the upper box's last row (40) is the lower box's first row; the
    # third box starts on the row after the lower box's last (81 > 80): no shared pixel.
    boxes = torch.tensor([[20.0, 5, 50, 40], [10.0, 40, 60, 80], [10.0, 81, 60, 90]])
    head = _head()
    assert head.candidate_pairs(boxes).tolist() == [[0, 1]]
    with torch.no_grad():
        m = head(feature, [boxes], 1 / 8)[0]
    assert m[0, 1].tolist() != [0.0, 0.0, 1.0]
    assert m[1, 2].tolist() == [0.0, 0.0, 1.0]


def test_pairs_of_one_object_are_answered_no_rel(feature):
    """Boxes with IoU above same_object_iou (one object, two labels) skip the head; the shipped config sets 0.7."""
    from relgraph_vision.config import ModelConfig

    boxes = torch.tensor([[10.0, 10, 50, 50], [11.0, 10, 51, 52], [30.0, 30, 80, 80]])
    head = _head(same_object_iou=0.7)
    assert head.candidate_pairs(boxes).tolist() == [[0, 2], [1, 2]]
    assert _head().candidate_pairs(boxes).tolist() == [[0, 1], [0, 2], [1, 2]]
    with torch.no_grad():
        assert head(feature, [boxes], 1 / 8)[0][0, 1].tolist() == [0.0, 0.0, 1.0]
    assert ModelConfig().relation_same_object_iou == 0.7


def test_pair_logits_batches_images_and_handles_no_pairs(feature):
    """pair_logits concatenates pairs of several images; none at all gives empty logits."""
    head = _head()
    two = feature.repeat(2, 1, 1, 1)
    pairs = [torch.tensor([[0, 1], [1, 2]]), torch.tensor([[0, 3]])]
    logits_ij, logits_ji = head.pair_logits(two, [BOXES, BOXES], pairs, 1 / 8)
    assert logits_ij.shape == logits_ji.shape == (3, 3)
    empty = [torch.zeros((0, 2), dtype=torch.int64)] * 2
    logits_ij, _ = head.pair_logits(two, [BOXES[:1], BOXES[:0]], empty, 1 / 8)
    assert logits_ij.shape == (0, 3)


def test_intersection_switch_changes_inputs(feature):
    """Without the intersection branch the head has no such branch and still runs."""
    head = _head(intersection=False, skip_disjoint=False)
    assert head.intersection_branch is None
    with torch.no_grad():
        m = head(feature, [BOXES], 1 / 8)[0]
    assert torch.allclose(m, m.transpose(0, 1)[..., [1, 0, 2]])


def test_no_or_single_box_gives_trivial_matrix(feature):
    """Zero or one box needs no head run: a 0x0 or 1x1 matrix."""
    with torch.no_grad():
        out = _head()(feature.repeat(2, 1, 1, 1), [BOXES[:0], BOXES[:1]], 1 / 8)
    assert out[0].shape == (0, 0, 3) and out[1].tolist() == [[[0.0, 0.0, 1.0]]]


def test_norm_switch_adds_group_norm(feature):
    """norm=True puts a GroupNorm after every conv; both variants keep the mirror property."""
    from torch import nn

    with_norm, without = _head(skip_disjoint=False), _head(norm=False, skip_disjoint=False)
    count = lambda head: sum(isinstance(m, nn.GroupNorm) for m in head.modules())  # noqa: E731
    convs = sum(isinstance(m, nn.Conv2d) for m in with_norm.modules())
    assert count(with_norm) == convs and count(without) == 0
    for head in (with_norm, without):
        with torch.no_grad():
            m = head(feature, [BOXES], 1 / 8)[0]
        assert torch.allclose(m, m.transpose(0, 1)[..., [1, 0, 2]])


def test_same_object_cut_keeps_a_pair_exactly_at_the_threshold():
    """A pair whose IoU equals same_object_iou is still two objects (the cut is IoU > threshold)."""
    # IoU of these two is exactly 0.5 in float32: intersection 50, union 100.
    boxes = torch.tensor([[0.0, 0, 10, 10], [0.0, 0, 10, 5]])
    assert _head(same_object_iou=0.5).candidate_pairs(boxes).tolist() == [[0, 1]]
    assert _head(same_object_iou=0.49).candidate_pairs(boxes).tolist() == []


def _pair_head_and_inputs(feature):
    from relgraph_vision.pair_head import PairHead, PairInputs, depth_planes

    torch.manual_seed(2)
    pair = PairHead(use_depth=True, crop_size=16, channels=(4, 8), hidden=8)
    torch.nn.init.normal_(pair.fc[-1].weight)  # an opinion, as after training
    head = _head(skip_disjoint=False, pair_head=pair)
    depth = torch.full((1, 96, 96), 0.6)
    depth[:, 20:60, 20:50] = 0.55
    masks = torch.rand(len(BOXES), 14, 14)
    inputs = PairInputs(
        torch.rand(1, 3, 96, 96), [masks], depth_planes([depth], [(96, 96)], (96, 96))
    )
    return head, inputs, masks


def test_pair_head_keeps_the_mirror_and_the_order_of_objects(feature):
    """With the pair network the output is still mirror-consistent and follows a reordering of the objects."""
    from relgraph_vision.pair_head import PairInputs

    head, inputs, masks = _pair_head_and_inputs(feature)
    perm = torch.tensor([2, 0, 3, 1])
    with torch.no_grad():
        m = head(feature, [BOXES], 1 / 8, inputs)[0]
        mp = head(
            feature, [BOXES[perm]], 1 / 8, PairInputs(inputs.image, [masks[perm]], inputs.depth)
        )[0]
        plain = _head(skip_disjoint=False)(feature, [BOXES], 1 / 8)[0]
    assert torch.allclose(m, m.transpose(0, 1)[..., [1, 0, 2]], atol=1e-6)
    assert torch.allclose(mp, m[perm][:, perm], atol=1e-5)
    assert not torch.allclose(m, plain)  # the pair network's opinion reaches the output


def test_pair_head_outputs_and_missing_inputs(feature):
    """pair_outputs gives r and d per pair; a head that reads masks refuses to run without them."""
    head, inputs, _ = _pair_head_and_inputs(feature)
    pairs = [torch.tensor([[0, 1], [1, 2]])]
    out = head.pair_outputs(feature, [BOXES], pairs, 1 / 8, inputs)
    assert out["related"].shape == out["direction"].shape == (2,)
    assert out["logits_ij"].shape == out["logits_ji"].shape == (2, 3)
    assert "related" not in _head().pair_outputs(feature, [BOXES], pairs, 1 / 8)
    with pytest.raises(ValueError, match="pass pair_inputs"):
        head.pair_logits(feature, [BOXES], pairs, 1 / 8)
    short = type(inputs)(inputs.image, [inputs.box_masks[0][:2]], inputs.depth)
    with pytest.raises(ValueError, match=r"box masks per image \[2\] do not match the boxes \[4\]"):
        head.pair_logits(feature, [BOXES], pairs, 1 / 8, short)


def test_contact_skip_answers_pairs_whose_masks_do_not_touch(feature):
    """contact_skip: overlapping boxes whose visible masks keep apart are no_rel 1.0; touching ones are scored."""
    head, inputs, _ = _pair_head_and_inputs(feature)
    boxes = torch.tensor([[0.0, 0, 40, 40], [30.0, 0, 70, 40], [35.0, 0, 90, 40]])
    masks = torch.zeros(3, 14, 14)
    masks[0, :, :5] = 1  # box 0's object: its left eighth (x 0-14), far from box 1's object
    masks[1, :, 7:] = 1  # box 1's object: x 50-70
    masks[2, :, :] = 1  # box 2's object: x 35-90, touching box 1's
    from relgraph_vision.pair_head import PairInputs

    inputs = PairInputs(inputs.image, [masks], inputs.depth)
    assert head.scored_pairs([boxes], inputs)[0].tolist() == [[0, 1], [0, 2], [1, 2]]
    head.contact_skip = True
    assert head.scored_pairs([boxes], inputs)[0].tolist() == [[1, 2]]  # 0's object is apart
    with torch.no_grad():
        m = head(feature, [boxes], 1 / 8, inputs)[0]
    assert m[0, 1].tolist() == m[0, 2].tolist() == [0.0, 0.0, 1.0]
    assert m[1, 2].tolist() != [0.0, 0.0, 1.0]
