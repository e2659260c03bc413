"""Tests of relgraph_vision.model: eval outputs, train losses, empty targets, overfitting, ablations."""

import math

import pytest
import torch

from relgraph_vision.config import ModelConfig, build_model
from relgraph_vision.model import LOSS_KEYS

CFG = ModelConfig.preset(
    "cpu", min_size=64, max_size=96, box_score_thresh=0.0, box_detections_per_img=6
)


def _target():
    return {
        "boxes": torch.tensor([[10.0, 10, 60, 60], [30, 30, 100, 80], [70, 5, 110, 40]]),
        "labels": torch.tensor([1, 5, 7]),
        "relations": torch.tensor([[2, 1, 2], [0, 2, 2], [2, 2, 2]]),
        "grasps": torch.tensor([[30.0, 30, 20, 8, 45], [60, 50, 10, 5, -89], [90, 20, 12, 6, 90]]),
        "grasp_object": torch.tensor([0, 1, 2]),
    }


def _empty_target():
    return {
        "boxes": torch.zeros(0, 4),
        "labels": torch.zeros(0, dtype=torch.int64),
        "relations": torch.zeros(0, 0, dtype=torch.int64),
        "grasps": torch.zeros(0, 5),
        "grasp_object": torch.zeros(0, dtype=torch.int64),
    }


@pytest.fixture(scope="module", autouse=True)
def _one_thread(one_thread):
    """Every test of this module on one intra-op thread (the shared ``one_thread`` fixture)."""


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(CFG)


def test_eval_output_format(model):
    """Eval mode gives the contract's keys, dtypes and shapes, in original image pixels."""
    torch.manual_seed(1)
    images = [torch.rand(3, 90, 120), torch.rand(3, 50, 40)]
    model.eval()
    with torch.no_grad():
        out = model(images)
    assert len(out) == 2
    for result, image in zip(out, images, strict=True):
        k = result["boxes"].shape[0]
        g = result["grasps"].shape[0]
        assert result["boxes"].shape == (k, 4) and result["boxes"].dtype == torch.float32
        assert result["labels"].dtype == torch.int64 and result["labels"].shape == (k,)
        assert ((result["labels"] >= 1) & (result["labels"] <= 31)).all()
        assert result["scores"].shape == (k,)
        rel = result["relations"]
        assert rel.shape == (k, k, 3)
        assert torch.allclose(rel, rel.transpose(0, 1)[..., [1, 0, 2]])
        assert torch.allclose(rel.sum(-1), torch.ones(k, k))
        assert result["grasps"].shape == (g, 5) and result["grasp_scores"].shape == (g,)
        assert (
            result["grasp_labels"].dtype == torch.int64
            and result["grasp_object"].dtype == torch.int64
        )
        assert ((result["grasp_object"] >= -1) & (result["grasp_object"] < k)).all()
        h, w = image.shape[-2:]
        assert (result["boxes"][:, [0, 2]] <= w + 1e-3).all() and (
            result["boxes"][:, [1, 3]] <= h + 1e-3
        ).all()
    assert out[0]["boxes"].shape[0] > 0  # score threshold 0: the random network detects something


def test_eval_outputs_stay_float32_under_autocast(model):
    """Under bfloat16 autocast the float outputs are still float32, as the contract says."""
    model.eval()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = model([torch.rand(3, 64, 64)])[0]
    for key in ("boxes", "scores", "relations", "grasps", "grasp_scores"):
        assert out[key].dtype == torch.float32, key


def test_train_losses_present_finite_and_weighted(model):
    """Train mode returns exactly the contract's loss keys, finite, grasp/relation scaled by alpha/beta."""
    model.train()
    torch.manual_seed(2)
    losses = model([torch.rand(3, 90, 120)], [_target()])
    assert tuple(losses) == LOSS_KEYS
    assert all(v.dim() == 0 and math.isfinite(v.item()) for v in losses.values())
    assert losses["loss_relation"] > 0 and losses["loss_grasp_offset"] > 0
    sum(losses.values()).backward()
    assert all(p.grad is not None for p in model.relation_head.parameters())
    model.zero_grad()

    # beta = 0 switches the relation term off; alpha scales the grasp terms linearly.
    half = build_model(CFG.model_copy(update={"alpha": 2.5, "beta": 0.0}))
    half.load_state_dict(model.state_dict())
    half.train()
    torch.manual_seed(2)
    scaled = half([torch.rand(3, 90, 120)], [_target()])
    assert scaled["loss_relation"].item() == 0.0
    assert scaled["loss_grasp_angle"].item() == pytest.approx(
        losses["loss_grasp_angle"].item() / 2, rel=1e-4
    )


