"""ONNX export of the whole network: detector, grasp head and relation head in one graph.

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
from torch import Tensor, nn
from torchvision.models.detection.transform import resize_boxes
from torchvision.ops import box_iou

from relgraph.guard import atomic_file

from ._boxes import intersection_boxes, rotated_iou
from .grasp_head import attach_grasps, decode_grasps
from .relation_head import pair_probabilities, relation_matrix

__all__ = [
    "ONNX_INPUTS",
    "ONNX_OPSET",
    "ONNX_OUTPUTS",
    "OnnxGraph",
    "export_onnx",
    "paper_head_network",
]

#: The opset the export targets.
ONNX_OPSET = 17

#: Graph input names, in order (see ``OnnxGraph.forward``).
ONNX_INPUTS = ("image", "boxes", "box_labels", "box_scores", "relation_min_score")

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


class OnnxGraph(nn.Module):
    """The network as one traceable function of a fixed-size image and optional given boxes.

    It runs the network's own modules (transform, backbone, RPN, RoI heads, grasp head, MSFA,
    relation head) the way ``RelGraphNet.forward`` does in eval mode. A traced graph holds no
    Python branch or loop over data, so three steps take a fixed shape instead:

    - relations: the relation head scores every pair of ``max_boxes`` slots, filled with the
      detections scoring at least ``relation_min_score``, then the given ``boxes``, then
      padding; the graph marks the pairs the head answers at inference
      (``RelationHead.candidate_pairs``: overlapping, not one object) and gives them their
      probabilities, every other pair (0, 0, 1);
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
    ) -> tuple[Tensor, ...]:
        """Detections, relations and grasp candidates of one image.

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

        Returns
        -------
        tuple of Tensor
            In ``ONNX_OUTPUTS`` order: ``det_boxes`` float [D, 4] (image pixels),
            ``det_labels`` int64 [D], ``det_scores`` float [D]; ``relations`` float
            [S, S, 3] over the S = ``max_boxes`` slots; ``grasps`` float [G, 5] (image
            pixels, best first), ``grasp_scores`` float [G], ``grasp_labels`` int64 [G],
            ``grasp_suppress`` bool [G, G] ([a, b]: a and b overlap, same label),
            ``grasp_object_det`` int64 [G] (owner among the D detections, D for none),
            ``grasp_object_box`` int64 [G] (owner among the K given boxes, K for none).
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

        relations = self._relations(features, batch, det, boxes, relation_min_score, resized)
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
        return (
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

    def _relations(self, features, batch, det, boxes, relation_min_score, resized) -> Tensor:
        """The [S, S, 3] relation matrix of the slots (class docstring)."""
        head = self.net.relation_head
        relation_map = self.net.relation_map(features)
        spatial_scale = relation_map.shape[-1] / batch.shape[-1]
        given = resize_boxes(boxes.to(torch.float32), (self.height, self.width), resized)
        kept = det["boxes"][det["scores"] >= relation_min_score]
        s = self.max_boxes
        padding = given.new_zeros((s, 4))
        padding[:, 2:] = 1.0
        slots = torch.cat([kept, given, padding])[:s]
        filled = torch.cat([kept[:, 0] * 0 + 1, given[:, 0] * 0 + 1, padding[:, 0] * 0])[:s] > 0
        pairs = torch.triu_indices(s, s, offset=1)
        i, j = pairs[0], pairs[1]
        _, overlap = intersection_boxes(slots[i], slots[j])
        answered = overlap & filled[i] & filled[j]
        if head.same_object_iou is not None:
            answered = answered & (box_iou(slots, slots)[i, j] <= head.same_object_iou)
        logits_ij, logits_ji = head.pair_logits(
            relation_map, [slots], [pairs.T.contiguous()], spatial_scale
        )
        probs = pair_probabilities(logits_ij, logits_ji, head.temperature)
        probs = torch.where(answered[:, None], probs, probs.new_tensor([0.0, 0.0, 1.0]))
        return relation_matrix(s, pairs.T, probs).float()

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


def _deg2rad(g, x):
    """ONNX for ``torch.deg2rad`` (the rotated IoU's), which the exporter lacks: x * pi / 180."""
    return g.op("Mul", x, g.op("Constant", value_t=torch.tensor(math.pi / 180.0)))


def _hypot(g, x, y):
    """ONNX for ``torch.hypot`` (the rotated IoU's), which the exporter lacks."""
    return g.op("Sqrt", g.op("Add", g.op("Mul", x, x), g.op("Mul", y, y)))


#: Symbolics for the aten ops of the rotated IoU that the TorchScript exporter lacks.
_SYMBOLICS = {"aten::deg2rad": _deg2rad, "aten::hypot": _hypot}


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
    """Write ``model`` as one ONNX graph for images of one ``size``: detector, grasps, relations.

    The graph (:class:`OnnxGraph`) takes a uint8 RGB image of exactly ``size`` and optional
    given boxes; :mod:`relgraph_vision.onnx_runtime` runs it without torch. The size is fixed
    because the trace turns the resize, the grasp anchors and the map strides into
    constants. The file's metadata (key ``relgraph``) holds the classes, the size and the
    grasp thresholds the runtime applies.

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
        shipped model); the most boxes ``relate`` takes. The relation head scores all pairs
        of the slots, so the graph's cost grows with its square.
    opset : int, default 17

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ValueError
        If ``size`` or ``max_boxes`` is out of range, ``opset`` is below 17, or the model's
        relation head has a pair network (masks and depth: v4), which is not exported yet.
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
    if getattr(model.relation_head, "pair_head", None) is not None:
        raise ValueError(
            "the ONNX export covers the paper's relation head; this model's reads masks"
            f"{' and depth' if model.relation_head.pair_head.use_depth else ''} "
            f"(relation_input {model.config.relation_input!r}), which it does not export yet; "
            "paper_head_network(model) gives its paper-head network"
        )
    out = check_output_path(path, "path")
    net = copy.deepcopy(model).float().eval()
    graph = OnnxGraph(net, height, width, int(max_boxes)).eval()
    for name, symbolic in _SYMBOLICS.items():
        torch.onnx.register_custom_op_symbolic(name, symbolic, int(opset))
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's warnings are about the constants above
        torch.onnx.export(
            graph,
            _example(height, width),
            str(out),
            input_names=list(ONNX_INPUTS),
            output_names=list(ONNX_OUTPUTS),
            dynamic_axes={
                "boxes": {0: "K"},
                "box_labels": {0: "K"},
                "box_scores": {0: "K"},
                **{name: {0: "D"} for name in ONNX_OUTPUTS[:3]},
            },
            opset_version=int(opset),
            dynamo=False,
        )
    _write_metadata(out, net, height, width, int(max_boxes))
    return out


def _example(height: int, width: int) -> tuple[Tensor, ...]:
    """Trace inputs: a flat synthetic pile and two overlapping given boxes (non-empty paths)."""
    from relgraph_vision.sim.flat import FlatWorld

    image = FlatWorld(0, 0, size=(height, width)).observe()
    boxes = torch.tensor([[0.1, 0.1, 0.6, 0.6], [0.4, 0.4, 0.9, 0.9]]) * torch.tensor(
        [width, height, width, height]
    )
    return (
        torch.from_numpy(np.ascontiguousarray(image)),
        boxes,
        torch.tensor([1, 1]),
        torch.tensor([0.9, 0.8]),
        torch.tensor(0.5),
    )


def _write_metadata(path: Path, net: nn.Module, height: int, width: int, max_boxes: int) -> None:
    import onnx

    from .onnx_runtime import ONNX_FORMAT

    proto = onnx.load(str(path))
    meta = {
        "format": ONNX_FORMAT,
        "version": 1,
        "classes": list(net.config.classes),
        "height": height,
        "width": width,
        "max_boxes": max_boxes,
        "grasp_score_thresh": float(net.grasp_head.score_thresh),
        "grasp_detections_per_img": int(net.grasp_head.detections_per_img),
        "uses_depth": False,
    }
    entry = proto.metadata_props.add()
    entry.key, entry.value = "relgraph", json.dumps(meta)
    proto.doc_string = "relgraph-vision network: detector, grasp head, relation head"
    with atomic_file(path) as handle:  # whole or not at all
        onnx.save(proto, handle)
