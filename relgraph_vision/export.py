"""ONNX export of the whole network: detector, masks, grasp head and relation head in one graph.

``export_onnx`` writes it; :mod:`relgraph_vision.onnx_runtime` runs it without PyTorch.
"""

from __future__ import annotations

import copy
import json
import math
import os
import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.detection.transform import resize_boxes

from relgraph.guard import atomic_file

from ._boxes import rotated_iou
from .grasp_head import attach_grasps, decode_grasps
from .io import relation_fusion, relation_related_odds, relation_temperature, uses_depth
from .pair_head import PairInputs, depth_planes, masks_touch
from .relation_head import pair_probabilities, relation_matrix

__all__ = [
    "ONNX_DEPTH_INPUTS",
    "ONNX_INPUTS",
    "ONNX_MASK_OUTPUTS",
    "ONNX_OPSET",
    "ONNX_OUTPUTS",
    "OnnxGraph",
    "export_onnx",
    "onnx_input_names",
    "onnx_output_names",
    "paper_head_network",
    "paste_box_masks_traceable",
]

#: The opset the export targets.
ONNX_OPSET = 17

#: Graph input names, in order (see ``OnnxGraph.forward``).
ONNX_INPUTS = ("image", "boxes", "box_labels", "box_scores", "relation_min_score")

#: Inputs after ``ONNX_INPUTS`` of a graph whose relation head reads depth.
ONNX_DEPTH_INPUTS = ("depth", "has_depth")

#: Graph output names, in order (see ``OnnxGraph.forward``).
ONNX_OUTPUTS = (
    "det_boxes",
    "det_labels",
    "det_scores",
    "relations",
    "grasps",
    "grasp_scores",
    "grasp_labels",
    "grasp_suppress",
    "grasp_object_det",
    "grasp_object_box",
)

#: Outputs after ``ONNX_OUTPUTS`` of a graph with a mask branch.
ONNX_MASK_OUTPUTS = ("det_masks",)


def onnx_input_names(model: nn.Module) -> tuple[str, ...]:
    """The input names of ``model``'s graph: ``ONNX_INPUTS``, then ``ONNX_DEPTH_INPUTS`` when
    its relation head reads depth.

    Examples
    --------
    >>> from relgraph_vision import ModelConfig, build_model
    >>> onnx_input_names(build_model(ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64)))
    ('image', 'boxes', 'box_labels', 'box_scores', 'relation_min_score', 'depth', 'has_depth')
    """
    return ONNX_INPUTS + (ONNX_DEPTH_INPUTS if uses_depth(model) else ())


def onnx_output_names(model: nn.Module) -> tuple[str, ...]:
    """The output names of ``model``'s graph: ``ONNX_OUTPUTS``, then ``ONNX_MASK_OUTPUTS``
    when it has a mask branch."""
    return ONNX_OUTPUTS + (ONNX_MASK_OUTPUTS if model.mask_head is not None else ())


