"""RelGraphNet: the thin class wiring transform, backbone, detector, masks, grasps, MSFA and relations.

Train mode returns weighted ``loss_*`` tensors, eval mode per-image result dicts (torchvision style).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.models.detection.rpn import RegionProposalNetwork, RPNHead
from torchvision.models.detection.transform import GeneralizedRCNNTransform, resize_boxes
from torchvision.ops import (
    MultiScaleRoIAlign,
    batched_nms,
    box_iou,
    clip_boxes_to_image,
    nms,
    remove_small_boxes,
)

from ._boxes import intersection_boxes
from .backbone import StagedBackbone
from .grasp_head import GraspHead, attach_grasps
from .losses import grasp_loss, mask_loss, relation_loss, relation_pair_loss
from .mask_head import MaskHead, box_masks_from_targets, mask_training_boxes, paste_box_masks
from .msfa import MSFA
from .pair_head import PairInputs, depth_planes
from .relation_head import RelationHead

__all__ = [
    "BOX_SCORES",
    "LOSS_KEYS",
    "MASK_LOSS_KEY",
    "PAIR_LOSS_KEY",
    "ObjectScoreRoIHeads",
    "RelGraphNet",
    "default_box_head",
    "default_roi_heads",
    "default_rpn",
]

#: Keys of the train-mode loss dict, in order.
LOSS_KEYS = (
    "loss_objectness",
    "loss_rpn_box_reg",
    "loss_classifier",
    "loss_box_reg",
    "loss_grasp_conf",
    "loss_grasp_angle",
    "loss_grasp_class",
    "loss_grasp_offset",
    "loss_relation",
)
#: What a detection's score is (``default_roi_heads(box_score=...)``): its class's probability
#: (torchvision's Faster R-CNN) or the probability that the box holds an object at all.
BOX_SCORES = ("class", "object")
#: Train-mode loss of the mask branch, after ``LOSS_KEYS``, when the network has one.
MASK_LOSS_KEY = "loss_mask"
#: Train-mode loss of the relation head's pair network (weighted by beta), last, when it has one.
PAIR_LOSS_KEY = "loss_relation_pair"


def default_rpn(
    in_channels: int,
    *,
    anchor_sizes: Sequence[int] = (32, 64, 128, 256, 512),
    aspect_ratios: Sequence[float] = (0.5, 1.0, 2.0),
    pre_nms_top_n_train: int = 2000,
    pre_nms_top_n_test: int = 1000,
    post_nms_top_n_train: int = 2000,
    post_nms_top_n_test: int = 300,
    nms_thresh: float = 0.7,
    fg_iou_thresh: float = 0.7,
    bg_iou_thresh: float = 0.3,
    batch_size_per_image: int = 256,
    positive_fraction: float = 0.5,
    score_thresh: float = 0.0,
) -> RegionProposalNetwork:
    """torchvision's RPN on one feature map, all anchor sizes at every cell (Faster R-CNN C4)."""
    generator = AnchorGenerator((tuple(anchor_sizes),), (tuple(aspect_ratios),))
    head = RPNHead(in_channels, generator.num_anchors_per_location()[0])
    return RegionProposalNetwork(
        generator,
        head,
        fg_iou_thresh,
        bg_iou_thresh,
        batch_size_per_image,
        positive_fraction,
        {"training": pre_nms_top_n_train, "testing": pre_nms_top_n_test},
        {"training": post_nms_top_n_train, "testing": post_nms_top_n_test},
        nms_thresh,
        score_thresh=score_thresh,
    )


def default_box_head(
    in_channels: int, pool_size: int = 7, hidden: int | None = None
) -> tuple[nn.Module, int]:
    """The box head before the predictor and its output width.

    An int gives torchvision's ``TwoMLPHead`` (two hidden FC layers of that width, Faster
    R-CNN's fc6/fc7), the presets' head: the predictor on it has no hidden layer of its own,
    the reading of the paper the project takes (docs/vision.md, "Box head"). ``hidden=None``
    puts the classifier and regressor straight on the flattened pooled features, the head of
    models saved before the presets changed (the shipped one).
    """
    flat = in_channels * pool_size * pool_size
    if hidden is None:
        return nn.Flatten(), flat
    return TwoMLPHead(flat, hidden), hidden


class ObjectScoreRoIHeads(RoIHeads):
    """torchvision's ``RoIHeads`` whose detections score objects rather than classes.

    Faster R-CNN turns each proposal into one detection per class, scored by that class's
    probability, so an object whose class the head hesitates over (a pen or a screwdriver)
    becomes two detections of 0.45 and 0.40, neither of which passes a 0.5 threshold. Here each
    proposal gives one detection: score ``1 - P(background)``, the probability that it holds an
    object at all, label the most likely class, box that class's regression; then the same
    score threshold, per-label NMS and top-k as torchvision's. Training is unchanged (the same
    losses and modules, so a model file switches either way with ``box_score`` in its config).
    """

    def postprocess_detections(
        self,
        class_logits: Tensor,
        box_regression: Tensor,
        proposals: list[Tensor],
        image_shapes: list[tuple[int, int]],
    ) -> tuple[list[Tensor], list[Tensor], list[Tensor]]:
        """One detection per proposal: (boxes, scores, labels) per image, as torchvision's."""
        counts = [p.shape[0] for p in proposals]  # shapes, not len(): ONNX traces them
        decoded = self.box_coder.decode(box_regression, proposals)  # [N, classes, 4]
        probs = torch.softmax(class_logits, -1)
        labels = probs[:, 1:].argmax(-1) + 1
        scores = 1.0 - probs[:, 0]
        boxes = decoded[torch.arange(labels.shape[0], device=labels.device), labels]
        out_boxes, out_scores, out_labels = [], [], []
        for b, s, lab, shape in zip(
            boxes.split(counts),
            scores.split(counts),
            labels.split(counts),
            image_shapes,
            strict=True,
        ):
            b = clip_boxes_to_image(b, shape)
            keep = torch.where(s > self.score_thresh)[0]
            b, s, lab = b[keep], s[keep], lab[keep]
            keep = remove_small_boxes(b, min_size=1e-2)
            b, s, lab = b[keep], s[keep], lab[keep]
            keep = batched_nms(b, s, lab, self.nms_thresh)[: self.detections_per_img]
            out_boxes.append(b[keep])
            out_scores.append(s[keep])
            out_labels.append(lab[keep])
        return out_boxes, out_scores, out_labels


