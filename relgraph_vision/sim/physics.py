"""The PyBullet tabletop world: seeded piles of the 15 synthetic classes, truth from physics, picks.

Each world owns one DIRECT-mode PyBullet client and renders with the CPU TinyRenderer.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

import relgraph
from relgraph import RelGraphError
from relgraph_vision.datasets._records import ImageRecord
from relgraph_vision.datasets.synthetic import (
    MAX_OCCLUSION,
    SYNTHETIC_CLASSES,
    _background,
    _exact_grasps,
    _grasps_of,
    _scene_rng,
    _size,
)
from relgraph_vision.sim._bodies import (
    BodySpec,
    body_mesh,
    collision_hull,
    make_body,
    paint_texture,
    quat_matrix,
)
from relgraph_vision.sim._camera import Camera, draw_camera
from relgraph_vision.sim._world import (
    DISTURB_DEGREES,
    DISTURB_METRES,
    MODES,
    PickResult,
    check_pile_arguments,
)

__all__ = [
    "FILL",
    "MODES",
    "PHYSICS_VERSION",
    "REMOVAL_METRES",
    "REMOVAL_SECONDS",
    "PhysicsWorld",
    "PileError",
    "Placement",
    "physics_scene",
]

#: Bumped whenever the same seed would build a different pile; in ``synthetic.json``.
PHYSICS_VERSION = "1.0"

# Pile modes (``_world.MODES``): ``pile`` drops objects from above into a small area (as VGN's
# pile scenes); ``stack`` lays them down flat, most onto an earlier object, the ``under`` class
# first.
#: Removal test: ``a`` is on ``b`` when, with ``b`` removed and everything but ``a`` held
#: still, ``a`` moves farther than this (metres, a point on its bounding sphere; or than a quarter of
#: ``b``'s height, when that is less: what lies on a 2 mm card drops 1-2 mm) ...
REMOVAL_METRES = 0.003
#: ... within this much simulated time (seconds).
REMOVAL_SECONDS = 0.2

_DT = 1.0 / 240.0
_SOLVER_ITERATIONS = 15  # PyBullet's default 50 costs 1.6x the time for resting piles
_SETTLE_CHECK = 12  # steps between rest checks
_SETTLE_MAX = 720  # 3 s at most
_REST_LINEAR = 0.005  # m/s
_REST_ANGULAR = 0.05  # rad/s
_TABLE_HALF = 0.8  # the table is 1.6 m square, its top at z = 0
_FALLEN_Z = -0.02  # a centre this far below the table top has fallen off
_TRIES = 40  # whole piles tried before giving up
_PLACE_TRIES = 8  # poses tried per object before leaving it out
_STACK_OBJECT = 0.7  # in stack mode, chance that an object is put onto an earlier one
_FAR = (0.0, 0.0, -50.0)
_UNLOAD_STEPS = 120  # 0.5 s of physics after lifting a load off (the generation check)
#: The settled pile spans this share of the image (its widest side), drawn per pile.
FILL = (0.6, 0.85)  # where a removed body waits during a removal test


class PileError(RelGraphError, RuntimeError):
    """No pile meeting the request was found within the bounded number of tries."""


def _pybullet():
    """Import PyBullet (lazily, so that ``relgraph_vision.sim`` imports without it), keeping its
    C-level build banner off stderr, where a CLI's one-line errors go."""
    import sys

    if sys.modules.get("pybullet") is not None:
        return sys.modules["pybullet"]
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no real stderr (e.g. captured): import plainly
        saved = None
    try:
        if saved is not None:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)
            os.close(devnull)
        import pybullet
    except ImportError as err:
        raise ImportError(
            "relgraph_vision.sim.PhysicsWorld needs PyBullet, which is not installed; "
            "install the 'sim' extra: pip install 'relgraph[sim]'"
        ) from err
    finally:
        if saved is not None:
            try:  # the banner sits in C's stdio buffer: flush it into /dev/null first
                import ctypes

                ctypes.CDLL(None).fflush(None)
            except (OSError, AttributeError):  # pragma: no cover - no C library to flush
                pass
            os.dup2(saved, 2)
            os.close(saved)
    return pybullet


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


@dataclass
class _Body:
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


def _yaw_quat(deg: float) -> tuple[float, float, float, float]:
    t = math.radians(deg) / 2
    return (0.0, 0.0, math.sin(t), math.cos(t))


