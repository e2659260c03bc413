"""The 15 synthetic classes as rigid bodies of real size, built from primitives (no mesh files).

Each maker returns a :class:`BodySpec` in the body's resting frame: z up, x its long axis,
origin at the centre of its bounding box (the centre of mass), lengths in metres, masses in kg.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "BODIES",
    "SIZE_RANGES",
    "BodySpec",
    "GraspSpec",
    "Part",
    "body_mesh",
    "collision_hull",
    "make_body",
    "paint_texture",
    "quat_matrix",
]

_Y90 = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))  # turns a z-axis cylinder onto the x axis


@dataclass
class Part:
    """One convex piece of a body: ``kind`` ``box`` (``size`` = half extents), ``cylinder``
    (``size`` = (radius, length), axis z before ``quat``), ``sphere`` (``size`` = (radius,)) or
    ``dome`` (``size`` = semi-axes (a, b, c) of an ellipsoid cut flat at ``cut`` * c below its
    centre; collides as a convex hull and must then be the body's only colliding part).
    ``collide`` / ``visual`` say whether the part takes part in physics / is drawn: round
    walls are drawn finely and collide as a few segments, which keeps the physics fast."""

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    colour: tuple[float, float, float] = (200.0, 200.0, 200.0)
    collide: bool = True
    cut: float = 1.0
    visual: bool = True


@dataclass
class GraspSpec:
    """A top-down grasp in the body frame: centre ``point``, horizontal closing ``direction``
    (unit), gripper ``opening`` and finger ``plate`` size in metres."""

    point: tuple[float, float, float]
    direction: tuple[float, float, float]
    opening: float
    plate: float


@dataclass
class BodySpec:
    """A body ready to be built: parts, mass, friction, grasps and texture decals."""

    label: str
    parts: list[Part]
    mass: float
    friction: float
    grasps: list[GraspSpec]
    rolling: float = 0.0005
    decals: list[tuple] = field(default_factory=list)  # (kind, xy points (m), colour, thickness)
    # Built once per spec (a placement tried again reuses them).
    mesh: tuple | None = field(default=None, repr=False, compare=False)
    lists: dict | None = field(default=None, repr=False, compare=False)  # for PyBullet's calls
    texture: np.ndarray | None = field(default=None, repr=False, compare=False)


#: Size ranges per class, metres: (length x, width y, height z) at the small and large end.
SIZE_RANGES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "apple": ((0.068, 0.068, 0.060), (0.090, 0.090, 0.078)),
    "banana": ((0.160, 0.030, 0.030), (0.220, 0.040, 0.040)),
    "box": ((0.080, 0.060, 0.040), (0.180, 0.120, 0.090)),
    "cans": ((0.064, 0.064, 0.100), (0.068, 0.068, 0.125)),
    "card": ((0.083, 0.052, 0.003), (0.088, 0.056, 0.003)),
    "cup": ((0.070, 0.070, 0.080), (0.090, 0.090, 0.100)),
    "knife": ((0.190, 0.018, 0.014), (0.250, 0.024, 0.018)),
    "mobile phone": ((0.138, 0.066, 0.007), (0.162, 0.078, 0.009)),
    "mouse": ((0.100, 0.055, 0.032), (0.120, 0.066, 0.040)),
    "notebook": ((0.210, 0.148, 0.005), (0.297, 0.210, 0.015)),
    "pen": ((0.130, 0.010, 0.010), (0.150, 0.012, 0.012)),
    "screwdriver": ((0.150, 0.024, 0.024), (0.220, 0.032, 0.032)),
    "tape": ((0.090, 0.090, 0.015), (0.110, 0.110, 0.030)),
    "toothpaste": ((0.150, 0.035, 0.022), (0.190, 0.045, 0.030)),
    "wallet": ((0.100, 0.080, 0.015), (0.120, 0.100, 0.025)),
}

_MASS: dict[str, tuple[float, float]] = {
    "apple": (0.12, 0.22), "banana": (0.12, 0.20), "box": (0.10, 0.40), "cans": (0.25, 0.38),
    "card": (0.04, 0.05), "cup": (0.18, 0.30), "knife": (0.05, 0.10),
    "mobile phone": (0.14, 0.20), "mouse": (0.07, 0.12), "notebook": (0.15, 0.45),
    "pen": (0.010, 0.020), "screwdriver": (0.05, 0.12), "tape": (0.08, 0.15),
    "toothpaste": (0.10, 0.16), "wallet": (0.08, 0.20),
}  # fmt: skip

_FRICTION: dict[str, float] = {
    "apple": 0.6, "banana": 0.6, "box": 0.5, "cans": 0.4, "card": 0.4, "cup": 0.5,
    "knife": 0.4, "mobile phone": 0.45, "mouse": 0.5, "notebook": 0.5, "pen": 0.4,
    "screwdriver": 0.5, "tape": 0.6, "toothpaste": 0.5, "wallet": 0.7,
}  # fmt: skip

_BRIGHT = [
    (200, 40, 40), (40, 90, 200), (40, 150, 70), (230, 190, 40), (230, 120, 30),
    (140, 60, 160), (240, 240, 235), (30, 30, 35), (90, 170, 200), (220, 90, 140),
]  # fmt: skip
_METAL = (175, 178, 185)


def _jitter(rng: np.random.Generator, colour, amount: float = 15.0) -> tuple[float, ...]:
    c = np.asarray(colour, np.float64) * rng.uniform(0.85, 1.12) + rng.normal(0, amount, 3)
    return tuple(np.clip(c, 0, 255).tolist())


def _choose(rng: np.random.Generator, palette) -> tuple[float, ...]:
    return _jitter(rng, palette[rng.integers(len(palette))])


def _dims(rng: np.random.Generator, label: str, t: float | None) -> np.ndarray:
    """Length, width, height drawn within the class range (``t`` in [0, 1] fixes the draw)."""
    small, large = (np.asarray(v) for v in SIZE_RANGES[label])
    if t is None:
        t = rng.uniform(0, 1, 3)
    return small + (large - small) * np.broadcast_to(np.asarray(t, np.float64), (3,))


def _along(length: float, width: float, z: float, offsets=(-0.3, 0.0, 0.3), x0: float = 0.0):
    """Grasps across the width at points along the x axis."""
    opening = width * 1.15 + 0.004
    plate = max(0.008, min(0.45 * opening, 0.3 * length))
    return [GraspSpec((x0 + o * length, 0.0, z), (0.0, 1.0, 0.0), opening, plate) for o in offsets]


def _round(rng: np.random.Generator, diameter: float, z: float, xy=(0.0, 0.0)):
    """Grasps through the centre at three angles."""
    opening = diameter * 1.15 + 0.004
    out = []
    for k in range(3):
        a = math.radians(k * 60.0 + rng.uniform(-5, 5))
        out.append(
            GraspSpec((xy[0], xy[1], z), (math.cos(a), math.sin(a), 0.0), opening, 0.4 * opening)
        )
    return out


def _rect_xy(w: float, h: float, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    return np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2],
                     [cx + w / 2, cy + h / 2], [cx - w / 2, cy + h / 2]])  # fmt: skip


def _circle_xy(r: float, cx: float = 0.0, cy: float = 0.0, n: int = 24) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], axis=1)


def _box_body(rng, t):
    L, W, H = _dims(rng, "box", t)
    colour = _choose(rng, [(190, 150, 100), (175, 135, 90), (240, 240, 235), *_BRIGHT[:5]])
    decals = [("loop", _rect_xy(L * 0.97, W * 0.97), tuple(c * 0.6 for c in colour), 1)]
    if rng.random() < 0.6:  # packing tape across the lid
        decals.append(("fill", _rect_xy(L, W * 0.2), _jitter(rng, (210, 190, 140), 10), -1))
    else:  # a printed logo
        logo = _choose(rng, _BRIGHT)
        decals.append(("fill", _circle_xy(W * 0.18, L * 0.2, 0), logo, -1))
        decals.append(("fill", _rect_xy(L * 0.3, W * 0.1, -L * 0.15, W * 0.2), logo, -1))
    parts = [Part("box", (L / 2, W / 2, H / 2), colour=colour)]
    return parts, _along(L, W, H / 2, (-0.15, 0.15)), decals


def _slab(label: str, palette, decal_fn):
    def make(rng, t):
        L, W, H = _dims(rng, label, t)
        colour = _choose(rng, palette)
        parts = [Part("box", (L / 2, W / 2, H / 2), colour=colour)]
        offsets = (-0.3, 0.0, 0.3) if L / W > 2.5 else (-0.15, 0.15)
        return parts, _along(L, W, H / 2, offsets), decal_fn(rng, L, W, colour)

    return make


def _phone_decals(rng, L, W, colour):
    screen = _jitter(rng, (25, 28, 35), 8) if rng.random() < 0.7 else _choose(rng, _BRIGHT)
    return [("fill", _rect_xy(L * 0.86, W * 0.88), screen, -1),
            ("fill", _circle_xy(W * 0.05, L * 0.46, 0), tuple(c * 0.6 for c in colour), -1)]  # fmt: skip


def _notebook_decals(rng, L, W, colour):
    out = [("fill", _rect_xy(L * 0.4, W * 0.3, 0.1 * L, 0), _jitter(rng, (240, 240, 230), 8), -1)]
    for k in range(12):  # the spiral binding along one long edge
        x = -L * 0.45 + k * L * 0.9 / 11
        out.append(("fill", _circle_xy(W * 0.015, x, W * 0.45, 8), _METAL, -1))
    return out


def _card_decals(rng, L, W, colour):
    if rng.random() < 0.5:
        return [("fill", _rect_xy(L, W * 0.18, 0, -W * 0.25), (30, 30, 30), -1)]
    return [("fill", _rect_xy(L * 0.14, W * 0.18, -L * 0.28, 0.05 * W), (215, 180, 80), -1),
            ("fill", _rect_xy(L * 0.6, W * 0.06, 0, W * 0.3), _choose(rng, _BRIGHT), -1)]  # fmt: skip


def _wallet_decals(rng, L, W, colour):
    return [("loop", _rect_xy(L * 0.9, W * 0.86), tuple(min(255, c * 1.3) for c in colour), 1),
            ("line", np.array([[L * 0.5, W * 0.1], [L * 0.3, W * 0.1]]), tuple(c * 0.6 for c in colour), 2)]  # fmt: skip


def _cans_body(rng, t):
    L, _, H = _dims(rng, "cans", t)
    colour = _choose(rng, _BRIGHT)
    decals = [
        ("loop", _circle_xy(L * 0.42), _METAL, 2),
        ("fill", _circle_xy(L * 0.08, L * 0.2, 0), _METAL, -1),
    ]
    parts = [Part("cylinder", (L / 2, H), colour=colour)]
    return parts, _round(rng, L, H / 2), decals


def _ring(r_in: float, r_out: float, height: float, z: float, colour, n: int, **kw) -> list[Part]:
    """A ring of ``n`` box segments (axis z) between radii ``r_in`` and ``r_out``."""
    seg = 2 * r_out * math.tan(math.pi / n) + 0.0005
    rc = (r_in + r_out) / 2
    out = []
    for k in range(n):
        a = 2 * math.pi * k / n
        q = (0.0, 0.0, math.sin(a / 2), math.cos(a / 2))
        pos = (rc * math.cos(a), rc * math.sin(a), z)
        out.append(
            Part(
                "box",
                ((r_out - r_in) / 2, seg / 2, height / 2),
                pos=pos,
                quat=q,
                colour=colour,
                **kw,
            )
        )
    return out


def _cup_body(rng, t):
    D, _, H = _dims(rng, "cup", t)
    r, wall, floor = D / 2, 0.004, 0.006
    colour = _choose(rng, [(240, 240, 235), *_BRIGHT])
    parts = [Part("cylinder", (r, floor), pos=(0, 0, -H / 2 + floor / 2), colour=colour)]
    parts += _ring(r - wall, r, H, 0.0, colour, 24, collide=False)
    parts += _ring(r - wall, r, H, 0.0, colour, 8, visual=False)
    # The handle, on the +x side.
    parts.append(Part("box", (0.006, 0.005, H * 0.3), pos=(r + 0.012, 0.0, 0.0), colour=colour))
    parts.append(Part("box", (0.009, 0.005, 0.004), pos=(r + 0.006, 0.0, H * 0.28), colour=colour))
    parts.append(Part("box", (0.009, 0.005, 0.004), pos=(r + 0.006, 0.0, -H * 0.28), colour=colour))
    decals = [("fill", _circle_xy(r - wall), tuple(c * 0.75 for c in colour), -1)]
    return parts, _round(rng, D, H / 2), decals


def _tape_body(rng, t):
    D, _, H = _dims(rng, "tape", t)
    r_out = D / 2
    r_in = r_out * rng.uniform(0.6, 0.72)
    colour = _choose(
        rng, [(205, 175, 120), (235, 235, 225), (40, 40, 45), (60, 110, 200), (225, 200, 60)]
    )
    core = _jitter(rng, (185, 150, 100), 10)
    thick = r_out - r_in
    parts = _ring(r_in, r_out, H, 0.0, colour, 24, collide=False)
    parts += _ring(r_in, r_out, H, 0.0, colour, 8, visual=False)
    decals = [
        ("loop", _circle_xy(r_in + thick * k / 4), _jitter(rng, colour, 6), 1) for k in range(1, 4)
    ]
    decals.append(("loop", _circle_xy(r_in * 1.04), core, 2))
    # Across the whole roll, and across its wall at three places (for when the hole shows
    # something else).
    grasps = _round(rng, D, H / 2)
    opening = thick * 1.15 + 0.004
    for k in range(3):
        a = math.radians(k * 120.0 + rng.uniform(-10, 10))
        rc = (r_in + r_out) / 2
        grasps.append(
            GraspSpec(
                (rc * math.cos(a), rc * math.sin(a), H / 2),
                (math.cos(a), math.sin(a), 0.0),
                opening,
                min(0.012, 0.45 * H + 0.004),
            )
        )
    return parts, grasps, decals


def _apple_body(rng, t):
    D, _, H = _dims(rng, "apple", t)
    colour = _jitter(
        rng, [(190, 30, 35), (150, 190, 60), (220, 180, 50), (170, 50, 40)][rng.integers(4)], 15
    )
    c = H / 2 / 0.85  # ellipsoid semi-axis z, cut flat at 0.85 c below the centre
    parts = [
        Part("dome", (D / 2, D / 2, c), pos=(0, 0, 0.15 * c / 2), colour=colour, cut=0.85),
        Part(
            "cylinder",
            (0.0025, 0.014),
            pos=(0, 0, H / 2 + 0.004),
            colour=(90, 65, 30),
            collide=False,
        ),
    ]
    decals = [
        ("fill", _circle_xy(0.003, *rng.uniform(-D / 3, D / 3, 2), 6), _jitter(rng, colour, 30), -1)
        for _ in range(6)
    ]
    return parts, _round(rng, D, H / 2), decals


def _mouse_body(rng, t):
    L, W, H = _dims(rng, "mouse", t)
    colour = _choose(rng, [(30, 30, 35), (200, 200, 205), (60, 60, 70), *_BRIGHT[:3]])
    parts = [Part("dome", (L / 2, W / 2, H), pos=(0, 0, -H / 2), colour=colour, cut=0.0)]
    dark = tuple(c * 0.5 for c in colour)
    decals = [("line", np.array([[L * 0.15, 0], [L * 0.5, 0]]), dark, 1),
              ("fill", _rect_xy(L * 0.08, W * 0.08, L * 0.3, 0), dark, -1)]  # fmt: skip
    return parts, _along(L, W, H / 2, (-0.1, 0.15)), decals


def _pen_body(rng, t):
    L, D, _ = _dims(rng, "pen", t)
    colour = _choose(rng, _BRIGHT)
    r = D / 2
    cap = 0.35 * L
    parts = [
        Part("cylinder", (r, L - cap), pos=(-cap / 2, 0, 0), quat=_Y90, colour=colour),
        Part(
            "cylinder",
            (r * 1.05, cap),
            pos=((L - cap) / 2, 0, 0),
            quat=_Y90,
            colour=_choose(rng, _BRIGHT),
        ),
        Part(
            "box",
            (cap * 0.35, r * 0.3, r * 0.25),
            pos=(L / 2 - cap * 0.45, 0, r * 0.9),
            colour=_METAL,
        ),
    ]
    return parts, _along(L, D, r, (-0.25, 0.0, 0.25)), []


def _screwdriver_body(rng, t):
    L, D, _ = _dims(rng, "screwdriver", t)
    handle = L * rng.uniform(0.42, 0.5)
    shaft = L - handle
    r = D / 2
    colour = _choose(
        rng, [(200, 40, 40), (230, 190, 40), (40, 90, 200), (30, 30, 35), (40, 150, 70)]
    )
    rs = max(0.0025, r * 0.18)
    parts = [
        Part("cylinder", (r, handle), pos=(-L / 2 + handle / 2, 0, 0), quat=_Y90, colour=colour),
        Part(
            "cylinder", (rs, shaft), pos=(L / 2 - shaft / 2, 0, -r + rs), quat=_Y90, colour=_METAL
        ),
    ]
    grasps = _along(handle, D, r, (-0.2, 0.2), x0=-L / 2 + handle / 2)
    grasps += _along(shaft, 2 * rs, -r + 2 * rs, (0.0,), x0=L / 2 - shaft / 2)
    return parts, grasps, []


def _knife_body(rng, t):
    L, W, H = _dims(rng, "knife", t)
    handle = L * rng.uniform(0.4, 0.48)
    blade = L - handle
    colour = _choose(rng, [(30, 30, 35), (120, 80, 50), (240, 240, 235), (200, 40, 40)])
    bt = 0.002
    parts = [
        Part("box", (handle / 2, W * 0.45, H / 2), pos=(-L / 2 + handle / 2, 0, 0), colour=colour),
        Part(
            "box",
            (blade / 2, W / 2, bt / 2),
            pos=(L / 2 - blade / 2, 0, -H / 2 + bt / 2),
            colour=_METAL,
        ),
    ]
    grasps = _along(handle, W * 0.9, H / 2, (-0.2, 0.2), x0=-L / 2 + handle / 2)
    grasps += _along(blade, W, -H / 2 + bt, (0.0,), x0=L / 2 - blade / 2)
    return parts, grasps, []


def _toothpaste_body(rng, t):
    L, W, H = _dims(rng, "toothpaste", t)
    cap = 0.12 * L
    colour = _choose(rng, [(240, 240, 240), (60, 110, 200), (200, 40, 40), (40, 150, 70)])
    parts = [
        Part("box", ((L - cap) / 2, W / 2, H / 2), pos=(-cap / 2, 0, 0), colour=colour),
        Part(
            "cylinder",
            (min(W, H) * 0.4, cap),
            pos=(L / 2 - cap / 2, 0, -H / 2 + min(W, H) * 0.4),
            quat=_Y90,
            colour=_choose(rng, _BRIGHT[:8]),
        ),
    ]
    decals = [("fill", _rect_xy(L * 0.35, W, -L * 0.1, 0), _choose(rng, _BRIGHT), -1)]
    for k in range(4):  # the crimped end
        x = -L / 2 + L * 0.015 * (k + 1)
        decals.append(
            ("line", np.array([[x, -W / 2], [x, W / 2]]), tuple(c * 0.7 for c in colour), 1)
        )
    return parts, _along(L - cap, W, H / 2, (-0.3, 0.0, 0.3), x0=-cap / 2), decals


def _banana_body(rng, t):
    L, W, _ = _dims(rng, "banana", t)
    bend = math.radians(rng.uniform(50, 80))
    radius = L / bend
    colour = _jitter(rng, [(225, 200, 60), (215, 190, 50), (170, 190, 60)][rng.integers(3)], 12)

    def arc(n: int, visual: bool) -> tuple[list[Part], np.ndarray]:
        us = np.linspace(-bend / 2, bend / 2, n + 1)
        pts = np.stack([radius * np.sin(us), radius * (1 - np.cos(us))], axis=1)
        pts[:, 1] -= (pts[:, 1].max() + pts[:, 1].min()) / 2
        parts = []
        for k in range(n):
            a, b = pts[k], pts[k + 1]
            mid = (a + b) / 2
            r = W / 2 * (0.65 + 0.35 * math.sin(math.pi * (k + 0.5) / n))
            yaw = math.atan2(b[1] - a[1], b[0] - a[0])
            # Cylinder axis z -> x (turn about y), then yaw about z.
            q = _qmul((0, 0, math.sin(yaw / 2), math.cos(yaw / 2)), _Y90)
            parts.append(Part("cylinder", (r, float(np.hypot(*(b - a))) + r * 0.6),
                              pos=(mid[0], mid[1], -W / 2 + r), quat=tuple(q), colour=colour,
                              collide=not visual, visual=visual))  # fmt: skip
        return parts, pts

    drawn, pts = arc(8, True)
    parts = drawn + arc(4, False)[0]
    grasps = []
    for k in (2, 4, 6):
        yaw = math.atan2(*(pts[k + 1] - pts[k - 1])[::-1])
        r = drawn[k].size[0]
        opening = 2 * r * 1.15 + 0.004
        normal = (-math.sin(yaw), math.cos(yaw), 0.0)
        grasps.append(
            GraspSpec((pts[k][0], pts[k][1], -W / 2 + 2 * r), normal, opening, 0.45 * opening)
        )
    brown = _jitter(rng, (90, 65, 30), 10)
    decals = [
        ("fill", _circle_xy(W * 0.14, *pts[0], 8), brown, -1),
        ("fill", _circle_xy(W * 0.12, *pts[-1], 8), brown, -1),
    ]
    return parts, grasps, decals


def _qmul(a, b) -> np.ndarray:
    """Hamilton product of quaternions in (x, y, z, w) order."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])  # fmt: skip


_MAKERS: dict[str, Callable] = {
    "apple": _apple_body,
    "banana": _banana_body,
    "box": _box_body,
    "cans": _cans_body,
    "card": _slab("card", [(240, 240, 235), (60, 110, 200), (200, 40, 40), (40, 150, 70), (215, 180, 80)], _card_decals),
    "cup": _cup_body,
    "knife": _knife_body,
    "mobile phone": _slab("mobile phone", [(30, 30, 35), (200, 200, 205), (215, 180, 80), (90, 170, 200)], _phone_decals),
    "mouse": _mouse_body,
    "notebook": _slab("notebook", _BRIGHT, _notebook_decals),
    "pen": _pen_body,
    "screwdriver": _screwdriver_body,
    "tape": _tape_body,
    "toothpaste": _toothpaste_body,
    "wallet": _slab("wallet", [(90, 60, 40), (30, 30, 30), (140, 90, 50), (120, 30, 30)], _wallet_decals),
}  # fmt: skip

#: The classes the physics world builds.
BODIES: tuple[str, ...] = tuple(sorted(_MAKERS))


def make_body(rng: np.random.Generator, label: str, t: float | None = None) -> BodySpec:
    """Draw one body of class ``label``: size within the class range, colour, mass, grasps.

    ``t`` in [0, 1] fixes the size (0 = smallest, 1 = largest); ``None`` draws it.

    Examples
    --------
    >>> spec = make_body(np.random.default_rng(0), "box", t=0.0)
    >>> [round(2 * float(h), 3) for h in spec.parts[0].size], spec.label
    ([0.08, 0.06, 0.04], 'box')
    """
    parts, grasps, decals = _MAKERS[label](rng, t)
    lo, hi = _MASS[label]
    return BodySpec(
        label=label,
        parts=parts,
        mass=float(rng.uniform(lo, hi)),
        friction=_FRICTION[label],
        grasps=grasps,
        rolling=0.002 if label in ("apple", "cans", "pen", "screwdriver") else 0.0005,
        decals=decals,
    )


# --- meshes -----------------------------------------------------------------------------


def quat_matrix(q) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def _box_mesh(h):
    verts, norms, tris = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, v = [a for a in range(3) if a != axis]
            base = len(verts)
            for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis], p[u], p[v] = sign * h[axis], su * h[u], sv * h[v]
                verts.append(p)
                norms.append(n)
            tris += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return np.array(verts), np.array(norms), np.array(tris)


