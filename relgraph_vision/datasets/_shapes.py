"""Class-specific object drawings of the synthetic generator: outline, holes and printed detail.

Each maker returns a :class:`Shape` in object coordinates (origin at its centre, x its long axis).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = ["NOMINAL_SIZE", "SHAPES", "Shape", "paint_shape", "place_polygons", "rasterise"]

_SHIFT = 3  # cv2 sub-pixel bits: polygons are rasterised at 1/8 pixel
_SCALE = float(1 << _SHIFT)


@dataclass
class Shape:
    """An object drawing: ``body`` polygons (union = the object) minus ``holes``, painted by
    ``paint`` entries ``(kind, points, colour, thickness)`` with kind ``fill``, ``line`` (open)
    or ``loop`` (closed); ``shading`` is ``flat``, ``dome`` or ``tube``."""

    body: list[np.ndarray]
    holes: list[np.ndarray] = field(default_factory=list)
    paint: list[tuple] = field(default_factory=list)
    shading: str = "flat"
    grain: float = 4.0


def _ellipse(a: float, b: float, cx: float = 0.0, cy: float = 0.0, n: int = 32) -> np.ndarray:
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.stack([cx + a * np.cos(t), cy + b * np.sin(t)], axis=1)


def _rect(w: float, h: float, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    return np.array(
        [[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2], [cx + w / 2, cy + h / 2],
         [cx - w / 2, cy + h / 2]]
    )  # fmt: skip


def _rrect(w: float, h: float, r: float, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    r = min(r, w / 2, h / 2)
    pts = []
    for (sx, sy), start in zip(
        ((1, 1), (-1, 1), (-1, -1), (1, -1)), (0, 90, 180, 270), strict=True
    ):
        t = np.radians(np.linspace(start, start + 90, 5))
        pts.append(
            np.stack(
                [cx + sx * (w / 2 - r) + r * np.cos(t), cy + sy * (h / 2 - r) + r * np.sin(t)],
                axis=1,
            )
        )
    return np.concatenate(pts)


def _jitter(rng: np.random.Generator, colour, amount: float = 18.0) -> tuple[float, ...]:
    c = np.asarray(colour, dtype=np.float64) * rng.uniform(0.8, 1.15) + rng.normal(0, amount, 3)
    return tuple(np.clip(c, 0, 255).tolist())


def _pick(rng: np.random.Generator, palette) -> tuple[float, ...]:
    return _jitter(rng, palette[rng.integers(len(palette))])


_BRIGHT = [
    (200, 40, 40),
    (40, 90, 200),
    (40, 150, 70),
    (230, 190, 40),
    (230, 120, 30),
    (140, 60, 160),
    (240, 240, 235),
    (30, 30, 35),
    (90, 170, 200),
    (220, 90, 140),
]


def _tape(rng: np.random.Generator, s: float) -> Shape:
    r_out = s / 2
    squash = rng.uniform(0.9, 1.0)  # a slightly tilted roll reads as an ellipse
    r_in = r_out * rng.uniform(0.5, 0.66)
    colour = _pick(
        rng,
        [
            (205, 175, 120),
            (235, 235, 225),
            (40, 40, 45),
            (60, 110, 200),
            (225, 200, 60),
            (200, 200, 190),
        ],
    )
    core = _jitter(rng, (185, 150, 100), 10)
    paint = [("fill", _ellipse(r_out, r_out * squash), colour, -1)]
    for k in range(1, 4):  # the wound layers
        rr = r_in + (r_out - r_in) * k / 4
        paint.append(("loop", _ellipse(rr, rr * squash), _jitter(rng, colour, 6), 1))
    paint.append(
        ("loop", _ellipse(r_in * 1.08, r_in * 1.08 * squash), core, max(1, round(r_in * 0.16)))
    )
    return Shape(
        body=[_ellipse(r_out, r_out * squash)],
        holes=[_ellipse(r_in, r_in * squash)],
        paint=paint,
        shading="flat",
    )


def _box(rng: np.random.Generator, s: float) -> Shape:
    w, h = s, s * rng.uniform(0.55, 0.9)
    colour = _pick(rng, [(190, 150, 100), (175, 135, 90), (240, 240, 235), *_BRIGHT[:5]])
    edge = tuple(c * 0.55 for c in colour)
    inset = min(w, h) * rng.uniform(0.08, 0.14)
    paint = [
        ("fill", _rect(w, h), colour, -1),
        ("fill", _rect(w - 2 * inset, h - 2 * inset), _jitter(rng, colour, 8), -1),
        ("loop", _rect(w - 2 * inset, h - 2 * inset), edge, 1),
        ("loop", _rect(w, h), edge, max(1, round(s / 60))),
    ]
    if rng.random() < 0.6:  # a strip of packing tape across the lid
        paint.append(("fill", _rect(w - 2, h * 0.18), _jitter(rng, (210, 190, 140), 12), -1))
    else:  # a printed logo
        logo = _pick(rng, _BRIGHT)
        paint.append(("fill", _ellipse(h * 0.18, h * 0.18, w * 0.2, 0), logo, -1))
        paint.append(("fill", _rect(w * 0.3, h * 0.1, -w * 0.15, h * 0.2), logo, -1))
    return Shape(body=[_rect(w, h)], paint=paint, shading="flat", grain=5.0)


def _toothpaste(rng: np.random.Generator, s: float) -> Shape:
    length, width = s, s * rng.uniform(0.18, 0.26)
    cap_len, cap_w = length * 0.12, width * 0.55
    x0, x1 = -length / 2, length / 2 - cap_len
    tube = np.array(
        [[x0, -width * 0.55], [x1, -width * 0.42], [x1, width * 0.42], [x0, width * 0.55]]
    )
    cap = _rect(cap_len + 1, cap_w, x1 + cap_len / 2, 0)
    colour = _pick(rng, [(240, 240, 240), (60, 110, 200), (200, 40, 40), (40, 150, 70)])
    band = _pick(rng, _BRIGHT)
    paint = [
        ("fill", tube, colour, -1),
        ("fill", cap, _pick(rng, _BRIGHT[:8]), -1),
        ("fill", _rect(length * 0.35, width * 0.7, -length * 0.05, 0), band, -1),
    ]
    for k in range(4):  # the crimped end
        x = x0 + length * 0.015 * (k + 1)
        paint.append(
            (
                "line",
                np.array([[x, -width * 0.5], [x, width * 0.5]]),
                tuple(c * 0.7 for c in colour),
                1,
            )
        )
    return Shape(body=[tube, cap], paint=paint, shading="tube")


def _banana(rng: np.random.Generator, s: float) -> Shape:
    bend = np.radians(rng.uniform(40, 85))
    thick = s * rng.uniform(0.15, 0.22)
    radius = s / bend
    u = np.linspace(-bend / 2, bend / 2, 24)
    centre = np.stack([radius * np.sin(u), radius * (1 - np.cos(u))], axis=1)
    centre[:, 1] -= centre[:, 1].mean()
    normal = np.stack([-np.sin(u), np.cos(u)], axis=1)
    half = thick / 2 * (0.3 + 0.7 * np.sin(np.pi * (u / bend + 0.5)) ** 0.6)
    outline = np.concatenate(
        [centre + normal * half[:, None], (centre - normal * half[:, None])[::-1]]
    )
    colour = _jitter(rng, [(225, 200, 60), (215, 190, 50), (170, 190, 60)][rng.integers(3)], 12)
    brown = _jitter(rng, (90, 65, 30), 10)
    paint = [
        ("fill", outline, colour, -1),
        ("line", centre + normal * half[:, None] * 0.3, tuple(c * 0.85 for c in colour), 1),
        ("fill", _ellipse(thick * 0.12, thick * 0.12, *centre[0]), brown, -1),
        ("line", centre[-3:], brown, max(2, round(thick * 0.2))),
    ]
    for _ in range(rng.integers(0, 5)):  # ripening spots
        k = rng.integers(3, 21)
        paint.append(("fill", _ellipse(thick * 0.06, thick * 0.05, *centre[k]), brown, -1))
    return Shape(body=[outline], paint=paint, shading="tube")


def _apple(rng: np.random.Generator, s: float) -> Shape:
    r = s / 2
    t = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    rr = r * (
        1 + 0.04 * np.sin(2 * t + rng.uniform(0, 6)) + 0.03 * np.sin(3 * t + rng.uniform(0, 6))
    )
    disc = np.stack([rr * np.cos(t), rr * np.sin(t)], axis=1)
    colour = _jitter(
        rng, [(190, 30, 35), (150, 190, 60), (220, 180, 50), (170, 50, 40)][rng.integers(4)], 15
    )
    stem_dir = rng.uniform(0, 2 * np.pi)
    stem = np.array([[0, 0], [r * 0.35 * np.cos(stem_dir), r * 0.35 * np.sin(stem_dir)]])
    paint = [
        ("fill", disc, colour, -1),
        ("fill", _ellipse(r * 0.16, r * 0.16), tuple(c * 0.7 for c in colour), -1),
        ("line", stem, _jitter(rng, (90, 60, 30), 10), max(2, round(r * 0.1))),
    ]
    if rng.random() < 0.5:
        leaf = stem[1] * 0.9 + np.array([r * 0.1, r * 0.05])
        paint.append(("fill", _ellipse(r * 0.18, r * 0.08, *leaf), _jitter(rng, (60, 140, 50)), -1))
    return Shape(body=[disc], paint=paint, shading="dome")


def _pen(rng: np.random.Generator, s: float) -> Shape:
    length, width = s, max(3.0, s * rng.uniform(0.05, 0.075))
    tip = length * 0.08
    body = np.array(
        [
            [-length / 2, -width / 2],
            [length / 2 - tip, -width / 2],
            [length / 2, 0],
            [length / 2 - tip, width / 2],
            [-length / 2, width / 2],
        ]
    )
    barrel = _pick(rng, _BRIGHT)
    cap = _pick(rng, _BRIGHT)
    paint = [
        ("fill", body, barrel, -1),
        (
            "fill",
            np.array(
                [[length / 2 - tip, -width / 2], [length / 2, 0], [length / 2 - tip, width / 2]]
            ),
            (170, 170, 175),
            -1,
        ),
        ("fill", _rect(length * 0.3, width, -length * 0.35, 0), cap, -1),
        (
            "line",
            np.array([[-length * 0.45, -width * 0.1], [-length * 0.22, -width * 0.1]]),
            tuple(c * 0.5 for c in cap),
            1,
        ),
    ]
    return Shape(body=[body], paint=paint, shading="tube")


def _cup(rng: np.random.Generator, s: float) -> Shape:
    r = s / 2 * 0.78
    handle = _rrect(r * 0.5, r * 0.42, r * 0.15, r * 1.08, 0)
    colour = _pick(
        rng,
        [
            (240, 240, 235),
            (200, 40, 40),
            (60, 110, 200),
            (40, 40, 45),
            (230, 190, 40),
            (120, 170, 90),
        ],
    )
    inside = _jitter(rng, [(90, 55, 30), (200, 200, 195)][rng.integers(2)], 10)
    paint = [
        ("fill", handle, colour, -1),
        ("fill", _ellipse(r, r), colour, -1),
        ("fill", _ellipse(r * 0.84, r * 0.84), tuple(c * 0.8 for c in colour), -1),
        ("fill", _ellipse(r * 0.74, r * 0.74), inside, -1),
        (
            "loop",
            _rrect(r * 0.3, r * 0.2, r * 0.08, r * 1.12, 0),
            tuple(c * 0.6 for c in colour),
            1,
        ),
    ]
    return Shape(body=[_ellipse(r, r), handle], paint=paint, shading="dome")


def _phone(rng: np.random.Generator, s: float) -> Shape:
    length, width = s, s * rng.uniform(0.45, 0.55)
    outline = _rrect(length, width, width * 0.14)
    colour = _pick(
        rng, [(25, 25, 30), (230, 230, 232), (180, 180, 185), (40, 70, 140), (190, 160, 140)]
    )
    paint = [("fill", outline, colour, -1)]
    if rng.random() < 0.6:  # screen side up
        screen = _jitter(rng, (25, 30, 45), 8)
        paint += [
            ("fill", _rect(length * 0.82, width * 0.86), screen, -1),
            (
                "fill",
                _rect(length * 0.4, width * 0.3, -length * 0.1, -width * 0.15),
                tuple(min(255, c * 1.8 + 20) for c in screen),
                -1,
            ),
            (
                "line",
                np.array([[length * 0.45, -width * 0.15], [length * 0.45, width * 0.15]]),
                (70, 70, 75),
                1,
            ),
        ]
    else:  # back side: camera and logo
        paint += [
            (
                "fill",
                _rrect(width * 0.35, width * 0.35, width * 0.08, length * 0.3, -width * 0.2),
                tuple(c * 0.6 for c in colour),
                -1,
            ),
            (
                "fill",
                _ellipse(width * 0.08, width * 0.08, length * 0.3, -width * 0.2),
                (20, 20, 25),
                -1,
            ),
            ("fill", _ellipse(width * 0.1, width * 0.1), tuple(c * 0.8 for c in colour), -1),
        ]
    return Shape(body=[outline], paint=paint, shading="flat", grain=2.0)


def _notebook(rng: np.random.Generator, s: float) -> Shape:
    length, width = s, s * rng.uniform(0.65, 0.8)
    cover = _pick(rng, _BRIGHT)
    paint = [("fill", _rect(length, width), cover, -1)]
    if rng.random() < 0.5:  # open on a ruled page
        page = _jitter(rng, (242, 240, 232), 6)
        paint.append(("fill", _rect(length * 0.94, width * 0.92), page, -1))
        for k in range(1, 11):
            y = -width * 0.46 + width * 0.92 * k / 11
            paint.append(
                ("line", np.array([[-length * 0.44, y], [length * 0.46, y]]), (150, 180, 215), 1)
            )
        paint.append(
            (
                "line",
                np.array([[-length * 0.3, -width * 0.46], [-length * 0.3, width * 0.46]]),
                (220, 100, 100),
                1,
            )
        )
    else:  # closed: a white label
        paint.append(
            ("fill", _rect(length * 0.4, width * 0.22, 0, -width * 0.15), (240, 240, 235), -1)
        )
    for k in range(int(width / max(4.0, s / 25))):  # spiral binding along a long edge
        x = -length / 2 + length * 0.04
        y = -width * 0.45 + k * max(4.0, s / 25)
        paint.append(("loop", _ellipse(s / 80 + 1, s / 80 + 1, x, y, 8), (60, 60, 65), 1))
    paint.append(("loop", _rect(length, width), tuple(c * 0.6 for c in cover), 1))
    return Shape(body=[_rect(length, width)], paint=paint, shading="flat", grain=3.0)


def _wallet(rng: np.random.Generator, s: float) -> Shape:
    length, width = s, s * rng.uniform(0.6, 0.8)
    outline = _rrect(length, width, width * 0.1)
    leather = _jitter(
        rng, [(100, 60, 35), (30, 28, 28), (160, 110, 70), (130, 30, 35)][rng.integers(4)], 10
    )
    stitch = tuple(min(255, c * 1.6 + 40) for c in leather)
    paint = [("fill", outline, leather, -1)]
    inner = _rrect(length * 0.9, width * 0.86, width * 0.08)
    for a, b in zip(inner[::2], inner[1::2], strict=False):  # dashed stitching
        paint.append(("line", np.array([a, a + (b - a) * 0.6]), stitch, 1))
    flap = length * rng.uniform(0.1, 0.3)
    paint.append(
        (
            "line",
            np.array([[flap, -width / 2], [flap, width / 2]]),
            tuple(c * 0.6 for c in leather),
            max(1, round(s / 90)),
        )
    )
    paint.append(
        ("fill", _ellipse(width * 0.06, width * 0.06, flap + width * 0.1, 0), (190, 190, 180), -1)
    )
    return Shape(body=[outline], paint=paint, shading="flat", grain=7.0)


def _cans(rng: np.random.Generator, s: float) -> Shape:
    r = s / 2
    colour = _pick(rng, _BRIGHT)
    metal = _jitter(rng, (190, 190, 195), 8)
    paint = [
        ("fill", _ellipse(r, r), colour, -1),
        ("fill", _ellipse(r * 0.86, r * 0.86), metal, -1),
        ("loop", _ellipse(r * 0.78, r * 0.78), (130, 130, 135), 1),
        ("fill", _rrect(r * 0.45, r * 0.22, r * 0.1, r * 0.25, 0), (150, 150, 155), -1),
    ]
    return Shape(body=[_ellipse(r, r)], paint=paint, shading="dome", grain=2.0)


def _mouse(rng: np.random.Generator, s: float) -> Shape:
    length, width = s, s * rng.uniform(0.5, 0.62)
    outline = _ellipse(length / 2, width / 2)
    colour = _pick(rng, [(30, 30, 35), (230, 230, 232), (150, 150, 155), (60, 90, 160)])
    paint = [
        ("fill", outline, colour, -1),
        (
            "line",
            np.array([[length * 0.5, 0], [length * 0.1, 0]]),
            tuple(c * 0.5 for c in colour),
            1,
        ),
        (
            "fill",
            _rrect(length * 0.12, width * 0.12, width * 0.05, length * 0.3, 0),
            (90, 90, 95),
            -1,
        ),
    ]
    return Shape(body=[outline], paint=paint, shading="dome", grain=2.0)


def _screwdriver(rng: np.random.Generator, s: float) -> Shape:
    length = s
    hw = s * rng.uniform(0.11, 0.15)
    handle_len = length * rng.uniform(0.38, 0.48)
    handle = _rrect(handle_len, hw, hw * 0.3, -length / 2 + handle_len / 2, 0)
    shaft_w = max(2.0, hw * 0.25)
    shaft = _rect(length - handle_len + 1, shaft_w, (handle_len) / 2, 0)
    colour = _pick(rng, _BRIGHT[:6])
    paint = [("fill", shaft, (175, 175, 180), -1), ("fill", handle, colour, -1)]
    for k in range(1, 4):  # grip ridges
        y = -hw / 2 + hw * k / 4
        paint.append(
            (
                "line",
                np.array([[-length / 2 + hw * 0.3, y], [-length / 2 + handle_len - hw * 0.3, y]]),
                tuple(c * 0.7 for c in colour),
                1,
            )
        )
    return Shape(body=[handle, shaft], paint=paint, shading="tube")


def _knife(rng: np.random.Generator, s: float) -> Shape:
    length = s
    bw = s * rng.uniform(0.1, 0.14)
    handle_len = length * 0.4
    handle = _rrect(handle_len, bw * 0.8, bw * 0.3, -length / 2 + handle_len / 2, 0)
    x0 = -length / 2 + handle_len - 1
    blade = np.array(
        [[x0, -bw / 2], [length / 2 - bw, -bw / 2], [length / 2, bw / 2], [x0, bw / 2]]
    )
    colour = _pick(rng, [(30, 30, 35), (110, 70, 40), (200, 40, 40), (240, 240, 235)])
    paint = [
        ("fill", blade, (200, 200, 205), -1),
        ("line", np.array([[x0, bw * 0.4], [length / 2 - 1, bw * 0.45]]), (235, 235, 240), 1),
        ("fill", handle, colour, -1),
    ]
    for k in (0.3, 0.7):  # rivets
        paint.append(
            (
                "fill",
                _ellipse(bw * 0.08, bw * 0.08, -length / 2 + handle_len * k, 0),
                (190, 190, 190),
                -1,
            )
        )
    return Shape(body=[handle, blade], paint=paint, shading="flat", grain=2.0)


def _card(rng: np.random.Generator, s: float) -> Shape:
    length, width = s, s * 0.63
    outline = _rrect(length, width, width * 0.07)
    colour = _pick(rng, _BRIGHT)
    paint = [
        ("fill", outline, colour, -1),
        (
            "fill",
            _rrect(width * 0.28, width * 0.22, 2, -length * 0.28, -width * 0.05),
            (215, 185, 90),
            -1,
        ),
        (
            "fill",
            _rect(length * 0.6, width * 0.07, -length * 0.05, width * 0.3),
            tuple(c * 0.6 for c in colour),
            -1,
        ),
    ]
    return Shape(body=[outline], paint=paint, shading="flat", grain=2.0)


#: Class name -> maker ``(rng, long_side_px) -> Shape``.
SHAPES: dict[str, Callable[[np.random.Generator, float], Shape]] = {
    "apple": _apple, "banana": _banana, "box": _box, "cans": _cans, "card": _card, "cup": _cup,
    "knife": _knife, "mobile phone": _phone, "mouse": _mouse, "notebook": _notebook,
    "pen": _pen, "screwdriver": _screwdriver, "tape": _tape, "toothpaste": _toothpaste,
    "wallet": _wallet,
}  # fmt: skip

#: Class name -> nominal long side as a fraction of the image's shorter side.
NOMINAL_SIZE: dict[str, float] = {
    "apple": 0.2, "banana": 0.4, "box": 0.32, "cans": 0.2, "card": 0.25, "cup": 0.26,
    "knife": 0.42, "mobile phone": 0.33, "mouse": 0.26, "notebook": 0.42, "pen": 0.38,
    "screwdriver": 0.42, "tape": 0.23, "toothpaste": 0.42, "wallet": 0.3,
}  # fmt: skip


def place_polygons(polys: list[np.ndarray], cx: float, cy: float, angle: float) -> list[np.ndarray]:
    """Rotate object-coordinate polygons by ``angle`` degrees and move them to ``(cx, cy)``."""
    t = np.radians(angle)
    rot = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])  # row vectors: p @ rot
    return [p @ rot + (cx, cy) for p in polys]


def _fixed(polys: list[np.ndarray], ox: float, oy: float) -> list[np.ndarray]:
    return [np.round((p - (ox, oy)) * _SCALE).astype(np.int32) for p in polys]


def rasterise(shape: Shape, cx: float, cy: float, angle: float, height: int, width: int):
    """The object's mask cropped to its bounding box, or ``None`` if it leaves the image.

    Returns ``(y0, x0, mask)`` with ``mask`` bool [h, w] placed at row ``y0``, column ``x0``.
    """
    body = place_polygons(shape.body, cx, cy, angle)
    pts = np.concatenate(body)
    x0, y0 = np.floor(pts.min(axis=0)).astype(int) - 1
    x1, y1 = np.ceil(pts.max(axis=0)).astype(int) + 2
    if x0 < 0 or y0 < 0 or x1 > width or y1 > height:
        return None
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(mask, _fixed(body, x0, y0), 1, lineType=cv2.LINE_8, shift=_SHIFT)
    if shape.holes:
        holes = place_polygons(shape.holes, cx, cy, angle)
        cv2.fillPoly(mask, _fixed(holes, x0, y0), 0, lineType=cv2.LINE_8, shift=_SHIFT)
    return int(y0), int(x0), mask.astype(bool)


def paint_shape(
    rng: np.random.Generator,
    shape: Shape,
    cx: float,
    cy: float,
    angle: float,
    y0: int,
    x0: int,
    size: tuple[int, int],
    light: np.ndarray,
) -> np.ndarray:
    """Paint the object into a float32 [h, w, 3] patch at ``(y0, x0)``: colours, shading, grain."""
    h, w = size
    layer = np.zeros((h, w, 3), np.uint8)
    for entry in shape.paint:
        kind, pts, colour, thickness = entry
        (poly,) = _fixed(place_polygons([pts], cx, cy, angle), x0, y0)
        if kind == "fill":
            cv2.fillPoly(layer, [poly], colour, lineType=cv2.LINE_AA, shift=_SHIFT)
        else:
            cv2.polylines(
                layer,
                [poly],
                kind == "loop",
                colour,
                int(thickness),
                lineType=cv2.LINE_AA,
                shift=_SHIFT,
            )
    out = layer.astype(np.float32)
    ys = (np.arange(h, dtype=np.float32) + y0 - cy)[:, None]
    xs = (np.arange(w, dtype=np.float32) + x0 - cx)[None, :]
    radius = max(h, w) / 2 + 1e-3
    # Light falls from direction ``light``: the facing side is brighter.
    facing = (xs * light[0] + ys * light[1]) / radius
    if shape.shading == "dome":
        spot = np.exp(
            -((xs + light[0] * radius * 0.4) ** 2 + (ys + light[1] * radius * 0.4) ** 2)
            / (2 * (radius * 0.3) ** 2)
        )
        gain = 1.0 - 0.18 * facing + 0.35 * spot
    elif shape.shading == "tube":
        t = np.radians(angle)
        across = (-xs * np.sin(t) + ys * np.cos(t)) / radius
        gain = 1.0 - 0.12 * facing + 0.25 * np.exp(-((across + 0.1) ** 2) / 0.02)
    else:
        gain = 1.0 - 0.1 * facing
    out *= gain[..., None]
    out += rng.standard_normal((h, w, 1), dtype=np.float32) * shape.grain
    return out
