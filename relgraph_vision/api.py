"""Inference API: an RGB image (and optionally depth) in, a ``relgraph.Scene`` out.

``detect`` / ``detect_batch`` run the network; ``result_to_scene`` turns one result dict into a Scene.
``load_depth`` reads a 16-bit millimetre depth PNG as metres.

``scene_text`` / ``plan_text`` say a Scene and a Plan in words (``relgraph-vision detect``, the demo).
"""

from __future__ import annotations

import contextlib
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import relgraph
from relgraph.guard import InputError, check_output_path
from relgraph_vision.images import ImageLike, check_depth, describe, load_depth, load_image

if TYPE_CHECKING:
    import torch
    from torch import nn

__all__ = [
    "detect",
    "detect_batch",
    "check_image_output",
    "load_depth",
    "load_image",
    "plan_text",
    "result_to_scene",
    "scene_text",
]

_RESULT_KEYS = ("boxes", "labels", "scores", "relations")


def _to_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 (H, W, 3) -> float [3, H, W] in [0, 1], the network's input."""
    import torch

    return torch.from_numpy(image).permute(2, 0, 1).float().div_(255.0)


def _numpy(value: Any, dtype: Any) -> np.ndarray:
    if hasattr(value, "detach"):  # a torch tensor, possibly on a GPU
        value = (
            value.detach().float().cpu().numpy() if dtype is float else value.detach().cpu().numpy()
        )
    return np.asarray(value, dtype=np.float64 if dtype is float else dtype)


def _check_depth(depth: Any, image: np.ndarray) -> np.ndarray | None:
    """``depth`` (array, path or None) checked as float32 [H, W] metres aligned with ``image``."""
    if isinstance(depth, (str, os.PathLike)):
        depth = load_depth(depth)
    return check_depth(depth, image.shape)


def _ignore_unused_depth(
    uses: bool, depths: Sequence[np.ndarray | None], *, stacklevel: int = 4
) -> bool:
    """Whether the depth maps are used: False (with a warning) for a model that reads none.

    As ``relate``: the warning shows once per calling line (Python's default filter).
    """
    given = any(d is not None for d in depths)
    if given and not uses:
        warnings.warn(
            "this model takes no depth input: the depth image is checked and ignored",
            UserWarning,
            stacklevel=stacklevel,  # the caller of detect / detect_batch
        )
        return False
    return given


@contextlib.contextmanager
def _sensor_temperature(model: Any, sensor: str):
    """Run a block with the relation temperature ``model`` has for ``sensor``."""
    from relgraph_vision.io import relation_temperature

    head = getattr(model, "relation_head", None)
    if head is None or not hasattr(head, "temperature"):
        yield
        return
    saved = head.temperature
    head.temperature = relation_temperature(model, sensor)
    try:
        yield
    finally:
        head.temperature = saved


def _check_score_threshold(score_threshold: float) -> None:
    if not 0.0 <= float(score_threshold) <= 1.0:
        raise ValueError(f"score_threshold must be in [0, 1]; got {score_threshold!r}")


