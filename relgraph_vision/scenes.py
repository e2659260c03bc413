"""Network outputs to a ``relgraph.Scene``, and the checks of boxes another detector found.

Shared by the torch path (:mod:`relgraph_vision.api`, :mod:`relgraph_vision.external`) and the
torch-free one (:mod:`relgraph_vision.onnx_runtime`); nothing here imports torch.

``result_to_scene`` builds the Scene of the network's own detections, ``relation_scene`` that of
given boxes (``check_boxes``); both attach grasps with ``grasps_per_object``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

import relgraph
from relgraph import RelGraphError

__all__ = [
    "DEFAULT_LABEL",
    "BoxError",
    "CheckedBoxes",
    "check_boxes",
    "check_depth",
    "check_score_threshold",
    "grasps_per_object",
    "relation_scene",
    "result_to_scene",
    "warn_ignored_depth",
]

_RESULT_KEYS = ("boxes", "labels", "scores", "relations")


def _numpy(value: Any, dtype: Any) -> np.ndarray:
    if hasattr(value, "detach"):  # a torch tensor, possibly on a GPU
        value = (
            value.detach().float().cpu().numpy() if dtype is float else value.detach().cpu().numpy()
        )
    return np.asarray(value, dtype=np.float64 if dtype is float else dtype)


def check_score_threshold(score_threshold: float) -> None:
    """Refuse a detection score threshold outside [0, 1] with a ``ValueError`` naming it.

    Examples
    --------
    >>> check_score_threshold(0.5)
    >>> check_score_threshold(1.5)
    Traceback (most recent call last):
    ...
    ValueError: score_threshold must be in [0, 1]; got 1.5
    """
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
    check_score_threshold(score_threshold)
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
        _probabilities(relations[np.ix_(keep, keep)]),
        ids=ids,
        scores=np.clip(scores[keep], 0.0, 1.0),
        boxes=boxes[keep],
        grasps=grasps_per_object(result, keep),
        masks=masks,
    )


def _probabilities(relations: np.ndarray) -> np.ndarray:
    """[N, N, 3] relation outputs as the core's probabilities: in [0, 1], rows summing to 1,
    each object ``no_rel`` to itself."""
    # fp16 weights and float32 softmax leave sums a hair off 1; the core checks probabilities
    probs = np.clip(np.asarray(relations, dtype=np.float64), 0.0, 1.0)
    probs /= np.maximum(probs.sum(axis=-1, keepdims=True), 1e-12)
    diagonal = np.arange(len(probs))
    probs[diagonal, diagonal] = (0.0, 0.0, 1.0)
    return probs


def grasps_per_object(result: Mapping[str, Any], keep: np.ndarray) -> list[list[relgraph.Grasp]]:
    """For each kept detection, its attached grasps as ``relgraph.Grasp``, best first.

    Parameters
    ----------
    result : mapping
        Optionally ``grasps`` float [G, 5] (x, y, w, h, theta degrees), ``grasp_scores``
        float [G] (default 1) and ``grasp_object`` int [G] (index into the detections, -1 for
        none), tensors or arrays. Without ``grasps`` or ``grasp_object`` no object has a grasp.
    keep : numpy.ndarray
        int [N]: the detections the Scene holds, in its order.

    Returns
    -------
    list of list of relgraph.Grasp
        One list per kept detection. A grasp of a detection not kept, or with no owner, is
        dropped, as is a degenerate one (``w`` or ``h`` not positive, or not finite); theta is
        brought into (-90, 90].

    Raises
    ------
    ValueError
        If the grasp arrays disagree in length.

    Examples
    --------
    >>> result = {"grasps": np.array([[5, 5, 4, 2, 170.0], [1, 1, 4, 2, 0.0]]),
    ...           "grasp_scores": np.array([0.6, 0.9]), "grasp_object": np.array([1, -1])}
    >>> per_object = grasps_per_object(result, np.array([1, 0]))
    >>> [len(g) for g in per_object], per_object[0][0].theta
    ([1, 0], -10.0)
    """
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
    relgraph_vision.scenes.BoxError: boxes[0] = (10, 0, 5, 20): x2 < x1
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

    Raises
    ------
    BoxError
        If it is not [H, W] of the image, not float metres, or holds a negative or infinite
        value (:func:`relgraph_vision.images.check_depth`, raising ``BoxError``).

    Examples
    --------
    >>> check_depth(np.full((4, 6), 0.5), (4, 6, 3)).shape
    (4, 6)
    >>> check_depth(np.ones((4, 5)), (4, 6, 3))
    Traceback (most recent call last):
    ...
    relgraph_vision.scenes.BoxError: depth must be [H, W] = [4, 6] metres aligned with the image; got (4, 5)
    """
    from relgraph_vision.images import check_depth as check

    try:
        return check(depth, image_shape)
    except ValueError as err:
        raise BoxError(str(err)) from err


def warn_ignored_depth(depth: np.ndarray | None, uses_depth: bool, *, stacklevel: int = 4) -> None:
    """Warn (``UserWarning``, by default at the caller of ``relate``) that a model without a
    depth input ignores the given ``depth``; nothing when ``depth`` is None or the model uses
    it. ``stacklevel`` counts from this function, as :func:`warnings.warn`'s does."""
    if depth is not None and not uses_depth:
        warnings.warn(
            "this model takes no depth input: the depth image is checked and ignored",
            UserWarning,
            stacklevel=stacklevel,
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
    result = {}
    if grasps is not None:
        result = {"grasps": grasps, "grasp_scores": grasp_scores, "grasp_object": grasp_object}
    return relgraph.Scene.from_matrix(
        checked.labels,
        _probabilities(relations),
        ids=checked.ids,
        scores=checked.scores,
        boxes=checked.boxes,
        grasps=grasps_per_object(result, np.arange(len(checked))),
    )
