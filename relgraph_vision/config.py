"""Model configuration (pydantic) and the builder that turns it into a RelGraphNet.

Presets: "cpu" (ResNet-18, small input), "vgg16" and "resnet101" (the paper's two, 600 px).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .backbone import BACKBONE_STAGES, DEFAULT_DETECTOR_STAGE, DEFAULT_MSFA_STAGES, build_backbone
from .classes import VMRD_CLASSES
from .grasp_head import GraspHead
from .mask_head import MaskHead
from .model import RelGraphNet, default_roi_heads, default_rpn
from .msfa import MSFA
from .pair_head import PairHead
from .relation_head import RelationHead

#: A finite, positive loss weight.
_Weight = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]

__all__ = ["PRESETS", "VMRD_CLASSES", "ModelConfig", "build_model"]


#: IoU above which two detections are taken for one object and their pair answered no_rel
#: (measured on held-out scenes, docs/vision.md "Relation head").
SAME_OBJECT_IOU = 0.7


class ModelConfig(BaseModel):
    """Everything needed to build a RelGraphNet; frozen and validated.

    The defaults are the paper's setting on a ResNet-18 (600 px input, alpha = beta = 5,
    19 angle classes, MSFA and intersection on). ``ModelConfig.preset(name, **overrides)``
    gives the named presets.

    Examples
    --------
    >>> cfg = ModelConfig.preset("cpu", min_size=96)
    >>> cfg.backbone, cfg.min_size, cfg.resolved_msfa_stages, len(cfg.classes)
    ('resnet18', 96, ('layer1', 'layer2', 'layer3'), 31)
    >>> ModelConfig(backbone="vgg16").resolved_detector_stage
    'conv5'
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    # Backbone and input.
    backbone: Literal["resnet18", "resnet34", "resnet50", "resnet101", "vgg16", "mobilenet_v3"] = (
        "resnet18"
    )
    weights_path: str | None = None
    norm_layer: Literal["batch", "group", "frozen", "none"] = "batch"
    min_size: int = Field(600, gt=0)
    max_size: int = Field(1000, gt=0)
    train_scales: tuple[Annotated[float, Field(gt=0)], ...] = ()
    image_mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    image_std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    detector_stage: str | None = None
    classes: tuple[str, ...] = VMRD_CLASSES

    # MSFA and relation head.
    msfa: bool = True
    msfa_stages: tuple[str, str, str] | None = None
    msfa_channels: int = Field(128, gt=0)
    msfa_rounds: int = Field(2, gt=0)
    msfa_output_level: Literal[0, 1, 2] = 1
    intersection: bool = True
    relation_channels: int = Field(64, gt=0)
    relation_pool_size: int = Field(7, gt=0)
    relation_hidden: int = Field(256, gt=0)
    relation_norm: bool = True
    skip_disjoint_pairs: bool = True
    relation_same_object_iou: float | None = Field(SAME_OBJECT_IOU, ge=0.0, le=1.0)
    relation_train_proposals: int = Field(4, ge=0)
    relation_train_max_pairs: int = Field(64, gt=0)
    relation_match_iou: float = Field(0.5, ge=0.0, le=1.0)
    relation_train_jitter: float = Field(0.0, ge=0.0, le=0.5)
    relation_same_object_pairs: bool = False
    relation_train_disjoint: bool = True
    relation_class_weights: tuple[_Weight, _Weight, _Weight] | None = None
    # What the relation head reads: "paper" the pooled pair features only (the seed paper's
    # head, every model before v4); "masks" also a pair network on crops of the union box with
    # the two visible masks; "masks+depth" also depth (optional at inference).
    relation_input: Literal["paper", "masks", "masks+depth"] = "paper"
    relation_crop_size: int = Field(32, gt=0)
    relation_pair_channels: tuple[Annotated[int, Field(gt=0)], ...] = (8, 16, 32)
    relation_pair_hidden: int = Field(64, gt=0)
    relation_predicted_mask_prob: float = Field(0.5, ge=0.0, le=1.0)
    relation_depth_dropout: float = Field(0.3, ge=0.0, le=1.0)
    relation_contact_skip: bool = False
    # How the pair network's answer meets the pooled-feature head's: "sum" adds their logits (a
    # product of experts, trained jointly); "pair" answers with the pair network alone (the
    # pooled-feature branches are not run; ``relgraph-vision train-pair`` trains it so); "mean"
    # averages the two experts' probabilities (v4.2); "pooled" answers with the pooled-feature
    # head alone (the paper's; the pair network is neither run nor trained).
    relation_fusion: Literal["sum", "pair", "mean", "pooled"] = "sum"
    # The fusion for images without depth (detect/relate without ``depth``); None: the same as
    # ``relation_fusion``. Inference only: training uses ``relation_fusion``.
    relation_fusion_rgb: Literal["sum", "pair", "mean", "pooled"] | None = None

    # Mask branch (visible instance masks; off in every model before v4).
    mask_head: bool = False
    mask_layers: tuple[Annotated[int, Field(gt=0)], ...] = (32, 32)
    mask_pool_size: int = Field(7, gt=0)
    mask_train_proposals: int = Field(16, ge=0)
    mask_weight: float = Field(1.0, ge=0.0)

    # Loss weights: L = L_O + alpha L_G + beta L_R.
    alpha: float = Field(5.0, ge=0.0)
    beta: float = Field(5.0, ge=0.0)

    # RPN.
    anchor_sizes: tuple[int, ...] = (32, 64, 128, 256, 512)
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    rpn_pre_nms_top_n_train: int = Field(2000, gt=0)
    rpn_pre_nms_top_n_test: int = Field(1000, gt=0)
    rpn_post_nms_top_n_train: int = Field(2000, gt=0)
    rpn_post_nms_top_n_test: int = Field(300, gt=0)
    rpn_nms_thresh: float = Field(0.7, ge=0.0, le=1.0)
    rpn_fg_iou_thresh: float = Field(0.7, ge=0.0, le=1.0)
    rpn_bg_iou_thresh: float = Field(0.3, ge=0.0, le=1.0)
    rpn_batch_size_per_image: int = Field(256, gt=0)
    rpn_positive_fraction: float = Field(0.5, ge=0.0, le=1.0)

    # Box head.
    roi_pool_size: int = Field(7, gt=0)
    box_predictor_hidden: int | None = Field(None, gt=0)
    box_fg_iou_thresh: float = Field(0.5, ge=0.0, le=1.0)
    box_bg_iou_thresh: float = Field(0.5, ge=0.0, le=1.0)
    box_batch_size_per_image: int = Field(256, gt=0)
    box_positive_fraction: float = Field(0.25, ge=0.0, le=1.0)
    box_score_thresh: float = Field(0.05, ge=0.0, le=1.0)
    box_nms_thresh: float = Field(0.5, ge=0.0, le=1.0)
    box_detections_per_img: int = Field(20, gt=0)
    box_agnostic_nms_thresh: float | None = Field(None, ge=0.0, le=1.0)
    box_score: Literal["class", "object"] = "class"

    # Grasp head.
    grasp_anchor_sizes: tuple[float, float, float] = (24.0, 48.0, 96.0)
    grasp_angle_bins: int = Field(19, ge=2)
    grasp_head_channels: int = Field(256, gt=0)
    grasp_score_thresh: float = Field(0.1, ge=0.0, le=1.0)
    grasp_nms_thresh: float = Field(0.3, ge=0.0, le=1.0)
    grasp_pre_nms_top_n: int = Field(300, gt=0)
    grasp_detections_per_img: int = Field(50, gt=0)

    @model_validator(mode="after")
    def _check(self) -> ModelConfig:
        stages = BACKBONE_STAGES[self.backbone]
        names = list(stages)
        if self.norm_layer == "none" and self.backbone != "vgg16":
            raise ValueError(f"norm_layer 'none' is only for vgg16, not {self.backbone!r}")
        if self.detector_stage is not None and self.detector_stage not in stages:
            raise ValueError(
                f"detector_stage {self.detector_stage!r} is not a {self.backbone} stage; stages are {', '.join(names)}"
            )
        if self.msfa_stages is not None:
            unknown = [s for s in self.msfa_stages if s not in stages]
            if unknown:
                raise ValueError(
                    f"msfa_stages {unknown} are not {self.backbone} stages; stages are {', '.join(names)}"
                )
            order = [names.index(s) for s in self.msfa_stages]
            if order != sorted(set(order)):
                raise ValueError(
                    f"msfa_stages {self.msfa_stages} must be three different stages, fine to coarse"
                )
        if not self.classes:
            raise ValueError("classes must name at least one class")
        if len(set(self.classes)) != len(self.classes):
            dup = sorted({c for c in self.classes if self.classes.count(c) > 1})
            raise ValueError(f"classes must be unique; repeated: {', '.join(dup)}")
        if self.min_size > self.max_size:
            raise ValueError(f"min_size {self.min_size} is larger than max_size {self.max_size}")
        if not self.anchor_sizes or not self.aspect_ratios:
            raise ValueError("anchor_sizes and aspect_ratios must not be empty")
        for name in ("relation_fusion", "relation_fusion_rgb"):
            fusion = getattr(self, name)
            if fusion in ("pair", "mean") and self.relation_input == "paper":
                raise ValueError(
                    f"{name} {fusion!r} reads the pair network: it needs "
                    "relation_input 'masks' or 'masks+depth'"
                )
        if self.relation_input != "paper":
            if not self.mask_head:
                raise ValueError(
                    f"relation_input {self.relation_input!r} reads masks: it needs mask_head=True"
                )
            stride = 2 ** len(self.relation_pair_channels)
            if not self.relation_pair_channels or self.relation_crop_size % stride:
                raise ValueError(
                    f"relation_crop_size {self.relation_crop_size} must be a multiple of "
                    f"2 ** len(relation_pair_channels) = {stride}"
                )
        if self.mask_head and not self.mask_layers:
            raise ValueError("mask_layers must name at least one layer")
        return self

    @property
    def resolved_detector_stage(self) -> str:
        """The detector stage, the backbone's default (stride 16) when not set."""
        return self.detector_stage or DEFAULT_DETECTOR_STAGE[self.backbone]

    @property
    def resolved_msfa_stages(self) -> tuple[str, str, str]:
        """The three MSFA stages, the backbone's default (strides 4, 8, 16) when not set."""
        return self.msfa_stages or DEFAULT_MSFA_STAGES[self.backbone]

    @property
    def num_classes(self) -> int:
        """Classes including background."""
        return len(self.classes) + 1

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> ModelConfig:
        """A named configuration, with any field overridden.

        Parameters
        ----------
        name : {"cpu", "cpu-rgbd", "vgg16", "resnet101"}
            "cpu": ResNet-18, GroupNorm, 320 px input, lighter heads and fewer proposals, for
            laptops and CI. "cpu-rgbd": "cpu" with the mask branch and the relation head that
            reads masks and depth (``relation_input="masks+depth"``), the network of v4.
            "vgg16" and "resnet101": the paper's two configurations at 600 px (plain VGG16
            as the paper; ResNet-101 with frozen BN for ImageNet weights).
        **overrides
            Field values replacing the preset's.

        Returns
        -------
        ModelConfig

        Raises
        ------
        ValueError
            On an unknown preset name or invalid override.

        Examples
        --------
        >>> ModelConfig.preset("vgg16").msfa_stages
        ('conv3', 'conv4', 'conv5')
        """
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; presets are {', '.join(PRESETS)}")
        return cls(**{**PRESETS[name], **overrides})