def result_to_scene(
    result: Mapping[str, Any], classes: Sequence[str], score_threshold: float = 0.5
) -> relgraph.Scene:
    """Turn one eval-mode result dict of the network into a :class:`relgraph.Scene`.

    Detections scoring below ``score_threshold`` are dropped. Objects are listed by descending
    score and get ids ``"<label>-<n>"``, numbered per label from 0 in that order (the most
    confident tape is ``"tape-0"``). Each object carries its box, score and the grasps attached
    to it (best first); every pair of objects gets its (on, under, no_rel) probabilities.

    Parameters
    ----------
    result : mapping
        Tensors or arrays, coordinates in input-image pixels: ``boxes`` float [K, 4]
        (x1, y1, x2, y2), ``labels`` int [K] (1-based into ``classes``), ``scores`` float [K],
        ``relations`` float [K, K, 3] ((on, under, no_rel) of "i ... j", mirrored), and
        optionally ``grasps`` float [G, 5] (x, y, w, h, theta degrees), ``grasp_scores``
        float [G], ``grasp_object`` int [G] (index into the K detections, -1 for none),
        ``masks`` float [K, 1, H, W] (a mask branch's visible-mask probabilities; each kept
        object's ``mask`` is its pixels at >= 0.5, as a ``relgraph.Mask``).
    classes : sequence of str
        Class names; label ``l`` is ``classes[l - 1]``.
    score_threshold : float, default 0.5
        Minimum detection score kept, in [0, 1].

    Returns
    -------
    relgraph.Scene

    Raises
    ------
    ValueError
        If a key is missing, shapes disagree, a label is outside ``classes`` or
        ``score_threshold`` is outside [0, 1].

    Examples
    --------
    >>> result = {
    ...     "boxes": np.array([[0, 0, 50, 40], [10, 20, 90, 60], [200, 0, 220, 9]], float),
    ...     "labels": np.array([1, 2, 2]), "scores": np.array([0.9, 0.8, 0.2]),
    ...     "relations": np.tile([0.0, 0.0, 1.0], (3, 3, 1)),
    ...     "grasps": np.array([[25, 20, 30, 10, 0.0]]), "grasp_scores": np.array([0.7]),
    ...     "grasp_object": np.array([0]),
    ... }
    >>> result["relations"][0, 1] = [0.8, 0.1, 0.1]  # box on tape
    >>> result["relations"][1, 0] = [0.1, 0.8, 0.1]
    >>> scene = result_to_scene(result, ["box", "tape"])
    >>> scene.ids
    ('box-0', 'tape-0')
    >>> len(scene.get("box-0").grasps)
    1
    >>> [round(float(p), 2) for p in scene.to_matrix()[0, 1]]
    [0.8, 0.1, 0.1]
    """
    _check_score_threshold(score_threshold)
    missing = [k for k in _RESULT_KEYS if k not in result]
    if missing:
        raise ValueError(
            f"result dict lacks {', '.join(missing)}; it has {', '.join(map(str, result)) or 'no keys'}"
        )
    boxes = _numpy(result["boxes"], float).reshape(-1, 4)
    labels = _numpy(result["labels"], np.int64).reshape(-1)
    scores = _numpy(result["scores"], float).reshape(-1)
    k = len(labels)
    relations = _numpy(result["relations"], float)
    if len(boxes) != k or len(scores) != k or relations.shape != (k, k, 3):
        raise ValueError(
            f"result shapes disagree: boxes {boxes.shape}, labels {labels.shape}, "
            f"scores {scores.shape}, relations {relations.shape} (want [K, 4], [K], [K], [K, K, 3])"
        )
    bad = labels[(labels < 1) | (labels > len(classes))]
    if bad.size:
        raise ValueError(
            f"result label {int(bad[0])} is outside the {len(classes)} classes (labels are 1-based)"
        )

    keep = np.flatnonzero(scores >= score_threshold)
    keep = keep[np.argsort(-scores[keep], kind="stable")]
    names = [str(classes[label - 1]) for label in labels[keep]]
    counts: dict[str, int] = {}
    ids = []
    for name in names:
        ids.append(f"{name}-{counts.get(name, 0)}")
        counts[name] = counts.get(name, 0) + 1

    probs = relations[np.ix_(keep, keep)]
    # fp16 weights and float32 softmax leave sums a hair off 1; the core checks probabilities
    probs = np.clip(probs, 0.0, 1.0)
    probs /= np.maximum(probs.sum(axis=-1, keepdims=True), 1e-12)
    diagonal = np.arange(len(keep))
    probs[diagonal, diagonal] = (0.0, 0.0, 1.0)

    masks = None
    if "masks" in result:  # a mask branch's [K, 1, H, W] probabilities: pixels at >= 0.5
        probabilities = _numpy(result["masks"], float)
        if probabilities.ndim != 4 or len(probabilities) != k:
            raise ValueError(
                f"result masks have shape {probabilities.shape}, expected [K, 1, H, W] for "
                f"K = {k} detections"
            )
        masks = [relgraph.Mask.from_array(probabilities[i, 0] >= 0.5) for i in keep]
    return relgraph.Scene.from_matrix(
        names,
        probs,
        ids=ids,
        scores=np.clip(scores[keep], 0.0, 1.0),
        boxes=boxes[keep],
        grasps=_grasps_per_object(result, keep),
        masks=masks,
    )