def default_roi_heads(
    in_channels: int,
    num_classes: int,
    *,
    pool_size: int = 7,
    predictor_hidden: int | None = None,
    fg_iou_thresh: float = 0.5,
    bg_iou_thresh: float = 0.5,
    batch_size_per_image: int = 256,
    positive_fraction: float = 0.25,
    score_thresh: float = 0.05,
    nms_thresh: float = 0.5,
    detections_per_img: int = 20,
    box_score: str = "class",
) -> RoIHeads:
    """torchvision's RoIHeads (RoI-align, box head, FastRCNNPredictor) on the map named "0".

    ``box_score="object"`` gives :class:`ObjectScoreRoIHeads` (one detection per proposal,
    scored by the probability of an object) instead of one detection per class.
    """
    if box_score not in BOX_SCORES:
        raise ValueError(f"box_score must be one of {', '.join(BOX_SCORES)}; got {box_score!r}")
    box_head, width = default_box_head(in_channels, pool_size, predictor_hidden)
    heads = ObjectScoreRoIHeads if box_score == "object" else RoIHeads
    return heads(
        MultiScaleRoIAlign(["0"], pool_size, sampling_ratio=2),
        box_head,
        FastRCNNPredictor(width, num_classes),
        fg_iou_thresh,
        bg_iou_thresh,
        batch_size_per_image,
        positive_fraction,
        None,
        score_thresh,
        nms_thresh,
        detections_per_img,
    )