# The box head: torchvision's TwoMLPHead (two hidden FC layers of 1,024, as Faster R-CNN's
# fc6/fc7) under the predictor; on the cpu preset it beat the Linear on the pooled features
# by 3.8 and 9.2 mAP points on two held-out sets after the same 1,200 stage-1 iterations
# (docs/vision.md, "Box head").
_BOX_HIDDEN = 1024

# Multi-scale training: 0.8x to 1.2x the evaluation size in five steps (256 to 384 px for the
# cpu preset, 480 to 720 px for the GPU ones), the range the datasets' RandomScale was meant
# to give before the model's own resizing was found to undo it.
_TRAIN_SCALES = (0.8, 0.9, 1.0, 1.1, 1.2)

#: Field values of each preset.
PRESETS: dict[str, dict[str, Any]] = {
    "cpu": {
        "backbone": "resnet18",
        "norm_layer": "group",
        "min_size": 320,
        "max_size": 544,
        "train_scales": _TRAIN_SCALES,
        "box_predictor_hidden": _BOX_HIDDEN,
        "msfa_channels": 16,
        "relation_channels": 32,
        "relation_hidden": 128,
        "grasp_head_channels": 64,
        "grasp_anchor_sizes": (16.0, 32.0, 64.0),
        "anchor_sizes": (32, 64, 128, 256),
        "rpn_pre_nms_top_n_train": 1000,
        "rpn_post_nms_top_n_train": 500,
        "rpn_pre_nms_top_n_test": 300,
        "rpn_post_nms_top_n_test": 100,
        "box_batch_size_per_image": 128,
        "grasp_pre_nms_top_n": 100,
        "grasp_detections_per_img": 30,
    },
    # The paper's maps for a 600 px input are 300, 100 and 40 px (strides 2, ~6, ~15). The
    # preset uses strides 4, 8, 16: a stride-2 conv2 map makes MSFA cost half of VGG16 itself
    # (1.5x a bare Faster R-CNN); msfa_stages=("conv2", "conv3", "conv5") restores it.
    "vgg16": {
        "backbone": "vgg16",
        "norm_layer": "none",
        "msfa_stages": ("conv3", "conv4", "conv5"),
        "train_scales": _TRAIN_SCALES,
        "box_predictor_hidden": _BOX_HIDDEN,
    },
    "resnet101": {
        "backbone": "resnet101",
        "norm_layer": "frozen",
        "msfa_stages": ("layer1", "layer2", "layer3"),
        "train_scales": _TRAIN_SCALES,
        "box_predictor_hidden": _BOX_HIDDEN,
    },
}
#: The cpu network with masks and the occlusion-edge relation head (v4); every field the cpu
#: preset has keeps its value, so a cpu (v3) file's weights fit all its other parts.
PRESETS["cpu-rgbd"] = {**PRESETS["cpu"], "mask_head": True, "relation_input": "masks+depth"}


