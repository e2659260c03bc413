"""Synthetic tabletop scenes in the VMRD layout: stacked household objects with exact ground truth.

Rendered with numpy and OpenCV; boxes, relations and grasps come from the drawing order and masks.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from relgraph_vision._geometry import corners_to_grasps, grasps_to_corners
from relgraph_vision.datasets._records import ImageRecord, write_image_sets, write_record
from relgraph_vision.datasets._shapes import NOMINAL_SIZE, SHAPES, Shape, paint_shape, rasterise

__all__ = [
    "GENERATOR_VERSION",
    "MAX_OCCLUSION",
    "SYNTHETIC_CLASSES",
    "WORLDS",
    "generate_scene",
    "generate_synthetic",
    "render_scene",
]

#: Bumped whenever the same seed would draw different files; written to ``synthetic.json``.
GENERATOR_VERSION = "1.0"

#: The VMRD classes the generator draws.
SYNTHETIC_CLASSES: tuple[str, ...] = tuple(sorted(SHAPES))

#: No object is hidden by more than this fraction of its area (placements that would are redrawn).
MAX_OCCLUSION = 0.6

_STACK_SCENES = 0.85  # share of scenes that try to stack
_STACK_OBJECT = 0.7  # in those, chance that an object is put onto another one
_TRIES = 30


@dataclass
class _Placed:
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


def _scene_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(index)])


def _background(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A table top: base colour, texture (wood, cloth, tiles or speckle) and uneven light."""
    palette = [(150, 105, 65), (185, 145, 100), (200, 200, 195), (120, 120, 125),
               (70, 110, 80), (70, 85, 120), (215, 205, 185), (95, 75, 60)]  # fmt: skip
    base = np.asarray(palette[rng.integers(len(palette))], np.float32)
    base = np.clip(base * rng.uniform(0.8, 1.2) + rng.normal(0, 12, 3), 10, 245)
    low = cv2.resize(
        rng.random((5, 5), dtype=np.float32), (width, height), interpolation=cv2.INTER_CUBIC
    )
    ys = np.linspace(-0.5, 0.5, height, dtype=np.float32)[:, None]
    xs = np.linspace(-0.5, 0.5, width, dtype=np.float32)[None, :]
    gain = 1.0 + rng.uniform(0.08, 0.2) * (low - 0.5)
    kind = rng.integers(4)
    t = rng.uniform(0, np.pi)
    u = xs * np.cos(t) + ys * np.sin(t)
    if kind == 0:  # wood grain
        gain = gain + 0.07 * np.sin(2 * np.pi * (rng.uniform(8, 20) * u + 1.5 * low))
    elif kind == 1:  # woven cloth
        p = rng.uniform(0.012, 0.03)
        v = -xs * np.sin(t) + ys * np.cos(t)
        gain = gain + 0.05 * np.sin(2 * np.pi * u / p) * np.sin(2 * np.pi * v / p)
    elif kind == 2:  # tiles with grout lines
        p = rng.uniform(0.15, 0.35)
        grout = (np.abs(((xs / p) % 1) - 0.5) > 0.48) | (np.abs(((ys / p) % 1) - 0.5) > 0.48)
        gain = gain - 0.25 * grout
    # Lighting: a gradient across the table and a darker rim.
    a, b = rng.uniform(-0.35, 0.35, 2)
    gain = gain * (1.0 + a * xs + b * ys) * (1.0 - rng.uniform(0.0, 0.6) * (xs**2 + ys**2))
    image = gain[..., None] * base
    image += rng.standard_normal((height, width, 1), dtype=np.float32) * rng.uniform(1, 6)
    return image


def _contact(a: int, b: int, scale: float) -> float:
    """Smallest overlap counted as touching; thinner slivers are redrawn, not labelled."""
    return max(12.0 * scale, 0.03 * min(a, b))