def test_detector_only_returns_the_detector_losses_unchanged(model):
    """detector_only skips the heads and gives the same four losses as a full pass."""
    model.train()
    torch.manual_seed(3)
    full = model([torch.rand(3, 90, 120)], [_target()])
    torch.manual_seed(3)
    only = model([torch.rand(3, 90, 120)], [_target()], detector_only=True)
    assert list(only) == list(LOSS_KEYS[:4])
    for key, value in only.items():
        assert value.item() == pytest.approx(full[key].item(), rel=1e-5), key
    sum(only.values()).backward()
    assert all(p.grad is None for p in model.relation_head.parameters())
    model.zero_grad()
    model.eval()
    with torch.no_grad():  # ignored in eval mode
        assert "relations" in model([torch.rand(3, 64, 64)], detector_only=True)[0]


def test_relation_min_score_skips_low_scoring_detections(model):
    """Relations among kept detections are unchanged; any pair with a dropped one is (0, 0, 1)."""
    model.eval()
    torch.manual_seed(4)
    image = [torch.rand(3, 90, 120)]
    with torch.no_grad():
        full = model(image)[0]
        scores = full["scores"]
        assert scores.numel() >= 3
        threshold = scores.sort(descending=True).values[2].item()  # keep the top three
        part = model(image, relation_min_score=threshold)[0]
    kept = scores >= threshold
    assert torch.equal(part["boxes"], full["boxes"])
    inner = full["relations"][kept][:, kept]
    assert torch.allclose(part["relations"][kept][:, kept], inner, atol=1e-6)
    dropped = part["relations"][~kept]
    assert torch.equal(dropped, torch.tensor([0.0, 0.0, 1.0]).expand_as(dropped))
    assert torch.equal(part["relations"][:, ~kept], part["relations"][~kept].transpose(0, 1))


def test_empty_targets_give_zero_regression_losses(model):
    """An image without objects: box, grasp-positive and relation losses are exactly zero."""
    model.train()
    losses = model([torch.rand(3, 64, 64)], [_empty_target()])
    for key in (
        "loss_rpn_box_reg",
        "loss_box_reg",
        "loss_grasp_offset",
        "loss_grasp_angle",
        "loss_grasp_class",
        "loss_relation",
    ):
        assert losses[key].item() == 0.0, key
    assert losses["loss_objectness"] > 0 and losses["loss_grasp_conf"] > 0
    sum(losses.values()).backward()
    model.zero_grad()


def test_mixed_batch_of_empty_and_annotated_images(model):
    """A batch mixing an empty image and an annotated one of another size trains."""
    model.train()
    losses = model([torch.rand(3, 64, 80), torch.rand(3, 90, 120)], [_empty_target(), _target()])
    assert all(math.isfinite(v.item()) for v in losses.values())
    assert losses["loss_relation"] > 0 and losses["loss_grasp_offset"] > 0


def test_optional_annotations_and_bad_targets(model):
    """Targets without relations or grasps add no such loss; inconsistent targets are errors."""
    model.train()
    target = {"boxes": _target()["boxes"], "labels": _target()["labels"]}
    losses = model([torch.rand(3, 64, 64)], [target])
    assert losses["loss_relation"].item() == 0.0 and losses["loss_grasp_conf"].item() == 0.0
    with pytest.raises(ValueError, match="required in training"):
        model([torch.rand(3, 64, 64)])
    bad = {**_target(), "grasp_object": torch.tensor([0, 1, 5])}
    with pytest.raises(ValueError, match="grasp_object 5"):
        model([torch.rand(3, 64, 64)], [bad])
    with pytest.raises(ValueError, match="'labels'"):
        model([torch.rand(3, 64, 64)], [{"boxes": torch.zeros(0, 4)}])