class RelGraphNet(nn.Module):
    """Multi-task network: Faster R-CNN detection, single-stage 6-D grasps and pairwise relations.

    transform -> backbone -> RPN -> RoIHeads (boxes) ; backbone map -> grasp head ;
    three backbone stages -> MSFA -> relation head (pairs of boxes).

    Parameters
    ----------
    backbone : StagedBackbone
        Returns at least ``detector_stage`` and, with MSFA, the three ``msfa_stages``.
    num_classes : int
        Object classes including background (so ``len(classes) + 1``).
    detector_stage : str
        The map read by the RPN, the box head and the grasp head.
    msfa_stages : sequence of 3 str, optional
        The MSFA inputs, fine to coarse. Required when ``msfa`` is on.
    msfa : bool
        Aggregate three scales for the relation head; off, it pools from the detector map.
    intersection : bool
        Give the relation head the intersection-box branch.
    alpha, beta : float
        Weights of the grasp and relation losses: L = L_O + alpha L_G + beta L_R.
    min_size, max_size : int
        Input resizing (torchvision's ``GeneralizedRCNNTransform``): the shorter side goes to
        ``min_size`` unless the longer would pass ``max_size``.
    train_scales : sequence of float, optional
        Multi-scale training: in training mode each batch is resized so the shorter sides go
        to ``round(min_size * s)`` for an ``s`` drawn uniformly from these factors (1.0 is
        always among them); evaluation uses ``min_size``. Still capped by ``max_size``. None or
        empty: every image at ``min_size``. This is the network's scale augmentation: the
        transform resizes every input, so a resize done before it (``datasets.RandomScale``)
        is undone.
    image_mean, image_std : sequence of float
        Input normalisation.
    transform, rpn, roi_heads, grasp_head, msfa_module, relation_head : nn.Module, optional
        Injected parts; each one left None is built with defaults (torchvision ``FasterRCNN``
        style).
    relation_train_proposals : int
        Training: per image, up to this many RPN proposals matched to a ground-truth box
        (IoU > ``relation_match_iou``) join the ground-truth boxes as relation-head inputs, so
        the head also learns from imperfect boxes as it will see them at test time.
    relation_train_max_pairs : int
        Training: unordered pairs per image at most (ground-truth pairs first, then a random
        sample of the rest); each gives two ordered examples.
    relation_match_iou : float
        IoU above which a proposal stands for a ground-truth box.
    relation_train_jitter : float
        Training: when > 0, each ground-truth box also joins the relation-head inputs once
        more with every side moved by a normal draw of this many box widths (heights), so
        the head learns from boxes as imperfect as detections. 0: no jittered copies.
    relation_same_object_pairs : bool
        Training: also use pairs of two boxes of one object (a ground-truth box and a matched
        proposal or jittered copy of it), labelled no_rel, so the head learns that a
        duplicate detection is not a support. Off: such pairs are left out.
    relation_train_disjoint : bool
        Training: use pairs whose boxes do not overlap. Off: leave them out, as the
        inference-time skip (``skip_disjoint_pairs``) answers them without the head, so
        the loss goes to the overlapping pairs.
    relation_class_weights : tuple of 3 floats or None
        Training: weights of on, under and no_rel in the relation loss, e.g. to count the
        rarer supports more than the many unrelated overlapping pairs. None: equal weights.
    agnostic_nms_thresh : float or None
        Eval: after the detector's per-class NMS, drop a detection whose IoU with a
        higher-scoring one of *any* class is above this, so one object is not detected twice
        under two labels (the relation head, never trained on a pair of one object, calls
        such pairs on or under). None: per-class NMS only.
    mask_head : MaskHead, optional
        The mask branch on the detector map (visible instance masks). None: no masks (the
        models saved before it existed). Unlike the other parts it is not built by default.
    mask_weight : float
        Weight of the mask loss.
    mask_train_proposals : int
        Training: per image with masks, up to this many RPN proposals matched to a
        ground-truth box (IoU >= 0.5) join its ground-truth boxes in the mask loss.
    relation_predicted_mask_prob : float
        Training, with a relation head that reads masks: the probability that an image with
        ground-truth masks shows the head its predicted masks instead (detached), so it learns
        from masks as imperfect as at inference. Images without ground-truth masks always
        show predicted ones.
    depth_dropout : float
        Training, with a relation head that reads depth: the probability that an image's
        depth is withheld, so the same network also answers without depth (RGB only).

    Notes
    -----
    Training targets, one dict per image (pixels of the input image):

    - ``boxes`` float [N, 4] (x1, y1, x2, y2); ``labels`` int64 [N], 1-based (0 is background);
    - ``relations`` int64 [N, N]: 0 = i on j, 1 = i under j, 2 = none; the diagonal is
      ignored. Optional: without it the image adds no relation loss;
    - ``grasps`` float [G, 5] (x, y, w, h, theta degrees in (-90, 90]) and ``grasp_object``
      int64 [G] (index of the owning box). Optional together: without them the image adds
      no grasp loss;
    - ``masks`` uint8 [N, H, W]: each object's visible mask, in the order of ``boxes``.
      Optional: without it the image adds no mask loss (a batch may mix both).

    Depth is an input, not a target: ``forward(..., depths=[...])``, one float [1, H, W] map
    in metres per image, aligned with it, 0 where the sensor has no reading, or None for an
    image without depth. Only a relation head that reads depth uses it.

    Eval output, one dict per image, in the input image's pixels: ``boxes`` float [K, 4],
    ``labels`` int64 [K], ``scores`` float [K], ``relations`` float [K, K, 3] (on, under,
    no_rel) of ordered pair (i, j), both orders averaged, diagonal (0, 0, 1); ``grasps``
    float [G, 5], ``grasp_scores`` float [G], ``grasp_labels`` int64 [G], ``grasp_object``
    int64 [G] (index into the K detections, -1 if none). With a mask branch also ``masks``
    float [K, 1, H, W]: each detection's visible-mask probabilities in the input image's
    pixels (torchvision's Mask R-CNN form; threshold at 0.5 for a binary mask).
    """

    def __init__(
        self,
        backbone: StagedBackbone,
        num_classes: int,
        *,
        detector_stage: str,
        msfa_stages: Sequence[str] | None = None,
        msfa: bool = True,
        intersection: bool = True,
        alpha: float = 5.0,
        beta: float = 5.0,
        min_size: int = 600,
        max_size: int = 1000,
        train_scales: Sequence[float] | None = None,
        image_mean: Sequence[float] = (0.485, 0.456, 0.406),
        image_std: Sequence[float] = (0.229, 0.224, 0.225),
        transform: nn.Module | None = None,
        rpn: nn.Module | None = None,
        roi_heads: nn.Module | None = None,
        grasp_head: GraspHead | None = None,
        msfa_module: nn.Module | None = None,
        relation_head: RelationHead | None = None,
        relation_train_proposals: int = 4,
        relation_train_max_pairs: int = 64,
        relation_match_iou: float = 0.5,
        relation_train_jitter: float = 0.0,
        relation_same_object_pairs: bool = False,
        relation_train_disjoint: bool = True,
        relation_class_weights: tuple[float, float, float] | None = None,
        agnostic_nms_thresh: float | None = None,
        mask_head: MaskHead | None = None,
        mask_weight: float = 1.0,
        mask_train_proposals: int = 16,
        relation_predicted_mask_prob: float = 0.5,
        depth_dropout: float = 0.0,
    ) -> None:
        super().__init__()
        if num_classes < 2:
            raise ValueError(
                f"num_classes counts the background and must be at least 2, got {num_classes}"
            )
        if detector_stage not in backbone.return_stages:
            raise ValueError(
                f"detector stage {detector_stage!r} is not returned by the backbone {backbone.return_stages}"
            )
        if msfa:
            if msfa_stages is None or len(msfa_stages) != 3:
                raise ValueError(f"msfa needs three msfa_stages, got {msfa_stages!r}")
            missing = [s for s in msfa_stages if s not in backbone.return_stages]
            if missing:
                raise ValueError(
                    f"msfa stages {missing} are not returned by the backbone {backbone.return_stages}"
                )
        #: The ModelConfig this network was built from (set by ``build_model``).
        self.config = None
        self.num_classes = num_classes
        self.detector_stage = detector_stage
        self.msfa_stages = tuple(msfa_stages) if msfa else None
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.relation_train_proposals = relation_train_proposals
        self.relation_train_max_pairs = relation_train_max_pairs
        self.relation_match_iou = relation_match_iou
        self.relation_train_jitter = float(relation_train_jitter)
        self.relation_same_object_pairs = relation_same_object_pairs
        self.relation_train_disjoint = relation_train_disjoint
        self.relation_class_weights = (
            None if relation_class_weights is None else tuple(map(float, relation_class_weights))
        )
        self.agnostic_nms_thresh = agnostic_nms_thresh
        channels = backbone.out_channels[detector_stage]

        # torchvision draws the training size from the tuple and evaluates at its last entry.
        sizes = dict.fromkeys(round(min_size * float(f)) for f in train_scales or ())
        sizes = tuple(s for s in sizes if s != min_size)
        self.transform = transform or GeneralizedRCNNTransform(
            (*sizes, min_size), max_size, list(image_mean), list(image_std)
        )
        self.backbone = backbone
        self.rpn = rpn or default_rpn(channels)
        self.roi_heads = roi_heads or default_roi_heads(channels, num_classes)
        self.grasp_head = grasp_head or GraspHead(channels, num_classes - 1)
        if msfa:
            self.msfa = msfa_module or MSFA([backbone.out_channels[s] for s in msfa_stages])
            relation_channels = self.msfa.out_channels
        else:
            self.msfa = None
            relation_channels = channels
        self.relation_head = relation_head or RelationHead(
            relation_channels, intersection=intersection
        )
        self.mask_head = mask_head
        if self.relation_head.pair_head is not None and mask_head is None:
            raise ValueError("a relation head that reads masks needs the mask branch (mask_head)")
        self.mask_weight = float(mask_weight)
        self.mask_train_proposals = mask_train_proposals
        self.relation_predicted_mask_prob = float(relation_predicted_mask_prob)
        self.depth_dropout = float(depth_dropout)
        #: The relation softmax temperature fitted with depth (``calibrate --sensor rgbd``);
        #: None: the head's ``temperature`` serves both sensors. A model file stores it.
        self.relation_temperature_rgbd: float | None = None
        #: The related odds with depth (``calibrate --sensor rgbd --related-odds``); None: the
        #: head's ``related_odds`` serves both sensors. A model file stores it.
        self.relation_related_odds_rgbd: float | None = None

    # -- helpers -------------------------------------------------------------------------------

    def relation_map(self, features: dict[str, Tensor]) -> Tensor:
        """The feature map the relation head reads: the MSFA fusion of ``msfa_stages``, or the
        detector's stage without an MSFA.

        Parameters
        ----------
        features : dict of str to Tensor
            The backbone's stages of one batch, as ``self.backbone(batch)`` returns them.

        Returns
        -------
        Tensor
            float [B, C, h, w].
        """
        if self.msfa is None:
            return features[self.detector_stage]
        return self.msfa([features[s] for s in self.msfa_stages])

    @staticmethod
    def stride(feature: Tensor, batch: Tensor) -> tuple[float, float]:
        """(y, x) input pixels per cell of ``feature`` [B, C, h, w] over ``batch`` [B, 3, H, W].

        Examples
        --------
        >>> RelGraphNet.stride(torch.zeros(1, 8, 4, 5), torch.zeros(1, 3, 64, 80))
        (16.0, 16.0)
        """
        return batch.shape[-2] / feature.shape[-2], batch.shape[-1] / feature.shape[-1]

    def _grasp_targets(self, targets, scales, feature_size, stride):
        out = []
        for target, (sy, sx) in zip(targets, scales, strict=True):
            if "grasps" not in target:
                out.append(None)
                continue
            grasps = target["grasps"].to(torch.float32).reshape(-1, 5)
            owner = target.get("grasp_object")
            if owner is None:
                raise ValueError("a target has 'grasps' but no 'grasp_object'")
            owner = owner.to(torch.int64).reshape(-1)
            num_boxes = target["labels"].shape[0]
            if owner.shape[0] != grasps.shape[0]:
                raise ValueError(
                    f"target has {grasps.shape[0]} grasps but {owner.shape[0]} grasp_object entries"
                )
            bad = owner[(owner < 0) | (owner >= num_boxes)]
            if bad.numel():
                raise ValueError(
                    f"grasp_object {bad[0].item()} is out of range for {num_boxes} boxes"
                )
            scale = math.sqrt(sx * sy)
            factor = grasps.new_tensor([sx, sy, scale, scale, 1.0])
            out.append(
                self.grasp_head.targets(
                    grasps * factor, target["labels"][owner], feature_size, stride
                )
            )
        return out

    def _relation_examples(self, proposals, targets):
        """Boxes, pairs and ordered-pair labels for the relation loss (see class docstring)."""
        return self._relation_examples_and_owners(proposals, targets)[:4]

    def _relation_examples_and_owners(self, proposals, targets):
        """``_relation_examples`` and each box's ground-truth object (int64 per image)."""
        boxes_out, pairs_out, labels_ij, labels_ji, owners_out = [], [], [], [], []
        for props, target in zip(proposals, targets, strict=True):
            gt = target["boxes"]
            n = gt.shape[0]
            device = gt.device
            relations = target.get("relations")
            if relations is None or n < 2:
                boxes_out.append(gt)
                pairs_out.append(torch.zeros((0, 2), dtype=torch.int64, device=device))
                owners_out.append(torch.arange(n, device=device))
                continue
            relations = relations.to(torch.int64)
            if tuple(relations.shape) != (n, n):
                raise ValueError(
                    f"relations has shape {tuple(relations.shape)}, expected ({n}, {n})"
                )
            owner = torch.arange(n, device=device)
            boxes = gt
            if self.relation_train_proposals > 0 and props.shape[0]:
                best, index = box_iou(props, gt).max(dim=1)
                chosen = torch.nonzero(best > self.relation_match_iou).squeeze(1)[
                    : self.relation_train_proposals
                ]
                boxes = torch.cat([gt, props[chosen].detach()])
                owner = torch.cat([owner, index[chosen]])
            if self.relation_train_jitter > 0:
                boxes = torch.cat([boxes, _jitter(gt, self.relation_train_jitter)])
                owner = torch.cat([owner, torch.arange(n, device=device)])
            i, j = torch.triu_indices(len(boxes), len(boxes), offset=1, device=device)
            keep = torch.ones_like(i, dtype=torch.bool)
            if not self.relation_same_object_pairs:
                keep &= owner[i] != owner[j]
            if not self.relation_train_disjoint:
                keep &= intersection_boxes(boxes[i], boxes[j])[1]
            i, j = i[keep], j[keep]
            if i.numel() > self.relation_train_max_pairs:
                # Ground-truth pairs first (lowest indices), then a random sample of the rest.
                is_gt = (i < n) & (j < n)
                priority = torch.rand(i.shape[0], device=device) - is_gt.to(torch.float32)
                sel = priority.argsort()[: self.relation_train_max_pairs]
                i, j = i[sel], j[sel]
            boxes_out.append(boxes)
            owners_out.append(owner)
            pairs_out.append(torch.stack([i, j], dim=1))
            # Two boxes of one object: no_rel (the diagonal of ``relations`` is not read).
            same = owner[i] == owner[j]
            no_rel = torch.full_like(i, 2)
            labels_ij.append(torch.where(same, no_rel, relations[owner[i], owner[j]]))
            labels_ji.append(torch.where(same, no_rel, relations[owner[j], owner[i]]))
        return boxes_out, pairs_out, labels_ij, labels_ji, owners_out

    # -- masks and depth -------------------------------------------------------------------------

    def _predicted_box_masks(self, head_input, boxes, image_sizes) -> list[Tensor]:
        """Per image float [K_b, M, M] mask probabilities of the given boxes."""
        probs = self.mask_head(head_input, boxes, image_sizes).sigmoid()
        return list(probs.split([len(b) for b in boxes]))

    def _mask_loss(self, head_input, proposals, targets, image_sizes) -> Tensor:
        """The mask loss over the images whose targets have masks (exact zero if none)."""
        has = [k for k, t in enumerate(targets) if "masks" in t]
        boxes, owners = mask_training_boxes(
            [proposals[k] for k in has],
            [targets[k]["boxes"] for k in has],
            max_proposals=self.mask_train_proposals,
        )
        # MultiScaleRoIAlign wants one box list per image of the batch: empty for the others
        every = [head_input["0"].new_zeros((0, 4)) for _ in targets]
        for k, b in zip(has, boxes, strict=True):
            every[k] = b
        logits = self.mask_head(head_input, every, image_sizes)
        return mask_loss(logits, boxes, [targets[k]["masks"] for k in has], owners)

    def _training_box_masks(self, head_input, image_sizes, boxes, owners, targets):
        """The relation head's box masks in training: ground truth, or predicted (detached)."""
        size = self.mask_head.resolution
        out: list[Tensor | None] = []
        for b, owner, target in zip(boxes, owners, targets, strict=True):
            use_truth = "masks" in target and (
                float(torch.rand(())) >= self.relation_predicted_mask_prob
            )
            out.append(
                box_masks_from_targets(target["masks"], b, owner, size) if use_truth else None
            )
        if any(m is None for m in out):
            wanted = [b if m is None else b[:0] for b, m in zip(boxes, out, strict=True)]
            with torch.no_grad():
                predicted = self._predicted_box_masks(head_input, wanted, image_sizes)
            out = [p if m is None else m for p, m in zip(predicted, out, strict=True)]
        return out

    def _depth_planes(self, depths, image_list) -> Tensor | None:
        """The batch's depth planes for a head that reads depth (None if it does not or none)."""
        head = self.relation_head.pair_head
        if depths is None or head is None or not head.use_depth:
            return None
        if len(depths) != len(image_list.image_sizes):
            raise ValueError(
                f"got {len(depths)} depth maps for {len(image_list.image_sizes)} images"
            )
        if self.training and self.depth_dropout > 0:
            drop = torch.rand(len(depths)) < self.depth_dropout
            depths = [None if d_out else d for d, d_out in zip(depths, drop.tolist(), strict=True)]
        return depth_planes(
            list(depths), list(image_list.image_sizes), tuple(image_list.tensors.shape[-2:])
        )

    def box_relation_logits(
        self,
        images: list[Tensor],
        boxes: Sequence[Tensor],
        *,
        depths: Sequence[Tensor | None] | None = None,
    ) -> list[dict[str, Tensor | float]]:
        """Run the relation head alone on given boxes (e.g. the ground truth), skipping detection.

        The images go through the transform, the backbone and MSFA as in ``forward``; the
        boxes are resized with the images. The pairs scored are those the head scores at
        inference (``RelationHead.scored_pairs``: every pair, or only overlapping ones with
        ``skip_disjoint``); every other pair's output is (0, 0, 1). The head's ``temperature``
        is not applied: these are logits (:func:`~relgraph_vision.relation_head.pair_probabilities`
        turns them into the output's probabilities).

        Parameters
        ----------
        images : list of Tensor
            float [3, H, W] RGB images in [0, 1].
        boxes : sequence of Tensor
            Per image float [K, 4] boxes (x1, y1, x2, y2) in that image's pixels.
        depths : sequence of Tensor or None, optional
            As ``forward``; used by a relation head that reads depth. A head that reads masks
            sees the mask branch's masks of these boxes.

        Returns
        -------
        list of dict
            Per image: ``pairs`` int64 [M, 2] (i < j), ``logits_ij`` and ``logits_ji`` float32
            [M, 3] (on, under, no_rel) of "i ... j" and of "j ... i", and ``cells_per_pixel``
            (float): relation-map cells per pixel of this image, for sizes on the map.

        Raises
        ------
        ValueError
            If the numbers of images and box tensors differ, a box tensor is not [K, 4], or
            a depth map does not fit its image.

        Examples
        --------
        >>> from relgraph_vision import ModelConfig, build_model
        >>> net = build_model(ModelConfig.preset("cpu", min_size=64, max_size=64)).eval()
        >>> boxes = torch.tensor([[0.0, 0, 30, 30], [20, 20, 50, 60], [55, 0, 60, 10]])
        >>> with torch.no_grad():
        ...     out = net.box_relation_logits([torch.rand(3, 64, 64)], [boxes])[0]
        >>> out["pairs"].tolist(), tuple(out["logits_ij"].shape), out["cells_per_pixel"]
        ([[0, 1]], (1, 3), 0.125)
        """
        if len(images) != len(boxes):
            raise ValueError(f"got {len(images)} images but {len(boxes)} box tensors")
        for k, b in enumerate(boxes):
            if b.ndim != 2 or b.shape[-1] != 4:
                raise ValueError(f"boxes[{k}] has shape {tuple(b.shape)}, expected [K, 4]")
        _check_depths(depths, images)
        original_sizes = [tuple(img.shape[-2:]) for img in images]
        image_list, _ = self.transform(images)
        batch = image_list.tensors
        features = self.backbone(batch)
        relation_map = self.relation_map(features)
        spatial_scale = relation_map.shape[-1] / batch.shape[-1]
        resized = [
            resize_boxes(b.to(batch.device, torch.float32), old, new)
            for b, old, new in zip(boxes, original_sizes, image_list.image_sizes, strict=True)
        ]
        pair_inputs = None
        if self.relation_head.pair_head is not None:
            head_input = {"0": features[self.detector_stage]}
            pair_inputs = PairInputs(
                batch,
                self._predicted_box_masks(head_input, resized, image_list.image_sizes),
                self._depth_planes(depths, image_list),
            )
        pairs = self.relation_head.scored_pairs(resized, pair_inputs)
        counts = [p.shape[0] for p in pairs]
        if sum(counts):
            logits_ij, logits_ji = self.relation_head.pair_logits(
                relation_map, resized, pairs, spatial_scale, pair_inputs
            )
        else:
            logits_ij = logits_ji = batch.new_zeros((0, 3))
        out = []
        for p, l_ij, l_ji, old, new in zip(
            pairs,
            logits_ij.float().split(counts),
            logits_ji.float().split(counts),
            original_sizes,
            image_list.image_sizes,
            strict=True,
        ):
            scale = math.sqrt(new[0] / old[0] * new[1] / old[1]) * spatial_scale
            out.append({"pairs": p, "logits_ij": l_ij, "logits_ji": l_ji, "cells_per_pixel": scale})
        return out

    def relation_crops(
        self,
        image: Tensor,
        boxes: Tensor,
        *,
        depth: Tensor | None = None,
        masks: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """The pair network's crops of the pairs of given boxes (e.g. the ground truth).

        The pairs are those the relation head considers at inference
        (``RelationHead.candidate_pairs``, before any ``contact_skip``). The crops carry the
        mask branch's masks of the boxes, and, with ``masks``, a second set carries the true
        ones: the examples of :func:`relgraph_vision.train.pair.collect_pair_examples`.

        Parameters
        ----------
        image : Tensor
            float [3, H, W] RGB in [0, 1].
        boxes : Tensor
            float [K, 4] boxes (x1, y1, x2, y2) in the image's pixels.
        depth : Tensor, optional
            float [1, H, W] (or [H, W]) metres, 0 = no reading; the depth channels are 0
            without it.
        masks : Tensor, optional
            uint8 or float [K, H, W] the boxes' visible masks.

        Returns
        -------
        dict of Tensor
            ``pairs`` int64 [M, 2] (i < j), ``predicted`` float [M, C, S, S] crops
            (``pair_head.pair_crops``' channels) with the predicted masks and, with ``masks``,
            ``truth`` the same with the true masks.

        Raises
        ------
        ValueError
            If the network has no pair network, or boxes, depth or masks do not fit the image.

        Examples
        --------
        >>> from relgraph_vision import ModelConfig, build_model
        >>> net = build_model(ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64)).eval()
        >>> boxes = torch.tensor([[0.0, 0, 30, 30], [20, 20, 50, 60]])
        >>> masks = torch.zeros(2, 64, 64, dtype=torch.uint8)
        >>> with torch.no_grad():
        ...     out = net.relation_crops(torch.rand(3, 64, 64), boxes, masks=masks)
        >>> out["pairs"].tolist(), tuple(out["predicted"].shape), float(out["truth"][:, 5:7].sum())
        ([[0, 1]], (1, 9, 32, 32), 0.0)
        """
        head = self.relation_head.pair_head
        if head is None or self.mask_head is None:
            raise ValueError("this network has no pair network (relation_input 'paper')")
        if boxes.ndim != 2 or boxes.shape[-1] != 4:
            raise ValueError(f"boxes has shape {tuple(boxes.shape)}, expected [K, 4]")
        if masks is not None and (
            masks.ndim != 3 or len(masks) != len(boxes) or masks.shape[-2:] != image.shape[-2:]
        ):
            raise ValueError(
                f"masks has shape {tuple(masks.shape)}, expected [{len(boxes)}, "
                f"{image.shape[-2]}, {image.shape[-1]}]"
            )
        _check_depths(None if depth is None else [depth], [image])
        original = tuple(image.shape[-2:])
        image_list, _ = self.transform([image])
        batch = image_list.tensors
        features = self.backbone(batch)
        resized = resize_boxes(
            boxes.to(batch.device, torch.float32), original, image_list.image_sizes[0]
        )
        pairs = self.relation_head.candidate_pairs(resized)
        head_input = {"0": features[self.detector_stage]}
        depth_planes = self._depth_planes(None if depth is None else [depth], image_list)
        sets = {
            "predicted": self._predicted_box_masks(head_input, [resized], image_list.image_sizes)
        }
        if masks is not None:
            owners = torch.arange(len(boxes), device=batch.device)
            sets["truth"] = [
                box_masks_from_targets(
                    masks.to(batch.device),
                    boxes.to(batch.device, torch.float32),
                    owners,
                    self.mask_head.resolution,
                )
            ]
        out = {"pairs": pairs}
        for key, box_masks in sets.items():
            out[key] = self.relation_head.crops(
                [resized], [pairs], PairInputs(batch, box_masks, depth_planes)
            )
        return out

    def suppress_across_labels(self, detection: dict[str, Tensor]) -> dict[str, Tensor]:
        """Class-agnostic NMS of one image's detections (``agnostic_nms_thresh``), by score.

        Parameters
        ----------
        detection : dict of str to Tensor
            One image's eval-mode detections: ``boxes`` float [K, 4] (x1, y1, x2, y2),
            ``scores`` float [K], and any other per-detection tensors of length K.

        Returns
        -------
        dict of str to Tensor
            The same keys, holding only the detections the NMS keeps, best first.
        """
        keep = nms(
            detection["boxes"].float(), detection["scores"].float(), self.agnostic_nms_thresh
        )
        return {key: value[keep] for key, value in detection.items()}

    # -- forward -------------------------------------------------------------------------------

    def forward(
        self,
        images: list[Tensor],
        targets: list[dict[str, Tensor]] | None = None,
        *,
        depths: Sequence[Tensor | None] | None = None,
        detector_only: bool = False,
        relation_min_score: float = 0.0,
    ):
        """Losses (train mode, needs ``targets``) or detections (eval mode); see the class notes.

        Parameters
        ----------
        images : list of Tensor
            float [3, H, W] RGB images in [0, 1], sizes may differ.
        targets : list of dict, optional
            One per image, required in training mode.
        depths : sequence of Tensor or None, optional
            One per image: float [1, H, W] (or [H, W]) depth in metres aligned with the
            image, 0 = no reading, or None for an image without depth. Read only by a
            relation head that reads depth (``relation_input="masks+depth"``); without it
            (None) that head answers from RGB and masks, as trained with ``depth_dropout``.
        detector_only : bool, default False
            Train mode: run and return only the detector's four losses, skipping the grasp
            head, MSFA and relation head (stage 1 of the two-stage schedule does not train
            them). Ignored in eval mode.
        relation_min_score : float, default 0.0
            Eval mode: run the relation head (and the mask branch) only on detections scoring
            at least this; pairs with a lower-scoring detection get (0, 0, 1), and its mask is
            all zeros. ``detect`` passes its ``score_threshold``, so no time goes to relations
            or masks of detections it drops.

        Returns
        -------
        dict of Tensor or list of dict
            Train mode: the ``LOSS_KEYS`` losses (the first four with ``detector_only``),
            then ``MASK_LOSS_KEY`` with a mask branch and ``PAIR_LOSS_KEY`` with a pair
            network, already weighted (their sum is the total loss). Eval mode: one result
            dict per image.
        """
        if self.training and targets is None:
            raise ValueError("targets are required in training mode")
        if self.training:
            for k, target in enumerate(targets):
                for key in ("boxes", "labels"):
                    if key not in target:
                        raise ValueError(f"target {k} has no {key!r}; it has {sorted(target)}")
                if "masks" in target:
                    _check_masks(k, target, images[k])
        _check_depths(depths, images)
        original_sizes = [tuple(img.shape[-2:]) for img in images]
        image_list, targets = self.transform(images, targets)
        batch = image_list.tensors
        features = self.backbone(batch)
        detector_map = features[self.detector_stage]
        head_input = {"0": detector_map}
        proposals, rpn_losses = self.rpn(image_list, head_input, targets)
        detections, det_losses = self.roi_heads(
            head_input, proposals, image_list.image_sizes, targets
        )
        if self.training and detector_only:
            losses = {**rpn_losses, **det_losses}
            return {key: losses[key] for key in LOSS_KEYS[:4]}
        if not self.training and self.agnostic_nms_thresh is not None:
            detections = [self.suppress_across_labels(d) for d in detections]
        grasp_pred = self.grasp_head(detector_map)
        feature_size = tuple(detector_map.shape[-2:])
        stride = self.stride(detector_map, batch)
        relation_map = self.relation_map(features)
        spatial_scale = relation_map.shape[-1] / batch.shape[-1]

        if self.training:
            scales = [
                (new[0] / old[0], new[1] / old[1])
                for new, old in zip(image_list.image_sizes, original_sizes, strict=True)
            ]
            g = grasp_loss(
                grasp_pred,
                self._grasp_targets(targets, scales, feature_size, stride),
                self.grasp_head.angle_bins,
            )
            boxes, pairs, labels_ij, labels_ji, owners = self._relation_examples_and_owners(
                proposals, targets
            )
            pair_inputs = None
            if self.relation_head.pair_head is not None:
                pair_inputs = PairInputs(
                    batch,
                    self._training_box_masks(
                        head_input, image_list.image_sizes, boxes, owners, targets
                    ),
                    self._depth_planes(depths, image_list),
                )
            pair_out = self.relation_head.pair_outputs(
                relation_map, boxes, pairs, spatial_scale, pair_inputs
            )
            logits_ij, logits_ji = pair_out["logits_ij"], pair_out["logits_ji"]
            device = logits_ij.device
            rel_targets = (
                torch.cat([*labels_ij, *labels_ji])
                if labels_ij
                else torch.zeros(0, dtype=torch.int64, device=device)
            )
            l_rel = relation_loss(
                torch.cat([logits_ij, logits_ji]), rel_targets, self.relation_class_weights
            )
            losses = {**rpn_losses, **det_losses}
            keys = list(LOSS_KEYS)
            if self.mask_head is not None:
                losses[MASK_LOSS_KEY] = self.mask_weight * self._mask_loss(
                    head_input, proposals, targets, image_list.image_sizes
                )
                keys.append(MASK_LOSS_KEY)
            if "related" in pair_out:
                l_pair = relation_pair_loss(
                    torch.cat([pair_out["related"], pair_out["related"]]),
                    torch.cat([pair_out["direction"], -pair_out["direction"]]),
                    rel_targets,
                )
                losses[PAIR_LOSS_KEY] = self.beta * l_pair
                keys.append(PAIR_LOSS_KEY)
            losses["loss_grasp_conf"] = self.alpha * g["conf"]
            losses["loss_grasp_angle"] = self.alpha * g["angle"]
            losses["loss_grasp_class"] = self.alpha * g["class"]
            losses["loss_grasp_offset"] = self.alpha * g["offset"]
            losses["loss_relation"] = self.beta * l_rel
            return {key: losses[key] for key in keys}

        anchors = self.grasp_head.anchors(feature_size, stride, device=batch.device)
        grasps = self.grasp_head.postprocess(grasp_pred, anchors)
        kept = [
            d["scores"] >= relation_min_score if relation_min_score > 0.0 else None
            for d in detections
        ]
        chosen = [
            d["boxes"] if k is None else d["boxes"][k]
            for d, k in zip(detections, kept, strict=True)
        ]
        # Masks of the detections the relation head sees (all, or those >= relation_min_score).
        box_masks = None
        if self.mask_head is not None:
            box_masks = self._predicted_box_masks(head_input, chosen, image_list.image_sizes)
        pair_inputs = None
        if self.relation_head.pair_head is not None:
            pair_inputs = PairInputs(batch, box_masks, self._depth_planes(depths, image_list))
        relations = self.relation_head(relation_map, chosen, spatial_scale, pair_inputs)
        if relation_min_score > 0.0:
            relations = [_expand(rel, k) for rel, k in zip(relations, kept, strict=True)]
        results = []
        for index, (det, grasp, rel, resized, original) in enumerate(
            zip(detections, grasps, relations, image_list.image_sizes, original_sizes, strict=True)
        ):
            owner = attach_grasps(
                grasp["grasps"], grasp["grasp_labels"], det["boxes"], det["labels"], det["scores"]
            )
            ry, rx = original[0] / resized[0], original[1] / resized[1]
            scale = math.sqrt(rx * ry)
            factor = grasp["grasps"].new_tensor([rx, ry, scale, scale, 1.0])
            boxes = resize_boxes(det["boxes"].float(), resized, original)
            result = {
                # float() undoes autocast's half precision: the contract is float32.
                "boxes": boxes,
                "labels": det["labels"],
                "scores": det["scores"].float(),
                "relations": rel.float(),
                "grasps": grasp["grasps"] * factor,
                "grasp_scores": grasp["grasp_scores"],
                "grasp_labels": grasp["grasp_labels"],
                "grasp_object": owner,
            }
            if box_masks is not None:
                result["masks"] = _pasted_masks(box_masks[index], boxes, kept[index], original)
            results.append(result)
        return results


def _jitter(boxes: Tensor, sigma: float) -> Tensor:
    """Copies of ``boxes`` with each side moved by N(0, sigma) box widths (x) or heights (y).

    Uses torch's global generator (seeded and checkpointed by training); a copy never inverts.
    """
    size = (boxes[:, 2:] - boxes[:, :2]).clamp(min=1.0).repeat(1, 2)
    moved = boxes + torch.randn(boxes.shape, device=boxes.device) * sigma * size
    top_left = torch.minimum(moved[:, :2], moved[:, 2:])
    bottom_right = torch.maximum(moved[:, :2], moved[:, 2:])
    return torch.cat([top_left, bottom_right], dim=1)


def _pasted_masks(
    probs: Tensor, boxes: Tensor, kept: Tensor | None, image_size: tuple[int, int]
) -> Tensor:
    """float [K, 1, H, W] masks of all K detections from the box masks of the ``kept`` ones."""
    if kept is None:
        return paste_box_masks(probs, boxes, image_size)
    out = probs.new_zeros((boxes.shape[0], 1, *image_size), dtype=torch.float32)
    out[kept] = paste_box_masks(probs, boxes[kept], image_size)
    return out


def _expand(relations: Tensor, kept: Tensor) -> Tensor:
    """The [K, K, 3] matrix of all K detections from that of the ``kept`` ones; others (0, 0, 1)."""
    k = kept.shape[0]
    out = relations.new_zeros((k, k, 3))
    out[..., 2] = 1.0
    index = torch.nonzero(kept).squeeze(1)
    out[index[:, None], index[None, :]] = relations
    return out


def _check_masks(index: int, target: dict[str, Tensor], image: Tensor) -> None:
    """Raise ValueError unless ``target["masks"]`` is [N, H, W] for its N boxes and the image."""
    masks = target["masks"]
    want = (target["boxes"].shape[0], *image.shape[-2:])
    if masks.ndim != 3 or tuple(masks.shape) != want:
        raise ValueError(
            f"target {index} has masks of shape {tuple(masks.shape)}, expected {want} "
            "(one visible mask per box, the image's size)"
        )


def _check_depths(depths: Sequence[Tensor | None] | None, images: Sequence[Tensor]) -> None:
    """Raise ValueError unless ``depths`` has one [1, H, W] / [H, W] map (or None) per image."""
    if depths is None:
        return
    if len(depths) != len(images):
        raise ValueError(f"got {len(depths)} depth maps for {len(images)} images")
    for k, (depth, image) in enumerate(zip(depths, images, strict=True)):
        if depth is None:
            continue
        ok = depth.ndim == 2 or (depth.ndim == 3 and depth.shape[0] == 1)
        if not ok or tuple(depth.shape[-2:]) != tuple(image.shape[-2:]):
            raise ValueError(
                f"depth {k} has shape {tuple(depth.shape)}; expected [1, H, W] matching "
                f"its image {tuple(image.shape[-2:])}"
            )
