"""Relations and grasps for boxes another detector found: ``relate``, the network without its detector.

The boxes go through the network's relation and grasp heads as its own detections do in ``detect``.
Their checks and the Scene they make live in :mod:`relgraph_vision.scenes` (``BoxError``,
``check_boxes``, ``check_depth`` and ``relation_scene`` are importable from here too).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

import relgraph
from relgraph_vision.forward import check_resizable, model_device, resolve_model, to_tensor
from relgraph_vision.images import ImageLike, load_image
from relgraph_vision.onnx_runtime import is_onnx_model, relate_onnx
from relgraph_vision.scenes import (
    DEFAULT_LABEL,
    BoxError,
    CheckedBoxes,
    check_boxes,
    check_depth,
    relation_scene,
    warn_ignored_depth,
)

if TYPE_CHECKING:
    import torch
    from torch import nn

__all__ = [
    "DEFAULT_LABEL",
    "BoxError",
    "CheckedBoxes",
    "check_boxes",
    "check_depth",
    "relate",
    "relation_scene",
]


def relate(
    image: ImageLike,
    boxes: Any,
    labels: Sequence[str] | None = None,
    *,
    scores: Any = None,
    depth: Any = None,
    ids: Sequence[str] | None = None,
    model: nn.Module | str | os.PathLike | None = None,
    device: str | torch.device | None = None,
) -> relgraph.Scene:
    """Relations and grasps of objects another detector found, from the network's own heads.

    The image goes through the network's transform, backbone and MSFA; the given boxes
    take the place of its detections in the relation head and in attaching grasps. On
    ``detect``'s own boxes, labels and scores it gives ``detect``'s relation probabilities.

    Parameters
    ----------
    image : str, os.PathLike or numpy.ndarray
        As :func:`relgraph_vision.detect` takes it.
    boxes : array-like of float, shape [N, 4]
        (x1, y1, x2, y2) pixels of ``image``, both ends included (docs/formats.md, "Boxes");
        up to the image's width and height.
    labels : sequence of str, optional
        One per box, kept as given; default ``"object"``. When every label is one of the
        model's classes, a grasp goes only to a box of its predicted class (as in
        ``detect``); otherwise to any box holding its centre.
    scores : array-like of float, shape [N], optional
        The detector's confidences in [0, 1], kept; default 1. A grasp whose centre lies in
        several boxes goes to the highest-scoring one (the first, on a tie).
    depth : numpy.ndarray, optional
        float [H, W] metres aligned with ``image`` (NaN or 0: no reading), for a model that
        reads depth (the shipped one); a model without a depth input (a paper-head network)
        checks it and ignores it with a ``UserWarning``.
    ids : sequence of str, optional
        Unique object ids, kept as given; default ``"<label>-<n>"`` as ``detect`` numbers them.
    model : RelGraphNet, str or os.PathLike, optional
        The network, or the path of an ONNX export (``.onnx``: run by onnxruntime without
        torch, see :mod:`relgraph_vision.onnx_runtime`). Default: the shipped model.
    device : str or torch.device, optional
        As :func:`relgraph_vision.detect` (not for an ONNX model).

    Returns
    -------
    relgraph.Scene
        The objects in box order with their boxes, scores and grasps, and (on, under, no_rel)
        for every pair (pairs the head does not score, as disjoint boxes, get no_rel 1).

    Raises
    ------
    BoxError
        A ``ValueError``: bad boxes (not [N, 4], NaN, ``x2 < x1``, outside the image), or
        labels, ids, scores or depth that do not fit them.
    TypeError, ValueError, OSError
        As :func:`relgraph_vision.detect` for the image, model and device.

    Examples
    --------
    >>> import numpy as np
    >>> from relgraph_vision import ModelConfig, build_model
    >>> model = build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=64))
    >>> scene = relate(np.zeros((64, 64, 3), np.uint8), [[0, 0, 30, 30], [20, 20, 60, 60]],
    ...                ["box", "tape"], model=model)
    >>> scene.ids, scene.get("tape-0").bbox
    (('box-0', 'tape-0'), (20.0, 20.0, 60.0, 60.0))
    """
    image = load_image(image)
    checked = check_boxes(boxes, image.shape, labels, ids, scores)
    depth = check_depth(depth, image.shape)
    if is_onnx_model(model):
        return relate_onnx(image, checked, model, depth=depth)
    return _relate_torch(image, checked, model, device, depth)


def _relate_torch(image, checked, model, device, depth) -> relgraph.Scene:
    """``relate`` with a torch network: its heads on the given boxes, as ``RelGraphNet.forward``."""
    import torch
    from torchvision.models.detection.transform import resize_boxes

    from relgraph_vision.grasp_head import attach_grasps
    from relgraph_vision.io import sensor_relations, uses_depth

    net = resolve_model(model, device)
    check_resizable(image, net)
    reads_depth = uses_depth(net)
    warn_ignored_depth(depth, uses_depth=reads_depth)
    depth = depth if reads_depth else None
    target = model_device(net)
    classes = list(net.config.classes)
    known = all(label in classes for label in checked.labels)
    was_training = net.training
    net.eval()
    try:
        with torch.inference_mode(), sensor_relations(net, "rgb" if depth is None else "rgbd"):
            tensor = to_tensor(image).to(target)
            original = tuple(tensor.shape[-2:])
            image_list, _ = net.transform([tensor])
            batch = image_list.tensors
            resized = image_list.image_sizes[0]
            features = net.backbone(batch)
            relation_map = net.relation_map(features)
            spatial_scale = relation_map.shape[-1] / batch.shape[-1]
            boxes = torch.as_tensor(checked.boxes, dtype=torch.float32, device=target)
            given = [resize_boxes(boxes, original, resized)]
            pair_inputs = None
            if net.relation_head.pair_head is not None:  # it reads the boxes' masks (v4)
                from relgraph_vision.pair_head import PairInputs

                head_input = {"0": features[net.detector_stage]}
                depths = None
                if depth is not None:
                    metres = np.nan_to_num(depth, nan=0.0).astype(np.float32)
                    depths = [torch.from_numpy(metres)[None].to(target)]
                pair_inputs = PairInputs(
                    batch,
                    net._predicted_box_masks(head_input, given, image_list.image_sizes),
                    net._depth_planes(depths, image_list),
                )
            relations = net.relation_head(relation_map, given, spatial_scale, pair_inputs)[0]

            detector_map = features[net.detector_stage]
            head = net.grasp_head
            feature_size = tuple(detector_map.shape[-2:])
            anchors = head.anchors(feature_size, net.stride(detector_map, batch), target)
            grasp = head.postprocess(head(detector_map), anchors)[0]
            ry, rx = original[0] / resized[0], original[1] / resized[1]
            scale = math.sqrt(rx * ry)
            grasps = grasp["grasps"] * grasp["grasps"].new_tensor([rx, ry, scale, scale, 1.0])
            grasp_labels = grasp["grasp_labels"]
            box_labels = torch.tensor(
                [classes.index(label) + 1 if known else 0 for label in checked.labels],
                dtype=torch.int64,
                device=target,
            )
            owner = attach_grasps(
                grasps,
                grasp_labels if known else torch.zeros_like(grasp_labels),
                boxes,
                box_labels,
                torch.as_tensor(checked.scores, dtype=torch.float32, device=target),
            )
    finally:
        net.train(was_training)
    return relation_scene(
        checked,
        relations.float().cpu().numpy(),
        grasps.float().cpu().numpy(),
        grasp["grasp_scores"].float().cpu().numpy(),
        owner.cpu().numpy(),
    )
