"""Truth from physics in the PyBullet world: what rests on what (the removal test), kept acyclic,
how much of each body is hidden, and which body a gripper closing at a grasp takes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from relgraph_vision.sim._bodies import BodySpec, quat_matrix
from relgraph_vision.sim._camera import Camera

__all__ = [
    "DT",
    "FAR",
    "REMOVAL_METRES",
    "REMOVAL_SECONDS",
    "Body",
    "acyclic",
    "angle",
    "grasp_target",
    "min_area",
    "occlusion",
    "silhouette_area",
    "support_pairs",
]

#: Removal test: ``a`` is on ``b`` when, with ``b`` removed and everything but ``a`` held
#: still, ``a`` moves farther than this (metres, a point on its bounding sphere; or than a quarter of
#: ``b``'s height, when that is less: what lies on a 2 mm card drops 1-2 mm) ...
REMOVAL_METRES = 0.003
#: ... within this much simulated time (seconds).
REMOVAL_SECONDS = 0.2
#: The physics time step, seconds.
DT = 1.0 / 240.0
#: Where a removed body waits during a removal test.
FAR = (0.0, 0.0, -50.0)


@dataclass
class Body:
    """One rigid body of the world: its truth id, PyBullet id, spec and geometry."""

    id: str
    uid: int
    spec: BodySpec
    pieces: list[np.ndarray]  # each part's vertices, body frame
    radius: float  # bounding sphere about the centre of mass
    mass: float
    inertia: tuple[float, float, float]

    def hold(self, pb, client: int) -> None:
        """Pin the body in place (mass 0: PyBullet treats it as static)."""
        pb.changeDynamics(self.uid, -1, mass=0.0, physicsClientId=client)

    def free(self, pb, client: int) -> None:
        """Give a held body back its mass and inertia."""
        pb.changeDynamics(
            self.uid, -1, mass=self.mass, localInertiaDiagonal=list(self.inertia),
            physicsClientId=client,
        )  # fmt: skip


def angle(q0, q1) -> float:
    """Rotation between two orientations, degrees."""
    d = abs(float(np.dot(q0, q1)))
    return math.degrees(2 * math.acos(min(1.0, d)))


def min_area(hw: tuple[int, int]) -> float:
    """Fewest visible pixels of a placed object, the flat generator's limit for this size."""
    return 20 * (min(hw) / 320.0) ** 2


def silhouette_area(pb, c: int, body: Body, camera: Camera) -> int:
    """Pixels of the body's whole silhouette, counting those beyond the image border."""
    pos, orn = pb.getBasePositionAndOrientation(body.uid, physicsClientId=c)
    rot = quat_matrix(orn)
    hulls = [
        cv2.convexHull(np.round(camera.project(piece @ rot.T + pos) * 8).astype(np.int32))
        for piece in body.pieces
    ]
    pts = np.concatenate(hulls).reshape(-1, 2)
    x0, y0 = pts.min(axis=0) // 8 - 1
    x1, y1 = pts.max(axis=0) // 8 + 2
    # A canvas just around the silhouette: parts outside the image count as hidden.
    canvas = np.zeros((int(y1 - y0), int(x1 - x0)), np.uint8)
    for hull in hulls:
        cv2.fillConvexPoly(canvas, hull - (x0 * 8, y0 * 8), 1, cv2.LINE_8, 3)
    return int(np.count_nonzero(canvas))


def occlusion(
    pb, c: int, bodies: Sequence[Body], camera: Camera, seg: np.ndarray
) -> dict[str, tuple[float, int]]:
    """Truth id -> (hidden share of its whole silhouette, visible pixels) in segmentation ``seg``."""
    counts = np.bincount(seg[seg >= 0].reshape(-1), minlength=1)
    out = {}
    for b in bodies:
        visible = int(counts[b.uid]) if b.uid < len(counts) else 0
        full = silhouette_area(pb, c, b, camera)
        out[b.id] = (1.0 - visible / max(full, 1), visible)
    return out


