"""Synthetic tabletop scenes in the VMRD layout: stacked household objects with exact ground truth.

Rendered with numpy and OpenCV; boxes, relations and grasps come from the drawing order and masks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from relgraph_vision.datasets._shapes import NOMINAL_SIZE, SHAPES, Shape, paint_shape, rasterise
from relgraph_vision.datasets.records import ImageRecord
from relgraph_vision.datasets.tabletop import (
    MAX_OCCLUSION,
    SIZE_RANGE,
    SYNTHETIC_CLASSES,
    check_class,
    check_size,
    exact_grasps,
    grasps_from_mask,
    scene_rng,
    table_background,
)
from relgraph_vision.datasets.writer import SceneFiles, write_dataset

__all__ = [
    "GENERATOR_VERSION",
    "MAX_OCCLUSION",
    "SIZE_RANGE",
    "SYNTHETIC_CLASSES",
    "Placed",
    "flat_scene",
    "generate_scene",
    "generate_synthetic",
    "layout",
    "layout_record",
    "paint_layout",
    "render_scene",
]

#: Bumped whenever the same seed would draw different files; written to ``synthetic.json``.
GENERATOR_VERSION = "1.0"

_STACK_SCENES = 0.85  # share of scenes that try to stack
_STACK_OBJECT = 0.7  # in those, chance that an object is put onto another one
_TRIES = 30


@dataclass
class Placed:
    label: str
    shape: Shape
    cx: float
    cy: float
    angle: float
    y0: int
    x0: int
    mask: np.ndarray  # bool, the whole object, cropped at (y0, x0)
    area: int
    level: int = 0  # 0 on the table, 1 + the highest support otherwise


def _contact(a: int, b: int, scale: float) -> float:
    """Smallest overlap counted as touching; thinner slivers are redrawn, not labelled."""
    return max(12.0 * scale, 0.03 * min(a, b))


def _try_place(
    rng: np.random.Generator,
    label: str,
    shape: Shape,
    placed: list[Placed],
    visible: list[np.ndarray],
    size: tuple[int, int],
    target: int | None,
    scale: float,
):
    """Try one pose; return (placed object, supports) or None when the pose is rejected."""
    height, width = size
    angle = rng.uniform(-180, 180)
    if target is None:
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
    else:
        vis = visible[target]
        ys, xs = np.nonzero(vis)
        if len(xs) == 0:
            return None
        k = rng.integers(len(xs))
        reach = math.sqrt(placed[target].area) * 0.5
        cx, cy = xs[k] + rng.normal(0, reach), ys[k] + rng.normal(0, reach)
    raster = rasterise(shape, cx, cy, angle, height, width)
    if raster is None:
        return None
    y0, x0, mask = raster
    area = int(mask.sum())
    if area < 20 * scale:
        return None
    h, w = mask.shape
    supports = []
    for j, other in enumerate(placed):
        inter = int(np.count_nonzero(visible[j][y0 : y0 + h, x0 : x0 + w] & mask))
        if inter == 0:
            continue
        if inter < _contact(area, other.area, scale):
            return None
        remaining = int(np.count_nonzero(visible[j])) - inter
        if 1.0 - remaining / other.area > MAX_OCCLUSION:
            return None
        supports.append(j)
    if target is None and supports:
        return None
    if target is not None and target not in supports:
        return None
    level = 1 + max((placed[j].level for j in supports), default=-1)
    obj = Placed(label, shape, cx, cy, angle, y0, x0, mask, area, level)
    return obj, supports


def layout(
    rng: np.random.Generator,
    size: tuple[int, int],
    require_under: str | None,
    n: int | None = None,
):
    """Choose classes and poses: returns placed objects, visible masks and on-pairs.

    ``n`` objects are tried (default: 2 to 5, drawn); one with no room is left out.
    """
    height, width = size
    short = min(height, width)
    scale = (short / 320.0) ** 2
    n = int(rng.integers(2, 6)) if n is None else int(n)
    labels = [str(c) for c in rng.choice(SYNTHETIC_CLASSES, size=n, replace=False)]
    if n > 2 and rng.random() < 0.15:  # VMRD scenes sometimes hold two of a kind
        labels[-1] = labels[0]
    if require_under is not None and require_under not in labels:
        labels[0] = require_under
    sizes = {i: NOMINAL_SIZE[lab] * short * rng.uniform(0.6, 1.4) for i, lab in enumerate(labels)}
    # Larger objects go down first (with some shuffling): stacks then look physically plausible.
    order = sorted(range(n), key=lambda i: -(sizes[i] ** 2) * rng.uniform(0.5, 1.5))
    if require_under is not None:
        order.remove(labels.index(require_under))
        order.insert(0, labels.index(require_under))
    stacking = require_under is not None or rng.random() < _STACK_SCENES
    placed: list[Placed] = []
    visible: list[np.ndarray] = []
    on_pairs: list[tuple[int, int]] = []
    for rank, i in enumerate(order):
        shape = SHAPES[labels[i]](rng, sizes[i])
        want_stack = (
            bool(placed)
            and stacking
            and ((require_under is not None and rank == 1) or rng.random() < _STACK_OBJECT)
        )
        result = None
        for attempt in range(2 * _TRIES):
            stack = want_stack if attempt < _TRIES else not want_stack
            if stack and not placed:
                continue
            target = None
            if stack:
                target = (
                    0 if require_under is not None and rank == 1 else int(rng.integers(len(placed)))
                )
            result = _try_place(rng, labels[i], shape, placed, visible, size, target, scale)
            if result is not None:
                break
        if result is None:
            continue  # no room for this object: the scene holds one fewer
        obj, supports = result
        k = len(placed)
        h, w = obj.mask.shape
        for j in supports:
            visible[j][obj.y0 : obj.y0 + h, obj.x0 : obj.x0 + w] &= ~obj.mask
            on_pairs.append((k, j))
        full = np.zeros(size, bool)
        full[obj.y0 : obj.y0 + h, obj.x0 : obj.x0 + w] = obj.mask
        placed.append(obj)
        visible.append(full)
    return placed, visible, on_pairs


def paint_layout(
    rng: np.random.Generator,
    placed: list[Placed],
    size: tuple[int, int],
    hidden: frozenset[int] = frozenset(),
) -> np.ndarray:
    """Background, then each object bottom-up with its shadow, then sensor noise and blur.

    Objects whose index is in ``hidden`` are left out (picked ones, in the flat world); their
    random draws are still made, so from the same ``rng`` state the table, the light and every
    other object look exactly as they did with them.
    """
    height, width = size
    image = table_background(rng, height, width)
    t = rng.uniform(0, 2 * np.pi)
    light = np.array([np.cos(t), np.sin(t)], np.float32)
    strength = rng.uniform(0.25, 0.5)
    unit = min(height, width) / 320.0
    for k, obj in enumerate(placed):
        h, w = obj.mask.shape
        if k in hidden:
            paint_shape(rng, obj.shape, obj.cx, obj.cy, obj.angle, obj.y0, obj.x0, (h, w), light)
            continue
        # Shadow: the mask pushed away from the light, blurred; higher objects cast it further.
        offset = (2.0 + 3.0 * obj.level) * unit
        dx, dy = int(round(-light[0] * offset)), int(round(-light[1] * offset))
        pad = int(math.ceil(offset + 6 * unit)) + 2
        sy0, sx0 = max(0, obj.y0 + dy - pad), max(0, obj.x0 + dx - pad)
        sy1, sx1 = min(height, obj.y0 + dy + h + pad), min(width, obj.x0 + dx + w + pad)
        if sy1 > sy0 and sx1 > sx0:
            shadow = np.zeros((sy1 - sy0, sx1 - sx0), np.float32)
            ty, tx = obj.y0 + dy - sy0, obj.x0 + dx - sx0
            ys0, xs0 = max(0, -ty), max(0, -tx)
            ys1, xs1 = min(h, shadow.shape[0] - ty), min(w, shadow.shape[1] - tx)
            shadow[ty + ys0 : ty + ys1, tx + xs0 : tx + xs1] = obj.mask[ys0:ys1, xs0:xs1]
            sigma = (1.5 + 1.5 * obj.level) * unit + 0.5
            shadow = cv2.GaussianBlur(shadow, (0, 0), sigma)
            image[sy0:sy1, sx0:sx1] *= (1.0 - strength * shadow)[..., None]
        patch = paint_shape(
            rng, obj.shape, obj.cx, obj.cy, obj.angle, obj.y0, obj.x0, (h, w), light
        )
        region = image[obj.y0 : obj.y0 + h, obj.x0 : obj.x0 + w]
        region[obj.mask] = patch[obj.mask]
    if rng.random() < 0.6:
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.4, 1.1))
    image += rng.standard_normal(image.shape, dtype=np.float32) * rng.uniform(1.0, 5.0)
    return np.clip(image, 0, 255).astype(np.uint8)


def _scene(
    rng: np.random.Generator, size: tuple[int, int], require_under: str | None, image_id: str
) -> tuple[np.ndarray, ImageRecord]:
    check_class(require_under)
    for _ in range(50):
        placed, visible, on_pairs = layout(rng, size, require_under)
        if len(placed) >= 2 and (
            require_under is None or any(placed[j].label == require_under for _, j in on_pairs)
        ):
            break
    image = paint_layout(rng, placed, size)
    return image, layout_record(rng, placed, visible, on_pairs, size, image_id)


def layout_record(
    rng: np.random.Generator,
    placed: list[Placed],
    visible: list[np.ndarray],
    on_pairs: list[tuple[int, int]],
    size: tuple[int, int],
    image_id: str,
    indices: Sequence[int] | None = None,
) -> ImageRecord:
    """The ground truth of a layout: boxes of the visible masks, grasps, on-pairs.

    ``indices`` (1-based, default ``1..N``) name the objects; the flat world passes the
    original ones of the objects still on the table, so ids stay stable as objects go.
    """
    boxes, grasps, owners = [], [], []
    for k, vis in enumerate(visible):
        rows, cols = np.flatnonzero(vis.any(axis=1)), np.flatnonzero(vis.any(axis=0))
        boxes.append([cols[0], rows[0], cols[-1], rows[-1]])
        for g in grasps_from_mask(rng, vis):
            grasps.append(g)
            owners.append(k)
    g, corners = exact_grasps(grasps)
    return ImageRecord(
        image_id=image_id,
        width=size[1],
        height=size[0],
        indices=tuple(range(1, len(placed) + 1)) if indices is None else tuple(indices),
        names=tuple(o.label for o in placed),
        boxes=np.asarray(boxes, np.float32).reshape(-1, 4),
        on_pairs=tuple(sorted(on_pairs)),
        grasps=g,
        grasp_object=np.asarray(owners, np.int64),
        grasp_corners=corners,
        difficult=(False,) * len(placed),
    )


def generate_scene(
    rng: np.random.Generator, *, size: int | Sequence[int] = 320, require_under: str | None = None
):
    """Render one synthetic scene from a random generator.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of every random choice; the same state gives the same scene.
    size : int or (int, int)
        Image size, square or ``(height, width)``, each 64 to 4096 (``SIZE_RANGE``).
    require_under : str, optional
        A class (e.g. ``"tape"``) that must lie under at least one other object.

    Returns
    -------
    image : numpy.ndarray
        uint8 [H, W, 3], RGB.
    scene : relgraph.Scene
        Ground truth: ids ``"1".."N"`` in drawing order (bottom first), boxes of the visible
        parts, grasps, and an ``on`` record for every object resting on another.

    Examples
    --------
    >>> image, scene = generate_scene(np.random.default_rng(3), size=96, require_under="tape")
    >>> image.shape, "tape" in [o.label for o in scene.objects]
    ((96, 96, 3), True)
    """
    image, record = _scene(rng, check_size(size), require_under, "000000")
    return image, record.to_scene()


def render_scene(
    seed: int,
    *,
    index: int = 0,
    size: int | Sequence[int] = 320,
    require_under: str | None = None,
):
    """Render scene ``index`` of seed ``seed`` in memory (no files).

    Without ``require_under`` this is the scene ``generate_synthetic(..., seed=seed)`` writes as
    image ``index`` (before JPEG compression).

    Parameters
    ----------
    seed, index : int
        Seed of the dataset and position of the scene in it.
    size : int or (int, int)
        Image size, square or ``(height, width)``.
    require_under : str, optional
        A class that must lie under at least one other object (the demo uses ``"tape"``).

    Returns
    -------
    image : numpy.ndarray
        uint8 [H, W, 3], RGB.
    scene : relgraph.Scene
        Its ground truth, as :meth:`VMRD.scene` reads it back from the files.

    Examples
    --------
    >>> image, scene = render_scene(0, size=96)
    >>> 2 <= len(scene.objects) <= 5
    True
    """
    image, record = _scene(scene_rng(seed, index), check_size(size), require_under, "000000")
    return image, record.to_scene()


def flat_scene(seed: int, index: int, size: tuple[int, int], image_id: str) -> SceneFiles:
    """Image ``index`` of flat dataset ``seed`` as :func:`generate_synthetic` writes it.

    Examples
    --------
    >>> files = flat_scene(0, 1, (64, 64), "000001")
    >>> files.image.shape, files.record.image_id, files.depth is None
    ((64, 64, 3), '000001', True)
    """
    image, record = _scene(scene_rng(seed, index), size, None, image_id)
    return SceneFiles(image, record)


def generate_synthetic(
    out: str | Path,
    n: int,
    seed: int = 0,
    *,
    size: int | Sequence[int] = 320,
    test_fraction: float = 0.1,
    jobs: int = 1,
    progress: bool = True,
    replace: bool = False,
) -> Path:
    """Write ``n`` flat synthetic scenes under ``out`` in the VMRD layout.

    Scene ``i`` is drawn from a generator seeded with ``(seed, i)``, so the same arguments give
    byte-identical files whatever ``jobs`` is. The last ``round(n * test_fraction)`` images form
    the ``test`` split (at least one when ``test_fraction > 0`` and ``n > 1``), the others
    ``trainval``. ``synthetic.json`` records the generator version, arguments and counts.
    PyBullet datasets are written by :func:`relgraph_vision.sim.generate_physics`.

    Parameters
    ----------
    out : str or pathlib.Path
        Dataset folder: missing or empty, written whole or not at all.
    n : int
        Number of scenes, at least 1.
    seed : int
        Non-negative seed of the dataset.
    size : int or (int, int)
        Image size, square or ``(height, width)``, each 64 to 4096 (``SIZE_RANGE``).
    test_fraction : float
        Share of scenes in the test split, in [0, 1).
    jobs : int
        Worker processes (1 = this process).
    progress : bool
        Show a tqdm progress bar.
    replace : bool, default False
        Replace a synthetic dataset already in ``out`` (``synth --force``); see
        :func:`relgraph_vision.datasets.writer.write_dataset`.

    Returns
    -------
    pathlib.Path
        ``out``, ready for :class:`VMRD`.

    Examples
    --------
    >>> import tempfile
    >>> root = generate_synthetic(tempfile.mkdtemp(), 3, seed=1, size=96, progress=False)
    >>> sorted(p.name for p in root.iterdir())
    ['Annotations', 'Grasps', 'ImageSets', 'JPEGImages', 'synthetic.json']
    """
    meta = {
        "generator": "relgraph_vision.datasets.synthetic",
        "generator_version": GENERATOR_VERSION,
    }
    return write_dataset(
        out,
        n,
        flat_scene,
        seed=seed,
        size=size,
        test_fraction=test_fraction,
        jobs=jobs,
        progress=progress,
        meta=meta,
        replace=replace,
    )