def test_a_few_steps_overfit_one_image():
    """Six Adam steps on one image lower the total loss (same sampling seed before and after)."""
    torch.manual_seed(0)
    model = build_model(CFG).train()
    image, target = torch.rand(3, 64, 64), _target()
    target["boxes"] = target["boxes"] * 0.55
    target["grasps"][:, :4] *= 0.55

    def total():
        torch.manual_seed(123)
        return sum(model([image], [target]).values())

    before = total().item()
    optimiser = torch.optim.Adam(model.parameters(), lr=2e-3)
    for _ in range(6):
        optimiser.zero_grad()
        total().backward()
        optimiser.step()
    with torch.no_grad():
        after = total().item()
    assert after < 0.6 * before


@pytest.mark.parametrize(("msfa", "intersection"), [(False, True), (True, False), (False, False)])
def test_ablation_switches_build_and_run(msfa, intersection):
    """msfa and intersection off still train and infer with the same output format."""
    torch.manual_seed(0)
    model = build_model(CFG.model_copy(update={"msfa": msfa, "intersection": intersection}))
    assert (model.msfa is None) == (not msfa)
    model.train()
    losses = model([torch.rand(3, 64, 64)], [_target()])
    assert all(math.isfinite(v.item()) for v in losses.values())
    model.eval()
    with torch.no_grad():
        out = model([torch.rand(3, 64, 64)])[0]
    k = out["boxes"].shape[0]
    assert out["relations"].shape == (k, k, 3)


