"""The tabletop pieces both worlds share: the classes, the table, grasps from a mask, sizes.

``datasets.synthetic`` (the flat drawings) and ``sim`` (the PyBullet piles) both build on this
module, which imports neither.

Examples
--------
>>> len(SYNTHETIC_CLASSES), check_size(96), check_size((64, 128))
(15, (96, 96), (64, 128))
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from relgraph_vision.datasets._shapes import SHAPES
from relgraph_vision.geometry import corners_to_grasps, grasps_to_corners

__all__ = [
    "MAX_OCCLUSION",
    "SIZE_RANGE",
    "SYNTHETIC_CLASSES",
    "check_class",
    "check_size",
    "exact_grasps",
    "grasps_from_mask",
    "scene_rng",
    "table_background",
]

#: The VMRD classes the generators draw.
SYNTHETIC_CLASSES: tuple[str, ...] = tuple(sorted(SHAPES))

#: No object is hidden by more than this fraction of its area (placements that would are redrawn).
MAX_OCCLUSION = 0.6


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The generator every random choice of scene ``index`` of dataset ``seed`` is drawn from."""
    return np.random.default_rng([int(seed), int(index)])


def table_background(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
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


def grasps_from_mask(rng: np.random.Generator, vis: np.ndarray) -> list[list[float]]:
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


def exact_grasps(grasps: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    """Grasps ``x, y, w, h, theta`` as a reader decodes them from the grasp file's two-decimal
    corners: (decoded float32 [G, 5], corners float64 [G, 8]). Truth then survives a file trip."""
    corners = grasps_to_corners(np.asarray(grasps, np.float64).reshape(-1, 5))
    corners = np.array([[float(f"{v:.2f}") for v in row] for row in corners.tolist()]).reshape(
        -1, 8
    )
    return corners_to_grasps(corners), corners


def check_class(require_under: str | None) -> None:
    """Refuse a class name that is not a synthetic class (``None`` passes)."""
    if require_under is not None and require_under not in SHAPES:
        raise ValueError(
            f"require_under={require_under!r} is not a synthetic class; expected one of "
            + ", ".join(SYNTHETIC_CLASSES)
        )


#: Image sides the generators accept, in pixels (both worlds, ``synth --size``, ``task --size``):
#: below the lower bound the objects are a few pixels wide; above the upper one a single
#: image no longer fits in memory comfortably (a 100,000 px side would need 30 GB).
SIZE_RANGE = (64, 4096)


def check_size(size: int | Sequence[int]) -> tuple[int, int]:
    """``size`` (a side or ``(height, width)``) as ``(height, width)``, each in ``SIZE_RANGE``."""
    hw = (int(size), int(size)) if np.ndim(size) == 0 else tuple(int(s) for s in size)
    low, high = SIZE_RANGE
    if len(hw) != 2 or min(hw) < low or max(hw) > high:
        raise ValueError(
            f"size must be an int or (height, width), each in [{low}, {high}]; got {size!r}"
        )
    return hw  # type: ignore[return-value]
