"""Relations and grasps for boxes another detector found: ``relate``, the network without its detector.

The boxes go through the network's relation and grasp heads as its own detections do in ``detect``.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

import relgraph
from relgraph import RelGraphError
from relgraph_vision.images import ImageLike, load_image

if TYPE_CHECKING:
    import torch
    from torch import nn

__all__ = ["BoxError", "CheckedBoxes", "check_boxes", "check_depth", "relate", "relation_scene"]

#: Label of a given box without one.
DEFAULT_LABEL = "object"


class BoxError(RelGraphError, ValueError):
    """Given boxes (or their labels, ids, scores or depth) are malformed; the message names the entry.

    Examples
    --------
    >>> issubclass(BoxError, ValueError)
    True
    """


class CheckedBoxes:
    """Boxes, labels, ids and scores of :func:`check_boxes`, as arrays and lists."""

    __slots__ = ("boxes", "ids", "labels", "scores")

    def __init__(self, boxes: np.ndarray, labels: list[str], ids: list[str], scores: np.ndarray):
        self.boxes, self.labels, self.ids, self.scores = boxes, labels, ids, scores

    def __len__(self) -> int:
        return len(self.labels)


def check_boxes(
    boxes: Any,
    image_shape: Sequence[int],
    labels: Sequence[str] | None = None,
    ids: Sequence[str] | None = None,
    scores: Any = None,
) -> CheckedBoxes:
    """Check boxes from another detector against an image; fill in default labels, ids, scores.

    Boxes follow the project's convention (docs/formats.md, "Boxes"): ``(x1, y1, x2, y2)``
    pixels, both ends included, so ``x2 == x1`` is a box one pixel wide. A box may reach the
    image's far edges (``x2 <= W``, ``y2 <= H``), as torchvision's clipped detections do.

    Parameters
    ----------
    boxes : array-like of float, shape [N, 4]
        N may be 0.
    image_shape : sequence of int
        ``(H, W, ...)`` of the image.
    labels : sequence of str, optional
        One per box; default ``"object"``.
    ids : sequence of str, optional
        Unique, one per box; default ``"<label>-<n>"`` numbered per label in box order, as
        ``detect`` names its objects.
    scores : array-like of float, shape [N], optional
        The detector's confidences in [0, 1]; default 1. A grasp goes to the highest-scoring
        box holding its centre.

    Returns
    -------
    CheckedBoxes
        ``boxes`` float64 [N, 4] (a copy), ``labels``, ``ids`` (lists of str), ``scores``
        float64 [N].

    Raises
    ------
    BoxError
        If ``boxes`` is not [N, 4] numbers, holds NaN or infinity, has ``x2 < x1`` or
        ``y2 < y1``, or reaches outside the image; or ``labels``, ``ids`` or ``scores`` do
        not have one valid entry per box, or ids repeat.

    Examples
    --------
    >>> checked = check_boxes([[0, 0, 10, 20], [5, 5, 30, 30]], (40, 50, 3), ["box", "box"])
    >>> checked.ids, checked.scores.tolist()
    (['box-0', 'box-1'], [1.0, 1.0])
    >>> check_boxes([[10, 0, 5, 20]], (40, 50, 3))
    Traceback (most recent call last):
    ...
    relgraph_vision.external.BoxError: boxes[0] = (10, 0, 5, 20): x2 < x1
    """
    try:
        array = np.array(boxes, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise BoxError(f"boxes must be an [N, 4] array of numbers: {err}") from err
    if array.size == 0:
        array = array.reshape(0, 4)
    if array.ndim != 2 or array.shape[1] != 4:
        raise BoxError(f"boxes must have shape [N, 4] (x1, y1, x2, y2); got {array.shape}")
    height, width = int(image_shape[0]), int(image_shape[1])
    for k, (x1, y1, x2, y2) in enumerate(array):
        where = f"boxes[{k}] = ({', '.join(f'{v:g}' for v in array[k])})"
        if not np.isfinite(array[k]).all():
            raise BoxError(f"{where}: not finite")
        if x2 < x1 or y2 < y1:
            raise BoxError(f"{where}: {'x2 < x1' if x2 < x1 else 'y2 < y1'}")
        if x1 < 0 or y1 < 0 or x2 > width or y2 > height:
            raise BoxError(f"{where}: outside the {width}x{height} image (0 <= x <= {width})")
    n = len(array)
    labels = _strings(labels, n, "labels", DEFAULT_LABEL)
    if ids is None:
        counts: dict[str, int] = {}
        ids = []
        for label in labels:
            ids.append(f"{label}-{counts.get(label, 0)}")
            counts[label] = counts.get(label, 0) + 1
    ids = _strings(ids, n, "ids", None)
    if len(set(ids)) != n:
        repeated = next(i for i in ids if ids.count(i) > 1)
        raise BoxError(f"ids must be unique; {repeated!r} repeats")
    if scores is None:
        values = np.ones(n)
    else:
        try:
            values = np.array(scores, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as err:
            raise BoxError(f"scores must be numbers: {err}") from err
        if len(values) != n:
            raise BoxError(f"got {len(values)} scores for {n} boxes")
        bad = np.flatnonzero(~((values >= 0) & (values <= 1)))
        if bad.size:
            raise BoxError(f"scores[{bad[0]}] = {values[bad[0]]:g} is not in [0, 1]")
    return CheckedBoxes(array, labels, ids, values)


def _strings(values: Any, n: int, name: str, default: str | None) -> list[str]:
    if values is None:
        return [default] * n
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
        raise BoxError(f"{name} must be a sequence of str; got {type(values).__name__}")
    if len(values) != n:
        raise BoxError(f"got {len(values)} {name} for {n} boxes")
    for k, value in enumerate(values):
        if not isinstance(value, str) or not value:
            raise BoxError(f"{name}[{k}] = {value!r} is not a non-empty str")
    return list(values)


def check_depth(depth: Any, image_shape: Sequence[int]) -> np.ndarray | None:
    """Check a depth image aligned with the RGB image: float [H, W] metres, NaN or 0 = no reading.

    :func:`relgraph_vision.images.check_depth`, raising ``BoxError``.

    Raises
    ------
    BoxError
        If it is not [H, W] of the image, not float metres, or holds a negative or infinite value.

    Examples
    --------
    >>> check_depth(np.full((2, 3), 750.0), (2, 3))
    Traceback (most recent call last):
    ...
    relgraph_vision.external.BoxError: depth holds 750, more than 20 m: that looks like millimetres; depth is in metres (divide by 1000)
    """
    from relgraph_vision.images import check_depth as check

    try:
        return check(depth, image_shape)
    except ValueError as err:
        raise BoxError(str(err)) from err


def _ignore_depth(depth: np.ndarray | None, uses_depth: bool) -> None:
    if depth is not None and not uses_depth:
        warnings.warn(
            "this model takes no depth input: the depth image is checked and ignored",
            UserWarning,
            stacklevel=4,  # the caller of relate
        )


def relation_scene(
    checked: CheckedBoxes,
    relations: np.ndarray,
    grasps: Any = None,
    grasp_scores: Any = None,
    grasp_object: Any = None,
) -> relgraph.Scene:
    """The Scene of given boxes and their network outputs, objects in box order.

    Parameters
    ----------
    checked : CheckedBoxes
        From :func:`check_boxes`.
    relations : numpy.ndarray
        float [N, N, 3] (on, under, no_rel), as the relation head gives them.
    grasps, grasp_scores, grasp_object : array-like, optional
        float [G, 5], float [G], int [G] (index into the boxes, -1 for none).

    Returns
    -------
    relgraph.Scene
    """
    from relgraph_vision.api import _grasps_per_object

    probs = np.clip(np.asarray(relations, dtype=np.float64), 0.0, 1.0)
    probs /= np.maximum(probs.sum(axis=-1, keepdims=True), 1e-12)
    diagonal = np.arange(len(checked))
    probs[diagonal, diagonal] = (0.0, 0.0, 1.0)
    result = {}
    if grasps is not None:
        result = {"grasps": grasps, "grasp_scores": grasp_scores, "grasp_object": grasp_object}
    return relgraph.Scene.from_matrix(
        checked.labels,
        probs,
        ids=checked.ids,
        scores=checked.scores,
        boxes=checked.boxes,
        grasps=_grasps_per_object(result, np.arange(len(checked))),
    )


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
        float [H, W] metres aligned with ``image`` (NaN or 0: no reading). A model without a
        depth input (the shipped one) checks it and ignores it with a ``UserWarning``.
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
    from relgraph_vision.onnx_runtime import is_onnx_model

    if is_onnx_model(model):
        from relgraph_vision.onnx_runtime import relate_onnx

        return relate_onnx(image, checked, model, depth=depth)
    return _relate_torch(image, checked, model, device, depth)


def _relate_torch(image, checked, model, device, depth) -> relgraph.Scene:
    """``relate`` with a torch network: its heads on the given boxes, as ``RelGraphNet.forward``."""
    import torch
    from torchvision.models.detection.transform import resize_boxes

    from relgraph_vision.api import _check_resizable, _model_device, _resolve_model, _to_tensor
    from relgraph_vision.grasp_head import attach_grasps
    from relgraph_vision.io import relation_temperature, uses_depth

    net = _resolve_model(model, device)
    _check_resizable(image, net)
    reads_depth = uses_depth(net)
    _ignore_depth(depth, uses_depth=reads_depth)
    depth = depth if reads_depth else None
    target = _model_device(net)
    classes = list(net.config.classes)
    known = all(label in classes for label in checked.labels)
    was_training = net.training
    net.eval()
    temperature = net.relation_head.temperature
    net.relation_head.temperature = relation_temperature(net, "rgb" if depth is None else "rgbd")
    try:
        with torch.inference_mode():
            tensor = _to_tensor(image).to(target)
            original = tuple(tensor.shape[-2:])
            image_list, _ = net.transform([tensor])
            batch = image_list.tensors
            resized = image_list.image_sizes[0]
            features = net.backbone(batch)
            relation_map = net._relation_map(features)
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
            anchors = head.anchors(feature_size, net._stride(detector_map, batch), target)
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
        net.relation_head.temperature = temperature
        net.train(was_training)
    return relation_scene(
        checked,
        relations.float().cpu().numpy(),
        grasps.float().cpu().numpy(),
        grasp["grasp_scores"].float().cpu().numpy(),
        owner.cpu().numpy(),
    )