def _cylinder_mesh(r, length, n=16):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([r * np.cos(t), r * np.sin(t)], axis=1)
    verts, norms, tris = [], [], []
    for z in (-length / 2, length / 2):  # side
        for (x, y), a in zip(ring, t, strict=True):
            verts.append((x, y, z))
            norms.append((np.cos(a), np.sin(a), 0.0))
    for k in range(n):
        a, b = k, (k + 1) % n
        tris += [(a, b, n + b), (a, n + b, n + a)]
    for sign in (-1.0, 1.0):  # caps
        centre = len(verts)
        verts.append((0.0, 0.0, sign * length / 2))
        norms.append((0.0, 0.0, sign))
        for x, y in ring:
            verts.append((x, y, sign * length / 2))
            norms.append((0.0, 0.0, sign))
        for k in range(n):
            a, b = centre + 1 + k, centre + 1 + (k + 1) % n
            tris.append((centre, a, b) if sign > 0 else (centre, b, a))
    return np.array(verts, float), np.array(norms, float), np.array(tris)


def _dome_mesh(a, b, c, cut, n=10, m=16):
    """An ellipsoid with semi-axes a, b, c, flattened where z < -cut * c."""
    verts, norms, tris = [], [], []
    for i in range(n + 1):
        phi = np.pi * i / n - np.pi / 2
        for j in range(m):
            th = 2 * np.pi * j / m
            p = np.array(
                [a * np.cos(phi) * np.cos(th), b * np.cos(phi) * np.sin(th), c * np.sin(phi)]
            )
            nrm = np.array([p[0] / a**2, p[1] / b**2, p[2] / c**2])
            if p[2] < -cut * c:
                p[2] = -cut * c
                nrm = np.array([0.0, 0.0, -1.0])
            verts.append(p)
            norms.append(nrm / np.linalg.norm(nrm))
    for i in range(n):
        for j in range(m):
            p0, p1 = i * m + j, i * m + (j + 1) % m
            q0, q1 = p0 + m, p1 + m
            tris += [(p0, p1, q1), (p0, q1, q0)]
    return np.array(verts), np.array(norms), np.array(tris)