def _grasps_per_object(result: Mapping[str, Any], keep: np.ndarray) -> list[list[relgraph.Grasp]]:
    """For each kept detection, its attached grasps as ``relgraph.Grasp``, best first."""
    per_object: list[list[relgraph.Grasp]] = [[] for _ in keep]
    if "grasps" not in result or "grasp_object" not in result:
        return per_object
    grasps = _numpy(result["grasps"], float).reshape(-1, 5)
    owner = _numpy(result["grasp_object"], np.int64).reshape(-1)
    g = len(grasps)
    gscores = (
        _numpy(result["grasp_scores"], float).reshape(-1)
        if "grasp_scores" in result
        else np.ones(g)
    )
    if len(owner) != g or len(gscores) != g:
        raise ValueError(
            f"result grasp shapes disagree: grasps {grasps.shape}, grasp_object {owner.shape}, "
            f"grasp_scores {gscores.shape}"
        )
    slot = {int(det): n for n, det in enumerate(keep)}
    for index in np.argsort(-gscores, kind="stable"):
        n = slot.get(int(owner[index]))
        if n is None:  # attached to no object, or to a detection below the threshold
            continue
        x, y, w, h, theta = (float(v) for v in grasps[index])
        if not (w > 0 and h > 0 and math.isfinite(x + y + w + h + theta)):
            continue  # a degenerate decode is no grasp a robot can execute
        theta -= 180.0 * math.ceil((theta - 90.0) / 180.0)  # into (-90, 90]; symmetric mod 180
        per_object[n].append(
            relgraph.Grasp(
                x=x, y=y, w=w, h=h, theta=theta, score=float(np.clip(gscores[index], 0, 1))
            )
        )
    return per_object


def _resolve_model(model: nn.Module | None, device: str | torch.device | None) -> nn.Module:
    from relgraph_vision.device import check_device

    # Checked before anything moves: model.to("meta") would throw the weights away.
    checked = None if device is None else check_device(device)
    if model is None:
        from relgraph_vision.io import load_model

        return _default_model(str(checked or "cpu"), load_model)
    if not hasattr(model, "config") or not callable(model):
        raise TypeError(
            "model must be a relgraph_vision network (as build_model or load_model return); "
            f"got {describe(model)}"
        )
    if checked is not None:
        model.to(checked)
    return model


def _check_resizable(image: np.ndarray, model: nn.Module) -> None:
    """Refuse an image so elongated that the model's resize would make it 0 pixels wide or tall.

    The network's transform scales the short side to ``min_size`` unless the long side would
    then pass ``max_size``; a 10000 x 10 image at ``max_size`` 1000 would be 1 x 0 pixels.
    """
    transform = getattr(model, "transform", None)
    min_size, max_size = getattr(transform, "min_size", None), getattr(transform, "max_size", None)
    if min_size is None or max_size is None:
        return  # another transform: it knows its own limits
    target = min(min_size) if isinstance(min_size, (tuple, list)) else min_size
    h, w = image.shape[:2]
    short, long = min(h, w), max(h, w)
    # As torchvision's GeneralizedRCNNTransform: a float32 scale, then floor(side * scale).
    scale = min(np.float32(target) / np.float32(short), np.float32(max_size) / np.float32(long))
    if math.floor(short * float(scale)) < 1:
        raise ValueError(
            f"image of {w}x{h} pixels is too elongated for this model: resized to at most "
            f"{max_size} pixels on its long side it would be under 1 pixel on its short side; "
            f"crop or pad it to an aspect ratio below {max_size}:1"
        )


_DEFAULT_CACHE: dict[tuple[str, str, int], nn.Module] = {}


def _default_model(device: str, load_model: Any) -> nn.Module:
    """The default model on ``device``, loaded once per file version (path and mtime)."""
    from relgraph_vision import io

    path = Path(io.DEFAULT_MODEL_PATH)
    key = (str(path), device, path.stat().st_mtime_ns if path.exists() else -1)
    if key not in _DEFAULT_CACHE:
        _DEFAULT_CACHE.clear()
        _DEFAULT_CACHE[key] = load_model(None, device=device)
    return _DEFAULT_CACHE[key]


def _model_device(model: nn.Module) -> torch.device:
    import torch

    for tensor in model.parameters():
        return tensor.device
    return torch.device("cpu")


