"""Tests of relgraph_vision.config: ModelConfig validation, presets, JSON round trip, build_model."""

import pydantic
import pytest
import torch

from relgraph_vision.config import PRESETS, VMRD_CLASSES, ModelConfig, build_model


def test_defaults_follow_the_paper():
    """Defaults: 31 VMRD classes, alpha = beta = 5, 19 angle bins, MSFA and intersection on."""
    cfg = ModelConfig()
    assert len(cfg.classes) == 31 and cfg.classes[0] == "box" and cfg.classes[-1] == "watch"
    assert cfg.num_classes == 32
    assert (cfg.alpha, cfg.beta, cfg.grasp_angle_bins) == (5.0, 5.0, 19)
    assert cfg.msfa and cfg.intersection and cfg.skip_disjoint_pairs
    assert cfg.box_predictor_hidden is None and len(cfg.grasp_anchor_sizes) == 3


def test_presets_and_overrides():
    """Each preset builds a valid config; overrides win; unknown names are refused."""
    for name in PRESETS:
        assert isinstance(ModelConfig.preset(name), ModelConfig)
    assert ModelConfig.preset("cpu").backbone == "resnet18"
    assert ModelConfig.preset("vgg16").min_size == 600
    assert ModelConfig.preset("resnet101", alpha=1.0).alpha == 1.0
    with pytest.raises(ValueError, match="'gpu'"):
        ModelConfig.preset("gpu")


def test_frozen_and_forbids_extra():
    """The config is immutable and rejects unknown fields."""
    cfg = ModelConfig()
    with pytest.raises(pydantic.ValidationError):
        cfg.alpha = 1.0
    with pytest.raises(pydantic.ValidationError, match="colour"):
        ModelConfig(colour="red")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"msfa_stages": ("layer1", "layer2", "conv5")}, "conv5"),
        ({"msfa_stages": ("layer3", "layer2", "layer1")}, "fine to coarse"),
        ({"detector_stage": "layer7"}, "layer7"),
        ({"norm_layer": "none"}, "resnet18"),
        ({"classes": ("a", "b", "a")}, "repeated: a"),
        ({"classes": ()}, "at least one"),
        ({"min_size": 900, "max_size": 800}, "900"),
    ],
)
def test_invalid_values_are_named(kwargs, message):
    """Invalid combinations raise a validation error naming the value."""
    with pytest.raises(pydantic.ValidationError, match=message):
        ModelConfig(**kwargs)


def test_json_round_trip():
    """A config survives model_dump_json / model_validate_json (as checkpoints store it)."""
    cfg = ModelConfig.preset("vgg16", classes=("cup", "tape"), box_predictor_hidden=64)
    assert ModelConfig.model_validate_json(cfg.model_dump_json()) == cfg


def test_build_model_wires_the_config():
    """build_model gives the named sub-modules, honours the switches and keeps the config."""
    cfg = ModelConfig.preset("cpu", min_size=64, max_size=64, classes=VMRD_CLASSES[:3])
    model = build_model(cfg)
    assert model.config is cfg
    for name in ("backbone", "rpn", "roi_heads", "msfa", "grasp_head", "relation_head"):
        assert isinstance(getattr(model, name), torch.nn.Module)
    assert model.roi_heads.box_predictor.cls_score.out_features == 4
    assert model.grasp_head.num_classes == 3
    off = build_model(cfg.model_copy(update={"msfa": False, "intersection": False}))
    assert off.msfa is None and off.relation_head.intersection_branch is None
    assert "layer1" not in off.backbone.return_stages


def test_train_scales_set_the_training_sizes():
    """train_scales give the transform's training sizes with min_size last (eval); none: one size."""
    cfg = ModelConfig(
        backbone="resnet18", min_size=100, max_size=200, train_scales=(0.8, 1.0, 1.25)
    )
    assert build_model(cfg).transform.min_size == (80, 125, 100)
    assert build_model(cfg.model_copy(update={"train_scales": ()})).transform.min_size == (100,)
    assert ModelConfig.preset("cpu").train_scales == (0.8, 0.9, 1.0, 1.1, 1.2)
    # A config saved before the field existed (the shipped model's) trains at one size.
    saved = {k: v for k, v in ModelConfig.preset("cpu").model_dump().items() if k != "train_scales"}
    assert ModelConfig.model_validate(saved).train_scales == ()


def test_presets_put_the_predictor_on_a_hidden_head_and_old_configs_keep_theirs():
    """The presets' box head is TwoMLPHead(1024); a config without the key keeps the Linear head."""
    from torchvision.models.detection.faster_rcnn import TwoMLPHead

    cfg = ModelConfig.preset("cpu", min_size=64, max_size=64)
    assert cfg.box_predictor_hidden == 1024
    assert isinstance(build_model(cfg).roi_heads.box_head, TwoMLPHead)
    saved = {k: v for k, v in cfg.model_dump().items() if k != "box_predictor_hidden"}
    old = build_model(ModelConfig.model_validate(saved))
    assert isinstance(old.roi_heads.box_head, torch.nn.Flatten)


def test_relation_inputs_need_the_mask_branch_and_a_fitting_crop():
    """relation_input other than paper needs mask_head; the crop side must fit the pair network's strides."""
    with pytest.raises(pydantic.ValidationError, match="needs mask_head=True"):
        ModelConfig(relation_input="masks")
    with pytest.raises(pydantic.ValidationError, match="relation_crop_size 20"):
        ModelConfig(mask_head=True, relation_input="masks", relation_crop_size=20)
    cfg = ModelConfig(mask_head=True, relation_input="masks", min_size=64, max_size=64)
    net = build_model(cfg)
    assert net.mask_head is not None and not net.relation_head.pair_head.use_depth


def test_rgbd_preset_is_the_cpu_network_plus_masks_and_depth():
    """cpu-rgbd keeps every cpu value and adds the mask branch and the masks+depth relation head."""
    cpu, rgbd = ModelConfig.preset("cpu"), ModelConfig.preset("cpu-rgbd")
    assert (rgbd.mask_head, rgbd.relation_input) == (True, "masks+depth")
    assert (cpu.mask_head, cpu.relation_input) == (False, "paper")
    changed = {k for k, v in rgbd.model_dump().items() if cpu.model_dump()[k] != v}
    assert changed == {"mask_head", "relation_input"}
    assert build_model(
        rgbd.model_copy(update={"min_size": 64, "max_size": 64})
    ).relation_head.pair_head.use_depth