@pytest.mark.parametrize("preset", ["cpu", "vgg16"])
def test_training_sees_objects_at_several_scales(preset):
    """The preset's training pipeline (augmentation, then the model's resize) varies object size; eval does not."""
    from relgraph_vision.datasets import train_transforms

    cfg = ModelConfig.preset(preset, backbone="resnet18", norm_layer="group", msfa_stages=None)
    model = build_model(cfg)
    image = torch.rand(3, 240, 320)
    target = {"boxes": torch.tensor([[40.0, 30, 139, 129]]), "labels": torch.tensor([1])}
    augment = train_transforms(generator=torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    widths = {"train": [], "eval": []}
    for mode in widths:
        model.train(mode == "train")
        for _ in range(30):
            img, tgt = augment(image, target)
            _, out = model.transform([img], [tgt])
            box = out[0]["boxes"][0]
            widths[mode].append(float(box[2] - box[0]))
    train = torch.tensor(widths["train"])
    # Objects at 0.8x to 1.2x the evaluation scale: the largest at least 1.3x the smallest.
    assert train.max() / train.min() > 1.3
    assert max(widths["eval"]) - min(widths["eval"]) < 0.5


def _relation_examples(**options):
    """Relation-head training examples of _target() with two proposals of object 0."""
    torch.manual_seed(0)
    net = build_model(CFG.model_copy(update=options))
    proposals = [torch.tensor([[11.0, 9, 61, 59], [12.0, 11, 59, 62], [200.0, 200, 220, 220]])]
    return net._relation_examples(proposals, [_target()])


def test_relation_examples_leave_same_object_pairs_out_by_default():
    """By default no pair joins two boxes of one object; labels follow the ground truth."""
    boxes, pairs, labels_ij, labels_ji = _relation_examples()
    assert boxes[0].shape[0] == 5  # 3 ground-truth boxes + 2 matched proposals
    owner = torch.tensor([0, 1, 2, 0, 0])
    i, j = pairs[0].T
    assert (owner[i] != owner[j]).all()
    relations = _target()["relations"]
    assert torch.equal(labels_ij[0], relations[owner[i], owner[j]])
    assert torch.equal(labels_ji[0], relations[owner[j], owner[i]])


def test_same_object_pairs_are_trained_as_no_rel():
    """relation_same_object_pairs adds the pairs of one object's boxes, labelled no_rel both ways."""
    _, pairs, labels_ij, labels_ji = _relation_examples(relation_same_object_pairs=True)
    owner = torch.tensor([0, 1, 2, 0, 0])
    i, j = pairs[0].T
    same = owner[i] == owner[j]
    assert int(same.sum()) == 3  # (gt 0, proposal), (gt 0, proposal'), (proposal, proposal')
    assert (labels_ij[0][same] == 2).all() and (labels_ji[0][same] == 2).all()
    relations = _target()["relations"]
    assert torch.equal(labels_ij[0][~same], relations[owner[i], owner[j]][~same])


def test_jittered_copies_join_the_relation_examples():
    """relation_train_jitter adds one moved, valid copy of each ground-truth box, labelled as its object."""
    boxes, pairs, labels_ij, _ = _relation_examples(relation_train_jitter=0.1)
    gt = _target()["boxes"]
    copies = boxes[0][5:]
    assert copies.shape == gt.shape and not torch.equal(copies, gt)
    assert (copies[:, 2:] >= copies[:, :2]).all()
    assert ((copies - gt).abs() < 0.5 * (gt[:, 2:] - gt[:, :2]).repeat(1, 2)).all()
    owner = torch.tensor([0, 1, 2, 0, 0, 0, 1, 2])
    i, j = pairs[0].T
    assert torch.equal(labels_ij[0], _target()["relations"][owner[i], owner[j]])


def test_disjoint_pairs_can_be_left_out_of_relation_training():
    """relation_train_disjoint=False keeps only pairs whose boxes overlap (the ones the skip does not answer)."""
    from relgraph_vision._boxes import intersection_boxes

    boxes, pairs, _, _ = _relation_examples()
    i, j = pairs[0].T
    assert not intersection_boxes(boxes[0][i], boxes[0][j])[1].all()  # box 2 touches no other
    boxes, pairs, _, _ = _relation_examples(relation_train_disjoint=False)
    i, j = pairs[0].T
    assert i.numel() and intersection_boxes(boxes[0][i], boxes[0][j])[1].all()


def test_one_object_under_two_labels_is_no_support(model, monkeypatch):
    """Two detections of one box under two labels: their pair is no_rel; agnostic NMS (option) keeps one."""
    box = torch.tensor([[10.0, 10, 50, 50]])
    fake = {
        "boxes": torch.cat([box, box + 1, box + 100]),
        "labels": torch.tensor([1, 2, 3]),
        "scores": torch.tensor([0.9, 0.8, 0.7]),
    }
    monkeypatch.setattr(model.roi_heads, "forward", lambda *args, **kwargs: ([dict(fake)], {}))
    model.eval()
    outputs = {}
    for thresh in (0.7, None):
        monkeypatch.setattr(model, "agnostic_nms_thresh", thresh)
        with torch.no_grad():
            outputs[thresh] = model([torch.rand(3, 64, 64)])[0]
    assert outputs[0.7]["labels"].tolist() == [1, 3]
    assert outputs[0.7]["relations"].shape == (2, 2, 3)
    assert outputs[None]["labels"].tolist() == [1, 2, 3]
    # Kept, the duplicate pair is answered no_rel (relation_same_object_iou), never on/under.
    assert outputs[None]["relations"][0, 1].tolist() == [0.0, 0.0, 1.0]


def test_relation_levers_train_with_finite_losses():
    """All three relation levers on, a training step gives finite losses, also for a batch of only disjoint boxes."""
    torch.manual_seed(0)
    options = {
        "relation_train_jitter": 0.1,
        "relation_same_object_pairs": True,
        "relation_train_disjoint": False,
    }
    net = build_model(CFG.model_copy(update=options)).train()
    losses = net([torch.rand(3, 90, 120)], [_target()])
    assert all(torch.isfinite(v) for v in losses.values())
    apart = _target()
    apart["boxes"] = torch.tensor([[0.0, 0, 10, 10], [40, 40, 50, 50], [80, 80, 90, 89]])
    apart["grasps"] = torch.tensor([[5.0, 5, 6, 3, 0], [45, 45, 6, 3, 0], [85, 85, 6, 3, 0]])
    net.relation_train_jitter, net.relation_train_proposals = 0.0, 0  # no second box per object
    losses = net([torch.rand(3, 90, 120)], [apart])
    assert (
        torch.isfinite(losses["loss_relation"]) and float(losses["loss_relation"].detach()) == 0.0
    )


# -- masks, depth and the occlusion-edge relation head ---------------------------------------


def _masks(target, size=(90, 120)):
    """Visible masks of _target()'s boxes (the box less what a later box covers)."""
    masks = torch.zeros(len(target["boxes"]), *size, dtype=torch.uint8)
    for k, (x1, y1, x2, y2) in enumerate(target["boxes"].round().int().tolist()):
        masks[:k, y1 : y2 + 1, x1 : x2 + 1] = 0
        masks[k, y1 : y2 + 1, x1 : x2 + 1] = 1
    return masks


def _depth(size=(90, 120)):
    """A table at 0.6 m with a nearer block and some pixels without a reading."""
    depth = torch.full((1, *size), 0.6)
    depth[:, 30:80, 30:100] = 0.55
    depth[:, ::7, ::5] = 0.0
    return depth


def _mask_model(relation_input):
    torch.manual_seed(0)
    return build_model(CFG.model_copy(update={"mask_head": True, "relation_input": relation_input}))


@pytest.fixture(scope="module")
def rgbd_model():
    return _mask_model("masks+depth")


@pytest.mark.parametrize("relation_input", ["paper", "masks", "masks+depth"])
def test_train_losses_finite_for_each_relation_input(relation_input):
    """With the mask branch, each relation input trains: its loss keys, finite, gradients to its new parts."""
    from relgraph_vision.model import MASK_LOSS_KEY, PAIR_LOSS_KEY

    net = _mask_model(relation_input).train()
    target = {**_target(), "masks": _masks(_target())}
    torch.manual_seed(2)
    losses = net([torch.rand(3, 90, 120)], [target], depths=[_depth()])
    pair = relation_input != "paper"
    assert tuple(losses) == LOSS_KEYS + (MASK_LOSS_KEY,) + ((PAIR_LOSS_KEY,) if pair else ())
    assert all(v.dim() == 0 and math.isfinite(v.item()) for v in losses.values())
    assert losses[MASK_LOSS_KEY] > 0
    sum(losses.values()).backward()
    assert all(p.grad is not None for p in net.mask_head.parameters())
    assert (net.relation_head.pair_head is not None) == pair
    if pair:
        assert losses[PAIR_LOSS_KEY] > 0
        assert all(p.grad is not None for p in net.relation_head.pair_head.parameters())


def test_targets_without_masks_give_no_mask_loss(rgbd_model):
    """No masks in the targets (VMRD): the mask loss is an exact zero; mixed with masked images it trains."""
    rgbd_model.train()
    torch.manual_seed(3)
    losses = rgbd_model([torch.rand(3, 90, 120)], [_target()])
    assert losses["loss_mask"].item() == 0.0
    assert losses["loss_relation"] > 0 and losses["loss_relation_pair"] > 0
    mixed = rgbd_model(
        [torch.rand(3, 90, 120), torch.rand(3, 90, 120)],
        [_target(), {**_target(), "masks": _masks(_target())}],
        depths=[None, _depth()],
    )
    assert mixed["loss_mask"] > 0 and all(math.isfinite(v.item()) for v in mixed.values())
    sum(mixed.values()).backward()
    rgbd_model.zero_grad()


def test_empty_targets_with_masks_train(rgbd_model):
    """An image without objects and its empty masks: zero mask, relation and pair losses."""
    rgbd_model.train()
    empty = {**_empty_target(), "masks": torch.zeros(0, 64, 64, dtype=torch.uint8)}
    losses = rgbd_model([torch.rand(3, 64, 64)], [empty], depths=[torch.full((1, 64, 64), 0.6)])
    for key in ("loss_mask", "loss_relation", "loss_relation_pair", "loss_box_reg"):
        assert losses[key].item() == 0.0, key
    sum(losses.values()).backward()
    rgbd_model.zero_grad()


def test_bad_masks_and_depths_are_named(rgbd_model):
    """Masks not one per box at the image's size, or a depth map of another size, are errors naming them."""
    rgbd_model.train()
    bad = {**_target(), "masks": _masks(_target())[:2]}
    with pytest.raises(ValueError, match="masks of shape"):
        rgbd_model([torch.rand(3, 90, 120)], [bad])
    rgbd_model.eval()
    with pytest.raises(ValueError, match="depth 0 has shape"):
        rgbd_model([torch.rand(3, 90, 120)], depths=[torch.zeros(1, 45, 60)])
    with pytest.raises(ValueError, match="2 depth maps for 1 images"):
        rgbd_model([torch.rand(3, 90, 120)], depths=[None, None])


def test_eval_outputs_contain_masks(rgbd_model):
    """Eval results carry each detection's mask, float [K, 1, H, W] probabilities in the input's pixels."""
    rgbd_model.eval()
    torch.manual_seed(4)
    images = [torch.rand(3, 90, 120), torch.rand(3, 50, 40)]
    with torch.no_grad():
        out = rgbd_model(images, depths=[_depth(), None])
    for result, image in zip(out, images, strict=True):
        k = result["boxes"].shape[0]
        assert result["masks"].shape == (k, 1, *image.shape[-2:])
        assert result["masks"].dtype == torch.float32
        assert ((result["masks"] >= 0) & (result["masks"] <= 1)).all()
        rel = result["relations"]
        assert torch.allclose(rel, rel.transpose(0, 1)[..., [1, 0, 2]], atol=1e-6)
    assert out[0]["boxes"].shape[0] > 0


def test_masks_and_relations_below_relation_min_score_are_skipped(rgbd_model):
    """With relation_min_score, kept detections keep their masks and relations; the others get zero masks."""
    rgbd_model.eval()
    torch.manual_seed(5)
    image = [torch.rand(3, 90, 120)]
    with torch.no_grad():
        full = rgbd_model(image, depths=[_depth()])[0]
        threshold = full["scores"].sort(descending=True).values[2].item()
        part = rgbd_model(image, depths=[_depth()], relation_min_score=threshold)[0]
    kept = full["scores"] >= threshold
    assert torch.allclose(part["masks"][kept], full["masks"][kept], atol=1e-6)
    assert part["masks"][~kept].abs().max() == 0.0
    inner = full["relations"][kept][:, kept]
    assert torch.allclose(part["relations"][kept][:, kept], inner, atol=1e-6)


def test_depth_is_optional_and_read_by_the_depth_head_only(rgbd_model):
    """Without depth the RGB-D head answers as with a map of no readings; real depth changes its answer."""
    head = rgbd_model.relation_head.pair_head
    torch.nn.init.normal_(head.fc[-1].weight, std=0.5)  # an opinion, as after training
    rgbd_model.eval()
    image = [torch.rand(3, 90, 120)]
    boxes = [_target()["boxes"]]
    with torch.no_grad():
        none = rgbd_model.box_relation_logits(image, boxes)[0]
        blank = rgbd_model.box_relation_logits(image, boxes, depths=[torch.zeros(1, 90, 120)])[0]
        seen = rgbd_model.box_relation_logits(image, boxes, depths=[_depth()])[0]
        rgb = rgbd_model(image)[0]
    assert torch.equal(none["logits_ij"], blank["logits_ij"])
    assert not torch.allclose(none["logits_ij"], seen["logits_ij"])
    assert "masks" in rgb
    torch.nn.init.zeros_(head.fc[-1].weight)


def test_depth_dropout_withholds_depth_in_training_only(rgbd_model, monkeypatch):
    """depth_dropout 1 drops every depth map in training; evaluation always reads it."""
    from relgraph_vision import model as model_module

    seen = []
    real = model_module.depth_planes
    monkeypatch.setattr(
        model_module, "depth_planes", lambda d, *a: seen.append(list(d)) or real(d, *a)
    )
    monkeypatch.setattr(rgbd_model, "depth_dropout", 1.0)
    rgbd_model.train()
    rgbd_model([torch.rand(3, 90, 120)], [_target()], depths=[_depth()])
    rgbd_model.eval()
    with torch.no_grad():
        rgbd_model([torch.rand(3, 90, 120)], depths=[_depth()])
    assert seen[0] == [None] and seen[-1][0] is not None


def test_paper_configs_build_the_network_of_older_files():
    """A config without the new fields builds no mask branch and no pair network: v3 files fit it."""
    cfg = ModelConfig.preset("cpu", min_size=64, max_size=64)
    net = build_model(cfg)
    assert net.mask_head is None and net.relation_head.pair_head is None
    new_fields = {
        "mask_head",
        "mask_layers",
        "mask_pool_size",
        "mask_train_proposals",
        "mask_weight",
        "relation_input",
        "relation_crop_size",
        "relation_pair_channels",
        "relation_pair_hidden",
        "relation_predicted_mask_prob",
        "relation_depth_dropout",
        "relation_contact_skip",
    }
    old = {k: v for k, v in cfg.model_dump().items() if k not in new_fields}
    assert len(old) == len(cfg.model_dump()) - len(new_fields)
    assert set(build_model(ModelConfig.model_validate(old)).state_dict()) == set(net.state_dict())
    net.eval()
    with torch.no_grad():
        assert "masks" not in net([torch.rand(3, 64, 64)])[0]


def test_a_masks_network_starts_from_a_paper_file(tmp_path):
    """load_weights(strict=False) fills all but the mask branch and pair network, whose fresh parts are the only ones missing; detections are the paper model's."""
    from relgraph_vision.io import load_weights, save_model

    torch.manual_seed(0)
    paper = build_model(CFG).eval()
    path = save_model(paper, tmp_path / "paper.pt")
    net = build_model(CFG.model_copy(update={"mask_head": True, "relation_input": "masks+depth"}))
    missing = load_weights(net, path, strict=False)
    assert missing and all(
        k.startswith(("mask_head.", "relation_head.pair_head.")) for k in missing
    )
    net.eval()
    image = [torch.rand(3, 90, 120)]
    with torch.no_grad():
        a, b = paper(image)[0], net(image, depths=[_depth()])[0]
    for key in ("boxes", "scores", "labels", "grasps"):
        assert torch.equal(a[key], b[key]), key
    # The fresh pair network has no opinion yet (r = d = 0): each order's odds of no_rel are
    # twice the paper head's, so every pair leans a little further toward no_rel.
    pairs = net.relation_head.candidate_pairs(b["boxes"]).T
    if pairs.shape[1]:
        pa, pb = a["relations"][pairs[0], pairs[1]], b["relations"][pairs[0], pairs[1]]
        assert (pb[:, 2] >= pa[:, 2] - 1e-6).all()


def test_object_scores_keep_an_object_whose_class_is_split():
    """box_score="object": a proposal with class probabilities 0.45 / 0.40 (background 0.15) is
    one detection of 0.85 labelled with the likelier class; "class" gives two below 0.5."""
    from relgraph_vision.model import ObjectScoreRoIHeads, default_roi_heads

    logits = torch.tensor([[0.15, 0.45, 0.40], [0.9, 0.05, 0.05]]).log()
    regression = torch.zeros(2, 3 * 4)  # decoded boxes are the proposals
    proposals = [torch.tensor([[10.0, 10, 50, 40], [60, 60, 90, 90]])]
    kwargs = {"score_thresh": 0.05, "nms_thresh": 0.5, "detections_per_img": 10}
    by_class = default_roi_heads(4, 3, **kwargs)
    by_object = default_roi_heads(4, 3, box_score="object", **kwargs)
    assert type(by_object) is ObjectScoreRoIHeads and type(by_class) is not ObjectScoreRoIHeads

    (boxes,), (scores,), (labels,) = by_class.postprocess_detections(
        logits, regression, proposals, [(100, 100)]
    )
    first = boxes[:, 0] == 10
    assert scores[first].tolist() == pytest.approx([0.45, 0.40])

    (boxes,), (scores,), (labels,) = by_object.postprocess_detections(
        logits, regression, proposals, [(100, 100)]
    )
    assert boxes.tolist() == [[10.0, 10, 50, 40], [60, 60, 90, 90]]
    assert scores.tolist() == pytest.approx([0.85, 0.10])
    assert labels.tolist() == [1, 1]
    with pytest.raises(ValueError, match="box_score must be one of class, object; got 'both'"):
        default_roi_heads(4, 3, box_score="both")


def test_box_score_reaches_the_network_and_runs():
    """ModelConfig(box_score="object") builds the object-scoring heads; eval output as before."""
    from relgraph_vision.model import ObjectScoreRoIHeads

    net = build_model(CFG.model_copy(update={"box_score": "object"})).eval()
    assert isinstance(net.roi_heads, ObjectScoreRoIHeads)
    torch.manual_seed(0)
    with torch.no_grad():
        (out,) = net([torch.rand(3, 64, 64)])
    assert out["scores"].shape == out["labels"].shape == out["boxes"].shape[:1]
    assert bool((out["labels"] >= 1).all())