class OnnxGraph(nn.Module):
    """The network as one traceable function of a fixed-size image and optional given boxes.

    It runs the network's own modules (transform, backbone, RPN, RoI heads, mask branch, grasp
    head, MSFA, relation head and its pair network) the way ``RelGraphNet.forward`` does in
    eval mode. A traced graph holds no Python branch or loop over data, so five steps take
    another form:

    - relations: the slots are ``max_boxes`` boxes, the detections scoring at least
      ``relation_min_score``, then the given ``boxes``, then padding; the graph finds among
      all pairs of the slots the ones the head answers at inference
      (``RelationHead.scored_pairs``: overlapping, not one object, and with ``contact_skip``
      visible masks that touch), a count of the data's (ONNX ``NonZero``), runs the relation
      head (its pair crops and pair network) on those alone plus one padding pair, so that
      no tensor is empty when none is answered, and scatters their probabilities into the
      [S, S, 3] matrix, every other pair (0, 0, 1);
    - masks (a network with a mask branch): the mask branch runs on the slots, as
      ``RelGraphNet.forward`` runs it on the detections it relates; each such detection's box
      mask is pasted into the image (:func:`paste_box_masks_traceable`, all at once), every
      other detection's mask is zeros;
    - depth (a relation head that reads depth): the graph always takes a depth image and a
      flag ``has_depth``; without it the depth planes are zeros, which give the pair network
      the crops it sees with no depth at all, and the relations take the model's "rgb"
      temperature, related odds and fusion instead of its "rgbd" ones (``io.sensor_relations``, as
      ``detect`` applies them);
    - grasps: the ``pre_nms_top_n`` most confident cells above the score threshold are
      decoded; the greedy pass of the rotated NMS runs outside the graph, on the graph's
      pairwise suppression matrix (rotated IoU above the threshold, same label);
    - grasp owners are found among the detections and the given boxes plus one padding box
      that holds nothing, so that neither set is ever empty.

    Parameters
    ----------
    net : RelGraphNet
        In eval mode, float32.
    height, width : int
        The image size the graph takes (fixed: the transform's resize, the grasp anchors and
        the map strides become constants of the trace).
    max_boxes : int
        Relation-head slots: detections kept for relations plus given boxes, at most.
    """

    def __init__(self, net: nn.Module, height: int, width: int, max_boxes: int) -> None:
        super().__init__()
        self.net = net
        self.height, self.width = int(height), int(width)
        self.max_boxes = int(max_boxes)

    def forward(
        self,
        image: Tensor,
        boxes: Tensor,
        box_labels: Tensor,
        box_scores: Tensor,
        relation_min_score: Tensor,
        depth: Tensor | None = None,
        has_depth: Tensor | None = None,
    ) -> tuple[Tensor, ...]:
        """Detections, masks, relations and grasp candidates of one image.

        Parameters
        ----------
        image : Tensor
            uint8 [H, W, 3] RGB, at the exported size.
        boxes : Tensor
            float32 [K, 4] given boxes (x1, y1, x2, y2) in image pixels; K may be 0.
        box_labels : Tensor
            int64 [K] 1-based classes of the given boxes, for attaching grasps; all 0 attaches
            grasps of any class.
        box_scores : Tensor
            float32 [K] scores of the given boxes, for attaching grasps.
        relation_min_score : Tensor
            float32 scalar: detections scoring at least this take the first relation slots.
        depth : Tensor, optional
            float32 [H, W] metres aligned with the image, 0 or NaN where there is no reading.
            Only (and always) with a relation head that reads depth.
        has_depth : Tensor, optional
            bool scalar, with ``depth``: False reads no depth at all (``depth`` is then not
            looked at) and applies the "rgb" relation temperature, related odds and fusion,
            True the "rgbd" ones.

        Returns
        -------
        tuple of Tensor
            In ``onnx_output_names`` order: ``det_boxes`` float [D, 4] (image pixels),
            ``det_labels`` int64 [D], ``det_scores`` float [D]; ``relations`` float
            [S, S, 3] over the S = ``max_boxes`` slots; ``grasps`` float [G, 5] (image
            pixels, best first), ``grasp_scores`` float [G], ``grasp_labels`` int64 [G],
            ``grasp_suppress`` bool [G, G] ([a, b]: a and b overlap, same label),
            ``grasp_object_det`` int64 [G] (owner among the D detections, D for none),
            ``grasp_object_box`` int64 [G] (owner among the K given boxes, K for none); with
            a mask branch ``det_masks`` float [D, 1, H, W] (visible-mask probabilities of
            the detections scoring at least ``relation_min_score``, zeros for the others).
        """
        net = self.net
        original = (self.height, self.width)
        tensor = image.permute(2, 0, 1).to(torch.float32) / 255.0
        image_list, _ = net.transform([tensor])
        batch = image_list.tensors
        resized = image_list.image_sizes[0]
        features = net.backbone(batch)
        detector_map = features[net.detector_stage]
        head_input = {"0": detector_map}
        proposals, _ = net.rpn(image_list, head_input)
        detections, _ = net.roi_heads(head_input, proposals, image_list.image_sizes)
        det = detections[0]
        if net.agnostic_nms_thresh is not None:
            det = net.suppress_across_labels(det)
        det_boxes = resize_boxes(det["boxes"], resized, original)

        kept = det["scores"] >= relation_min_score
        slots, filled = self._slots(det["boxes"][kept], boxes, resized)
        slot_masks = None
        if net.mask_head is not None:
            slot_masks = net.mask_head(head_input, [slots], [resized]).sigmoid()
        planes = None
        if depth is not None:
            planes = self._depth_planes(depth, has_depth, batch, resized)
        relations = self._relations(features, batch, slots, filled, slot_masks, planes, has_depth)
        # One padding grasp, last, far outside the image: no branch of the trace sees no grasp.
        grasps, grasp_scores, grasp_labels, suppress = self._grasp_candidates(
            detector_map, batch, resized
        )
        nowhere = boxes.new_full((1, 4), -1.0e9)  # contains no grasp centre
        owner_det = attach_grasps(
            grasps,
            grasp_labels,
            torch.cat([det_boxes, nowhere]),
            torch.cat([det["labels"], det["labels"].new_zeros(1)]),
            torch.cat([det["scores"], det["scores"].new_zeros(1)]),
        )[:-1]
        any_class = (box_labels == 0).all()
        owner_box = attach_grasps(
            grasps,
            torch.where(any_class, torch.zeros_like(grasp_labels), grasp_labels),
            torch.cat([boxes.to(torch.float32), nowhere]),
            torch.cat([box_labels, box_labels.new_zeros(1)]),
            torch.cat([box_scores.to(torch.float32), box_scores.new_zeros(1)]),
        )[:-1]
        grasps, grasp_labels = grasps[:-1], grasp_labels[:-1]
        out = (
            det_boxes,
            det["labels"],
            det["scores"],
            relations,
            grasps,
            grasp_scores,
            grasp_labels,
            suppress,
            owner_det,
            owner_box,
        )
        if slot_masks is None:
            return out
        return (*out, self._detection_masks(slot_masks, kept, det_boxes))

    def _slots(self, kept: Tensor, boxes: Tensor, resized) -> tuple[Tensor, Tensor]:
        """The S relation slots in network pixels (kept detections, given boxes, padding) and
        which of them hold a box."""
        given = resize_boxes(boxes.to(torch.float32), (self.height, self.width), resized)
        s = self.max_boxes
        padding = given.new_zeros((s, 4))
        padding[:, 2:] = 1.0
        slots = torch.cat([kept, given, padding])[:s]
        filled = torch.cat([kept[:, 0] * 0 + 1, given[:, 0] * 0 + 1, padding[:, 0] * 0])[:s] > 0
        return slots, filled

    def _depth_planes(self, depth: Tensor, has_depth: Tensor, batch: Tensor, resized) -> Tensor:
        """``pair_head.depth_planes`` of ``depth``, all zeros (no reading) without ``has_depth``.

        No reading anywhere gives the pair network the crops that no depth map gives it
        (``pair_crops``: relative depth and validity 0), so one graph serves both sensors.
        """
        metres = torch.where(has_depth, depth.to(torch.float32), torch.zeros_like(depth))
        return depth_planes([metres[None]], [resized], tuple(batch.shape[-2:]))

    def _relations(self, features, batch, slots, filled, slot_masks, planes, has_depth) -> Tensor:
        """The [S, S, 3] relation matrix of the slots (class docstring)."""
        net = self.net
        head = net.relation_head
        relation_map = net.relation_map(features)
        spatial_scale = relation_map.shape[-1] / batch.shape[-1]
        s = self.max_boxes
        pairs = torch.triu_indices(s, s, offset=1).T  # [P, 2], the constant slot pairs
        answered = self._candidates(slots, filled, pairs)
        pair_inputs = None
        if head.pair_head is not None:
            pair_inputs = PairInputs(batch, [slot_masks], planes)
            if head.contact_skip:  # RelationHead.scored_pairs: on the crops without depth
                crops = head.crops(
                    [slots], [_padded(pairs, answered)], PairInputs(batch, [slot_masks])
                )
                answered = answered[torch.nonzero(masks_touch(crops)[:-1])[:, 0]]
        scored = [_padded(pairs, answered)]
        # Each sensor's temperature, related odds and fusion (io.sensor_relations); one pass
        # per fusion.
        sensors = ("rgb", "rgbd") if planes is not None else ("rgb",)
        logits: dict[str, tuple[Tensor, Tensor]] = {}
        probs = []
        for sensor in sensors:
            fusion = head.fusion if head.pair_head is None else relation_fusion(net, sensor)
            if fusion not in logits:
                saved, head.fusion = head.fusion, fusion
                try:
                    logits[fusion] = head.pair_logits(
                        relation_map, [slots], scored, spatial_scale, pair_inputs
                    )
                finally:
                    head.fusion = saved
            probs.append(
                pair_probabilities(
                    *logits[fusion],
                    relation_temperature(net, sensor),
                    relation_related_odds(net, sensor),
                )
            )
        chosen = probs[0] if len(probs) == 1 else torch.where(has_depth, probs[1], probs[0])
        # Scattered back over the P pairs, (0, 0, 1) where none lands; the padding pair's
        # answer lands in a row past them, dropped.
        every = chosen.new_zeros((pairs.shape[0] + 1, 3))
        every[:, 2] = 1.0
        rows = torch.cat([answered, answered.new_full((1,), pairs.shape[0])])
        every = every.index_copy(0, rows, chosen)[:-1]
        return relation_matrix(s, pairs, every).float()

    def _candidates(self, slots: Tensor, filled: Tensor, pairs: Tensor) -> Tensor:
        """int64 [M] indices into ``pairs`` of the filled slots' pairs the head answers
        (``RelationHead.answers``); M is counted in the graph (ONNX NonZero), and may be 0."""
        i, j = pairs[:, 0], pairs[:, 1]
        keep = filled[i] & filled[j] & self.net.relation_head.answers(slots, i, j)
        return torch.nonzero(keep)[:, 0]

    def _detection_masks(self, slot_masks: Tensor, kept: Tensor, det_boxes: Tensor) -> Tensor:
        """float [D, 1, H, W] masks of the D detections: each kept one's slot mask pasted into
        the image (:func:`paste_box_masks_traceable`), zeros for the others (``RelGraphNet``)."""
        # The kept detections fill the first slots, in their order (max_boxes >= D).
        slot = torch.cumsum(kept.to(torch.int64), 0) - 1
        probs = slot_masks[slot.clamp(min=0)][kept]
        pasted = paste_box_masks_traceable(probs, det_boxes[kept], (self.height, self.width))
        # then one mask of zeros, which every detection not kept takes
        pasted = torch.cat([pasted, pasted.new_zeros((1, *pasted.shape[1:]))])
        return pasted[torch.where(kept, slot, kept.to(torch.int64).sum())]

    def _grasp_candidates(self, detector_map: Tensor, batch: Tensor, resized) -> tuple[Tensor, ...]:
        """The decoded grasp candidates in image pixels, best first, then the padding grasp
        (label 0); their scores and suppression matrix (without the padding grasp)."""
        head = self.net.grasp_head
        pred = head(detector_map)[0].float()
        feature_size = tuple(detector_map.shape[-2:])
        stride = self.net.stride(detector_map, batch)
        anchors = head.anchors(feature_size, stride, device=pred.device)
        bins = head.angle_bins
        conf = torch.sigmoid(pred[:, 4])
        scores, top = conf.topk(min(head.pre_nms_top_n, conf.shape[0]))
        above = scores > head.score_thresh
        scores, top = scores[above], top[above]
        sel = pred[top]
        angle = sel[:, 5 : 5 + bins].argmax(dim=1)
        labels = sel[:, 5 + bins :].argmax(dim=1) + 1
        grasps = decode_grasps(sel[:, :4], angle, anchors[top], bins)
        grasps = torch.cat([grasps, grasps.new_tensor([[-1.0e4, -1.0e4, 1.0, 1.0, 0.0]])])
        labels = torch.cat([labels, labels.new_zeros(1)])
        # In network pixels, as GraspHead.postprocess: the IoU is not invariant to the resize.
        overlap = rotated_iou(grasps, grasps)[:-1, :-1] > head.nms_thresh
        suppress = overlap & (labels[:-1, None] == labels[None, :-1])
        ry, rx = self.height / resized[0], self.width / resized[1]
        scale = (rx * ry) ** 0.5
        grasps = grasps * grasps.new_tensor([rx, ry, scale, scale, 1.0])
        return grasps, scores, labels, suppress