def _angle(q0, q1) -> float:
    """Rotation between two orientations, degrees."""
    d = abs(float(np.dot(q0, q1)))
    return math.degrees(2 * math.acos(min(1.0, d)))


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
    ) -> None:
        check_pile_arguments(seed, index, n_objects, mode, under, SYNTHETIC_CLASSES)
        self._open(size)
        self._seed = (int(seed), int(index))
        try:
            rng = _scene_rng(seed, index)
            for _ in range(_TRIES):
                if self._generate(rng, n_objects, mode, under):
                    break
            else:
                raise PileError(
                    f"no {mode} pile of seed {seed}, index {index}"
                    + (f" with a {under!r} under another object" if under else "")
                    + f" in {_TRIES} tries"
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
            rng = _scene_rng(seed, 0)
            self._reset(rng)
            spread = max(0.15, max(math.hypot(p.x, p.y) for p in placements) + 0.15)
            self._camera = draw_camera(rng, (0.0, 0.0, 0.02), spread, *self._hw)
            for pl in placements:
                spec = make_body(rng, pl.label, pl.size)
                body = self._add(rng, spec, (pl.x, pl.y), _yaw_quat(pl.yaw), drop=0.002)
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

    def pick(self, obj: relgraph.SceneObject) -> PickResult:
        """Grasp the body under ``obj``, remove it, let the rest settle and report what moved.

        The grasped body is the one at the centre of ``obj``'s top grasp (highest score) in the
        segmentation of ``observe()``'s image; when the centre is on the table (a tape's hole),
        the body both fingers meet along the closing line. An object without grasps is taken by
        the body whose visible mask covers most of its box. A detection over nothing (table,
        background, two different bodies) is a failed grasp: nothing is removed or moves.

        After removal the physics runs until every body rests (3 s at most). Every remaining
        object that moved more than ``DISTURB_METRES`` or turned more than ``DISTURB_DEGREES``
        is disturbed. Objects that fell off the table or left the camera's view are then removed
        from the world (they are reported in ``moved`` and ``disturbed``, and absent from the
        next ``truth()``), as VGN removes objects that leave its workspace.

        Parameters
        ----------
        obj : relgraph.SceneObject
            A detection in ``observe()``'s image, or an object of ``truth()``.

        Returns
        -------
        PickResult
        """
        pb = self._pb
        self._ensure_truth()
        uid = self._grasped(obj)
        if uid is None:
            return PickResult(
                picked=None, disturbed=(), moved={b.id: (0.0, 0.0) for b in self._bodies}
            )
        body = next(b for b in self._bodies if b.uid == uid)
        self._bodies.remove(body)
        before = {
            b.id: pb.getBasePositionAndOrientation(b.uid, physicsClientId=self._client)
            for b in self._bodies
        }
        pb.removeBody(uid, physicsClientId=self._client)
        self._settle()
        moved: dict[str, tuple[float, float]] = {}
        for b in self._bodies:
            pos, orn = pb.getBasePositionAndOrientation(b.uid, physicsClientId=self._client)
            p0, q0 = before[b.id]
            moved[b.id] = (float(np.linalg.norm(np.subtract(pos, p0))), _angle(q0, orn))
        disturbed = tuple(
            b.id
            for b in self._bodies
            if moved[b.id][0] > DISTURB_METRES or moved[b.id][1] > DISTURB_DEGREES
        )
        self._remove_lost()
        self._picks += 1
        self._scene = None
        return PickResult(picked=body.id, disturbed=disturbed, moved=moved)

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
        self._pb = _pybullet()
        self._hw = _size(size)
        self._client = self._pb.connect(self._pb.DIRECT)
        self._tmp = Path(tempfile.mkdtemp(prefix="relgraph-sim-"))
        self._textures = 0
        self._bodies: list[_Body] = []
        self._scene = None
        self._picks = 0

    def _reset(self, rng: np.random.Generator) -> None:
        """Empty the world and build the table with a fresh texture."""
        pb, c = self._pb, self._client
        pb.resetSimulation(physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=_DT,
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
        image = np.clip(_background(rng, 256, 256), 0, 255).astype(np.uint8)
        self._texture(self._table, image)

    def _texture(self, uid: int, image: np.ndarray) -> None:
        path = self._tmp / f"t{self._textures}.bmp"  # uncompressed: quick to write and read
        self._textures += 1
        cv2.imwrite(str(path), np.ascontiguousarray(image[..., ::-1]))
        tex = self._pb.loadTexture(str(path), physicsClientId=self._client)
        self._pb.changeVisualShape(uid, -1, textureUniqueId=tex, physicsClientId=self._client)

    def _add(self, rng, spec: BodySpec, xy, quat, drop: float) -> _Body:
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
        vis = pb.createVisualShape(
            pb.GEOM_MESH,
            vertices=verts.tolist(),
            indices=tris.reshape(-1).tolist(),
            uvs=uvs.tolist(),
            normals=norms.tolist(),
            physicsClientId=c,
        )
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
        return _Body(str(self._next_id), uid, spec, pieces, radius, float(info[0]), tuple(info[2]))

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

    def _world_points(self, body: _Body) -> np.ndarray:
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

    def _lost(self, body: _Body) -> bool:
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

    def _generate(
        self, rng: np.random.Generator, n: int | None, mode: str, under: str | None
    ) -> bool:
        """Try one pile; True when it meets the request (else the caller tries again)."""
        pb, c = self._pb, self._client
        self._reset(rng)
        n = int(rng.integers(2, 6)) if n is None else int(n)
        if under is None:
            labels = [str(x) for x in rng.choice(SYNTHETIC_CLASSES, size=n, replace=False)]
            if n > 2 and rng.random() < 0.15:  # VMRD scenes sometimes hold two of a kind
                labels[-1] = labels[0]
        else:
            others = [x for x in SYNTHETIC_CLASSES if x != under]
            labels = [under] + [str(x) for x in rng.choice(others, size=n - 1, replace=False)]
        specs = [make_body(rng, lab) for lab in labels]
        if under is None and mode == "stack":  # larger objects first, with some shuffling
            area = [
                np.ptp(body_mesh(s)[0][:, :2], axis=0).prod() * rng.uniform(0.5, 1.5) for s in specs
            ]
            specs = [specs[k] for k in np.argsort(area)[::-1]]
        spread = 0.07 * math.sqrt(n)
        self._camera = draw_camera(rng, (0.0, 0.0, 0.02), spread + 0.06, *self._hw)
        check = replace(
            self._camera, height=max(48, self._hw[0] // 4), width=max(48, self._hw[1] // 4)
        )
        for rank, spec in enumerate(specs):
            for _ in range(_PLACE_TRIES):
                state = pb.saveState(physicsClientId=c)
                if mode == "pile":
                    q = rng.normal(size=4)
                    quat = tuple((q / np.linalg.norm(q)).tolist())
                    r, t = 0.5 * spread * math.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
                    xy = (r * math.cos(t), r * math.sin(t))
                    drop = float(rng.uniform(0.03, 0.12))
                    if under is not None and rank == 1:  # dropped onto the one to lie under
                        pos, _ = pb.getBasePositionAndOrientation(
                            self._bodies[0].uid, physicsClientId=c
                        )
                        xy = tuple(
                            np.asarray(pos[:2]) + rng.normal(0, 0.3 * self._bodies[0].radius, 2)
                        )
                        drop = float(rng.uniform(0.01, 0.05))  # lower, so it stays on top
                else:
                    quat = _yaw_quat(rng.uniform(-180, 180))
                    drop = 0.002
                    onto = None
                    if self._bodies and (
                        under is not None and rank == 1 or rng.random() < _STACK_OBJECT
                    ):
                        onto = (
                            self._bodies[0]
                            if under is not None and rank == 1
                            else self._bodies[int(rng.integers(len(self._bodies)))]
                        )
                    if onto is None:
                        r, t = spread * math.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
                        xy = (r * math.cos(t), r * math.sin(t))
                    elif under is not None and rank == 1:
                        # Off-centre, so that the one underneath stays partly visible.
                        pos, _ = pb.getBasePositionAndOrientation(onto.uid, physicsClientId=c)
                        r, t = onto.radius * rng.uniform(0.2, 0.7), rng.uniform(0, 2 * np.pi)
                        xy = (pos[0] + r * math.cos(t), pos[1] + r * math.sin(t))
                    else:
                        pos, _ = pb.getBasePositionAndOrientation(onto.uid, physicsClientId=c)
                        xy = tuple(np.asarray(pos[:2]) + rng.normal(0, 0.3 * onto.radius, 2))
                body = self._add(rng, spec, xy, quat, drop)
                self._bodies.append(body)
                self._settle()
                ok = not any(self._lost(b) for b in self._bodies) and self._visible_enough(check, 4)
                pb.removeState(state) if ok else None
                if ok:
                    break
                self._bodies.pop()
                pb.removeBody(body.uid, physicsClientId=c)
                pb.restoreState(state, physicsClientId=c)
                pb.removeState(state)
        if len(self._bodies) < 2:
            return False
        self._aim(rng)
        if any(self._lost(b) for b in self._bodies):
            return False
        self._ensure_truth()
        min_area = _min_area(self._hw)
        if any(occ > MAX_OCCLUSION or area < min_area for occ, area in self._occlusion.values()):
            return False
        if under is not None:
            ids = [b.id for b in self._bodies if b.spec.label == under]
            if len(ids) != 1 or not any(r.object == ids[0] for r in self._scene.relations):
                return False
        return self._unloads_cleanly()

    def _unloads_cleanly(self) -> bool:
        """True when the pile is at rest and lifting any object that rests on another disturbs
        nothing else.

        A pile that still creeps (a wallet slowly rolling the pen it lies on) would "disturb"
        objects during any later pick. A support held in place only by its load (a screwdriver
        on a pen, pinned by a box on top; a mouse rocked onto its edge by a leaning box) springs
        back when the load goes: no pick order is then safe and the on/under truth cannot say
        so. Such piles are drawn again.
        """
        pb, c = self._pb, self._client
        loaded: list[str | None] = [None]  # first: nothing lifted, the pile must stay put
        loaded += sorted({r.subject for r in self._scene.relations}, key=int)
        state = pb.saveState(physicsClientId=c)
        try:
            for oid in loaded:
                pb.restoreState(state, physicsClientId=c)
                body = next((b for b in self._bodies if b.id == oid), None)
                before = {
                    b.id: pb.getBasePositionAndOrientation(b.uid, physicsClientId=c)
                    for b in self._bodies
                }
                if body is not None:
                    body.hold(pb, c)
                    pb.resetBasePositionAndOrientation(
                        body.uid, _FAR, (0, 0, 0, 1), physicsClientId=c
                    )
                for _ in range(_UNLOAD_STEPS):
                    pb.stepSimulation(physicsClientId=c)
                if body is not None:
                    body.free(pb, c)
                # Creep is slow: at rest means within 1 mm and 2 degrees in 0.5 s.
                metres, degrees = (
                    (0.001, 2.0) if body is None else (DISTURB_METRES / 2, DISTURB_DEGREES / 2)
                )
                for b in self._bodies:
                    if b is body:
                        continue
                    pos, orn = pb.getBasePositionAndOrientation(b.uid, physicsClientId=c)
                    p0, q0 = before[b.id]
                    if np.linalg.norm(np.subtract(pos, p0)) > metres or _angle(q0, orn) > degrees:
                        return False
            return True
        finally:
            pb.restoreState(state, physicsClientId=c)
            pb.removeState(state)

    # --- seeing -----------------------------------------------------------------------------

    def _render(self, camera: Camera, shadow: bool = True) -> tuple[np.ndarray, np.ndarray]:
        view, proj = camera.matrices()
        _, _, rgba, _, seg = self._pb.getCameraImage(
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
        rgb = np.asarray(rgba, np.uint8).reshape(camera.height, camera.width, 4)[..., :3]
        return np.ascontiguousarray(rgb), np.asarray(seg, np.int64).reshape(
            camera.height, camera.width
        )

    def _silhouette_area(self, body: _Body, camera: Camera) -> int:
        """Pixels of the body's whole silhouette, counting those beyond the image border."""
        pos, orn = self._pb.getBasePositionAndOrientation(body.uid, physicsClientId=self._client)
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

    def _visible_enough(self, camera: Camera, min_area: float) -> bool:
        _, seg = self._render(camera, shadow=False)  # the mask only: shadows change nothing
        counts = np.bincount(seg[seg >= 0].reshape(-1), minlength=1)
        for b in self._bodies:
            visible = int(counts[b.uid]) if b.uid < len(counts) else 0
            full = self._silhouette_area(b, camera)
            if visible < min_area or 1.0 - visible / max(full, 1) > MAX_OCCLUSION:
                return False
        return True

    def _ensure_truth(self) -> None:
        if self._scene is not None:
            return
        rgb, seg = self._render(self._camera)
        self._rgb, self._seg = rgb, seg
        counts = np.bincount(seg[seg >= 0].reshape(-1), minlength=1)
        self._occlusion = {}
        for b in self._bodies:
            visible = int(counts[b.uid]) if b.uid < len(counts) else 0
            full = self._silhouette_area(b, self._camera)
            self._occlusion[b.id] = (1.0 - visible / max(full, 1), visible)
        on_pairs = self._support()
        rng = np.random.default_rng([*self._seed, self._picks, 7])
        uids = self._uids
        min_area = _min_area(self._hw)
        boxes, grasps, owners, shown = [], [], [], []
        for k, b in enumerate(self._bodies):
            vis = seg == b.uid
            if not vis.any():
                continue
            shown.append(k)
            rows, cols = np.flatnonzero(vis.any(axis=1)), np.flatnonzero(vis.any(axis=0))
            boxes.append([cols[0], rows[0], max(cols[-1], cols[0] + 1), max(rows[-1], rows[0] + 1)])
            own = self._grasps(b, seg)
            if not own and int(vis.sum()) >= min_area:  # the flat generator's smallest object
                own = [
                    g
                    for g in _grasps_of(rng, vis)
                    if np.isfinite(g).all() and _grasp_target(seg, g, uids) == b.uid
                ]
            grasps += own
            owners += [len(shown) - 1] * len(own)
        g, corners = _exact_grasps(grasps)
        position = {k: i for i, k in enumerate(shown)}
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

    def _grasps(self, body: _Body, seg: np.ndarray) -> list[list[float]]:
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
            if w > 1.0 and _grasp_target(seg, grasp, self._uids) == body.uid:
                out.append(grasp)
        return out

    @property
    def _uids(self) -> frozenset[int]:
        return frozenset(b.uid for b in self._bodies)

    def _grasped(self, obj: relgraph.SceneObject) -> int | None:
        if obj.grasps:
            top = max(obj.grasps, key=lambda g: g.score)
            return _grasp_target(self._seg, [top.x, top.y, top.w, top.h, top.theta], self._uids)
        if obj.bbox is None:
            return None
        x1, y1, x2, y2 = obj.bbox
        h, w = self._seg.shape
        c0, c1 = max(0, int(math.floor(x1))), min(w, int(math.ceil(x2)) + 1)
        r0, r1 = max(0, int(math.floor(y1))), min(h, int(math.ceil(y2)) + 1)
        crop = self._seg[r0:r1, c0:c1]
        best, count = None, 0
        for uid in self._uids:
            n = int(np.count_nonzero(crop == uid))
            if n > count:
                best, count = uid, n
        return best

    # --- truth from physics -------------------------------------------------------------------

    def _support(self) -> list[tuple[int, int]]:
        """Pairs (i, j) of body positions: i rests directly on j (the removal test)."""
        pb, c = self._pb, self._client
        bodies = self._bodies
        touching: dict[int, list[int]] = {i: [] for i in range(len(bodies))}
        for i in range(len(bodies)):
            for j in range(i + 1, len(bodies)):
                if pb.getClosestPoints(bodies[i].uid, bodies[j].uid, 0.002, physicsClientId=c):
                    touching[i].append(j)
                    touching[j].append(i)
        if not any(touching.values()):
            return []
        state = pb.saveState(physicsClientId=c)
        steps = int(round(REMOVAL_SECONDS / _DT))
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
                pb.resetBasePositionAndOrientation(
                    bodies[j].uid, _FAR, (0, 0, 0, 1), physicsClientId=c
                )
                p0, q0 = pb.getBasePositionAndOrientation(a.uid, physicsClientId=c)
                for _ in range(steps):
                    pb.stepSimulation(physicsClientId=c)
                p1, q1 = pb.getBasePositionAndOrientation(a.uid, physicsClientId=c)
                moved = (
                    float(np.linalg.norm(np.subtract(p1, p0)))
                    + math.radians(_angle(q0, q1)) * a.radius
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
        return _acyclic(found)


def _min_area(hw: tuple[int, int]) -> float:
    """Fewest visible pixels of a placed object, the flat generator's limit for this size."""
    return 20 * (min(hw) / 320.0) ** 2


def _acyclic(found: dict[tuple[int, int], float]) -> list[tuple[int, int]]:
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


def _grasp_target(seg: np.ndarray, grasp, uids: frozenset[int]) -> int | None:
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
    met = []
    for sign in (-1.0, 1.0):
        hit = None
        for s in np.arange(1.0, width / 2 + 1.0):
            px, py = int(round(x + sign * s * ux)), int(round(y + sign * s * uy))
            if 0 <= px < w and 0 <= py < h and int(seg[py, px]) in uids:
                hit = int(seg[py, px])
                break
        met.append(hit)
    return met[0] if met[0] is not None and met[0] == met[1] else None


def physics_scene(
    seed: int, index: int, size: int | tuple[int, int] = 320, image_id: str = "000000"
) -> tuple[np.ndarray, ImageRecord]:
    """Scene ``index`` of dataset ``seed`` as ``synth --world physics`` writes it.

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
    mode = "stack" if index % 2 == 0 else "pile"
    with PhysicsWorld(seed, index, mode=mode, size=size) as world:
        return world.observe(), world.record(image_id)
