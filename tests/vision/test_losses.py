"""Tests of relgraph_vision.losses: grasp and relation losses, empty cases, gradients."""

import pytest
import torch

from relgraph_vision.grasp_head import grasp_targets
from relgraph_vision.losses import grasp_loss, relation_loss

BINS = 19
D = 5 + BINS + 3


def _targets():
    grasps = torch.tensor([[8.0, 8.0, 16.0, 8.0, 30.0]])
    return grasp_targets(grasps, torch.tensor([2]), (2, 2), (16.0, 16.0), (16.0,), BINS)


def test_empty_grasp_targets_give_zero_positive_terms():
    """No grasps: only the confidence term (all negatives) is non-zero, and all terms backprop."""
    pred = torch.randn(1, 4, D, requires_grad=True)
    empty = torch.zeros(0, dtype=torch.int64)
    losses = grasp_loss(pred, [(empty, torch.zeros(0, 4), empty, empty)], BINS)
    assert losses["conf"] > 0
    assert losses["angle"] == 0 and losses["class"] == 0 and losses["offset"] == 0
    sum(losses.values()).backward()
    assert pred.grad is not None


def test_unannotated_images_add_nothing():
    """An image whose target is None contributes no loss at all."""
    pred = torch.randn(2, 4, D)
    alone = grasp_loss(pred[:1], [_targets()], BINS)
    mixed = grasp_loss(pred, [_targets(), None], BINS)
    assert all(torch.allclose(alone[k], mixed[k]) for k in alone)
    assert all(v == 0 for v in grasp_loss(pred, [None, None], BINS).values())


def test_perfect_prediction_has_small_grasp_loss():
    """Predicting the targets confidently gives near-zero loss; a wrong angle class costs more."""
    index, offsets, angle, cls = _targets()
    pred = torch.zeros(1, 4, D)
    pred[0, :, 4] = -20.0
    pred[0, index, 4] = 20.0
    pred[0, index, :4] = offsets
    pred[0, index, 5 + angle] = 20.0
    pred[0, index, 5 + BINS + cls] = 20.0
    good = grasp_loss(pred, [(index, offsets, angle, cls)], BINS)
    assert all(v < 1e-6 for v in good.values())
    pred[0, index, 5 + angle] = 0.0
    assert grasp_loss(pred, [(index, offsets, angle, cls)], BINS)["angle"] > 1.0


def test_relation_loss_values():
    """Cross-entropy of the logits; an exact zero without pairs."""
    logits = torch.tensor([[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    loss = relation_loss(logits, torch.tensor([0, 1]))
    expected = (torch.log1p(2 * torch.exp(torch.tensor(-10.0))) + torch.log(torch.tensor(3.0))) / 2
    assert torch.allclose(loss, expected)
    empty = torch.zeros(0, 3, requires_grad=True)
    zero = relation_loss(empty, torch.zeros(0, dtype=torch.int64))
    assert zero.item() == 0.0 and zero.requires_grad


def test_relation_class_weights_weight_the_mean():
    """With class weights the loss is the weighted mean: sum w_t * nll / sum w_t."""
    logits = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 3.0]])
    targets = torch.tensor([0, 1, 2])
    nll = -torch.log_softmax(logits, dim=1)[torch.arange(3), targets]
    w = torch.tensor([2.0, 3.0, 1.0])
    loss = relation_loss(logits, targets, (2.0, 3.0, 1.0))
    assert torch.allclose(loss, (w * nll).sum() / w.sum())
    assert torch.allclose(relation_loss(logits, targets, (1.0, 1.0, 1.0)), nll.mean())


def test_relation_class_weights_reach_the_training_loss():
    """ModelConfig.relation_class_weights is what the network's relation loss uses; bad weights
    are refused by the config."""
    import pydantic

    from relgraph_vision.config import ModelConfig, build_model

    config = ModelConfig(backbone="resnet18", min_size=64, max_size=64)
    weighted = config.model_copy(update={"relation_class_weights": (2.0, 2.0, 1.0)})
    assert build_model(weighted).relation_class_weights == (2.0, 2.0, 1.0)
    assert build_model(config).relation_class_weights is None
    for bad in ((1.0, 1.0), (0.0, 1.0, 1.0), (float("inf"), 1.0, 1.0), (-1.0, 1.0, 1.0)):
        with pytest.raises(pydantic.ValidationError, match="relation_class_weights"):
            ModelConfig(relation_class_weights=bad)


def test_mask_loss_is_zero_without_masks_and_learns_the_owner():
    """No box with a mask: an exact zero that backprops; a box's target is its own object's mask."""
    from relgraph_vision.losses import mask_loss

    empty = torch.zeros(0, 4, 4, requires_grad=True)
    zero = mask_loss(empty, [], [], [])
    assert zero.item() == 0.0
    zero.backward()
    masks = torch.zeros(2, 8, 8, dtype=torch.uint8)
    masks[0] = 1  # object 0 fills the box, object 1 is absent from it
    box = [torch.tensor([[0.0, 0, 8, 8]])]
    confident = torch.full((1, 4, 4), 6.0)  # says "all object"
    right = mask_loss(confident, box, [masks], [torch.tensor([0])])
    wrong = mask_loss(confident, box, [masks], [torch.tensor([1])])
    assert right.item() < 0.01 < 5.0 < wrong.item()


def test_relation_pair_loss_teaches_direction_on_related_pairs_only():
    """The direction logit of an unrelated pair costs nothing; of a related one, it does."""
    from relgraph_vision.losses import relation_pair_loss

    r = torch.zeros(2)
    base = relation_pair_loss(r, torch.zeros(2), torch.tensor([2, 2]))
    assert relation_pair_loss(r, torch.tensor([9.0, -9.0]), torch.tensor([2, 2])) == base
    on = relation_pair_loss(r, torch.tensor([9.0, 0.0]), torch.tensor([0, 2]))
    under = relation_pair_loss(r, torch.tensor([9.0, 0.0]), torch.tensor([1, 2]))
    assert on.item() == pytest.approx(base.item(), abs=1e-3)  # a right direction costs ~0
    assert under.item() > on.item() + 5.0