def detect_batch(
    images: Sequence[ImageLike],
    model: nn.Module | None = None,
    *,
    depths: Sequence[Any] | None = None,
    score_threshold: float = 0.5,
    device: str | torch.device | None = None,
    batch_size: int = 4,
) -> list[relgraph.Scene]:
    """Run :func:`detect` on several images, ``batch_size`` per forward pass.

    Parameters
    ----------
    images : sequence of str, os.PathLike or numpy.ndarray
        Each as :func:`detect` accepts; sizes may differ.
    model, score_threshold, device
        As :func:`detect`.
    depths : sequence, optional
        One depth image per image, each as :func:`detect`'s ``depth`` (None for an image
        without). Images with depth use the model's ``rgbd`` temperature, the others its
        ``rgb`` one.
    batch_size : int, default 4
        Images per forward pass.

    Returns
    -------
    list of relgraph.Scene
        One per image, in order.

    Raises
    ------
    TypeError, ValueError, OSError
        As :func:`detect`; the message starts with the index of the offending image.

    Examples
    --------
    >>> from relgraph_vision import ModelConfig, build_model
    >>> model = build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=64))
    >>> scenes = detect_batch([np.zeros((64, 64, 3), np.uint8)] * 2, model)
    >>> len(scenes)
    2
    """
    if isinstance(images, (str, os.PathLike, np.ndarray)):
        raise TypeError(
            f"detect_batch takes a sequence of images; got {describe(images)} (use detect for one)"
        )
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be at least 1; got {batch_size!r}")
    _check_score_threshold(score_threshold)
    if depths is not None and (
        isinstance(depths, (str, os.PathLike, np.ndarray)) or len(depths) != len(images)
    ):
        raise ValueError(
            f"depths must be a sequence of one depth image (or None) per image: "
            f"{len(images)} images, depths {describe(depths)}"
        )
    arrays, depth_arrays = [], []
    for index, image in enumerate(images):
        try:
            arrays.append(load_image(image))
            depth_arrays.append(None if depths is None else _check_depth(depths[index], arrays[-1]))
        except (TypeError, ValueError, OSError) as err:
            raise type(err)(f"images[{index}]: {err}") from err
    where = [f"images[{index}]: " for index in range(len(arrays))]
    return _detect_arrays(
        arrays, depth_arrays, where, model, score_threshold, device, int(batch_size)
    )


def _detect_arrays(
    arrays: list[np.ndarray],
    depths: list[np.ndarray | None],
    where: list[str],
    model: nn.Module | None,
    score_threshold: float,
    device: str | torch.device | None,
    batch_size: int,
) -> list[relgraph.Scene]:
    """Scenes of the loaded ``arrays``; a bad image's message starts with its ``where``."""
    import torch

    from relgraph_vision.model import RelGraphNet

    model = _resolve_model(model, device)
    for prefix, array in zip(where, arrays, strict=True):
        try:
            _check_resizable(array, model)
        except ValueError as err:
            raise ValueError(f"{prefix}{err}") from err
    from relgraph_vision.io import uses_depth

    if not _ignore_unused_depth(uses_depth(model), depths):
        depths = [None] * len(arrays)
    target = _model_device(model)
    classes = list(model.config.classes)
    was_training = model.training
    model.eval()
    # A RelGraphNet spends no time on relations of detections the Scene will not hold.
    options = (
        {"relation_min_score": float(score_threshold)} if isinstance(model, RelGraphNet) else {}
    )
    # Images with depth and without it run apart: each sensor has its own temperature.
    out: dict[int, relgraph.Scene] = {}
    try:
        with torch.inference_mode():
            for sensor in ("rgb", "rgbd"):
                chosen = [k for k, d in enumerate(depths) if (d is not None) == (sensor == "rgbd")]
                with _sensor_temperature(model, sensor):
                    for start in range(0, len(chosen), batch_size):
                        part = chosen[start : start + batch_size]
                        batch = [_to_tensor(arrays[k]).to(target) for k in part]
                        extra = {}
                        if sensor == "rgbd":
                            extra["depths"] = [_depth_tensor(depths[k]).to(target) for k in part]
                        for k, result in zip(part, model(batch, **options, **extra), strict=True):
                            out[k] = result_to_scene(result, classes, score_threshold)
    finally:
        model.train(was_training)
    return [out[k] for k in range(len(arrays))]