def support_pairs(pb, c: int, bodies: Sequence[Body]) -> list[tuple[int, int]]:
    """Pairs (i, j) of body positions: i rests directly on j (the removal test)."""
    touching: dict[int, list[int]] = {i: [] for i in range(len(bodies))}
    for i in range(len(bodies)):
        for j in range(i + 1, len(bodies)):
            if pb.getClosestPoints(bodies[i].uid, bodies[j].uid, 0.002, physicsClientId=c):
                touching[i].append(j)
                touching[j].append(i)
    if not any(touching.values()):
        return []
    state = pb.saveState(physicsClientId=c)
    steps = int(round(REMOVAL_SECONDS / DT))
    found: dict[tuple[int, int], float] = {}

    def test(i: int, supports: list[int], free: set[int]) -> None:
        """Remove each of ``supports`` in turn, bodies outside ``free`` held still; record
        (i, j) when body i moves."""
        a = bodies[i]
        held = [o for k, o in enumerate(bodies) if k not in free]
        for o in held:
            o.hold(pb, c)
        for j in supports:
            pb.restoreState(state, physicsClientId=c)
            low, high = pb.getAABB(bodies[j].uid, physicsClientId=c)
            # A card is 2 mm thick, and bodies sink into their supports by about half a mm:
            # what lay on it drops by 1-2 mm.
            threshold = min(REMOVAL_METRES, 0.25 * (high[2] - low[2]))
            pb.resetBasePositionAndOrientation(bodies[j].uid, FAR, (0, 0, 0, 1), physicsClientId=c)
            p0, q0 = pb.getBasePositionAndOrientation(a.uid, physicsClientId=c)
            for _ in range(steps):
                pb.stepSimulation(physicsClientId=c)
            p1, q1 = pb.getBasePositionAndOrientation(a.uid, physicsClientId=c)
            moved = (
                float(np.linalg.norm(np.subtract(p1, p0))) + math.radians(angle(q0, q1)) * a.radius
            )
            if moved > threshold:
                found[(i, j)] = moved
        for o in held:
            o.free(pb, c)

    height = {
        i: pb.getBasePositionAndOrientation(b.uid, physicsClientId=c)[0][2]
        for i, b in enumerate(bodies)
    }

    def untangle() -> None:
        # Two bodies can each fall without the other (leaning together): keep the upper one.
        for i, j in list(found):
            if (j, i) in found and (i, j) in found and height[i] < height[j]:
                del found[(i, j)]

    for i, supports in touching.items():
        if supports:
            test(i, supports, {i})
    untangle()
    # A body held still pins what it rests on: a can lying against a chock, with a wallet
    # on it, cannot roll while the wallet is held. Test again with the load free.
    loads: dict[int, set[int]] = {i: set() for i in range(len(bodies))}
    for i, j in found:
        loads[j].add(i)
    for i, supports in touching.items():
        free, todo = {i}, list(loads[i])
        while todo:
            k = todo.pop()
            if k not in free:
                free.add(k)
                todo.extend(loads[k])
        again = [j for j in supports if j not in free and (i, j) not in found]
        if len(free) > 1 and again:
            test(i, again, free)
    pb.restoreState(state, physicsClientId=c)
    pb.removeState(state)
    untangle()
    return acyclic(found)


def acyclic(found: dict[tuple[int, int], float]) -> list[tuple[int, int]]:
    """Drop the weakest edge of each cycle until the support graph is acyclic."""
    import networkx as nx

    graph = nx.DiGraph()
    for (i, j), moved in found.items():
        graph.add_edge(i, j, moved=moved)
    while True:
        try:
            cycle = nx.find_cycle(graph)
        except nx.NetworkXNoCycle:
            return sorted(graph.edges)
        weakest = min(cycle, key=lambda e: graph.edges[e[0], e[1]]["moved"])
        graph.remove_edge(weakest[0], weakest[1])


def _steps_in_image(x, y, dx, dy, w, h) -> tuple[int, int]:
    """Integer steps ``s`` (first, last) for which ``(x + s dx, y + s dy)`` may round into the
    ``w`` x ``h`` image (a pixel's margin kept); ``last < first`` when none can."""
    lo, hi = -math.inf, math.inf
    for p, d, size in ((x, dx, w), (y, dy, h)):
        a, b = -1.0, size  # a margin of half a pixel beyond the rounding bounds
        if abs(d) < 1e-12:
            if not a <= p <= b:
                return 1, 0
            continue
        s0, s1 = sorted(((a - p) / d, (b - p) / d))
        lo, hi = max(lo, s0), min(hi, s1)
    if lo > hi:
        return 1, 0
    return max(-(2**62), math.floor(lo)), min(2**62, math.ceil(hi))


def grasp_target(seg: np.ndarray, grasp, uids: frozenset[int]) -> int | None:
    """The body a parallel gripper closing at ``grasp`` (x, y, w, h, theta) takes, or None.

    The body at the centre; else (the centre over the table, as in a tape's hole) the body
    that the fingers closing from both ends along the grasp's width meet first on both sides.
    """
    h, w = seg.shape
    x, y, width, _, theta = (float(v) for v in grasp)
    cx, cy = int(round(x)), int(round(y))
    if 0 <= cx < w and 0 <= cy < h and int(seg[cy, cx]) in uids:
        return int(seg[cy, cx])
    t = math.radians(theta)
    ux, uy = math.cos(t), math.sin(t)
    last = math.ceil(width / 2 + 1.0) - 1  # the steps 1, 2, ... below width / 2 + 1
    met = []
    for sign in (-1.0, 1.0):
        hit = None
        # Only the steps whose point can fall in the image: a grasp far wider than the image,
        # or centred far off it, costs no more than one crossing of the image.
        first, stop = _steps_in_image(x, y, sign * ux, sign * uy, w, h)
        for s in range(max(1, first), min(last, stop) + 1):
            px, py = int(round(x + sign * s * ux)), int(round(y + sign * s * uy))
            if 0 <= px < w and 0 <= py < h and int(seg[py, px]) in uids:
                hit = int(seg[py, px])
                break
        met.append(hit)
    return met[0] if met[0] is not None and met[0] == met[1] else None
