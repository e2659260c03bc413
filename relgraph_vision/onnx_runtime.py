"""Run an ONNX export of the network (``relgraph-vision export``) with onnxruntime, without PyTorch.

``detect(image, depth=..., model="model.onnx")`` and ``relate(..., model="model.onnx")`` come here;
nothing here imports torch.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

import relgraph
from relgraph_vision.images import ImageLike, check_depth, load_image
from relgraph_vision.scenes import (
    BoxError,
    CheckedBoxes,
    check_score_threshold,
    relation_scene,
    result_to_scene,
    warn_ignored_depth,
)

__all__ = [
    "ONNX_FORMAT",
    "ONNX_VERSION",
    "OnnxModel",
    "detect_onnx",
    "is_onnx_model",
    "load_onnx",
    "relate_onnx",
]

#: ``format`` of the metadata an export stores under the key ``relgraph``.
ONNX_FORMAT = "relgraph-vision-onnx"

#: The newest metadata ``version`` this runtime reads (2: the depth inputs and mask output).
ONNX_VERSION = 2

#: A score above any detection's: no detection takes a relation slot (``relate``).
_NO_DETECTIONS = 2.0


class OnnxModel:
    """An onnxruntime session of an exported network and the facts its metadata holds.

    Attributes
    ----------
    path : pathlib.Path
    classes : tuple of str
        Label ``l`` of a detection is ``classes[l - 1]``.
    height, width : int
        The one image size the graph takes.
    max_boxes : int
        Relation slots: the most boxes ``relate`` takes.
    uses_depth : bool
        Whether the graph takes a depth image (inputs ``depth`` and ``has_depth``: a model
        whose relation head reads depth, as the shipped one).
    has_masks : bool
        Whether the graph gives the detections' visible masks (output ``det_masks``: a
        model with a mask branch).
    """

    def __init__(self, path: str | os.PathLike, threads: int | None = None) -> None:
        try:
            import onnxruntime
        except ImportError as err:
            raise ImportError(
                "running an ONNX model needs onnxruntime: pip install 'relgraph[onnx]'"
            ) from err
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{os.fspath(path)}: no such ONNX model file")
        options = onnxruntime.SessionOptions()
        if threads is not None:
            options.intra_op_num_threads = int(threads)
            options.inter_op_num_threads = 1
        try:
            self.session = onnxruntime.InferenceSession(
                str(self.path), options, providers=["CPUExecutionProvider"]
            )
        except Exception as err:  # onnxruntime raises its own exception types
            raise ValueError(f"{self.path}: not a loadable ONNX model ({err})") from err
        raw = self.session.get_modelmeta().custom_metadata_map.get("relgraph")
        try:
            meta = json.loads(raw) if raw is not None else {}
        except ValueError:
            meta = {}
        if meta.get("format") != ONNX_FORMAT:
            raise ValueError(
                f"{self.path}: an ONNX model, but not a relgraph-vision export "
                "(make one with `relgraph-vision export --format onnx`)"
            )
        if int(meta.get("version", 1)) > ONNX_VERSION:
            raise ValueError(
                f"{self.path}: export format version {meta['version']}, newer than this "
                f"runtime's {ONNX_VERSION}: update relgraph, or export with this version"
            )
        self.classes = tuple(meta["classes"])
        self.height, self.width = int(meta["height"]), int(meta["width"])
        self.max_boxes = int(meta["max_boxes"])
        self.grasp_score_thresh = float(meta["grasp_score_thresh"])
        self.grasp_detections_per_img = int(meta["grasp_detections_per_img"])
        self.inputs = [i.name for i in self.session.get_inputs()]
        self.outputs = [o.name for o in self.session.get_outputs()]
        self.uses_depth = "has_depth" in self.inputs
        self.has_masks = "det_masks" in self.outputs

    def __repr__(self) -> str:
        return f"OnnxModel({os.fspath(self.path)!r}, {self.width}x{self.height})"

    def run(
        self,
        image: np.ndarray,
        boxes: np.ndarray,
        box_labels: np.ndarray,
        box_scores: np.ndarray,
        relation_min_score: float,
        depth: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """The graph's outputs by name for one uint8 [H, W, 3] image (see ``OnnxGraph``).

        ``depth`` (float [H, W] metres, 0 or NaN = no reading; None: none) goes to a graph
        that reads depth as its ``depth`` input with ``has_depth`` True; None sends zeros and
        False. A graph without a depth input is run without it (callers warn).

        Raises
        ------
        ValueError
            If ``image`` is not of the export's size, or ``depth`` is not float metres
            [H, W] of it (``relgraph.guard.InputError``, naming ``depth``).
        """
        if image.shape[:2] != (self.height, self.width):
            raise ValueError(
                f"{self.path.name} takes {self.width}x{self.height} images; got "
                f"{image.shape[1]}x{image.shape[0]}: resize the image or export for its size "
                f"(relgraph-vision export --size {image.shape[0]} {image.shape[1]})"
            )
        depth = check_depth(depth, image.shape)
        feeds = {
            "image": np.ascontiguousarray(image, dtype=np.uint8),
            "boxes": np.asarray(boxes, dtype=np.float32).reshape(-1, 4),
            "box_labels": np.asarray(box_labels, dtype=np.int64).reshape(-1),
            "box_scores": np.asarray(box_scores, dtype=np.float32).reshape(-1),
            "relation_min_score": np.asarray(relation_min_score, dtype=np.float32),
        }
        if self.uses_depth:
            feeds["depth"] = np.zeros(image.shape[:2], np.float32) if depth is None else depth
            feeds["has_depth"] = np.asarray(depth is not None)
        return dict(zip(self.outputs, self.session.run(None, feeds), strict=True))

    def grasps(self, out: dict[str, np.ndarray], owner_key: str, count: int) -> dict[str, Any]:
        """The kept grasps of ``out``: score threshold, then the greedy pass of the rotated NMS.

        ``owner_key`` names the owner output, ``count`` the number of boxes it indexes; its
        padding box (index ``count``) becomes -1, no owner.
        """
        scores = out["grasp_scores"]  # best first
        suppress = out["grasp_suppress"]
        removed = scores <= self.grasp_score_thresh
        keep = []
        for k in range(len(scores)):
            if not removed[k]:
                keep.append(k)
                removed |= suppress[k]
        keep = np.asarray(keep[: self.grasp_detections_per_img], dtype=np.int64)
        owner = out[owner_key][keep]
        return {
            "grasps": out["grasps"][keep],
            "grasp_scores": scores[keep],
            "grasp_object": np.where(owner >= count, -1, owner),
        }


_SESSIONS: dict[tuple[str, int, int | None], OnnxModel] = {}


def load_onnx(path: str | os.PathLike, threads: int | None = None) -> OnnxModel:
    """Open an exported model, once per file version (path, mtime) and thread count.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.onnx`` file of ``relgraph-vision export``.
    threads : int, optional
        onnxruntime's intra-op threads; default: its own choice (one per core).

    Returns
    -------
    OnnxModel

    Raises
    ------
    FileNotFoundError
        If there is no file at ``path``.
    ValueError
        If it is no ONNX model, or not a relgraph-vision export.
    ImportError
        If onnxruntime is not installed.
    """
    resolved = Path(path).resolve()
    mtime = resolved.stat().st_mtime_ns if resolved.exists() else -1
    key = (str(resolved), mtime, threads)
    if key not in _SESSIONS:
        _SESSIONS[key] = OnnxModel(resolved, threads)
    return _SESSIONS[key]


def is_onnx_model(model: Any) -> bool:
    """Whether ``model`` names an ONNX export: an ``OnnxModel`` or a path ending in ``.onnx``.

    Examples
    --------
    >>> is_onnx_model("model.onnx"), is_onnx_model(None), is_onnx_model("model.pt")
    (True, False, False)
    """
    if isinstance(model, OnnxModel):
        return True
    return isinstance(model, (str, os.PathLike)) and os.fspath(model).lower().endswith(".onnx")


def _session(model: OnnxModel | str | os.PathLike) -> OnnxModel:
    return model if isinstance(model, OnnxModel) else load_onnx(model)


def detect_onnx(
    image: ImageLike,
    model: OnnxModel | str | os.PathLike,
    *,
    depth: np.ndarray | None = None,
    score_threshold: float = 0.5,
) -> relgraph.Scene:
    """``detect`` through onnxruntime: the same Scene as the torch network gives.

    Parameters
    ----------
    image : str, os.PathLike or numpy.ndarray
        As ``detect`` takes it, of the export's size.
    model : OnnxModel, str or os.PathLike
    depth : numpy.ndarray, optional
        float [H, W] metres aligned with the image, 0 or NaN = no reading, as ``detect``
        takes it. A graph that reads depth (``uses_depth``) uses it and the model's "rgbd"
        relation temperature, without it the "rgb" one; any other graph checks it and
        ignores it with a ``UserWarning``.
    score_threshold : float, default 0.5

    Returns
    -------
    relgraph.Scene
        With a mask branch in the graph (``has_masks``), each object carries its visible
        ``mask``, as ``detect`` with the torch network gives it.

    Raises
    ------
    ValueError
        If the image is not of the export's size, ``depth`` is not float metres [H, W] of
        the image, or ``score_threshold`` is outside [0, 1].
    """
    check_score_threshold(score_threshold)
    image = load_image(image)
    depth = check_depth(depth, image.shape)
    net = _session(model)
    warn_ignored_depth(depth, net.uses_depth)
    none = np.zeros((0,))
    out = net.run(
        image,
        none.reshape(0, 4),
        none,
        none,
        float(score_threshold),
        depth if net.uses_depth else None,
    )
    scores = out["det_scores"]
    kept = np.flatnonzero(scores >= np.float32(score_threshold))
    d = len(scores)
    relations = np.zeros((d, d, 3), dtype=np.float32)
    relations[..., 2] = 1.0
    n = min(len(kept), net.max_boxes)
    relations[np.ix_(kept[:n], kept[:n])] = out["relations"][:n, :n]
    result = {
        "boxes": out["det_boxes"],
        "labels": out["det_labels"],
        "scores": scores,
        "relations": relations,
        **net.grasps(out, "grasp_object_det", d),
    }
    if net.has_masks:
        result["masks"] = out["det_masks"]
    return result_to_scene(result, net.classes, score_threshold)


def relate_onnx(
    image: np.ndarray,
    checked: CheckedBoxes,
    model: OnnxModel | str | os.PathLike,
    *,
    depth: np.ndarray | None = None,
) -> relgraph.Scene:
    """``relate`` through onnxruntime, for boxes already checked by ``check_boxes``.

    ``depth`` (checked by ``check_depth``) goes to a graph that reads depth, as to the torch
    network; any other graph ignores it with a ``UserWarning``.
    """
    net = _session(model)
    warn_ignored_depth(depth, net.uses_depth)
    if len(checked) > net.max_boxes:
        raise BoxError(
            f"got {len(checked)} boxes; {net.path.name} relates at most {net.max_boxes} "
            "(export with a larger --max-boxes)"
        )
    known = all(label in net.classes for label in checked.labels)
    labels = [net.classes.index(label) + 1 if known else 0 for label in checked.labels]
    out = net.run(
        image,
        checked.boxes,
        labels,
        checked.scores,
        _NO_DETECTIONS,
        depth if net.uses_depth else None,
    )
    n = len(checked)
    grasps = net.grasps(out, "grasp_object_box", n)
    return relation_scene(checked, out["relations"][:n, :n], **grasps)