def _padded(pairs: Tensor, index: Tensor) -> Tensor:
    """int64 [M + 1, 2]: the pairs at ``index``, then one padding pair (slot 0 with itself).

    The relation head runs on these; the padding pair, whose answer is dropped, keeps every
    tensor of the trace non-empty when no pair is answered (onnxruntime's GroupNorm cannot
    reshape an empty batch).
    """
    return torch.cat([pairs[index], pairs.new_zeros((1, 2))])


def _bilinear_taps(
    start: Tensor, size: Tensor, count: int, source: int
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Where ``F.interpolate(..., mode="bilinear", align_corners=False)`` of a ``source``-long
    axis to ``size`` samples reads, for image pixels ``0..count-1`` of boxes from ``start``.

    Returns, each [N, count]: the two source indices, their two weights, and whether the pixel
    lies in the box (``start <= pixel < start + size``).
    """
    pixel = torch.arange(count, device=start.device)[None]
    inside = (pixel >= start[:, None]) & (pixel < (start + size)[:, None])
    local = torch.minimum((pixel - start[:, None]).clamp(min=0), size[:, None] - 1)
    scale = torch.tensor(float(source)) / size.to(torch.float32)[:, None]
    real = (scale * (local.to(torch.float32) + 0.5) - 0.5).clamp(min=0.0)
    low = real.to(torch.int64)
    weight_high = (real - low.to(torch.float32)).clamp(0.0, 1.0)
    high = low + (low < source - 1).to(torch.int64)
    return low, high, 1.0 - weight_high, weight_high, inside


def paste_box_masks_traceable(
    probs: Tensor, boxes: Tensor, image_size: tuple[int, int], padding: int = 1
) -> Tensor:
    """:func:`~relgraph_vision.mask_head.paste_box_masks` in array ops, for the ONNX graph.

    torchvision's paste (``paste_masks_in_image``) resizes each box's mask with
    ``F.interpolate`` to the box's integer size and copies it in, one box at a time; traced,
    that becomes an ONNX loop whose output grows each step (slow, and onnxruntime warns at
    every step). Here every box is pasted at once: the same padding, box expansion and
    truncation to integers, and the bilinear taps and weights of ``F.interpolate``
    (``align_corners=False``) gathered for every image pixel. The two agree to float
    rounding (1e-6; tests/vision/test_onnx_v4.py).

    Parameters
    ----------
    probs : Tensor
        float [K, M, M] mask probabilities over each box.
    boxes : Tensor
        float [K, 4] boxes (x1, y1, x2, y2) in the image's pixels.
    image_size : (int, int)
        (height, width) of the image.
    padding : int
        As torchvision's.

    Returns
    -------
    Tensor
        float [K, 1, H, W] probabilities in the image's pixels.

    Examples
    --------
    >>> out = paste_box_masks_traceable(torch.ones(1, 4, 4), torch.tensor([[2.0, 2, 5, 5]]), (8, 8))
    >>> tuple(out.shape), out[0, 0, 3, 3].item(), out[0, 0, 7, 7].item()
    ((1, 1, 8, 8), 1.0, 0.0)
    """
    height, width = image_size
    m = probs.shape[-1]
    padded = F.pad(probs.to(torch.float32), (padding,) * 4)  # [K, P, P]
    side = m + 2 * padding
    # torchvision's expand_boxes, then its truncation to int64 and the box size (at least 1)
    boxes = boxes.to(torch.float32)
    half = (boxes[:, 2:] - boxes[:, :2]) * 0.5 * float(side / m)
    centre = (boxes[:, 2:] + boxes[:, :2]) * 0.5
    corners = torch.cat([centre - half, centre + half], 1).to(torch.int64)
    size = (corners[:, 2:] - corners[:, :2] + 1).clamp(min=1)
    y0, y1, wy0, wy1, in_y = _bilinear_taps(corners[:, 1], size[:, 1], height, side)
    x0, x1, wx0, wx1, in_x = _bilinear_taps(corners[:, 0], size[:, 0], width, side)

    def rows(index: Tensor) -> Tensor:  # [K, H, P]
        return padded.gather(1, index[:, :, None].expand(-1, -1, side))

    def columns(row: Tensor, index: Tensor) -> Tensor:  # [K, H, W]
        return row.gather(2, index[:, None, :].expand(-1, height, -1))

    top, bottom = rows(y0), rows(y1)
    wx0, wx1 = wx0[:, None, :], wx1[:, None, :]
    upper = columns(top, x0) * wx0 + columns(top, x1) * wx1
    lower = columns(bottom, x0) * wx0 + columns(bottom, x1) * wx1
    pasted = upper * wy0[:, :, None] + lower * wy1[:, :, None]
    inside = in_y[:, :, None] & in_x[:, None, :]
    return torch.where(inside, pasted, torch.zeros_like(pasted))[:, None]


def _deg2rad(g, x):
    """ONNX for ``torch.deg2rad`` (the rotated IoU's), which the exporter lacks: x * pi / 180."""
    return g.op("Mul", x, g.op("Constant", value_t=torch.tensor(math.pi / 180.0)))


def _hypot(g, x, y):
    """ONNX for ``torch.hypot`` (the rotated IoU's), which the exporter lacks."""
    return g.op("Sqrt", g.op("Add", g.op("Mul", x, x), g.op("Mul", y, y)))


def _logaddexp(g, x, y):
    """ONNX for ``torch.logaddexp`` (the relation head's "mean" fusion), which the exporter
    lacks: max(x, y) + log(1 + exp(-|x - y|)), the stable form torch computes (with log1p,
    which differs by under 1e-7 where exp(-|x - y|) is below float precision)."""
    top = g.op("Max", x, y)
    gap = g.op("Neg", g.op("Abs", g.op("Sub", x, y)))
    one = g.op("Constant", value_t=torch.tensor(1.0))
    return g.op("Add", top, g.op("Log", g.op("Add", one, g.op("Exp", gap))))


#: Symbolics for the aten ops the TorchScript exporter lacks: the rotated IoU's, and the
#: relation head's "mean" fusion.
_SYMBOLICS = {"aten::deg2rad": _deg2rad, "aten::hypot": _hypot, "aten::logaddexp": _logaddexp}


def paper_head_network(model: nn.Module) -> nn.Module:
    """``model`` with the paper's relation head only, which :func:`export_onnx` covers.

    A network whose relation head reads masks (v4) keeps its trained detector, grasp head,
    MSFA and pooled-feature relation branches, without the mask branch and the pair network
    (``relation_fusion`` "sum"; the rgb temperature kept); its relations are then the
    pooled-feature head's, not the pair network's. A paper-head network is returned as it is.

    Examples
    --------
    >>> from relgraph_vision import ModelConfig, build_model
    >>> v4 = build_model(ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64))
    >>> net = paper_head_network(v4)
    >>> net.relation_head.pair_head is None, net.mask_head is None, net.config.relation_input
    (True, True, 'paper')
    >>> paper_head_network(net) is net
    True
    """
    from relgraph_vision.io import rebuild_model

    if getattr(model.relation_head, "pair_head", None) is None:
        return model
    net = rebuild_model(model, relation_input="paper", mask_head=False, relation_fusion="sum")
    return net.train(model.training)


def export_onnx(
    model: nn.Module,
    path: str | os.PathLike,
    *,
    size: tuple[int, int] = (320, 320),
    max_boxes: int | None = None,
    opset: int = ONNX_OPSET,
) -> Path:
    """Write ``model`` as one ONNX graph for images of one ``size``: detector, masks, grasps,
    relations.

    The graph (:class:`OnnxGraph`) takes a uint8 RGB image of exactly ``size`` and optional
    given boxes; :mod:`relgraph_vision.onnx_runtime` runs it without torch. The size is fixed
    because the trace turns the resize, the grasp anchors and the map strides into
    constants. The file's metadata (key ``relgraph``) holds the classes, the size and the
    grasp thresholds the runtime applies.

    Every network exports: the paper's relation head, and one with a mask branch and a pair
    network that reads masks and depth (v4, the shipped model). A network with a mask branch
    adds the output ``det_masks``; one whose relation head reads depth adds the inputs
    ``depth`` (float32 [H, W] metres, 0 or NaN = no reading) and ``has_depth`` (bool
    scalar: False is RGB only, with the model's "rgb" relation temperature, related odds and
    fusion; True its "rgbd" ones), so one file answers with and without depth as ``detect`` does.

    Parameters
    ----------
    model : RelGraphNet
        Not changed (a float32 copy is traced).
    path : str or os.PathLike
        Where to write the ``.onnx`` file.
    size : (int, int), default (320, 320)
        Image height and width the graph takes (the physics and flat scenes' 320 x 320).
    max_boxes : int, optional
        Relation slots: at least the model's detections per image (the default; 20 for the
        shipped model); the most boxes ``relate`` takes. The graph tests every pair of the
        slots (box overlap and IoU, a cost that grows with its square) and runs the relation
        head and its pair network only on the pairs it answers.
    opset : int, default 17

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ValueError
        If ``size`` or ``max_boxes`` is out of range, or ``opset`` is below 17.
    relgraph.guard.InputError
        If ``path``'s folder does not exist or is not writable.
    """
    from relgraph.guard import check_output_path

    height, width = (int(v) for v in size)
    if min(height, width) < 32 or max(height, width) > 4096:
        raise ValueError(f"size must be 32 to 4096 pixels a side; got {height}x{width}")
    per_image = int(model.roi_heads.detections_per_img)
    max_boxes = per_image if max_boxes is None else max_boxes
    if int(max_boxes) < per_image or int(max_boxes) > 256:
        raise ValueError(
            f"max_boxes must be from the model's {per_image} detections per image to 256; "
            f"got {max_boxes}"
        )
    if int(opset) < ONNX_OPSET:
        raise ValueError(f"opset must be at least {ONNX_OPSET}; got {opset}")
    out = check_output_path(path, "path")
    net = copy.deepcopy(model).float().eval()
    graph = OnnxGraph(net, height, width, int(max_boxes)).eval()
    inputs, outputs = onnx_input_names(net), onnx_output_names(net)
    per_detection = [name for name in outputs if name.startswith("det_")]
    for name, symbolic in _SYMBOLICS.items():
        torch.onnx.register_custom_op_symbolic(name, symbolic, int(opset))
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's warnings are about the constants above
        torch.onnx.export(
            graph,
            _example(height, width)[: len(inputs)],
            str(out),
            input_names=list(inputs),
            output_names=list(outputs),
            dynamic_axes={
                "boxes": {0: "K"},
                "box_labels": {0: "K"},
                "box_scores": {0: "K"},
                **{name: {0: "D"} for name in per_detection},
            },
            opset_version=int(opset),
            dynamo=False,
        )
    _write_metadata(out, net, height, width, int(max_boxes))
    return out


def _example(height: int, width: int) -> tuple[Tensor, ...]:
    """Trace inputs: a flat synthetic pile, two overlapping given boxes (non-empty paths) and a
    depth map with and without readings."""
    from relgraph_vision.sim.flat import FlatWorld

    image = torch.from_numpy(np.ascontiguousarray(FlatWorld(0, 0, size=(height, width)).observe()))
    boxes = torch.tensor([[0.1, 0.1, 0.6, 0.6], [0.4, 0.4, 0.9, 0.9]]) * torch.tensor(
        [width, height, width, height]
    )
    depth = 0.6 - 0.02 * (image[..., 0] > 128).to(torch.float32)  # a step at the objects' edges
    depth[:, : width // 8] = 0.0  # no reading
    return (
        image,
        boxes,
        torch.tensor([1, 1]),
        torch.tensor([0.9, 0.8]),
        torch.tensor(0.5),
        depth,
        torch.tensor(True),
    )


def _write_metadata(path: Path, net: nn.Module, height: int, width: int, max_boxes: int) -> None:
    import onnx

    from .onnx_runtime import ONNX_FORMAT

    proto = onnx.load(str(path))
    masks, depth = net.mask_head is not None, uses_depth(net)
    meta = {
        "format": ONNX_FORMAT,
        # 2: the depth inputs and the mask output, which a version-1 runtime does not know
        "version": 2 if masks or depth else 1,
        "classes": list(net.config.classes),
        "height": height,
        "width": width,
        "max_boxes": max_boxes,
        "grasp_score_thresh": float(net.grasp_head.score_thresh),
        "grasp_detections_per_img": int(net.grasp_head.detections_per_img),
        "uses_depth": depth,
        "masks": masks,
    }
    entry = proto.metadata_props.add()
    entry.key, entry.value = "relgraph", json.dumps(meta)
    parts = ["detector", "mask branch" if masks else None, "grasp head", "relation head"]
    proto.doc_string = "relgraph-vision network: " + ", ".join(p for p in parts if p)
    with atomic_file(path) as handle:  # whole or not at all
        onnx.save(proto, handle)
