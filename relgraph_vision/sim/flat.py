"""The flat world: the synthetic generator's drawn piles, picked from one object at a time.

No physics: a pick removes the object under the chosen detection; it is unsafe when the truth has
something resting on that object. The fast stand-in for :mod:`relgraph_vision.sim.physics`.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

import relgraph
from relgraph_vision.geometry import grasps_to_corners
from relgraph_vision.sim._world import (
    MODES,
    LookNotSupportedError,
    PickResult,
    WorldValueError,
    check_pick_object,
    check_pile_arguments,
    check_world_size,
    view_number,
)

__all__ = ["BOX_COVER", "GRASP_COVER", "MODES", "FlatWorld"]

#: A grasp holds the object that covers at least this share of its rectangle (visible part).
GRASP_COVER = 0.25
#: A detection without grasps is grasped in its box: the object covering at least this share.
BOX_COVER = 0.1
_PILE_TRIES = 100


def _visible_masks(full: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Visible part of each object, given full masks in drawing order (later ones cover)."""
    covered = np.zeros_like(full[0]) if full else None
    visible: list[np.ndarray] = [None] * len(full)  # type: ignore[list-item]
    for k in range(len(full) - 1, -1, -1):
        visible[k] = full[k] & ~covered
        covered |= full[k]
    return visible


def _clip_polygon(points: np.ndarray, width: int, height: int) -> np.ndarray:
    """A convex polygon float [N, 2], itself when it lies within twice the image's larger
    side of the image, else cut to that box (Sutherland-Hodgman): its pixels in the image are
    the polygon's, up to the rounding of the new corners far outside it.

    Examples
    --------
    >>> big = 1e12 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
    >>> np.round(_clip_polygon(big, 4, 4), 2).tolist()
    [[-8.0, 12.0], [-8.0, -8.0], [12.0, -8.0], [12.0, 12.0]]
    """
    pts = np.asarray(points)
    margin = 2.0 * max(width, height)
    lo, hi = -margin, (width + margin, height + margin)
    if pts.size and pts.min() >= lo and pts[:, 0].max() <= hi[0] and pts[:, 1].max() <= hi[1]:
        return pts
    poly = [tuple(p) for p in pts.astype(np.float64)]
    edges = ((0, lo, False), (0, hi[0], True), (1, lo, False), (1, hi[1], True))
    for axis, bound, below in edges:
        out = []
        for k, cur in enumerate(poly):
            prev = poly[k - 1]
            cur_in = cur[axis] <= bound if below else cur[axis] >= bound
            prev_in = prev[axis] <= bound if below else prev[axis] >= bound
            if cur_in != prev_in:
                t = (bound - prev[axis]) / (cur[axis] - prev[axis])
                out.append(tuple(prev[i] + t * (cur[i] - prev[i]) for i in (0, 1)))
            if cur_in:
                out.append(cur)
        poly = out
        if not poly:
            break
    return np.asarray(poly, np.float64).reshape(-1, 2)


