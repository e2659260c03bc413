"""Inference API: an RGB image (and optionally depth) in, a ``relgraph.Scene`` out.

``detect`` / ``detect_batch`` run the network; ``result_to_scene`` (from
:mod:`relgraph_vision.scenes`) turns one result dict into a Scene.
``load_depth`` reads a 16-bit millimetre depth PNG as metres.

``scene_text`` says a Scene in words (``relgraph-vision detect``); plans are worded by ``relgraph.format_plan``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import relgraph
from relgraph.guard import InputError, check_output_path
from relgraph_vision.forward import check_resizable, model_device, resolve_model, to_tensor
from relgraph_vision.images import ImageLike, check_depth, describe, load_depth, load_image
from relgraph_vision.scenes import check_score_threshold, result_to_scene, warn_ignored_depth

if TYPE_CHECKING:
    import torch
    from torch import nn

__all__ = [
    "detect",
    "detect_batch",
    "check_image_output",
    "load_depth",
    "load_image",
    "result_to_scene",
    "scene_text",
]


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
    given = next((d for d in depths if d is not None), None)
    # one frame deeper than this function: the caller of detect / detect_batch
    warn_ignored_depth(given, uses, stacklevel=stacklevel + 1)
    return given is not None and uses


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
    check_score_threshold(score_threshold)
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

    model = resolve_model(model, device)
    for prefix, array in zip(where, arrays, strict=True):
        try:
            check_resizable(array, model)
        except ValueError as err:
            raise ValueError(f"{prefix}{err}") from err
    from relgraph_vision.io import sensor_relations, uses_depth

    if not _ignore_unused_depth(uses_depth(model), depths):
        depths = [None] * len(arrays)
    target = model_device(model)
    classes = list(model.config.classes)
    was_training = model.training
    model.eval()
    # A RelGraphNet spends no time on relations of detections the Scene will not hold.
    options = (
        {"relation_min_score": float(score_threshold)} if isinstance(model, RelGraphNet) else {}
    )
    # Images with depth and without it run apart: each sensor has its own temperature, and may
    # have its own fusion (relation_fusion_rgb).
    out: dict[int, relgraph.Scene] = {}
    try:
        with torch.inference_mode():
            for sensor in ("rgb", "rgbd"):
                chosen = [k for k, d in enumerate(depths) if (d is not None) == (sensor == "rgbd")]
                with sensor_relations(model, sensor):
                    for start in range(0, len(chosen), batch_size):
                        part = chosen[start : start + batch_size]
                        batch = [to_tensor(arrays[k]).to(target) for k in part]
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
    check_score_threshold(score_threshold)
    depth = _check_depth(depth, image)
    from relgraph_vision.onnx_runtime import detect_onnx, is_onnx_model

    if is_onnx_model(model):  # an export: onnxruntime on the CPU, no torch
        if device is not None:
            raise ValueError(f"device={device!r}: an ONNX model runs on the CPU (onnxruntime)")
        # the depth goes to an export that reads it; detect_onnx warns for one that does not
        return detect_onnx(image, model, depth=depth, score_threshold=score_threshold)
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
