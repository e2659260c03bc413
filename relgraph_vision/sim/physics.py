"""The PyBullet tabletop world: seeded piles of the 15 synthetic classes, truth from physics, picks.

Each world owns one DIRECT-mode PyBullet client and renders with the CPU TinyRenderer.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

import relgraph
from relgraph import RelGraphError
from relgraph_vision.datasets.records import ImageRecord
from relgraph_vision.datasets.tabletop import (
    SYNTHETIC_CLASSES,
    exact_grasps,
    grasps_from_mask,
    scene_rng,
    table_background,
)
from relgraph_vision.sim import _pile
from relgraph_vision.sim._bodies import (
    BodySpec,
    body_mesh,
    collision_hull,
    make_body,
    paint_texture,
    quat_matrix,
)
from relgraph_vision.sim._camera import CLIP, Camera, draw_camera
from relgraph_vision.sim._pile import TRIES, yaw_quat
from relgraph_vision.sim._pybullet import load_pybullet
from relgraph_vision.sim._truth import (
    DT,
    REMOVAL_METRES,
    REMOVAL_SECONDS,
    Body,
    angle,
    grasp_target,
    min_area,
    occlusion,
    support_pairs,
)
from relgraph_vision.sim._world import (
    DISTURB_DEGREES,
    DISTURB_METRES,
    MODES,
    PickResult,
    WorldClosedError,
    WorldTypeError,
    WorldValueError,
    check_pick_object,
    check_pile_arguments,
    check_world_size,
    view_number,
)
from relgraph_vision.sim.depth import D435, DepthNoise, Observation

__all__ = [
    "AWAY_METRES",
    "FILL",
    "GRIPPER_SPEED",
    "HOLD_NEWTONS",
    "LIFT_METRES",
    "LOOK_SCALE",
    "MODES",
    "PHYSICS_VERSION",
    "REMOVAL_METRES",
    "REMOVAL_SECONDS",
    "PhysicsWorld",
    "PileError",
    "Placement",
    "dataset_world",
    "physics_scene",
]

#: Bumped whenever the same seed would build a different pile or dataset scene; in
#: ``synthetic.json``. 1.2: dataset scenes leave out the 3-s at-rest trial
#: (``PhysicsWorld(..., at_rest=False)``); worlds built for picks keep it and build 1.1's piles.
PHYSICS_VERSION = "1.2"

_SOLVER_ITERATIONS = 15  # PyBullet's default 50 costs 1.6x the time for resting piles
_SETTLE_CHECK = 12  # steps between rest checks
_SETTLE_MAX = 720  # 3 s at most
_REST_LINEAR = 0.005  # m/s
_REST_ANGULAR = 0.05  # rad/s
_TABLE_HALF = 0.8  # the table is 1.6 m square, its top at z = 0
_FALLEN_Z = -0.02  # a centre this far below the table top has fallen off
#: A pick lifts the grasped body this high (metres) ...
LIFT_METRES = 0.15
#: ... then carries it this far sideways, away from the pile (metres) ...
AWAY_METRES = 0.3
#: ... at this speed (metres per second), a parallel gripper's pace.
GRIPPER_SPEED = 0.15
#: The most force the grasp exerts to hold the body on its path (newtons).
HOLD_NEWTONS = 200.0
_TRACK_STEPS = 4  # physics steps between checks of what moved during a lift
_CLEARANCE = 0.02  # metres between a carried body's bounding sphere and the pile's top
#: A closer look comes this share of the world camera's distance to the point it looks at.
LOOK_SCALE = 0.5
#: The settled pile spans this share of the image (its widest side), drawn per pile.
FILL = (0.6, 0.85)


class PileError(RelGraphError, RuntimeError):
    """No pile meeting the request was found within the bounded number of tries."""


@dataclass(frozen=True)
class Placement:
    """One object of a hand-built pile (:meth:`PhysicsWorld.from_placements`).

    It is laid flat at ``(x, y)`` (metres, table centre = 0) turned by ``yaw`` degrees, and
    lowered onto whatever lies below that spot, then the pile settles. ``size`` in [0, 1]
    picks its size within the class range (0 = smallest).
    """

    label: str
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    size: float = 0.5


class PhysicsWorld:
    """A PyBullet pile of synthetic-class objects on a table, seen by an oblique camera.

    ``seed, index`` select the pile as ``render_scene``'s do for the flat generator: the same
    arguments give the same pile, truth and image on one machine (PyBullet is deterministic for
    the same sequence of calls; other machines or PyBullet versions may differ).

    Parameters
    ----------
    seed, index : int
        Non-negative; every random choice is drawn from ``numpy.random.default_rng([seed, index])``.
    n_objects : int, optional
        Objects to place, 2-15 (default: drawn from 2-5). An object that cannot be placed
        visibly (see below) in 8 poses is left out, as in the flat generator, so the pile may
        hold fewer; it always holds at least 2.
    mode : {"stack", "pile"}
        ``stack`` lays objects flat with random yaw, most onto an earlier object; ``pile`` drops
        them with random orientation from 3-12 cm above the pile into a small area.
    under : str, optional
        A class that must end up, by the physics truth after settling, under at least one
        object; it is unique in the pile. Piles are redrawn (deterministically) until it holds.
    size : int or (int, int)
        Image size, square or ``(height, width)``, each 64 to 4096 (as ``render_scene``).
    at_rest : bool, default True
        Redraw a pile that does not stay within 1 mm and 2 degrees for 3 s with nothing
        lifted (``_pile.REST_STEPS``): a pile that creeps would be "disturbed" during any pick,
        which lasts that long. False leaves the trial out, as the datasets do (a still
        image's truth does not need it, and it is half the cost of a scene); the other
        checks (visibility, unloading, the ``under`` request) stay.

    Raises
    ------
    ValueError
        A bad argument (the message names it).
    PileError
        No pile met the request in 40 tries.
    ImportError
        PyBullet is missing (install the ``sim`` extra).

    Notes
    -----
    As in the flat generator, no object of a generated pile is hidden by more than
    ``MAX_OCCLUSION`` of its silhouette (other objects and the image border both hide):
    placements that would are tried again. Truth ids are ``"1".."N"`` in placement order, stable
    for the world's life. Use the world as a context manager, or call :meth:`close`.

    Examples
    --------
    >>> with PhysicsWorld(0, n_objects=3, under="box", size=96) as world:
    ...     scene = world.truth()
    ...     image = world.observe()
    >>> image.shape, [o.label for o in scene.objects].count("box")
    ((96, 96, 3), 1)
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
        at_rest: bool = True,
    ) -> None:
        check_pile_arguments(seed, index, n_objects, mode, under, SYNTHETIC_CLASSES)
        if not isinstance(at_rest, bool):
            raise ValueError(f"at_rest must be True or False; got {at_rest!r}")
        self._open(size)
        self._seed = (int(seed), int(index))
        try:
            rng = scene_rng(seed, index)
            for _ in range(TRIES):
                if _pile.generate(self, rng, n_objects, mode, under, at_rest):
                    break
            else:
                raise PileError(
                    f"no {mode} pile of seed {seed}, index {index}"
                    + (f" with a {under!r} under another object" if under else "")
                    + f" in {TRIES} tries"
                )
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_placements(
        cls,
        placements: Sequence[Placement],
        *,
        seed: int = 0,
        size: int | tuple[int, int] = 320,
    ) -> PhysicsWorld:
        """A world holding exactly the given objects, laid down in order (for tests and demos).

        Each object is lowered onto whatever lies under its ``(x, y)`` and settled before the
        next; colours, textures, the camera and the light are drawn from ``seed``. Occlusion is
        not checked: an object may be hidden (its truth box is then ``None``).

        Parameters
        ----------
        placements : sequence of Placement
            At least one; labels must be synthetic classes.
        seed : int
            Seed of the looks and the camera.
        size : int or (int, int)
            Image size.

        Returns
        -------
        PhysicsWorld

        Examples
        --------
        >>> world = PhysicsWorld.from_placements(
        ...     [Placement("box", size=1.0), Placement("box", size=0.0)], size=64)
        >>> [(r.subject, r.object) for r in world.truth().relations]
        [('2', '1')]
        >>> world.close()
        """
        placements = list(placements)
        if not placements:
            raise ValueError("placements is empty; give at least one Placement")
        for k, pl in enumerate(placements):
            if not isinstance(pl, Placement):
                raise ValueError(f"placements[{k}] is not a Placement: {pl!r}")
            if pl.label not in SYNTHETIC_CLASSES:
                raise ValueError(
                    f"placements[{k}] has unknown class {pl.label!r}; expected one of "
                    + ", ".join(SYNTHETIC_CLASSES)
                )
            if not 0.0 <= pl.size <= 1.0:
                raise ValueError(f"placements[{k}].size must be in [0, 1]; got {pl.size!r}")
        self = cls.__new__(cls)
        self._open(size)
        self._seed = (int(seed), 0)
        try:
            rng = scene_rng(seed, 0)
            self._reset(rng)
            spread = max(0.15, max(math.hypot(p.x, p.y) for p in placements) + 0.15)
            self._camera = draw_camera(rng, (0.0, 0.0, 0.02), spread, *self._hw)
            for pl in placements:
                spec = make_body(rng, pl.label, pl.size)
                body = self._add(rng, spec, (pl.x, pl.y), yaw_quat(pl.yaw), drop=0.002)
                self._settle()
                self._bodies.append(body)
            self._aim(rng)
            self._remove_lost()
        except BaseException:
            self.close()
            raise
        return self

    # --- public ---------------------------------------------------------------------------

    @property
    def camera(self) -> Camera:
        """The camera (pose, image size, light); fixed for the world's life."""
        return self._camera

    @property
    def labels(self) -> dict[str, str]:
        """Truth id -> class of every object now in the world."""
        return {b.id: b.spec.label for b in self._bodies}

    def observe(self) -> np.ndarray:
        """An RGB image of the pile as it is now: uint8, shape (H, W, 3)."""
        self._ensure_truth()
        self._looks += 1
        return self._rgb.copy()

    def truth(self) -> relgraph.Scene:
        """The pile now: visible boxes and grasps in ``observe()``'s pixels, and ``on`` records.

        ``a on b`` when b directly supports a: with everything but ``a`` held still and ``b``
        removed, ``a`` moves more than ``REMOVAL_METRES`` (or a quarter of ``b``'s height, if less)
        within ``REMOVAL_SECONDS`` (tested
        for pairs in contact only). Boxes are the visible part (segmentation mask); grasps
        are the object's geometric grasps projected into the image, kept where a gripper
        closing there would take this object (else grasps fitted to the visible part). A
        wholly hidden object has no box and no grasps. Cached until the next pick.
        """
        self._ensure_truth()
        return self._scene

    def record(self, image_id: str = "000000") -> ImageRecord:
        """The truth as a VMRD :class:`ImageRecord` (what ``synth --world physics`` writes)."""
        self._ensure_truth()
        return replace(self._record, image_id=image_id)

    def observe_rgbd(self, noise: DepthNoise | None = D435) -> Observation:
        """The pile as it is now, through the RGB-D camera: colour, depth, segmentation,
        intrinsics and table plane, all from the one render that ``observe()`` shows.

        Parameters
        ----------
        noise : DepthNoise or None
            The depth camera's noise (default :data:`D435`); ``None`` gives exact depth. The
            noise is seeded by the world's seed and the number of picks made, so the same
            world gives the same reading at the same moment.

        Returns
        -------
        Observation

        Examples
        --------
        >>> with PhysicsWorld(0, n_objects=2, size=64) as world:
        ...     exact, noisy = world.observe_rgbd(None), world.observe_rgbd()
        >>> exact.depth.dtype, exact.depth.shape, bool(exact.depth.min() > 0)
        (dtype('float32'), (64, 64), True)
        >>> bool(np.abs(noisy.depth - exact.depth)[noisy.depth > 0].max() < 0.02)
        True
        """
        self._ensure_truth()
        self._looks += 1
        return self._observation(0, noise)

    @property
    def looks(self) -> int:
        """Images taken so far: calls of ``observe``, ``observe_rgbd`` and ``look``."""
        return self._looks

    def look(
        self,
        u: float,
        v: float,
        *,
        view: int | Observation | None = None,
        distance: float | None = None,
        noise: DepthNoise | None = D435,
    ) -> Observation:
        """A closer look, as a wrist camera gives: the camera comes towards the point seen at
        pixel ``(u, v)`` of ``view`` and looks at it from ``distance``.

        The point is the pixel's exact depth back-projected (where nothing is seen, the pixel's
        ray meets the table plane). The camera keeps the world camera's direction, light, image
        size and intrinsics; only its target and distance change. The view lasts until the next
        pick: ``pick(detection, view=observation)`` takes a detection made in it.

        Parameters
        ----------
        u, v : float
            Pixel (x right, y down) of the image of ``view``; inside it.
        view : int or Observation, optional
            The view the pixel is in: default 0, ``observe()``'s image.
        distance : float, optional
            Metres from the point, in ``(CLIP[0], camera.distance]``; default ``LOOK_SCALE``
            times the world camera's distance (twice as close, twice as large).
        noise : DepthNoise or None
            The depth noise, as :meth:`observe_rgbd`.

        Returns
        -------
        Observation
            Its ``view`` is the look's number (1, 2, ... in the world's life).

        Raises
        ------
        WorldTypeError, WorldValueError
            A pixel or distance of the wrong type or out of range; a view that does not exist
            or was taken before the last pick.
        WorldClosedError
            After :meth:`close`.

        Examples
        --------
        >>> with PhysicsWorld(0, n_objects=2, size=64) as world:
        ...     near = world.look(32, 32)
        ...     far = world.observe_rgbd(None)
        >>> near.view, near.rgb.shape
        (1, (64, 64, 3))
        >>> bool(np.median(near.depth[near.depth > 0]) < np.median(far.depth[far.depth > 0]))
        True
        """
        self._ensure_truth()
        number = view_number(view)
        camera, depth = self._view(number)[:2]
        for name, value in (("u", u), ("v", v)):
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.integer, np.floating)
            ):
                raise WorldTypeError(f"{name} must be a number; got {value!r}"[:200])
        if not (-0.5 <= u <= camera.width - 0.5 and -0.5 <= v <= camera.height - 0.5):
            raise WorldValueError(
                f"pixel ({u!r}, {v!r}) is outside view {number}'s "
                f"{camera.width} x {camera.height} image"
            )
        if distance is None:
            distance = LOOK_SCALE * self._camera.distance
        if isinstance(distance, bool) or not isinstance(distance, (int, float, np.floating)):
            raise WorldTypeError(f"distance must be a number of metres; got {distance!r}"[:200])
        if not CLIP[0] < distance <= self._camera.distance:
            raise WorldValueError(
                f"distance must be in ({CLIP[0]}, {self._camera.distance:.3f}] metres (no "
                f"farther than the world camera); got {distance!r}"
            )
        point = _seen_point(camera, depth, float(u), float(v))
        close = replace(camera, target=tuple(float(c) for c in point), distance=float(distance))
        rgb, exact, seg = self._render(close)
        self._views.append((close, exact, seg, rgb, self._picks))
        self._looks += 1
        return self._observation(len(self._views) - 1, noise)

    def _view(self, number: int):
        """(camera, exact depth, PyBullet segmentation, rgb) of view ``number``, refused when
        it does not exist or the pile has changed since (a pick)."""
        if number == 0:
            return self._camera, self._depth, self._seg, self._rgb
        if number >= len(self._views):
            raise WorldValueError(
                f"view {number} does not exist: {len(self._views) - 1} closer looks were taken"
            )
        camera, depth, seg, rgb, picks = self._views[number]
        if picks != self._picks:
            raise WorldValueError(
                f"view {number} was taken before the last pick and shows the pile as it was; "
                "look again"
            )
        return camera, depth, seg, rgb

    def _observation(self, number: int, noise: DepthNoise | None) -> Observation:
        camera, depth, seg, rgb = self._view(number)
        depth = depth.copy()
        if noise is not None:
            stream = [*self._seed, self._picks, 11] + ([number] if number else [])
            depth = noise.apply(depth, rgb, np.random.default_rng(stream), camera.intrinsics)
        ids = np.zeros(max(self._uids | {self._table}) + 2, np.int32)
        for b in self._bodies:
            ids[b.uid] = int(b.id)
        return Observation(
            rgb=rgb.copy(),
            depth=depth,
            segmentation=ids[seg],  # -1 (nothing) reads the last entry, 0
            intrinsics=camera.intrinsics,
            table_plane=camera.table_plane,
            view=number,
        )

    def instance_masks(self) -> np.ndarray:
        """uint16 [H, W]: ``k + 1`` where :meth:`record`'s object ``k`` is visible, else 0
        (what ``masks/NNNNNN.png`` holds)."""
        self._ensure_truth()
        return self._masks.copy()

    def pick(self, obj: relgraph.SceneObject, view: int | Observation | None = None) -> PickResult:
        """Grasp the body under ``obj``, lift it and carry it away, let the rest settle and
        report what moved.

        The grasped body is the one at the centre of ``obj``'s top grasp (highest score) in the
        segmentation of the image ``obj`` was detected in (``view``: default ``observe()``'s;
        a closer look's observation or its number for a detection made in that look: the
        world finds the body through that view's camera); when the centre is on the table (a tape's hole),
        the body both fingers meet along the closing line. An object without grasps is taken by
        the body whose visible mask covers most of its box. A detection over nothing (table,
        background, two different bodies) is a failed grasp: nothing is removed or moves.

        The grasped body is then held as a gripper holds it (a fixed constraint, so it keeps
        its orientation), lifted ``LIFT_METRES`` straight up (higher where the pile would be in
        the way) and carried ``AWAY_METRES`` sideways, away from the pile, at
        ``GRIPPER_SPEED``, the physics stepping all the while;
        then it leaves the world and the rest settles (3 s at most). Whatever lay on it comes
        along, slides off or falls. An object is disturbed when, at any moment of the pick, it
        is more than ``DISTURB_METRES`` from where it was or turned more than
        ``DISTURB_DEGREES``; and every object the truth had *on* the picked one is disturbed
        whatever its motion (it lost its support). Objects that fell off the table or left the
        camera's view are then removed from the world (they are reported in ``moved`` and
        ``disturbed``, and absent from the next ``truth()``), as VGN removes objects that leave
        its workspace.

        Parameters
        ----------
        obj : relgraph.SceneObject
            A detection in the image of ``view``, or an object of ``truth()``.
        view : int or Observation, optional
            The view ``obj`` was detected in (0, the default, is ``observe()``'s image).

        Returns
        -------
        PickResult
            ``moved`` holds each other object's largest displacement (m) and rotation
            (degrees) during the pick.

        Raises
        ------
        WorldTypeError
            ``obj`` is not a ``relgraph.SceneObject``, or ``view`` not a view.
        WorldValueError
            ``obj`` has neither grasp nor box, or ``view`` does not exist or is older than
            the last pick.
        WorldClosedError
            After :meth:`close`.

        Grasps far wider than the image or centred off it cost no more than one crossing of
        the image (a grasp centred off the image and reaching no body fails).
        """
        check_pick_object(obj)
        pb, c = self._pb, self._client
        self._ensure_truth()
        uid = self._grasped(obj, self._view(view_number(view))[2])
        if uid is None:
            return PickResult(
                picked=None, disturbed=(), moved={b.id: (0.0, 0.0) for b in self._bodies}
            )
        body = next(b for b in self._bodies if b.uid == uid)
        loaded = {r.subject for r in self._scene.relations if r.object == body.id}
        self._bodies.remove(body)
        before = {
            b.id: pb.getBasePositionAndOrientation(b.uid, physicsClientId=c) for b in self._bodies
        }
        moved = {b.id: (0.0, 0.0) for b in self._bodies}

        def track() -> None:
            for b in self._bodies:
                pos, orn = pb.getBasePositionAndOrientation(b.uid, physicsClientId=c)
                p0, q0 = before[b.id]
                now = (float(np.linalg.norm(np.subtract(pos, p0))), angle(q0, orn))
                moved[b.id] = (max(moved[b.id][0], now[0]), max(moved[b.id][1], now[1]))

        self._lift(body, track)
        pb.removeBody(uid, physicsClientId=c)
        self._settle()
        track()
        disturbed = tuple(
            b.id
            for b in self._bodies
            if b.id in loaded or moved[b.id][0] > DISTURB_METRES or moved[b.id][1] > DISTURB_DEGREES
        )
        self._remove_lost()
        self._picks += 1
        self._scene = None
        self._views = self._views[:1] + [(None, None, None, None, -1)] * (len(self._views) - 1)
        return PickResult(picked=body.id, disturbed=disturbed, moved=moved)

    def _lift(self, body: Body, track) -> None:
        """Hold ``body`` at its pose and move it up ``LIFT_METRES`` (or until it clears every
        other body by ``_CLEARANCE``), then ``AWAY_METRES`` horizontally away from the camera's
        target, at ``GRIPPER_SPEED``, calling ``track`` every ``_TRACK_STEPS`` steps."""
        pb, c = self._pb, self._client
        p0, q0 = pb.getBasePositionAndOrientation(body.uid, physicsClientId=c)
        p0 = np.asarray(p0, np.float64)
        out = p0[:2] - np.asarray(self._camera.target[:2])
        out = out / np.linalg.norm(out) if np.linalg.norm(out) > 1e-6 else np.array([1.0, 0.0])
        # Up by LIFT_METRES, and higher if need be, so that the carry clears the pile.
        lowest = p0[2] + LIFT_METRES
        for b in self._bodies:
            clear = pb.getAABB(b.uid, physicsClientId=c)[1][2] + body.radius + _CLEARANCE
            lowest = max(lowest, clear)
        top = np.array([p0[0], p0[1], lowest])
        end = top + (out[0] * AWAY_METRES, out[1] * AWAY_METRES, 0.0)
        held = pb.createConstraint(
            body.uid, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], p0.tolist(),
            childFrameOrientation=q0, physicsClientId=c,
        )  # fmt: skip
        step = GRIPPER_SPEED * DT
        k = 0
        for a, b in ((p0, top), (top, end)):
            n = max(1, int(math.ceil(np.linalg.norm(b - a) / step)))
            for i in range(1, n + 1):
                pb.changeConstraint(
                    held, (a + (b - a) * i / n).tolist(), jointChildFrameOrientation=q0,
                    maxForce=HOLD_NEWTONS, physicsClientId=c,
                )  # fmt: skip
                pb.stepSimulation(physicsClientId=c)
                k += 1
                if k % _TRACK_STEPS == 0:
                    track()
        track()
        pb.removeConstraint(held, physicsClientId=c)

    def close(self) -> None:
        """Disconnect the physics client and delete the textures; the world is unusable after."""
        if getattr(self, "_client", None) is not None:
            try:
                self._pb.disconnect(physicsClientId=self._client)
            except Exception:  # pragma: no cover - already gone
                pass
            self._client = None
        tmp = getattr(self, "_tmp", None)
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> PhysicsWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    # --- building -------------------------------------------------------------------------

    def _open(self, size) -> None:
        self._client = None
        self._tmp = None
        self._pb = load_pybullet()
        self._hw = check_world_size(size)
        self._client = self._pb.connect(self._pb.DIRECT)
        self._tmp = Path(tempfile.mkdtemp(prefix="relgraph-sim-"))
        self._textures = 0
        self._bodies: list[Body] = []
        self._scene = None
        self._picks = 0
        self._looks = 0
        self._views: list[tuple] = [(None, None, None, None, 0)]  # 0: the world camera's

    def _reset(self, rng: np.random.Generator) -> None:
        """Empty the world and build the table with a fresh texture."""
        pb, c = self._pb, self._client
        pb.resetSimulation(physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=DT,
            numSolverIterations=_SOLVER_ITERATIONS,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        self._bodies = []
        self._scene = None
        h = _TABLE_HALF
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[h, h, 0.025], physicsClientId=c)
        verts = [[-h, -h, 0.025], [h, -h, 0.025], [h, h, 0.025], [-h, h, 0.025]]
        vis = pb.createVisualShape(
            pb.GEOM_MESH,
            vertices=verts,
            indices=[0, 1, 2, 0, 2, 3],
            uvs=[[0, 0], [1, 0], [1, 1], [0, 1]],
            normals=[[0, 0, 1]] * 4,
            physicsClientId=c,
        )
        self._table = pb.createMultiBody(
            0, col, vis, basePosition=[0, 0, -0.025], physicsClientId=c
        )
        pb.changeDynamics(self._table, -1, lateralFriction=0.6, physicsClientId=c)
        image = np.clip(table_background(rng, 256, 256), 0, 255).astype(np.uint8)
        self._texture(self._table, image)

    def _texture(self, uid: int, image: np.ndarray) -> None:
        path = self._tmp / f"t{self._textures}.bmp"  # uncompressed: quick to write and read
        self._textures += 1
        cv2.imwrite(str(path), np.ascontiguousarray(image[..., ::-1]))
        tex = self._pb.loadTexture(str(path), physicsClientId=self._client)
        self._pb.changeVisualShape(uid, -1, textureUniqueId=tex, physicsClientId=self._client)

    def _add(self, rng, spec: BodySpec, xy, quat, drop: float) -> Body:
        """Create ``spec``'s body at ``xy`` with orientation ``quat``, its lowest point ``drop``
        metres above the highest thing under its footprint."""
        pb, c = self._pb, self._client
        verts, norms, uvs, tris, extent, pieces = body_mesh(spec)
        rot = quat_matrix(quat)
        world = verts @ rot.T
        lo, hi = world.min(axis=0), world.max(axis=0)
        top = 0.0
        for b in self._bodies:
            a0, a1 = pb.getAABB(b.uid, physicsClientId=c)
            if (
                a0[0] < xy[0] + hi[0]
                and a1[0] > xy[0] + lo[0]
                and a0[1] < xy[1] + hi[1]
                and a1[1] > xy[1] + lo[1]
            ):
                top = max(top, a1[2])
        pos = (float(xy[0]), float(xy[1]), float(top - lo[2] + drop))
        colliding = [p for p in spec.parts if p.collide]
        if len(colliding) == 1 and colliding[0].kind == "dome":
            hull = collision_hull(colliding[0]).tolist()
            col = pb.createCollisionShape(pb.GEOM_MESH, vertices=hull, physicsClientId=c)
        else:
            if any(p.kind == "dome" for p in colliding):
                raise ValueError(f"{spec.label}: a dome part must be the only colliding part")
            kinds = {"box": pb.GEOM_BOX, "cylinder": pb.GEOM_CYLINDER, "sphere": pb.GEOM_SPHERE}
            col = pb.createCollisionShapeArray(
                shapeTypes=[kinds[p.kind] for p in colliding],
                halfExtents=[list(p.size) if p.kind == "box" else [0, 0, 0] for p in colliding],
                radii=[p.size[0] if p.kind != "box" else 0.0 for p in colliding],
                lengths=[p.size[1] if p.kind == "cylinder" else 0.0 for p in colliding],
                collisionFramePositions=[list(p.pos) for p in colliding],
                collisionFrameOrientations=[list(p.quat) for p in colliding],
                physicsClientId=c,
            )
        if spec.lists is None:  # a placement tried again reuses them
            spec.lists = {
                "vertices": verts.tolist(),
                "indices": tris.reshape(-1).tolist(),
                "uvs": uvs.tolist(),
                "normals": norms.tolist(),
            }
        vis = pb.createVisualShape(pb.GEOM_MESH, **spec.lists, physicsClientId=c)
        uid = pb.createMultiBody(
            spec.mass, col, vis, basePosition=pos, baseOrientation=quat, physicsClientId=c
        )
        pb.changeDynamics(
            uid,
            -1,
            lateralFriction=spec.friction,
            rollingFriction=spec.rolling,
            spinningFriction=spec.rolling,
            activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
            physicsClientId=c,
        )
        if spec.texture is None:
            spec.texture = paint_texture(rng, spec, extent, pieces)
        self._texture(uid, spec.texture)
        info = pb.getDynamicsInfo(uid, -1, physicsClientId=c)
        radius = float(np.linalg.norm(verts, axis=1).max())
        return Body(str(self._next_id), uid, spec, pieces, radius, float(info[0]), tuple(info[2]))

    def _aim(self, rng: np.random.Generator) -> None:
        """Point the camera at the settled pile from the distance at which the pile spans
        ``FILL`` of the image (keeping the drawn elevation, azimuth and light)."""
        points = np.concatenate([self._world_points(b) for b in self._bodies])
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre = (float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), float(hi[2] / 2))
        cam = replace(self._camera, target=centre)
        px = cam.project(points)
        half = np.array([cam.width, cam.height]) / 2
        spread = float((np.abs(px - (half - 0.5)) / half).max())
        fill = float(rng.uniform(*FILL))
        self._camera = replace(cam, distance=cam.distance * spread / fill)

    def _world_points(self, body: Body) -> np.ndarray:
        pos, orn = self._pb.getBasePositionAndOrientation(body.uid, physicsClientId=self._client)
        return np.concatenate(body.pieces) @ quat_matrix(orn).T + pos

    @property
    def _next_id(self) -> int:
        return 1 + max((int(b.id) for b in self._bodies), default=0)

    def _settle(self) -> None:
        """Step until every body rests (linear and angular speed small), 3 s at most."""
        pb, c = self._pb, self._client
        for _ in range(0, _SETTLE_MAX, _SETTLE_CHECK):
            for _ in range(_SETTLE_CHECK):
                pb.stepSimulation(physicsClientId=c)
            resting = True
            for b in self._bodies:
                lin, ang = pb.getBaseVelocity(b.uid, physicsClientId=c)
                if np.linalg.norm(lin) > _REST_LINEAR or np.linalg.norm(ang) > _REST_ANGULAR:
                    resting = False
                    break
            if resting:
                return

    def _lost(self, body: Body) -> bool:
        """Fell off the table, or its centre left the image."""
        pos, _ = self._pb.getBasePositionAndOrientation(body.uid, physicsClientId=self._client)
        if pos[2] < _FALLEN_Z:
            return True
        ((x, y),) = self._camera.project([pos])
        return not (-0.5 <= x <= self._hw[1] - 0.5 and -0.5 <= y <= self._hw[0] - 0.5)

    def _remove_lost(self) -> None:
        for b in [b for b in self._bodies if self._lost(b)]:
            self._pb.removeBody(b.uid, physicsClientId=self._client)
            self._bodies.remove(b)
        self._scene = None

    # --- seeing -----------------------------------------------------------------------------

    def _render(
        self, camera: Camera, shadow: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One TinyRenderer call: RGB uint8 [H, W, 3], exact depth float32 [H, W] (metres, 0 =
        nothing) and PyBullet's segmentation int64 [H, W] (body uid, -1 = nothing)."""
        view, proj = camera.matrices()
        _, _, rgba, buffer, seg = self._pb.getCameraImage(
            camera.width,
            camera.height,
            view,
            proj,
            lightDirection=list(camera.light),
            lightAmbientCoeff=camera.ambient,
            lightDiffuseCoeff=camera.diffuse,
            lightSpecularCoeff=camera.specular,
            shadow=int(shadow),
            renderer=self._pb.ER_TINY_RENDERER,
            physicsClientId=self._client,
        )
        hw = (camera.height, camera.width)
        rgb = np.asarray(rgba, np.uint8).reshape(*hw, 4)[..., :3]
        depth = camera.depth(np.asarray(buffer, np.float32).reshape(hw))
        return np.ascontiguousarray(rgb), depth, np.asarray(seg, np.int64).reshape(hw)

    def _ensure_truth(self, on_pairs: list[tuple[int, int]] | None = None) -> None:
        """Render the pile and work out its truth, unless cached; ``on_pairs`` gives the
        removal test's result when the caller has it already (a new pile's checks)."""
        if getattr(self, "_client", None) is None:
            raise WorldClosedError("this PhysicsWorld is closed; build a new one")
        if self._scene is not None:
            return
        rgb, depth, seg = self._render(self._camera)
        self._rgb, self._depth, self._seg = rgb, depth, seg
        self._occlusion = occlusion(self._pb, self._client, self._bodies, self._camera, seg)
        if on_pairs is None:
            on_pairs = support_pairs(self._pb, self._client, self._bodies)
        rng = np.random.default_rng([*self._seed, self._picks, 7])
        uids = self._uids
        least = min_area(self._hw)
        boxes, grasps, owners, shown = [], [], [], []
        for k, b in enumerate(self._bodies):
            vis = seg == b.uid
            if not vis.any():
                continue
            shown.append(k)
            rows, cols = np.flatnonzero(vis.any(axis=1)), np.flatnonzero(vis.any(axis=0))
            boxes.append([cols[0], rows[0], max(cols[-1], cols[0] + 1), max(rows[-1], rows[0] + 1)])
            own = self._grasps(b, seg)
            if not own and int(vis.sum()) >= least:  # the flat generator's smallest object
                own = [
                    g
                    for g in grasps_from_mask(rng, vis)
                    if np.isfinite(g).all() and grasp_target(seg, g, uids) == b.uid
                ]
            grasps += own
            owners += [len(shown) - 1] * len(own)
        g, corners = exact_grasps(grasps)
        position = {k: i for i, k in enumerate(shown)}
        masks = np.zeros(seg.shape, np.uint16)
        for k, i in position.items():
            masks[seg == self._bodies[k].uid] = i + 1
        self._masks = masks
        record = ImageRecord(
            image_id="000000",
            width=self._hw[1],
            height=self._hw[0],
            indices=tuple(int(self._bodies[k].id) for k in shown),
            names=tuple(self._bodies[k].spec.label for k in shown),
            boxes=np.asarray(boxes, np.float32).reshape(-1, 4),
            on_pairs=tuple(
                sorted(
                    (position[i], position[j])
                    for i, j in on_pairs
                    if i in position and j in position
                )
            ),
            grasps=g,
            grasp_object=np.asarray(owners, np.int64),
            grasp_corners=corners,
            difficult=(False,) * len(shown),
        )
        # Hidden objects are in the truth too (no box, no grasps): the planner must know them.
        scene = record.to_scene()
        hidden = [k for k in range(len(self._bodies)) if k not in position]
        objects = list(scene.objects) + [
            relgraph.SceneObject(id=self._bodies[k].id, label=self._bodies[k].spec.label)
            for k in hidden
        ]
        objects.sort(key=lambda o: int(o.id))
        relations = [
            relgraph.Relation(subject=self._bodies[i].id, object=self._bodies[j].id, kind="on")
            for i, j in sorted(on_pairs)
        ]
        self._record = record
        self._scene = relgraph.Scene(objects=tuple(objects), relations=tuple(relations))

    def _grasps(self, body: Body, seg: np.ndarray) -> list[list[float]]:
        """The body's geometric grasps projected into the image, kept where they take it."""
        pos, orn = self._pb.getBasePositionAndOrientation(body.uid, physicsClientId=self._client)
        rot = quat_matrix(orn)
        out = []
        for g in body.spec.grasps:
            p = rot @ np.asarray(g.point) + pos
            d = rot @ np.asarray(g.direction)
            d[2] = 0.0  # the gripper closes horizontally
            if np.linalg.norm(d) < 1e-6:
                continue
            d /= np.linalg.norm(d)
            e = np.array([-d[1], d[0], 0.0])
            pts = self._camera.project(
                [
                    p,
                    p - d * g.opening / 2,
                    p + d * g.opening / 2,
                    p - e * g.plate / 2,
                    p + e * g.plate / 2,
                ]
            )
            centre = pts[0]
            w = float(np.hypot(*(pts[2] - pts[1])))
            h = float(np.hypot(*(pts[4] - pts[3])))
            theta = math.degrees(math.atan2(*(pts[2] - pts[1])[::-1]))
            grasp = [float(centre[0]), float(centre[1]), w, max(h, 2.0), theta]
            if w > 1.0 and grasp_target(seg, grasp, self._uids) == body.uid:
                out.append(grasp)
        return out

    @property
    def _uids(self) -> frozenset[int]:
        return frozenset(b.uid for b in self._bodies)

    def _grasped(self, obj: relgraph.SceneObject, seg: np.ndarray) -> int | None:
        """The body a pick of ``obj`` takes, seen through the segmentation ``seg`` of its view."""
        if obj.grasps:
            top = max(obj.grasps, key=lambda g: g.score)
            return grasp_target(seg, [top.x, top.y, top.w, top.h, top.theta], self._uids)
        if obj.bbox is None:
            return None
        x1, y1, x2, y2 = (min(max(float(v), -1.0), 1e6) for v in obj.bbox)
        h, w = seg.shape
        c0, c1 = max(0, int(math.floor(x1))), min(w, int(math.ceil(x2)) + 1)
        r0, r1 = max(0, int(math.floor(y1))), min(h, int(math.ceil(y2)) + 1)
        crop = seg[r0:r1, c0:c1]
        best, count = None, 0
        for uid in self._uids:
            n = int(np.count_nonzero(crop == uid))
            if n > count:
                best, count = uid, n
        return best

    # --- truth from physics -------------------------------------------------------------------


def _seen_point(camera: Camera, depth: np.ndarray, u: float, v: float) -> np.ndarray:
    """The world point seen at pixel ``(u, v)``: its exact ``depth`` back-projected, or where
    nothing is seen, where the pixel's ray meets the table top (else the camera's target)."""
    fx, fy, cx, cy = camera.intrinsics
    h, w = depth.shape
    z = float(depth[min(h - 1, max(0, round(v))), min(w - 1, max(0, round(u)))])
    ray = camera.rotation.T @ np.array([(u - cx) / fx, (v - cy) / fy, 1.0])  # world, per metre z
    if z > 0:
        return camera.eye + z * ray
    if ray[2] < -1e-9:
        return camera.eye + (-camera.eye[2] / ray[2]) * ray
    return np.asarray(camera.target, np.float64)


def dataset_world(
    seed: int, index: int, size: int | tuple[int, int] = 320, *, at_rest: bool = False
) -> PhysicsWorld:
    """The world of scene ``index`` of physics dataset ``seed``: a ``stack`` pile for even
    indices, a ``pile`` pile for odd ones, of 2-5 objects, without the at-rest trial unless
    ``at_rest`` (``PHYSICS_VERSION`` 1.1's scenes). What :func:`physics_scene` and
    ``synth --world physics`` render."""
    mode = "stack" if index % 2 == 0 else "pile"
    return PhysicsWorld(seed, index, mode=mode, size=size, at_rest=at_rest)


def physics_scene(
    seed: int,
    index: int,
    size: int | tuple[int, int] = 320,
    image_id: str = "000000",
    *,
    at_rest: bool = False,
) -> tuple[np.ndarray, ImageRecord]:
    """Scene ``index`` of dataset ``seed`` as ``synth --world physics`` writes it
    (``at_rest=True``: as ``synth --at-rest`` and ``PHYSICS_VERSION`` 1.1 wrote it).

    Even indices are ``stack`` piles, odd ones ``pile`` piles, of 2-5 objects.

    Returns
    -------
    image : numpy.ndarray
        uint8 [H, W, 3], RGB.
    record : ImageRecord
        Its VMRD annotations (ids = VMRD indices, the truth ids).

    Examples
    --------
    >>> image, record = physics_scene(0, 1, 64)
    >>> image.shape, len(record.names) == len(record.boxes) >= 2
    ((64, 64, 3), True)
    """
    with dataset_world(seed, index, size, at_rest=at_rest) as world:
        return world.observe(), world.record(image_id)