class FlatWorld:
    """A flat synthetic pile (``relgraph_vision.datasets.synthetic``) that a robot picks from.

    The pile is the generator's scene ``index`` of ``seed``: with ``under=None`` (and
    ``n_objects=None``) it is exactly the scene :func:`relgraph_vision.render_scene` draws.
    With ``under``, the pile is redrawn (from the same generator) until exactly one object has
    that label and at least one object rests on it, so it is the episode's target.

    ``pick`` grasps the object whose visible part covers the most of the detection's best grasp
    rectangle (at least ``GRASP_COVER`` of it; without grasps, of its box, at least
    ``BOX_COVER``); when none does, the grasp fails and nothing changes. The grasped object
    is removed and the pile redrawn without it (same table, light and textures). Everything
    resting on it, directly or through others, is reported as disturbed; without physics it
    stays where it was drawn, and the relations that held it are dropped with the object.

    Parameters
    ----------
    seed, index : int
        The generator seed and scene number (both >= 0); the same pair gives the same pile.
    n_objects : int, optional
        Objects to try to place, 2 to 15 (one with no room is left out); default 2 to 5, drawn.
    mode : {"stack", "pile"}
        Accepted for the physics world's signature; the flat generator draws both the same way.
    under : str, optional
        A synthetic class that must lie, once, under at least one other object.
    size : int or (int, int)
        Image side, or (height, width), in pixels, each in ``SIZE_RANGE`` (64 to 4096).

    Raises
    ------
    ValueError
        On a bad argument (the message names it), or when no such pile turns up in 100 draws.

    Examples
    --------
    >>> world = FlatWorld(3, under="tape", size=96)
    >>> world.observe().shape
    (96, 96, 3)
    >>> tape = world.truth().get(world.target)
    >>> result = world.pick(tape)  # something rests on the tape: an unsafe pick
    >>> result.picked == tape.id, result.collapse
    (True, True)
    >>> tape.id in world.truth().ids
    False
    """

    def __init__(
        self,
        seed: int,
        index: int = 0,
        *,
        n_objects: int | None = None,
        mode: str = "stack",
        under: str | None = None,
        size: int | tuple[int, int] = 320,
    ) -> None:
        # The generator's package imports torch: only once a world is made.
        from relgraph_vision.datasets import synthetic

        check_pile_arguments(seed, index, n_objects, mode, under, synthetic.SYNTHETIC_CLASSES)
        self.seed, self.index, self.mode, self.under = int(seed), int(index), mode, under
        self.size = check_world_size(size)

        rng = synthetic.scene_rng(seed, index)
        for _ in range(_PILE_TRIES):
            placed, _, on_pairs = synthetic.layout(rng, self.size, under, n_objects)
            if self._acceptable(placed, on_pairs):
                break
        else:
            raise ValueError(
                f"no flat pile of seed {seed}, index {index} has one {under!r} under another "
                f"object in {_PILE_TRIES} draws; try another index"
            )
        self._placed = placed
        self._on_pairs = tuple(on_pairs)
        full = []
        for obj in placed:
            mask = np.zeros(self.size, bool)
            h, w = obj.mask.shape
            mask[obj.y0 : obj.y0 + h, obj.x0 : obj.x0 + w] = obj.mask
            full.append(mask)
        self._full = full
        # The generator draws the picture, then the grasps, from one stream: keep both states,
        # so every later picture and truth starts where the first did.
        self._render_state = rng.bit_generator.state
        self._image: np.ndarray | None = synthetic.paint_layout(rng, placed, self.size)
        self._truth_state = rng.bit_generator.state
        self._removed: set[int] = set()
        self._truth: relgraph.Scene | None = None
        self._visible: dict[str, np.ndarray] = {}
        self.target: str | None = None
        if under is not None:
            self.target = next(str(k + 1) for k, o in enumerate(placed) if o.label == under)

    def _acceptable(self, placed, on_pairs) -> bool:
        if len(placed) < 2:
            return False
        if self.under is None:
            return True
        targets = [k for k, o in enumerate(placed) if o.label == self.under]
        return len(targets) == 1 and any(j == targets[0] for _, j in on_pairs)

    def _rng(self, state: dict) -> np.random.Generator:
        rng = np.random.default_rng()
        rng.bit_generator.state = state
        return rng

    @property
    def n_objects(self) -> int:
        """Objects still on the table."""
        return len(self._placed) - len(self._removed)

    def observe(self) -> np.ndarray:
        """The pile as it is now: uint8 RGB, shape (H, W, 3)."""
        if self._image is None:
            from relgraph_vision.datasets import synthetic

            self._image = synthetic.paint_layout(
                self._rng(self._render_state),
                self._placed,
                self.size,
                hidden=frozenset(self._removed),
            )
        return self._image.copy()

    def truth(self) -> relgraph.Scene:
        """The pile as it is now: ids ``"1".."N"`` (bottom first, kept as objects go), visible
        boxes, grasps and an ``on`` record for each object resting on another."""
        if self._truth is None:
            keep = [k for k in range(len(self._placed)) if k not in self._removed]
            visible = _visible_masks([self._full[k] for k in keep])
            position = {k: n for n, k in enumerate(keep)}
            pairs = [
                (position[a], position[b])
                for a, b in self._on_pairs
                if a in position and b in position
            ]
            from relgraph_vision.datasets import synthetic

            record = synthetic.layout_record(
                self._rng(self._truth_state),
                [self._placed[k] for k in keep],
                visible,
                pairs,
                self.size,
                "000000",
                indices=[k + 1 for k in keep],
            )
            self._truth = record.to_scene()
            self._visible = {str(k + 1): v for k, v in zip(keep, visible, strict=True)}
        return self._truth

    def _region(self, obj: relgraph.SceneObject) -> tuple[np.ndarray, float]:
        """Pixels the gripper closes over for ``obj``, and the share one object must cover."""
        height, width = self.size
        region = np.zeros((height, width), np.uint8)
        if obj.grasps:
            g = obj.grasps[0]
            corners = grasps_to_corners(np.array([[g.x, g.y, g.w, g.h, g.theta]], float))
            # A rectangle reaching far beyond the image (10^12 px overflows OpenCV's int32
            # points) is cut to a box around it first and filled as the convex polygon it is
            # (fillPoly smears such cut polygons along the image border); one nearer is filled
            # as it always was.
            corners = corners.reshape(4, 2)
            inside = _clip_polygon(corners, width, height)
            if inside is corners:
                cv2.fillPoly(region, [np.round(corners).astype(np.int32)], 1)
            elif len(inside) >= 3:
                cv2.fillConvexPoly(region, np.round(inside).astype(np.int32), 1)
            return region.astype(bool), GRASP_COVER
        if obj.bbox is None:
            raise WorldValueError(f"cannot pick {obj.id!r}: it has neither a grasp nor a box")
        x1, y1, x2, y2 = (min(max(float(v), -1.0), 1e6) for v in obj.bbox)
        c0, r0 = max(0, int(np.floor(x1))), max(0, int(np.floor(y1)))
        c1, r1 = min(width, int(np.ceil(x2)) + 1), min(height, int(np.ceil(y2)) + 1)
        region[r0:r1, c0:c1] = 1
        return region.astype(bool), BOX_COVER

    def _grasped(self, obj: relgraph.SceneObject) -> str | None:
        """Truth id of the object a pick of ``obj`` grasps, or None (a failed grasp)."""
        truth = self.truth()
        if obj.id in truth._lookup[1] and truth.get(obj.id) == obj:
            return obj.id  # a truth object: the oracle's own, perfect grasp
        region, cover = self._region(obj)
        area = int(region.sum())
        if area == 0:
            return None
        # The jaws meet the highest object first: of those that fill enough of the region,
        # the one stacked highest (then drawn last) is grasped.
        held = [
            (self._placed[int(i) - 1].level, int(i))
            for i, v in self._visible.items()
            if np.count_nonzero(v & region) >= cover * area
        ]
        return str(max(held)[1]) if held else None

    def look(self, u: float, v: float, *, view: object = None, distance: float | None = None):
        """Not in the flat world: its one picture is drawn, not seen by a camera that can move.

        Raises
        ------
        LookNotSupportedError
            Always (a ``NotImplementedError``); closer looks need ``PhysicsWorld``.
        """
        raise LookNotSupportedError(
            "the flat world has one fixed, drawn picture and no camera to move: closer looks "
            "need the physics world (PhysicsWorld.look)"
        )

    def pick(self, obj: relgraph.SceneObject, view: object = None) -> PickResult:
        """Grasp the object under ``obj`` (a detection or a truth object) and remove it.

        ``view`` is for the World protocol: the flat world has one view, 0 (or None).

        Returns
        -------
        PickResult
            ``picked`` the truth id removed (None: a failed grasp), ``disturbed`` the truth ids
            that rested on it, directly or through others (a collapse when any), ``moved``
            empty (nothing moves without physics).

        Raises
        ------
        WorldTypeError
            If ``obj`` is not a ``relgraph.SceneObject`` (a ``TypeError``), or ``view`` is
            not a view.
        WorldValueError
            If it has neither a grasp nor a box, or ``view`` is not 0 (a ``ValueError``).
        """
        check_pick_object(obj)
        if view_number(view) != 0:
            raise WorldValueError(f"the flat world has one view, 0; got view {view!r}"[:200])
        best = self._grasped(obj)
        if best is None:
            return PickResult(picked=None)
        k = int(best) - 1
        above = {k}
        grew = True
        while grew:  # everything resting on the picked object, directly or through others
            grew = False
            for a, b in self._on_pairs:
                if b in above and a not in above and a not in self._removed:
                    above.add(a)
                    grew = True
        disturbed = tuple(str(a + 1) for a in sorted(above - {k}))
        self._removed.add(k)
        self._image = None
        self._truth = None
        return PickResult(picked=best, disturbed=disturbed)