def _try_place(
    rng: np.random.Generator,
    label: str,
    shape: Shape,
    placed: list[_Placed],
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
    obj = _Placed(label, shape, cx, cy, angle, y0, x0, mask, area, level)
    return obj, supports


def _layout(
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
    placed: list[_Placed] = []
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


def _render(
    rng: np.random.Generator,
    placed: list[_Placed],
    size: tuple[int, int],
    hidden: frozenset[int] = frozenset(),
) -> np.ndarray:
    """Background, then each object bottom-up with its shadow, then sensor noise and blur.

    Objects whose index is in ``hidden`` are left out (picked ones, in the flat world); their
    random draws are still made, so from the same ``rng`` state the table, the light and every
    other object look exactly as they did with them.
    """
    height, width = size
    image = _background(rng, height, width)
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


def _grasps_of(rng: np.random.Generator, vis: np.ndarray) -> list[list[float]]:
    """Grasp rectangles across the narrow side of the visible part of one object."""
    rows = np.flatnonzero(vis.any(axis=1))
    cols = np.flatnonzero(vis.any(axis=0))
    y0, x0 = rows[0], cols[0]
    crop = vis[y0 : rows[-1] + 1, x0 : cols[-1] + 1].astype(np.uint8)
    count, comp, stats, _ = cv2.connectedComponentsWithStats(crop, connectivity=8)
    total = int(crop.sum())
    grasps: list[list[float]] = []
    for c in range(1, count):
        if stats[c, cv2.CC_STAT_AREA] < max(0.25 * total, 12):
            continue
        part = (comp == c).astype(np.uint8)
        points = cv2.findNonZero(part)
        corners = cv2.boxPoints(cv2.minAreaRect(points))
        e1, e2 = corners[1] - corners[0], corners[2] - corners[1]
        l1, l2 = float(np.hypot(*e1)), float(np.hypot(*e2))
        narrow, along = (e1, e2) if l1 <= l2 else (e2, e1)
        short, long_ = min(l1, l2) + 1.0, max(l1, l2) + 1.0
        theta = math.degrees(math.atan2(narrow[1], narrow[0]))
        centre = corners.mean(axis=0)
        unit = along / (np.hypot(*along) + 1e-9)
        opening = short * 1.15 + 2.0
        plate = max(3.0, min(0.45 * opening, 0.3 * long_))
        round_ = long_ / short < 1.3
        if round_:  # round: through the centre at a few angles
            candidates = [(centre, theta + k * 60.0 + rng.uniform(-5, 5)) for k in range(3)]
            hull = cv2.convexHull(points)  # a tape's centre is its hole: test against the hull
        else:  # long: a few places along the long axis
            offsets = (-0.3, 0.0, 0.3) if long_ / short > 2.5 else (-0.15, 0.15)
            candidates = [(centre + unit * long_ * o, theta + rng.uniform(-5, 5)) for o in offsets]
        for p, t in candidates:
            if round_:
                inside = cv2.pointPolygonTest(hull, (float(p[0]), float(p[1])), False) >= 0
            else:
                py = min(part.shape[0] - 1, max(0, round(float(p[1]))))
                px = min(part.shape[1] - 1, max(0, round(float(p[0]))))
                inside = bool(part[py, px])
            if inside:
                grasps.append([p[0] + x0, p[1] + y0, opening, plate, t])
    if not grasps:  # odd leftovers: one grasp at the deepest visible point
        depth = cv2.distanceTransform(crop, cv2.DIST_L2, 3)
        py, px = np.unravel_index(int(np.argmax(depth)), depth.shape)
        width = 2.0 * float(depth[py, px]) * 1.15 + 2.0
        grasps.append([px + x0, py + y0, width, max(3.0, 0.45 * width), 0.0])
    return grasps


def _exact_grasps(grasps: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    """Grasps ``x, y, w, h, theta`` as a reader decodes them from the grasp file's two-decimal
    corners: (decoded float32 [G, 5], corners float64 [G, 8]). Truth then survives a file trip."""
    corners = grasps_to_corners(np.asarray(grasps, np.float64).reshape(-1, 5))
    corners = np.array([[float(f"{v:.2f}") for v in row] for row in corners.tolist()]).reshape(
        -1, 8
    )
    return corners_to_grasps(corners), corners


def _check_class(require_under: str | None) -> None:
    if require_under is not None and require_under not in SHAPES:
        raise ValueError(
            f"require_under={require_under!r} is not a synthetic class; expected one of "
            + ", ".join(SYNTHETIC_CLASSES)
        )


def _scene(
    rng: np.random.Generator, size: tuple[int, int], require_under: str | None, image_id: str
) -> tuple[np.ndarray, ImageRecord]:
    _check_class(require_under)
    for _ in range(50):
        placed, visible, on_pairs = _layout(rng, size, require_under)
        if len(placed) >= 2 and (
            require_under is None or any(placed[j].label == require_under for _, j in on_pairs)
        ):
            break
    image = _render(rng, placed, size)
    return image, _record(rng, placed, visible, on_pairs, size, image_id)


def _record(
    rng: np.random.Generator,
    placed: list[_Placed],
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
        for g in _grasps_of(rng, vis):
            grasps.append(g)
            owners.append(k)
    g, corners = _exact_grasps(grasps)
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


#: Image sides the generators accept, in pixels (both worlds, ``synth --size``, ``task --size``):
#: below the lower bound the objects are a few pixels wide; above the upper one a single
#: image no longer fits in memory comfortably (a 100,000 px side would need 30 GB).
SIZE_RANGE = (64, 4096)


def _size(size: int | Sequence[int]) -> tuple[int, int]:
    hw = (int(size), int(size)) if np.ndim(size) == 0 else tuple(int(s) for s in size)
    low, high = SIZE_RANGE
    if len(hw) != 2 or min(hw) < low or max(hw) > high:
        raise ValueError(
            f"size must be an int or (height, width), each in [{low}, {high}]; got {size!r}"
        )
    return hw  # type: ignore[return-value]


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
    image, record = _scene(rng, _size(size), require_under, "000000")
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
    image, record = _scene(_scene_rng(seed, index), _size(size), require_under, "000000")
    return image, record.to_scene()


def _image_id(index: int, n: int) -> str:
    return f"{index:0{max(6, len(str(n - 1)))}d}"


#: The worlds ``generate_synthetic`` draws scenes from: the flat drawings of this module, or the
#: PyBullet piles of :mod:`relgraph_vision.sim.physics` (the ``sim`` extra).
WORLDS = ("flat", "physics")


def _write_one(job: tuple[str, int, int, int, tuple[int, int], str]) -> dict:
    out, seed, index, n, size, world = job
    if world == "physics":
        from relgraph_vision.sim.physics import physics_scene

        image, record = physics_scene(seed, index, size, _image_id(index, n))
    else:
        image, record = _scene(_scene_rng(seed, index), size, None, _image_id(index, n))
    write_record(Path(out), record, image)
    return {"objects": len(record.indices), "relations": len(record.on_pairs)}


def generate_synthetic(
    out: str | Path,
    n: int,
    seed: int = 0,
    *,
    size: int | Sequence[int] = 320,
    test_fraction: float = 0.1,
    jobs: int = 1,
    progress: bool = True,
    world: str = "flat",
) -> Path:
    """Write ``n`` synthetic scenes under ``out`` in the VMRD layout.

    Scene ``i`` is drawn from a generator seeded with ``(seed, i)``, so the same arguments give
    byte-identical files whatever ``jobs`` is (for ``world="physics"``: on one machine, as
    PyBullet is deterministic there). The last ``round(n * test_fraction)`` images form
    the ``test`` split (at least one when ``test_fraction > 0`` and ``n > 1``), the others
    ``trainval``. ``synthetic.json`` records the generator
    version, arguments and counts.

    Parameters
    ----------
    out : str or pathlib.Path
        Dataset folder (created; existing files of the same names are overwritten).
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
    world : {"flat", "physics"}
        ``flat``: this module's drawings. ``physics``: PyBullet piles
        (:class:`relgraph_vision.sim.PhysicsWorld`, even scenes in ``stack`` mode, odd ones in
        ``pile`` mode; needs the ``sim`` extra).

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
    from tqdm import tqdm

    if int(n) < 1:
        raise ValueError(f"n must be at least 1; got {n!r}")
    if int(seed) < 0:
        raise ValueError(f"seed must be non-negative; got {seed!r}")
    if not 0.0 <= float(test_fraction) < 1.0:
        raise ValueError(f"test_fraction must be in [0, 1); got {test_fraction!r}")
    if int(jobs) < 1:
        raise ValueError(f"jobs must be at least 1; got {jobs!r}")
    if world not in WORLDS:
        raise ValueError(f"world must be one of {', '.join(WORLDS)}; got {world!r}")
    if world == "physics":
        from relgraph_vision.sim.physics import _pybullet

        _pybullet()  # a missing extra fails here, with its name, not inside a worker
    n, seed, hw = int(n), int(seed), _size(size)
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    work = [(str(root), seed, i, n, hw, world) for i in range(n)]
    bar = tqdm(total=n, desc="synth", unit="scene", disable=not progress)
    stats: list[dict] = []
    if jobs == 1:
        for job in work:
            stats.append(_write_one(job))
            bar.update()
    else:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(
            int(jobs), initializer=cv2.setNumThreads, initargs=(1,)
        ) as pool:
            for item in pool.imap(_write_one, work, chunksize=8):
                stats.append(item)
                bar.update()
    bar.close()
    ids = [_image_id(i, n) for i in range(n)]
    n_test = int(round(n * float(test_fraction)))
    if n_test == 0 and test_fraction > 0 and n > 1:
        n_test = 1  # a requested test split is never silently empty
    write_image_sets(root, {"trainval": ids[: n - n_test], "test": ids[n - n_test :]})
    objects = [s["objects"] for s in stats]
    if world == "physics":
        from relgraph_vision.sim.physics import PHYSICS_VERSION

        generator = {
            "generator": "relgraph_vision.sim.physics",
            "generator_version": PHYSICS_VERSION,
            "world": "physics",
        }
    else:
        generator = {
            "generator": "relgraph_vision.datasets.synthetic",
            "generator_version": GENERATOR_VERSION,
        }
    meta = {
        **generator,
        "seed": seed,
        "n": n,
        "size": list(hw),
        "test_fraction": float(test_fraction),
        "trainval": n - n_test,
        "test": n_test,
        "objects_per_image": {str(k): objects.count(k) for k in range(2, 6)},
        "images_with_relations": sum(s["relations"] > 0 for s in stats),
        "classes": list(SYNTHETIC_CLASSES),
    }
    (root / "synthetic.json").write_text(json.dumps(meta, indent=2) + "\n")
    return root