def build_model(config: ModelConfig | None = None) -> RelGraphNet:
    """Build the network a configuration describes (random weights unless ``weights_path``).

    Parameters
    ----------
    config : ModelConfig, optional
        Default ``ModelConfig()``.

    Returns
    -------
    RelGraphNet
        With ``model.config`` set to ``config``.

    Examples
    --------
    >>> import torch
    >>> model = build_model(ModelConfig.preset("cpu", min_size=64, max_size=96)).eval()
    >>> with torch.no_grad():
    ...     out = model([torch.rand(3, 60, 80)])
    >>> sorted(out[0])
    ['boxes', 'grasp_labels', 'grasp_object', 'grasp_scores', 'grasps', 'labels', 'relations', 'scores']
    """
    config = config or ModelConfig()
    detector_stage = config.resolved_detector_stage
    msfa_stages = config.resolved_msfa_stages
    wanted = (*msfa_stages, detector_stage) if config.msfa else (detector_stage,)
    stage_names = list(BACKBONE_STAGES[config.backbone])
    return_stages = sorted(set(wanted), key=stage_names.index)
    backbone = build_backbone(
        config.backbone,
        return_stages=return_stages,
        norm_layer=config.norm_layer,
        weights_path=config.weights_path,
    )
    channels = backbone.out_channels[detector_stage]
    rpn = default_rpn(
        channels,
        anchor_sizes=config.anchor_sizes,
        aspect_ratios=config.aspect_ratios,
        pre_nms_top_n_train=config.rpn_pre_nms_top_n_train,
        pre_nms_top_n_test=config.rpn_pre_nms_top_n_test,
        post_nms_top_n_train=config.rpn_post_nms_top_n_train,
        post_nms_top_n_test=config.rpn_post_nms_top_n_test,
        nms_thresh=config.rpn_nms_thresh,
        fg_iou_thresh=config.rpn_fg_iou_thresh,
        bg_iou_thresh=config.rpn_bg_iou_thresh,
        batch_size_per_image=config.rpn_batch_size_per_image,
        positive_fraction=config.rpn_positive_fraction,
    )
    roi_heads = default_roi_heads(
        channels,
        config.num_classes,
        pool_size=config.roi_pool_size,
        predictor_hidden=config.box_predictor_hidden,
        fg_iou_thresh=config.box_fg_iou_thresh,
        bg_iou_thresh=config.box_bg_iou_thresh,
        batch_size_per_image=config.box_batch_size_per_image,
        positive_fraction=config.box_positive_fraction,
        score_thresh=config.box_score_thresh,
        nms_thresh=config.box_nms_thresh,
        detections_per_img=config.box_detections_per_img,
        box_score=config.box_score,
    )
    grasp_head = GraspHead(
        channels,
        len(config.classes),
        anchor_sizes=config.grasp_anchor_sizes,
        angle_bins=config.grasp_angle_bins,
        hidden_channels=config.grasp_head_channels,
        score_thresh=config.grasp_score_thresh,
        nms_thresh=config.grasp_nms_thresh,
        pre_nms_top_n=config.grasp_pre_nms_top_n,
        detections_per_img=config.grasp_detections_per_img,
    )
    msfa_module = None
    relation_in = channels
    if config.msfa:
        msfa_module = MSFA(
            [backbone.out_channels[s] for s in msfa_stages],
            config.msfa_channels,
            rounds=config.msfa_rounds,
            output_level=config.msfa_output_level,
        )
        relation_in = config.msfa_channels
    pair_head = None
    if config.relation_input != "paper":
        pair_head = PairHead(
            use_depth=config.relation_input == "masks+depth",
            crop_size=config.relation_crop_size,
            channels=config.relation_pair_channels,
            hidden=config.relation_pair_hidden,
        )
    mask_head = None
    if config.mask_head:
        mask_head = MaskHead(channels, layers=config.mask_layers, pool_size=config.mask_pool_size)
    relation_head = RelationHead(
        relation_in,
        channels=config.relation_channels,
        pool_size=config.relation_pool_size,
        hidden=config.relation_hidden,
        intersection=config.intersection,
        skip_disjoint=config.skip_disjoint_pairs,
        same_object_iou=config.relation_same_object_iou,
        norm=config.relation_norm,
        pair_head=pair_head,
        contact_skip=config.relation_contact_skip,
        fusion=config.relation_fusion,
    )
    model = RelGraphNet(
        backbone,
        config.num_classes,
        detector_stage=detector_stage,
        msfa_stages=msfa_stages,
        msfa=config.msfa,
        intersection=config.intersection,
        alpha=config.alpha,
        beta=config.beta,
        min_size=config.min_size,
        max_size=config.max_size,
        train_scales=config.train_scales,
        image_mean=config.image_mean,
        image_std=config.image_std,
        rpn=rpn,
        roi_heads=roi_heads,
        grasp_head=grasp_head,
        msfa_module=msfa_module,
        relation_head=relation_head,
        relation_train_proposals=config.relation_train_proposals,
        relation_train_max_pairs=config.relation_train_max_pairs,
        relation_match_iou=config.relation_match_iou,
        relation_train_jitter=config.relation_train_jitter,
        relation_same_object_pairs=config.relation_same_object_pairs,
        relation_train_disjoint=config.relation_train_disjoint,
        relation_class_weights=config.relation_class_weights,
        agnostic_nms_thresh=config.box_agnostic_nms_thresh,
        mask_head=mask_head,
        mask_weight=config.mask_weight,
        mask_train_proposals=config.mask_train_proposals,
        relation_predicted_mask_prob=config.relation_predicted_mask_prob,
        depth_dropout=config.relation_depth_dropout,
    )
    model.config = config
    return model