def _depth_tensor(depth: np.ndarray) -> torch.Tensor:
    """float32 [H, W] metres (NaN = no reading) -> [1, H, W] with 0 for no reading."""
    import torch

    return torch.from_numpy(np.nan_to_num(depth, nan=0.0).astype(np.float32))[None]


def detect(
    image: ImageLike,
    model: nn.Module | None = None,
    *,
    depth: Any = None,
    score_threshold: float = 0.5,
    device: str | torch.device | None = None,
) -> relgraph.Scene:
    """Detect objects, their grasps and their pairwise relations in one RGB (or RGB-D) image.

    Parameters
    ----------
    image : str, os.PathLike or numpy.ndarray
        A path to an image file (read with OpenCV, converted to RGB), or a uint8 array
        (H, W, 3) in RGB order; grayscale (H, W) / (H, W, 1) and RGBA (H, W, 4) are converted.
    model : RelGraphNet, str or os.PathLike, optional
        The network (``load_model(...)`` or ``build_model(...)``). Default: the shipped default
        model, loaded once and cached. A path ending in ``.onnx`` (``relgraph-vision
        export``) or an ``onnx_runtime.OnnxModel`` runs through onnxruntime on the CPU
        without importing torch; the image must then be of the export's size.
    depth : numpy.ndarray, str or os.PathLike, optional
        Depth aligned with the image, pixel for pixel: float [H, W] metres along the optical
        axis, 0 or NaN where there is no reading; or the path of a 16-bit millimetre PNG
        (:func:`load_depth`). A model whose relation head reads depth (``relation_input=
        "masks+depth"``, default model v4) uses it and its ``rgbd`` temperature; any other
        model checks it and ignores it with a ``UserWarning``.
    score_threshold : float, default 0.5
        Detections scoring below it are dropped.
    device : str or torch.device, optional
        Where to run. Default: where ``model`` is (CPU for the default model). A given
        ``model`` is moved there. Not for an ONNX model.

    Returns
    -------
    relgraph.Scene
        Objects with unique ids (``"tape-0"``), labels, scores, boxes (x1, y1, x2, y2 pixels)
        and grasps, and (on, under, no_rel) probabilities for every pair, ready for
        ``relgraph.plan``.

    Raises
    ------
    TypeError
        If ``image`` is neither a path nor a uint8 array, or ``model`` is not a network.
    ValueError
        If the array is empty or wrongly shaped, too elongated for the model's resize (its
        short side would shrink below one pixel, e.g. 10000 x 10), ``score_threshold`` is
        outside [0, 1], or ``device`` is no device this machine has (``"bogus"``, ``"meta"``,
        ``"cuda:7"`` on a machine without it); ``model`` is not moved then. Also if
        ``depth`` is not [H, W] of the image, not float metres (integers, or values above
        20 that look like millimetres) or holds a negative or infinite value
        (``relgraph.guard.InputError``).
    OSError
        If the file is missing or unreadable (``FileNotFoundError`` when missing).
    relgraph_vision.ModelFileError
        If ``model`` is None and no default model is installed.

    Examples
    --------
    >>> import relgraph
    >>> from relgraph_vision import ModelConfig, build_model
    >>> model = build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=64))
    >>> scene = detect(np.zeros((64, 80, 3), np.uint8), model)
    >>> isinstance(relgraph.plan(scene), relgraph.Plan)
    True
    """
    image = load_image(image)
    _check_score_threshold(score_threshold)
    depth = _check_depth(depth, image)
    from relgraph_vision.onnx_runtime import detect_onnx, is_onnx_model

    if is_onnx_model(model):  # an export: onnxruntime on the CPU, no torch
        if device is not None:
            raise ValueError(f"device={device!r}: an ONNX model runs on the CPU (onnxruntime)")
        _ignore_unused_depth(False, [depth], stacklevel=3)  # the export reads no depth
        return detect_onnx(image, model, score_threshold=score_threshold)
    return _detect_arrays([image], [depth], [""], model, score_threshold, device, 1)[0]


# ---------------------------------------------------------------------------------------------
# Text and files for people: what `relgraph-vision detect` prints and writes