def _outward(v: np.ndarray, n: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Triangles wound counter-clockwise seen from outside (the side the normals point to)."""
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    face = np.cross(b - a, c - a)
    wrong = np.einsum("ij,ij->i", face, n[t].sum(axis=1)) < 0
    t = t.copy()
    t[wrong] = t[wrong][:, ::-1]
    return t


def collision_hull(part: Part) -> np.ndarray:
    """Vertices (body frame) of a coarse convex hull for a ``dome`` part's collision shape."""
    v, _, _ = _dome_mesh(*part.size, part.cut, n=6, m=10)
    return np.unique(np.round(v @ quat_matrix(part.quat).T + np.asarray(part.pos), 6), axis=0)


def part_mesh(part: Part) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, normals (both [V, 3], body frame) and triangles [T, 3] of one part."""
    if part.kind == "box":
        v, n, t = _box_mesh(part.size)
    elif part.kind == "cylinder":
        v, n, t = _cylinder_mesh(*part.size)
    elif part.kind == "sphere":
        r = part.size[0]
        v, n, t = _dome_mesh(r, r, r, 1.0)
    elif part.kind == "dome":
        v, n, t = _dome_mesh(*part.size, part.cut)
    else:
        raise ValueError(f"unknown part kind {part.kind!r}")
    v, n = np.asarray(v, float), np.asarray(n, float)
    t = _outward(v, n, np.asarray(t))
    rot = quat_matrix(part.quat)
    return v @ rot.T + np.asarray(part.pos), n @ rot.T, t


def body_mesh(spec: BodySpec):
    """The body's merged visual mesh: vertices, normals, uvs (planar from above), triangles,
    the xy extent ``(x0, y0, x1, y1)`` the uvs span, and each drawn part's vertices (for
    silhouettes and painting, in the order of the drawn parts). Cached on the spec."""
    if spec.mesh is not None:
        return spec.mesh
    vs, ns, ts, pieces = [], [], [], []
    base = 0
    for part in spec.parts:
        if not part.visual:
            continue
        v, n, t = part_mesh(part)
        vs.append(v)
        ns.append(n)
        ts.append(t + base)
        pieces.append(v)
        base += len(v)
    v, n, t = np.concatenate(vs), np.concatenate(ns), np.concatenate(ts)
    x0, y0 = v[:, :2].min(axis=0) - 1e-4
    x1, y1 = v[:, :2].max(axis=0) + 1e-4
    uv = np.stack([(v[:, 0] - x0) / (x1 - x0), (v[:, 1] - y0) / (y1 - y0)], axis=1)
    spec.mesh = (v, n, uv, t, (x0, y0, x1, y1), pieces)
    return spec.mesh


def paint_texture(
    rng: np.random.Generator, spec: BodySpec, extent, pieces, size: int = 128
) -> np.ndarray:
    """The body's texture, uint8 RGB [size, size, 3]: a drawing of it seen from above.

    Texel (row, col) is body point ``x = x0 + col/size * (x1 - x0)``, ``y = y0 + row/size * ...``,
    the planar mapping :func:`body_mesh` gives the uvs; parts are painted bottom-up.
    """
    x0, y0, x1, y1 = extent
    scale = np.array([size / (x1 - x0), size / (y1 - y0)])

    def px(xy: np.ndarray) -> np.ndarray:
        return np.round((np.asarray(xy)[:, :2] - (x0, y0)) * scale * 8).astype(np.int32)

    image = np.zeros((size, size, 3), np.float32)
    drawn = [p for p in spec.parts if p.visual]
    image[:] = drawn[0].colour
    order = sorted(range(len(drawn)), key=lambda k: float(pieces[k][:, 2].max()))
    for k in order:
        hull = cv2.convexHull(px(pieces[k]))
        cv2.fillConvexPoly(image, hull, drawn[k].colour, cv2.LINE_AA, 3)
    for kind, pts, colour, thick in spec.decals:
        poly = px(pts)
        if kind == "fill":
            cv2.fillPoly(image, [poly], colour, cv2.LINE_AA, 3)
        else:
            cv2.polylines(image, [poly], kind == "loop", colour, max(1, thick), cv2.LINE_AA, 3)
    image += rng.normal(0, 5.0, (size, size, 1)).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8)