def check_image_output(path: str | os.PathLike, option: str) -> Path:
    """Check, before any work, that an image can be written at ``path``; ``option`` names it.

    The extension must be one OpenCV has a writer for (``.png``, ``.jpg``, ``.bmp``, ...) and
    the folder must exist and be writable.

    Raises
    ------
    relgraph.guard.InputError
        A ``ValueError`` whose one-line message starts with ``option`` and the path.

    Examples
    --------
    >>> check_image_output("annotated.png", "--out").name
    'annotated.png'
    >>> check_image_output("annotated.svg", "--out")
    Traceback (most recent call last):
    ...
    relgraph.guard.InputError: --out annotated.svg: OpenCV has no writer for '.svg' files; use .png or .jpg
    """
    import cv2

    out = check_output_path(path, option)
    if not out.suffix or not cv2.haveImageWriter(str(out)):
        what = f"{out.suffix!r} files" if out.suffix else "a name without an extension"
        raise InputError(
            f"{option} {os.fspath(path)}: OpenCV has no writer for {what}; use .png or .jpg"
        )
    return out


def _relations_text(scene: relgraph.Scene, minimum: float = 0.5) -> list[str]:
    """Likely on-relations of ``scene`` as lines "'a' on 'b' (p = 0.86)"."""
    matrix = scene.to_matrix()
    ids = scene.ids
    lines = []
    for i in range(len(ids)):
        for j in range(len(ids)):
            p_on = matrix[i, j, 0]
            if i != j and p_on >= minimum and p_on == matrix[i, j].max():
                lines.append(f"{ids[i]} on {ids[j]} (p = {p_on:.2f})")
    return lines


def scene_text(scene: relgraph.Scene) -> str:
    """A human-readable listing of a detected scene: objects, grasps, likely relations.

    Examples
    --------
    >>> scene = relgraph.Scene.from_matrix(["box"], np.array([[[0, 0, 1.0]]]), ids=["box-0"])
    >>> print(scene_text(scene))
    1 object:
      box-0  box  score 1.00
    """
    objects = scene.objects
    lines = [f"{len(objects)} object{'s' if len(objects) != 1 else ''}:"]
    width = max((len(o.id) for o in objects), default=0)
    for obj in objects:
        line = f"  {obj.id:<{width}}  {obj.label}  score {obj.score:.2f}"
        if obj.bbox is not None:
            line += "  box (" + ", ".join(f"{c:.0f}" for c in obj.bbox) + ")"
        if obj.grasps:
            line += f"  {len(obj.grasps)} grasp{'s' if len(obj.grasps) != 1 else ''}"
        lines.append(line)
    relations = _relations_text(scene)
    if relations:
        lines.append("relations:")
        lines.extend(f"  {r}" for r in relations)
    return "\n".join(lines)


def plan_text(plan: relgraph.Plan, *, one_line: bool = False) -> str:
    """A human-readable pick order: numbered steps with risks, then repairs.

    With ``one_line`` only the order: labels joined by arrows, each with its risk, the steps a
    success floor added marked (the demo's sentences use it).

    Examples
    --------
    >>> scene = relgraph.Scene.from_matrix(["box"], np.array([[[0, 0, 1.0]]]), ids=["box-0"])
    >>> print(plan_text(relgraph.plan(scene, target="box-0")))
    plan for box-0 (success probability 1.00):
      1. pick box-0 (box)  risk 0.00
    >>> plan_text(relgraph.plan(scene, target="box-0"), one_line=True)
    'box (risk 0.00)'
    """
    if one_line:
        added = ", added for the floor"
        return " -> ".join(
            f"{s.label} (risk {s.risk:.2f}{added if s.added else ''})" for s in plan.steps
        )
    head = f"plan for {plan.target}" if plan.target is not None else "pick order"
    lines = [f"{head} (success probability {plan.success_probability:.2f}):"]
    for number, step in enumerate(plan.steps, 1):
        line = f"  {number}. pick {step.object_id} ({step.label})  risk {step.risk:.2f}"
        if step.blocked_by:
            line += "  blocked by " + ", ".join(step.blocked_by)
        lines.append(line)
    if plan.repairs:
        lines.append("repairs (relations dropped to make the scene consistent):")
        lines.extend(f"  {repair}" for repair in plan.repairs)
    return "\n".join(lines)
