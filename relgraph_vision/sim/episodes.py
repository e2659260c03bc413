"""Closed-loop task episodes: a robot must pick a covered target from a pile without a collapse.

Five policies (oracle, open, closed, naive, careful) run in any World; ``relgraph-vision task``
reports them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

import relgraph
from relgraph_vision.datasets.tabletop import SYNTHETIC_CLASSES, check_class
from relgraph_vision.sim._world import LookNotSupportedError, PickResult, World
from relgraph_vision.sim.physics import PileError
from relgraph_vision.sim.worlds import world_class

__all__ = [
    "CAREFUL_FLOOR",
    "CAREFUL_LOOK_VALUE",
    "CAREFUL_THRESHOLD",
    "HEIGHT_GRASP_SCORE",
    "HEIGHT_WINDOW",
    "OUTCOMES",
    "POLICIES",
    "REMOVALS",
    "SENSORS",
    "CarefulPolicy",
    "ClosedLoopPolicy",
    "Decision",
    "Episode",
    "NaivePolicy",
    "OpenLoopPolicy",
    "OraclePolicy",
    "Policy",
    "check_min_success",
    "check_sensor",
    "default_sensor",
    "episode_target",
    "highest_over",
    "make_policy",
    "run_episode",
    "run_episodes",
    "summary_table",
    "uses_depth",
    "world_factory",
]

#: Policy names, as ``relgraph-vision task --policy`` takes them.
POLICIES = ("oracle", "open", "closed", "naive", "careful")
#: How an episode ends: the target picked (a success unless the pick was a collapse), a
#: collapse, two failed grasps in a row, the pick limit (2 x objects), or the policy has
#: nothing left to pick (nothing detected, or an open-loop plan used up).
OUTCOMES = ("target", "collapse", "failed_grasps", "pick_limit", "gave_up")
#: What the detecting policies look with: the colour image alone, or colour and depth.
SENSORS = ("rgb", "rgbd")
#: Consecutive failed grasps that end an episode (VGN's clutter-removal rule).
MAX_CONSECUTIVE_FAILURES = 2
#: The careful policy's success floor when none is given.
CAREFUL_FLOOR = 0.9
#: The careful policy's detection score threshold when none is given: it plans with the unsure
#: detections too, each weighed by its score.
CAREFUL_THRESHOLD = 0.05
#: The value (rise in expected success, ``relgraph.uncertain_pairs``) that makes a pair on the
#: careful policy's plan worth a closer look.
CAREFUL_LOOK_VALUE = 0.05
#: How the careful policy chooses a removal when no plan reaches its floor: ``"height"``, the
#: highest object over the target (depth needed; without it, ``"risk"``), or ``"risk"``, the
#: likeliest clean removal by the relation probabilities.
REMOVALS = ("height", "risk")
#: Half the side, in pixels, of the window of depth readings whose median is a grasp's height.
HEIGHT_WINDOW = 2
#: The grasps the removal by height weighs: those scored at least this (a detection with none
#: is weighed by its best grasp).
HEIGHT_GRASP_SCORE = 0.5
#: A detection the removal by height took as likely on the target is not taken so again while
#: one of its label lies where it was (box IoU at least this): the pick failed, or it was a
#: reading of nothing or of the target itself.
TRIED_IOU = 0.5


# -- decisions and policies ------------------------------------------------------------------
@dataclass(frozen=True)
class Decision:
    """What a policy chose to pick, and what it saw when it chose.

    Attributes
    ----------
    obj : relgraph.SceneObject or None
        The object to pick (a detection, or a truth object for the oracle); None when the
        policy has nothing to pick.
    scene : relgraph.Scene
        The scene it decided on (detected, or the truth).
    plan : relgraph.Plan or None
        The plan it followed, if any.
    note : str
        Why this object (or why nothing), for records and pictures.
    image : numpy.ndarray or None
        The picture it looked at (None for the oracle).
    looks : int
        Images the policy took for this decision (0 for the oracle and for an open-loop
        plan's later steps), closer looks included.
    view : int or None
        The view ``obj`` was detected in, handed to ``world.pick(obj, view=...)``: a closer
        look's number; None for the world's own camera (the pick is then ``pick(obj)``).
    """

    obj: relgraph.SceneObject | None
    scene: relgraph.Scene
    plan: relgraph.Plan | None = None
    note: str = ""
    image: np.ndarray | None = field(default=None, repr=False)
    looks: int = 0
    view: int | None = None


class Policy(Protocol):
    """Chooses the next pick in a world; ``reset`` starts a new episode for a target label."""

    name: str
    needs_model: bool

    def reset(self, world: World, target: str) -> None:
        """Forget the last episode; the robot must now pick the object labelled ``target``."""
        ...

    def decide(self, world: World) -> Decision:
        """Look (or peek at the truth), plan, and say what to pick next."""
        ...


def check_min_success(min_success: float | None) -> None:
    """Refuse a bad success floor: None or a number in [0, 1] (not a bool).

    Examples
    --------
    >>> check_min_success(0.9)
    >>> check_min_success(1.5)
    Traceback (most recent call last):
    ...
    ValueError: min_success must be None or a number in [0, 1]; got 1.5
    """
    if min_success is None:
        return
    if (
        isinstance(min_success, bool)
        or not isinstance(min_success, (int, float))
        or not 0.0 <= float(min_success) <= 1.0
    ):
        raise ValueError(f"min_success must be None or a number in [0, 1]; got {min_success!r}")


def check_sensor(sensor: str | None) -> None:
    """Refuse a sensor that is not None or one of :data:`SENSORS`.

    Examples
    --------
    >>> check_sensor("rgbd")
    >>> check_sensor("lidar")
    Traceback (most recent call last):
    ...
    ValueError: sensor must be None or one of rgb, rgbd; got 'lidar'
    """
    if sensor is not None and sensor not in SENSORS:
        raise ValueError(f"sensor must be None or one of {', '.join(SENSORS)}; got {sensor!r}")


def default_sensor(world: object) -> str:
    """``"rgbd"`` for a world with a depth camera (``observe_rgbd``, the physics world), else
    ``"rgb"`` (the flat world).

    Examples
    --------
    >>> from relgraph_vision.sim import FlatWorld
    >>> default_sensor(FlatWorld)
    'rgb'
    """
    return "rgbd" if callable(getattr(world, "observe_rgbd", None)) else "rgb"


def uses_depth(model: Any) -> bool:
    """Whether ``model`` reads depth (its config's ``relation_input`` is ``"masks+depth"``);
    False for the shipped v3, an ONNX model or None."""
    config = getattr(model, "config", None)
    return getattr(config, "relation_input", "paper") == "masks+depth"


def _plan(scene: relgraph.Scene, target: str, min_success: float | None) -> relgraph.Plan:
    """``relgraph.plan`` to the object id ``target``, with the success floor when one is set."""
    if min_success is None:
        return relgraph.plan(scene, target=target)
    return relgraph.plan(scene, target=target, min_success=float(min_success))


def _first_with_label(scene: relgraph.Scene, label: str) -> relgraph.SceneObject | None:
    """The most confident object labelled ``label`` (the first listed among equals)."""
    found = [o for o in scene.objects if o.label == label]
    return max(found, key=lambda o: o.score) if found else None


def _on(scene: relgraph.Scene, existence: bool = False) -> np.ndarray:
    """[k, x] = P(k on x) (the diagonal 0); with ``existence`` score_k P(k on x), each k
    weighed by the probability that it is there."""
    p_on = scene.to_matrix()[:, :, 0]
    if existence:
        p_on = p_on * np.array([o.score for o in scene.objects])[:, None]
    return p_on


def _risks(scene: relgraph.Scene, existence: bool = False) -> np.ndarray:
    """Each object's risk of something resting on it, every object present: 1 - prod_k(1 - P(k
    on x)), as ``relgraph.Step.risk``; with ``existence`` each k weighed by its score,
    1 - prod_k(1 - score_k P(k on x)), as ``relgraph.plan(..., existence="score")``."""
    return 1.0 - np.prod(1.0 - _on(scene, existence), axis=0)


def _safest(
    scene: relgraph.Scene, existence: bool = False, skip: str | None = None
) -> relgraph.SceneObject | None:
    """The object (other than the id ``skip``) least likely to have something resting on it
    (:func:`_risks`); ties to the higher score."""
    candidates = [x for x, o in enumerate(scene.objects) if o.id != skip]
    if not candidates:
        return None
    risk = _risks(scene, existence)
    best = min(candidates, key=lambda x: (risk[x], -scene.objects[x].score, x))
    return scene.objects[best]


def _grasp_height(heights: np.ndarray, grasp: relgraph.Grasp) -> float | None:
    """The height above the table at ``grasp``'s centre: the median of the readings within
    :data:`HEIGHT_WINDOW` pixels of it; None where there is none."""
    u, v = int(round(grasp.x)), int(round(grasp.y))
    r = HEIGHT_WINDOW
    window = heights[max(0, v - r) : max(0, v + r + 1), max(0, u - r) : max(0, u + r + 1)]
    readings = window[np.isfinite(window)]
    return float(np.median(readings)) if readings.size else None


def _overlaps(a: relgraph.SceneObject, b: relgraph.SceneObject) -> bool:
    """Whether the boxes of ``a`` and ``b`` share any area."""
    if a.bbox is None or b.bbox is None:
        return False
    return min(a.bbox[2], b.bbox[2]) > max(a.bbox[0], b.bbox[0]) and min(
        a.bbox[3], b.bbox[3]
    ) > max(a.bbox[1], b.bbox[1])


def highest_over(
    scene: relgraph.Scene, heights: np.ndarray, goal: relgraph.SceneObject | None = None
) -> relgraph.SceneObject | None:
    """The highest grasp above the table over ``goal``: the detection it belongs to, holding
    that one grasp, among the detections whose box overlaps ``goal``'s (every detection when
    ``goal`` is None, or when none overlaps).

    What rests on an object lies higher than it, so the highest grasp over the target takes
    the object least likely to carry another: the careful policy's removal when no plan
    reaches its floor (``removal="height"``). Every grasp scored at least
    :data:`HEIGHT_GRASP_SCORE` counts (a detection with none such, its best grasp), the
    target's too; a grasp's height is the median reading within :data:`HEIGHT_WINDOW` pixels
    of its centre; ties go to the higher detection score, then grasp score. The detection is
    returned with that grasp alone, so that a pick goes through it.

    Parameters
    ----------
    scene : relgraph.Scene
        Detections in the image of ``heights``.
    heights : numpy.ndarray
        [H, W] metres above the table, NaN where the depth has no reading
        (:func:`relgraph_vision.geometry.table_heights`, ``Observation.heights()``).
    goal : relgraph.SceneObject, optional
        The target's detection.

    Returns
    -------
    relgraph.SceneObject or None
        None when no grasp of those detections has a reading at its centre.

    Examples
    --------
    >>> def seen(name, box, *centres):
    ...     grasps = tuple(relgraph.Grasp(x=x, y=y, w=4, h=2, theta=0) for x, y in centres)
    ...     return relgraph.SceneObject(id=name, label=name, bbox=box, grasps=grasps)
    >>> scene = relgraph.Scene(objects=[seen("tape", (0, 0, 8, 8), (4, 4)),
    ...     seen("box", (4, 4, 12, 12), (6, 6), (10, 10)), seen("cup", (20, 20, 30, 30), (25, 25))])
    >>> heights = np.zeros((32, 32)); heights[8:13, 8:13] = 0.05; heights[22:28, 22:28] = 0.1
    >>> box = highest_over(scene, heights, scene.get("tape"))
    >>> box.id, (box.grasps[0].x, box.grasps[0].y), highest_over(scene, heights).id
    ('box', (10.0, 10.0), 'cup')
    """
    graspable = [o for o in scene.objects if o.grasps]
    if goal is not None:
        graspable = [o for o in graspable if o.id == goal.id or _overlaps(o, goal)] or graspable
    best, key = None, None
    for obj in graspable:
        weighed = [g for g in obj.grasps if g.score >= HEIGHT_GRASP_SCORE]
        for grasp in weighed or [max(obj.grasps, key=lambda g: g.score)]:
            height = _grasp_height(heights, grasp)
            if height is not None and (key is None or (height, obj.score, grasp.score) > key):
                best, key = (obj, grasp), (height, obj.score, grasp.score)
    if best is None:
        return None
    obj, grasp = best
    return obj.model_copy(update={"grasps": (grasp,)})


class OraclePolicy:
    """Plans on the true scene before every pick and picks its first step (perfect perception).

    Parameters
    ----------
    min_success : float, optional
        Passed to ``relgraph.plan`` (the success floor) when set.
    """

    name = "oracle"
    needs_model = False

    def __init__(self, *, min_success: float | None = None) -> None:
        check_min_success(min_success)
        self.min_success = min_success
        self.target = ""

    def reset(self, world: World, target: str) -> None:
        self.target = target

    def decide(self, world: World) -> Decision:
        truth = world.truth()
        goal = _first_with_label(truth, self.target)
        if goal is None:
            return Decision(None, truth, note=f"no {self.target} in the truth")
        plan = _plan(truth, goal.id, self.min_success)
        step = plan.steps[0]
        return Decision(truth.get(step.object_id), truth, plan, f"plan step 1 of {len(plan.steps)}")


def _heights(seen: Any) -> np.ndarray | None:
    """``seen.heights()`` of an observation with intrinsics and a table plane, else None."""
    heights = getattr(seen, "heights", None)
    return heights() if callable(heights) else None


class _Detecting:
    """A policy that looks with the network: observe, then ``relgraph_vision.detect``.

    With ``sensor="rgbd"`` it observes through the world's depth camera
    (``observe_rgbd()``) and hands the depth to ``detect(image, depth=...)`` when the model
    reads depth; ``None`` picks the world's default (:func:`default_sensor`) at each reset.
    """

    needs_model = True

    def __init__(
        self,
        *,
        model: Any = None,
        min_success: float | None = None,
        score_threshold: float = 0.5,
        sensor: str | None = None,
    ) -> None:
        check_min_success(min_success)
        check_sensor(sensor)
        if not 0.0 <= float(score_threshold) <= 1.0:
            raise ValueError(f"score_threshold must be in [0, 1]; got {score_threshold!r}")
        self.model = model
        self.min_success = min_success
        self.score_threshold = float(score_threshold)
        self.sensor = sensor
        self.target = ""
        self._sensor = "rgb"
        #: The last look's RGB-D observation (rgbd only), else None.
        self._observation: Any = None

    def reset(self, world: World, target: str) -> None:
        self.target = target
        self._observation = None
        self._sensor = self.sensor if self.sensor is not None else default_sensor(world)
        if self._sensor == "rgbd" and not callable(getattr(world, "observe_rgbd", None)):
            raise ValueError(
                f"sensor='rgbd' needs a world with a depth camera (observe_rgbd); "
                f"{type(world).__name__} has none: use sensor='rgb'"
            )

    def _look(self, world: World) -> tuple[np.ndarray, relgraph.Scene]:
        if self._sensor == "rgbd":
            seen = self._observation = world.observe_rgbd()  # type: ignore[attr-defined]
            return seen.rgb, self._detect(seen.rgb, seen.depth)
        image = world.observe()
        self._observation = None
        return image, self._detect(image, None)

    def _detect(self, image: np.ndarray, depth: np.ndarray | None) -> relgraph.Scene:
        """``detect`` on ``image``, given ``depth`` when the sensor is rgbd and the model reads it."""
        from relgraph_vision.api import detect

        options: dict[str, Any] = {"model": self.model, "score_threshold": self.score_threshold}
        if depth is not None and self._sensor == "rgbd" and uses_depth(self.model):
            options["depth"] = depth
        return detect(image, **options)


class OpenLoopPolicy(_Detecting):
    """Detects once, plans to the target and executes the whole plan without looking again.

    When the target is not detected in that one look there is no plan, and it gives up.
    ``model``, ``min_success``, ``score_threshold``: as :class:`ClosedLoopPolicy`.
    """

    name = "open"

    def reset(self, world: World, target: str) -> None:
        super().reset(world, target)
        self._steps: list[relgraph.SceneObject] | None = None
        self._seen: tuple[np.ndarray, relgraph.Scene, relgraph.Plan | None] | None = None
        self._total = 0

    def decide(self, world: World) -> Decision:
        if self._steps is None:
            image, scene = self._look(world)
            goal = _first_with_label(scene, self.target)
            plan = None if goal is None else _plan(scene, goal.id, self.min_success)
            self._steps = [] if plan is None else [scene.get(s.object_id) for s in plan.steps]
            self._seen = (image, scene, plan)
            self._total = len(self._steps)
            if plan is None:
                return Decision(None, scene, None, f"no {self.target} seen", image, looks=1)
        image, scene, plan = self._seen  # type: ignore[misc]
        if not self._steps:
            return Decision(None, scene, plan, "plan used up", image, looks=int(self._total == 0))
        number = self._total - len(self._steps) + 1
        return Decision(
            self._steps.pop(0),
            scene,
            plan,
            f"plan step {number} of {self._total}",
            image,
            looks=int(number == 1),
        )


class ClosedLoopPolicy(_Detecting):
    """Looks, detects and re-plans before every pick; picks the plan's first step.

    When the target is not detected, it picks the safest detected object (the lowest risk of
    something resting on it): clearing the pile uncovers the target.

    Parameters
    ----------
    model : RelGraphNet, optional
        The network; default the shipped model (loaded once, cached).
    min_success : float, optional
        Passed to ``relgraph.plan`` when set.
    score_threshold : float, default 0.5
        Minimum detection score.
    """

    name = "closed"

    def decide(self, world: World) -> Decision:
        image, scene = self._look(world)
        goal = _first_with_label(scene, self.target)
        if goal is not None:
            plan = _plan(scene, goal.id, self.min_success)
            obj = scene.get(plan.steps[0].object_id)
            return Decision(obj, scene, plan, f"plan step 1 of {len(plan.steps)}", image, looks=1)
        obj = _safest(scene)
        if obj is None:
            return Decision(None, scene, None, "nothing detected", image, looks=1)
        return Decision(obj, scene, None, f"no {self.target} seen: safest", image, looks=1)


class NaivePolicy(_Detecting):
    """Looks before every pick; picks the target when detected, else the most confident object.

    No relations, no plan: the baseline that shows what the relations are for.
    ``model``, ``min_success`` (unused), ``score_threshold``: as :class:`ClosedLoopPolicy`.
    """

    name = "naive"

    def decide(self, world: World) -> Decision:
        image, scene = self._look(world)
        goal = _first_with_label(scene, self.target)
        if goal is not None:
            return Decision(goal, scene, None, f"{self.target} seen: pick it", image, looks=1)
        if not scene.objects:
            return Decision(None, scene, None, "nothing detected", image, looks=1)
        obj = max(scene.objects, key=lambda o: o.score)
        return Decision(obj, scene, None, f"no {self.target} seen: most confident", image, looks=1)


def _centre(*objs: relgraph.SceneObject) -> tuple[float, float] | None:
    """The centre of the box around the objects' boxes; None when one has no box."""
    boxes = [o.bbox for o in objs]
    if any(b is None for b in boxes):
        return None
    x1, y1 = min(b[0] for b in boxes), min(b[1] for b in boxes)  # type: ignore[index]
    x2, y2 = max(b[2] for b in boxes), max(b[3] for b in boxes)  # type: ignore[index]
    return (x1 + x2) / 2.0, (y1 + y2) / 2.0


class CarefulPolicy(_Detecting):
    """Plans with the unsure detections, looks closer when its plan is unsafe, and removes the
    safest object when no plan is safe enough.

    Before every pick it observes and detects at a low score threshold, and plans to the
    target with ``relgraph.plan(..., min_success=floor, existence="score")``: each detection's
    score is the probability that it exists, so an object the detector is unsure of still
    counts, weighed by its score. Then:

    1. **A closer look**, when ``max_looks`` allows one (the default allows none, see 2), when
       the plan's success probability is below the floor, or when
       ``relgraph.uncertain_pairs`` gives a pair with an object on the plan a value of at least
       ``look_value``: the camera comes closer (``world.look``), centred on the target's box
       (below the floor) or on that pair's boxes, and the policy detects in that view. At most
       ``max_looks`` per decision and ``look_budget`` per episode; in a world without closer
       looks (the flat world, :class:`~relgraph_vision.sim.LookNotSupportedError`) it takes
       none.
    2. **How the views combine: the later view replaces the earlier.** When the closer view
       detects the target, the policy plans on that view's detections alone and picks through
       it (``pick(obj, view=...)``); otherwise it keeps the first view's. Nothing moved
       between the two images (a view lasts until the next pick), so where they disagree they
       disagree about the same pile, and the closer view, each object twice as large, was
       taken for the better reading. Measured, it is not: the looks cost 6 points of success
       with v4.1, 8 with v4 and 5 with v3 on 199 piles, the closer view reading more
       objects twice (a second, lower-scored detection of one object), which is why
       ``max_looks`` defaults to 0. Objects that the closer view cuts off are left out of its
       plan; what rests on the target lies at the target, in the middle of that view.
    3. **A pick it can stand behind.** When the plan reaches the floor it picks the plan's
       first step. When not, even after its looks, it removes an object, chosen by
       ``removal``:

       - ``"height"`` (the default; it needs depth, so with ``sensor="rgbd"``): **the
         highest grasp over the target** (:func:`highest_over`): of the grasps (scored at
         least 0.5) of the detections whose box overlaps the target's, the target's included,
         the one highest above the table, read from the depth image and the table plane; it
         picks that detection through that grasp. What rests on an object lies higher than
         it, so this takes the top of the pile over the target first and the target when it
         is on top (docs/sim.md, "Results", for what it measured) — unless, the target
         being the highest over itself, a detection with a grasp lies on it with more than
         1 − floor probability (score × P(on), or P(on) without ``existence``): an object
         leaning on a tall target lies lower than its top. Then it takes, of those, the
         highest P(on) × (1 − risk), and not again in that episode while a detection of its
         label lies where it was (box IoU ≥ :data:`TRIED_IOU`: the pick failed, or it read
         nothing or the target again). Without depth, or when no such grasp has a depth
         reading, the ``"risk"`` rule decides.
       - ``"risk"``: a safe non-target object (risk 1 − Π (1 − score_k · P(k on x)) at most
         1 − floor): of those, the likeliest clean removal, the highest score × (1 − risk),
         since a detection of nothing removes nothing and a failed grasp brings the
         episode's end nearer; clearing the pile uncovers the target and changes what the
         next look sees. When no other object is that safe it takes the safest one, or the
         target when the target is safer still: it never takes a pick whose own risk exceeds
         1 − floor while a safer one exists.

    Without the target detected it removes an object by the same rule (by height: the highest
    object in the image); it takes no closer look, having nothing to centre it on.

    Parameters
    ----------
    model : RelGraphNet, optional
        The network; default the shipped model.
    min_success : float, optional
        The floor; default :data:`CAREFUL_FLOOR` (0.9).
    score_threshold : float, optional
        Minimum detection score; default :data:`CAREFUL_THRESHOLD` (0.05), or 0.5 without
        ``existence``.
    sensor : {"rgb", "rgbd"}, optional
        As :class:`ClosedLoopPolicy`; a closer look's depth goes to ``detect`` like the first
        view's.
    max_looks : int, default 0
        Closer looks per decision; 0, none, is the default since they were measured to cost
        success with the existence probabilities (docs/sim.md, "Results").
    look_budget : int, default 2
        Closer looks per episode, so that an episode takes at most this many.
    look_value : float, default :data:`CAREFUL_LOOK_VALUE` (0.05)
        The value of a pair on the plan (``UncertainPair.value``) worth a look.
    existence : bool, default True
        Plan with each detection's score as the probability that it exists
        (``existence="score"``). False plans as ``closed`` does, every detection above the
        threshold certain (``existence=None``), its closer looks and removal rule unchanged:
        the closer looks measured without the existence probabilities.
    removal : {"height", "risk"}, default "height"
        How it chooses a removal when no plan reaches the floor (3. above); ``"height"``
        falls back to ``"risk"`` where there is no depth.

    Examples
    --------
    >>> policy = CarefulPolicy()
    >>> policy.floor, policy.score_threshold, policy.max_looks, policy.look_budget
    (0.9, 0.05, 0, 2)
    >>> policy.removal
    'height'
    """

    name = "careful"

    def __init__(
        self,
        *,
        model: Any = None,
        min_success: float | None = None,
        score_threshold: float | None = None,
        sensor: str | None = None,
        max_looks: int = 0,
        look_budget: int = 2,
        look_value: float = CAREFUL_LOOK_VALUE,
        existence: bool = True,
        removal: str = "height",
    ) -> None:
        if not isinstance(existence, bool):
            raise ValueError(f"existence must be True or False; got {existence!r}")
        if removal not in REMOVALS:
            raise ValueError(f"removal must be one of {', '.join(REMOVALS)}; got {removal!r}")
        if score_threshold is None:
            score_threshold = CAREFUL_THRESHOLD if existence else 0.5
        super().__init__(
            model=model, min_success=min_success, score_threshold=score_threshold, sensor=sensor
        )
        self.existence = existence
        self.removal = removal
        for label, value in (("max_looks", max_looks), ("look_budget", look_budget)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"{label} must be an int >= 0; got {value!r}")
        if isinstance(look_value, bool) or not isinstance(look_value, (int, float)):
            raise ValueError(f"look_value must be a number; got {look_value!r}")
        self.floor = CAREFUL_FLOOR if min_success is None else float(min_success)
        self.max_looks = int(max_looks)
        self.look_budget = int(look_budget)
        self.look_value = float(look_value)
        self._looked = 0
        self._tried_on: list[relgraph.SceneObject] = []

    def reset(self, world: World, target: str) -> None:
        super().reset(world, target)
        self._looked = 0
        self._can_look = callable(getattr(world, "look", None))
        self._tried_on = []

    def _plan(self, scene: relgraph.Scene, goal: relgraph.SceneObject) -> relgraph.Plan:
        return relgraph.plan(
            scene, target=goal.id, min_success=self.floor, existence=self._existence
        )

    @property
    def _existence(self) -> str | None:
        """The ``existence`` keyword of ``relgraph.plan`` and ``uncertain_pairs``."""
        return "score" if self.existence else None

    def _spot(
        self, scene: relgraph.Scene, goal: relgraph.SceneObject, plan: relgraph.Plan
    ) -> tuple[tuple[float, float] | None, str]:
        """Where a closer look is worth taking, and why: the target's box centre when the plan
        is below the floor, else that of the most valuable pair on the plan; (None, "") when
        no look is worth it."""
        if plan.success_probability < self.floor:
            return _centre(goal), f"plan {plan.success_probability:.2f} < floor {self.floor:g}"
        on_plan = set(plan.order)
        pairs = relgraph.uncertain_pairs(
            scene, target=goal.id, min_success=self.floor, existence=self._existence
        )
        for pair in pairs:
            if pair.value < self.look_value:
                break
            if pair.subject in on_plan or pair.object in on_plan:
                why = f"{pair.subject}-{pair.object} worth {pair.value:.2f}"
                return _centre(scene.get(pair.subject), scene.get(pair.object)), why
        return None, ""

    def _closer(
        self, world: World, at: tuple[float, float], image: np.ndarray, view: int | None
    ) -> tuple[Any, relgraph.Scene] | None:
        """A closer look centred on pixel ``at`` of ``view`` (None: the world camera's), whose
        image is ``image``, and its detections; None in a world that cannot look (remembered
        for the episode)."""
        height, width = image.shape[:2]
        u = min(max(at[0], 0.0), width - 1.0)
        v = min(max(at[1], 0.0), height - 1.0)
        try:
            seen = world.look(u, v, view=view)  # type: ignore[attr-defined]
        except LookNotSupportedError:
            self._can_look = False
            return None
        self._looked += 1
        return seen, self._detect(seen.rgb, seen.depth)

    def decide(self, world: World) -> Decision:
        image, scene = self._look(world)
        looks, view, notes = 1, None, []
        goal = _first_with_label(scene, self.target)
        if goal is None:
            obj, why = self._removal(scene, None)
            note = why if obj is None else f"no {self.target} seen: {why}"
            return Decision(obj, scene, None, note, image, looks=looks)
        plan = self._plan(scene, goal)
        for _ in range(self.max_looks):
            if not self._can_look or self._looked >= self.look_budget:
                break
            at, why = self._spot(scene, goal, plan)
            if at is None:
                break
            closer = self._closer(world, at, image, view)
            if closer is None:
                break
            looks += 1
            seen, near = closer
            near_goal = _first_with_label(near, self.target)
            if near_goal is None:
                notes.append(f"looked closer ({why}): no {self.target} there, kept the first view")
                break
            notes.append(f"looked closer ({why})")
            image, scene, goal, view = seen.rgb, near, near_goal, seen.view
            self._observation = seen if self._sensor == "rgbd" else None
            plan = self._plan(scene, goal)
        head = "; ".join(notes) + ": " if notes else ""
        if plan.min_success_met:
            obj = scene.get(plan.steps[0].object_id)
            note = f"{head}plan step 1 of {len(plan.steps)}"
            return Decision(obj, scene, plan, note, image, looks=looks, view=view)
        obj, why = self._removal(scene, goal)
        return Decision(
            obj,
            scene,
            plan,
            f"{head}below floor {self.floor:g}: {why}",
            image,
            looks=looks,
            view=view,
        )

    def _likeliest_on(
        self, scene: relgraph.Scene, goal: relgraph.SceneObject
    ) -> relgraph.SceneObject | None:
        """The detection with a grasp likeliest on ``goal`` and clean to remove (the highest
        P(on goal) x (1 - risk)), when one is on it with more than 1 - floor probability
        (score-weighed with ``existence``), else None."""
        g = scene.ids.index(goal.id)
        p_on = _on(scene, self.existence)[:, g]
        risk = _risks(scene, existence=self.existence)
        likely = [
            x
            for x, o in enumerate(scene.objects)
            if x != g and o.grasps and p_on[x] > 1.0 - self.floor and not self._tried(o)
        ]
        if not likely:
            return None
        best = scene.objects[max(likely, key=lambda x: (p_on[x] * (1.0 - risk[x]), -x))]
        self._tried_on.append(best)
        return best

    def _tried(self, obj: relgraph.SceneObject) -> bool:
        """Whether ``_likeliest_on`` took a detection of ``obj``'s label where ``obj`` lies
        (box IoU at least :data:`TRIED_IOU`) this episode."""
        from relgraph_vision.metrics import box_iou  # torch is loaded: the policy detects

        where = [t.bbox for t in self._tried_on if t.label == obj.label and t.bbox is not None]
        return (
            bool(where) and obj.bbox is not None and box_iou([obj.bbox], where).max() >= TRIED_IOU
        )

    def _removal(
        self, scene: relgraph.Scene, goal: relgraph.SceneObject | None
    ) -> tuple[relgraph.SceneObject | None, str]:
        """The pick when no plan to ``goal`` (None: the target unseen) reaches the floor, and why.

        By height (``removal="height"`` and the look had depth): :func:`highest_over` the
        goal, or, where that is the goal itself, the detection likeliest on it if one is
        likely enough (:meth:`_likeliest_on`). Otherwise (or when no detection has a reading
        at its grasp), by risk: among the other objects whose risk is at most 1 - floor, the
        likeliest clean removal: the highest score x (1 - risk), since a detection that is not
        there removes nothing and a failed grasp counts towards the episode's end; when none
        is that safe, the safest (lowest risk), or the target itself when it is safer than
        that one."""
        heights = _heights(self._observation) if self.removal == "height" else None
        if heights is not None:
            highest = highest_over(scene, heights, goal)
            if highest is not None:
                if goal is None:
                    return highest, "highest object"
                if highest.id == goal.id:
                    on_it = self._likeliest_on(scene, goal)
                    if on_it is not None:
                        return on_it, (
                            f"{self.target} is the highest over itself, "
                            f"but {on_it.label} likely on it"
                        )
                    return highest, f"{self.target} is the highest over itself"
                return highest, f"highest over the {self.target}"
        others = [x for x, o in enumerate(scene.objects) if goal is None or o.id != goal.id]
        risk = _risks(scene, existence=self.existence) if scene.objects else np.zeros(0)
        safe = [x for x in others if risk[x] <= 1.0 - self.floor]
        if safe:
            score = [o.score for o in scene.objects]
            best = max(safe, key=lambda x: (score[x] * (1.0 - risk[x]), -x))
            return scene.objects[best], "likeliest clean removal"
        if others:
            best = min(others, key=lambda x: (risk[x], -scene.objects[x].score, x))
            if goal is None or risk[best] <= risk[scene.ids.index(goal.id)]:
                return scene.objects[best], "safest other object"
        if goal is None:
            return None, "nothing detected"
        return goal, f"{self.target} is the safest pick"


_POLICY_CLASSES: dict[str, type] = {
    "oracle": OraclePolicy,
    "open": OpenLoopPolicy,
    "closed": ClosedLoopPolicy,
    "naive": NaivePolicy,
    "careful": CarefulPolicy,
}


def make_policy(
    name: str,
    *,
    model: Any = None,
    min_success: float | None = None,
    score_threshold: float | None = None,
    sensor: str | None = None,
    max_looks: int | None = None,
    existence: bool | None = None,
    removal: str | None = None,
) -> Policy:
    """The policy called ``name`` (one of :data:`POLICIES`); ``sensor`` (one of
    :data:`SENSORS`, None = the world's default) and ``score_threshold`` (None = the policy's
    default: 0.5, and :data:`CAREFUL_THRESHOLD` for ``careful``) are for the detecting policies,
    ``max_looks`` (None = its default, 0: no closer look), ``existence`` (None = its
    default, True) and ``removal`` (None = its default, ``"height"``) for ``careful`` alone.

    Examples
    --------
    >>> make_policy("oracle").needs_model
    False
    >>> make_policy("careful", max_looks=1).max_looks
    1
    >>> make_policy("closed", max_looks=0)
    Traceback (most recent call last):
    ...
    ValueError: max_looks is an option of the careful policy, not of 'closed'
    >>> make_policy("greedy")
    Traceback (most recent call last):
    ...
    ValueError: unknown policy 'greedy'; policies are oracle, open, closed, naive, careful
    """
    if name not in _POLICY_CLASSES:
        raise ValueError(f"unknown policy {name!r}; policies are {', '.join(POLICIES)}")
    check_sensor(sensor)
    for option, value in (("max_looks", max_looks), ("existence", existence), ("removal", removal)):
        if value is not None and name != "careful":
            raise ValueError(f"{option} is an option of the careful policy, not of {name!r}")
    if name == "oracle":
        return OraclePolicy(min_success=min_success)
    options: dict[str, Any] = {"model": model, "min_success": min_success, "sensor": sensor}
    if score_threshold is not None:
        options["score_threshold"] = score_threshold
    if max_looks is not None:
        options["max_looks"] = max_looks
    if existence is not None:
        options["existence"] = existence
    if removal is not None:
        options["removal"] = removal
    return _POLICY_CLASSES[name](**options)


# -- one episode ------------------------------------------------------------------------------
@dataclass
class Episode:
    """What happened in one episode.

    Attributes
    ----------
    target : str
        The target's label; ``target_id`` its truth id.
    objects : int
        Objects in the pile at the start.
    covered : bool
        Whether the truth had something resting on the target at the start (the worlds'
        ``under`` piles guarantee it).
    outcome : str
        One of :data:`OUTCOMES`.
    success : bool
        The target was picked and that pick disturbed nothing (no pick before it did either:
        a collapse ends the episode).
    collapse : bool
        A pick disturbed another object.
    picks, failed_grasps : int
        Pick attempts, and those that grasped nothing.
    looks : int
        Images the policy took (:attr:`Decision.looks` summed; 0 for the oracle).
    displacement_cm : float
        The other objects' displacement summed over the objects and the picks, in cm (each
        object's largest displacement during a pick, as ``PickResult.moved``; SafePicking's
        figure). 0 in the flat world, which has no motion.
    steps : list of dict
        Per pick: ``chosen`` (id in the policy's scene), ``label``, ``picked`` (truth id or
        None), ``picked_label``, ``disturbed``, ``note``, ``ms`` (decision time) and, after a
        plan, ``plan_success`` (its success probability).
    decision_ms : list of float
        Wall time of every decision (observe + detect + plan), the last one included when it
        chose nothing.
    frames : list
        With ``run_episode(..., frames=True)``: (image, Decision, PickResult or None) per
        decision and the pile at the end; not part of :meth:`to_dict`.
    """

    target: str
    target_id: str
    objects: int
    covered: bool = True
    outcome: str = "gave_up"
    success: bool = False
    collapse: bool = False
    picks: int = 0
    failed_grasps: int = 0
    looks: int = 0
    displacement_cm: float = 0.0
    steps: list[dict[str, Any]] = field(default_factory=list)
    decision_ms: list[float] = field(default_factory=list)
    frames: list[tuple[Any, ...]] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """The record as plain JSON-ready values (no frames)."""
        record = asdict(self)
        del record["frames"]
        return record


def _start(world: World, target: str | None) -> tuple[str, relgraph.SceneObject, relgraph.Scene]:
    label = target if target is not None else getattr(world, "under", None)
    if not label:
        raise ValueError("no target: pass target=LABEL or a world built with under=LABEL")
    truth = world.truth()
    found = [o for o in truth.objects if o.label == label]
    if len(found) != 1:
        raise ValueError(
            f"the pile holds {len(found)} objects labelled {label!r}; an episode needs exactly one"
        )
    return label, found[0], truth


def run_episode(
    world: World,
    policy: str | Policy,
    *,
    target: str | None = None,
    model: Any = None,
    min_success: float | None = None,
    score_threshold: float | None = None,
    sensor: str | None = None,
    frames: bool = False,
) -> Episode:
    """Run one episode: the policy picks until the target is out or the episode must stop.

    It stops when the target is picked, after a collapse (a pick that disturbed anything),
    after 2 x (objects at the start) picks, after 2 failed grasps in a row, or when the policy
    has nothing to pick.

    Parameters
    ----------
    world : World
        A fresh pile (it is changed: picked objects leave it).
    policy : str or Policy
        One of :data:`POLICIES`, or a policy object.
    target : str, optional
        The label to retrieve; default the world's ``under``. It must be unique in the pile.
    model, min_success, score_threshold, sensor
        For a policy given by name: see :class:`ClosedLoopPolicy` and :func:`make_policy`.
    frames : bool
        Keep the pictures and decisions (for :func:`episode_strip`).

    Returns
    -------
    Episode

    Raises
    ------
    ValueError
        If there is no target label, it is not unique in the pile, or a policy argument is bad.

    Examples
    --------
    >>> from relgraph_vision.sim import FlatWorld
    >>> episode = run_episode(FlatWorld(3, under="tape", size=96), "oracle")
    >>> episode.outcome, episode.success, episode.picks
    ('target', True, 4)
    """
    if isinstance(policy, str):
        policy = make_policy(
            policy,
            model=model,
            min_success=min_success,
            score_threshold=score_threshold,
            sensor=sensor,
        )
    label, goal, truth = _start(world, target)
    labels = {o.id: o.label for o in truth.objects}  # truth ids are stable: label them once
    n_objects = len(labels)
    on_goal = truth.to_matrix()[:, truth.ids.index(goal.id), 0]  # P(k on the target)
    episode = Episode(
        target=label, target_id=goal.id, objects=n_objects, covered=bool((on_goal > 0.5).any())
    )
    policy.reset(world, label)
    failures = 0
    while True:
        if episode.picks >= 2 * n_objects:
            episode.outcome = "pick_limit"
            break
        start = time.perf_counter()
        decision = policy.decide(world)
        ms = (time.perf_counter() - start) * 1000.0
        episode.decision_ms.append(ms)
        episode.looks += decision.looks
        if frames:
            image = decision.image if decision.image is not None else world.observe()
        if decision.obj is None:
            episode.outcome = "gave_up"
            if frames:
                episode.frames.append((image, decision, None))
            break
        if decision.view is None:
            result: PickResult = world.pick(decision.obj)
        else:
            result = world.pick(decision.obj, view=decision.view)
        if frames:
            episode.frames.append((image, decision, result))
        episode.picks += 1
        episode.displacement_cm += 100.0 * sum(d for d, _ in result.moved.values())
        step: dict[str, Any] = {
            "chosen": decision.obj.id,
            "label": decision.obj.label,
            "picked": result.picked,
            "picked_label": labels.get(result.picked) if result.picked is not None else None,
            "disturbed": list(result.disturbed),
            "note": decision.note,
            "ms": round(ms, 3),
        }
        if decision.view is not None:
            step["view"] = decision.view
        if decision.plan is not None:
            step["plan_success"] = round(float(decision.plan.success_probability), 6)
        episode.steps.append(step)
        if result.failed:
            episode.failed_grasps += 1
            failures += 1
            if failures >= MAX_CONSECUTIVE_FAILURES:
                episode.outcome = "failed_grasps"
                break
            continue
        failures = 0
        if result.collapse:
            episode.collapse = True
            episode.outcome = "collapse"
            break
        if result.picked == goal.id:
            episode.outcome = "target"
            episode.success = True
            break
    if frames:
        episode.frames.append((world.observe(), None, None))
    return episode


# -- many episodes ----------------------------------------------------------------------------
def world_factory(world: str | Callable[..., World]) -> tuple[str, Callable[..., World]]:
    """(name, constructor) of a world given by name (:func:`~relgraph_vision.sim.worlds.world_class`)
    or as a constructor (its ``__name__`` is the name).

    Examples
    --------
    >>> world_factory("flat")[1].__name__
    'FlatWorld'
    """
    if callable(world):
        return getattr(world, "__name__", type(world).__name__), world
    return world, world_class(world)


def episode_target(seed: int, index: int) -> str:
    """The target label of episode ``index`` of ``seed`` when none is given: a synthetic class
    drawn from its own stream (``numpy.random.default_rng([seed, index, 1])``).

    Examples
    --------
    >>> episode_target(0, 0) == episode_target(0, 0)
    True
    """
    rng = np.random.default_rng([int(seed), int(index), 1])
    return str(SYNTHETIC_CLASSES[int(rng.integers(len(SYNTHETIC_CLASSES)))])


def _run_closing(world: World, policy: Policy, label: str) -> Episode:
    """One episode, then the world's ``close()`` if it has one (a physics world's connection)."""
    try:
        return run_episode(world, policy, target=label)
    finally:
        close = getattr(world, "close", None)
        if callable(close):
            close()


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if len(values) else math.nan


def _load(model: Any) -> Any:
    """A network from a path (None: the shipped default), or ``model`` itself."""
    if model is None or isinstance(model, (str, Path)):
        from relgraph_vision.io import load_model

        return load_model(model)
    return model


def run_episodes(
    world: str | Callable[..., World] = "flat",
    policy: str = "closed",
    episodes: int = 100,
    seed: int = 0,
    *,
    target: str | None = None,
    model: Any = None,
    min_success: float | None = None,
    size: int | tuple[int, int] = 320,
    n_objects: int | None = None,
    score_threshold: float | None = None,
    progress: bool = True,
    on_episode: Callable[[int, Episode], None] | None = None,
    sensor: str | None = None,
    max_looks: int | None = None,
    existence: bool | None = None,
    removal: str | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` task episodes of ``policy`` and summarise them.

    Episode ``i`` is a fresh pile ``world(seed, index=i, mode="stack", under=label, ...)``,
    where the label is ``target`` or, when None, :func:`episode_target` ``(seed, i)``; the
    oracle also runs on the same pile (a fresh copy) for ``mean_picks_oracle``. A pile the
    world cannot build (:class:`~relgraph_vision.sim.physics.PileError`: no pile with the
    label under another in its tries) is no episode: its index is listed in ``no_pile``.

    Parameters
    ----------
    world : {"flat", "physics"} or callable
        The world, by name or as a constructor with PhysicsWorld's signature.
    policy : str
        One of :data:`POLICIES`.
    episodes : int
        At least 1.
    seed : int
        Non-negative; the same arguments give the same piles and, on one machine, results.
    target : str, optional
        A synthetic class retrieved in every episode.
    model : RelGraphNet or str or pathlib.Path, optional
        The network or a model file; default the shipped model. Loaded once, not for the
        oracle.
    min_success : float, optional
        The success floor passed to ``relgraph.plan`` (when relgraph has it).
    size : int or (int, int)
        Image side (or height, width) of the worlds' camera.
    n_objects : int, optional
        Objects per pile (the world's default when None).
    score_threshold : float, optional
        Minimum detection score; None: the policy's default (0.5; ``careful``
        :data:`CAREFUL_THRESHOLD`).
    progress : bool
        Show a tqdm progress bar on stderr.
    on_episode : callable, optional
        Called with (index, Episode) after each episode (e.g. to keep pictures).
    sensor : {"rgb", "rgbd"}, optional
        What the detecting policies look with; default :func:`default_sensor` of the world
        (``rgbd`` for physics, ``rgb`` for flat, which has no depth camera).
    max_looks : int, optional
        Closer looks per decision of ``careful`` (None: its default, 0, none); refused for the
        other policies.
    existence : bool, optional
        Whether ``careful`` plans with the scores as existence probabilities (None: its
        default, True); refused for the other policies.
    removal : {"height", "risk"}, optional
        How ``careful`` removes an object when no plan reaches its floor (None: its default,
        ``"height"``); refused for the other policies.

    Returns
    -------
    dict
        ``world``, ``policy``, ``sensor``, ``episodes`` (episodes run), ``no_pile`` (indices
        of the piles that could not be built), ``seed``, ``target``, ``size``,
        ``min_success``, ``options`` (the policy's settings, its defaults included:
        ``score_threshold``, ``sensor``, and for ``careful`` ``floor``, ``max_looks``,
        ``look_budget``, ``look_value``, ``existence``, ``removal``),
        ``success_rate`` (target picked, no collapse), ``collapse_rate``, ``failed_grasp_rate``
        (failed grasps / attempted picks), ``mean_picks``, ``mean_picks_oracle`` (the oracle on
        the same piles), ``mean_looks`` (images a policy took per episode),
        ``mean_displacement_cm`` (:attr:`Episode.displacement_cm` averaged), ``ms_per_decision`` (mean wall time of a decision: observe, detect,
        plan; an open-loop plan decides once, its later picks cost nothing), ``outcomes``
        (episodes per outcome) and ``records`` (one :meth:`Episode.to_dict` per episode, with
        ``index`` and ``oracle_picks``).

    Raises
    ------
    ValueError
        On a bad argument (the message names it).
    ImportError
        If the physics world is asked for without pybullet (the ``sim`` extra).

    Examples
    --------
    >>> summary = run_episodes("flat", "oracle", 2, seed=1, size=96, progress=False)
    >>> summary["success_rate"], summary["collapse_rate"], len(summary["records"])
    (1.0, 0.0, 2)
    """
    from tqdm import tqdm

    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; policies are {', '.join(POLICIES)}")
    for name, value, low in (("episodes", episodes, 1), ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an int >= {low}; got {value!r}")
    check_class(target)
    check_min_success(min_success)
    check_sensor(sensor)
    world_name, make_world = world_factory(world)
    if sensor is None:
        sensor = default_sensor(make_world)
    elif sensor == "rgbd" and default_sensor(make_world) == "rgb":
        raise ValueError(f"sensor='rgbd': the {world_name} world has no depth camera; use 'rgb'")
    net = _load(model) if policy != "oracle" else None
    chosen = make_policy(
        policy,
        model=net,
        min_success=min_success,
        score_threshold=score_threshold,
        sensor=sensor,
        max_looks=max_looks,
        existence=existence,
        removal=removal,
    )
    oracle = OraclePolicy(min_success=min_success)
    options: dict[str, Any] = {"mode": "stack", "size": size, "n_objects": n_objects}

    records: list[dict[str, Any]] = []
    no_pile: list[int] = []
    decision_ms: list[float] = []
    bar = tqdm(
        total=int(episodes), desc=f"{world_name} {policy}", unit="episode", disable=not progress
    )
    try:
        for i in range(int(episodes)):
            label = target if target is not None else episode_target(seed, i)
            try:
                first = make_world(int(seed), i, under=label, **options)
            except PileError:
                no_pile.append(i)
                bar.update()
                continue
            episode = _run_closing(first, chosen, label)
            if policy == "oracle":
                oracle_picks = episode.picks
            else:
                again = make_world(int(seed), i, under=label, **options)
                oracle_picks = _run_closing(again, oracle, label).picks
            record = {"index": i, **episode.to_dict(), "oracle_picks": oracle_picks}
            records.append(record)
            decision_ms.extend(episode.decision_ms)
            if on_episode is not None:
                on_episode(i, episode)
            bar.update()
            bar.set_postfix(success=f"{np.mean([r['success'] for r in records]):.0%}")
    finally:
        bar.close()
    picks = sum(r["picks"] for r in records)
    return {
        "world": world_name,
        "policy": policy,
        "sensor": sensor if policy != "oracle" else None,
        "episodes": len(records),
        "no_pile": no_pile,
        "seed": int(seed),
        "target": target,
        "size": size if isinstance(size, int) else list(size),
        "min_success": min_success,
        "options": _settings(chosen),
        "success_rate": _mean([r["success"] for r in records]),
        "collapse_rate": _mean([r["collapse"] for r in records]),
        "failed_grasp_rate": sum(r["failed_grasps"] for r in records) / picks if picks else 0.0,
        "mean_picks": _mean([r["picks"] for r in records]),
        "mean_picks_oracle": _mean([r["oracle_picks"] for r in records]),
        "mean_looks": _mean([r["looks"] for r in records]),
        "mean_displacement_cm": _mean([r["displacement_cm"] for r in records]),
        "ms_per_decision": _mean(decision_ms),
        "outcomes": {o: sum(r["outcome"] == o for r in records) for o in OUTCOMES},
        "records": records,
    }


def _settings(policy: Policy) -> dict[str, Any]:
    """The settings a policy ran with, defaults included, for a table's JSON."""
    names = ("score_threshold", "sensor", "floor", "max_looks", "look_budget", "look_value",
             "existence", "removal")  # fmt: skip
    return {k: getattr(policy, k) for k in names if hasattr(policy, k)}


_COLUMNS = (
    ("world", "world", "{}"),
    ("policy", "policy", "{}"),
    ("episodes", "episodes", "{}"),
    ("success", "success_rate", "{:.1%}"),
    ("collapse", "collapse_rate", "{:.1%}"),
    ("failed grasps", "failed_grasp_rate", "{:.1%}"),
    ("picks", "mean_picks", "{:.2f}"),
    ("oracle picks", "mean_picks_oracle", "{:.2f}"),
    ("looks", "mean_looks", "{:.2f}"),
    ("moved cm", "mean_displacement_cm", "{:.1f}"),
    ("ms/decision", "ms_per_decision", "{:.1f}"),
)


def summary_table(summaries: Sequence[dict[str, Any]]) -> str:
    """A plain-text table of one or more :func:`run_episodes` summaries, a row each.

    Examples
    --------
    >>> row = {"world": "flat", "policy": "oracle", "episodes": 2, "success_rate": 1.0,
    ...        "collapse_rate": 0.0, "failed_grasp_rate": 0.0, "mean_picks": 2.5,
    ...        "mean_picks_oracle": 2.5, "mean_looks": 0.0, "mean_displacement_cm": 0.0,
    ...        "ms_per_decision": 3.25}
    >>> print(summary_table([row]))
    world  policy  episodes  success  collapse  failed grasps  picks  oracle picks  looks  moved cm  ms/decision
    flat   oracle         2   100.0%      0.0%           0.0%   2.50          2.50   0.00       0.0          3.2
    """
    cells = [[fmt.format(s[key]) for _, key, fmt in _COLUMNS] for s in summaries]
    widths = [
        max([len(head)] + [len(row[c]) for row in cells]) for c, (head, _, _) in enumerate(_COLUMNS)
    ]
    lines = [
        "  ".join(head.ljust(w) for (head, _, _), w in zip(_COLUMNS, widths, strict=True)).rstrip()
    ]
    for row in cells:
        lines.append(
            "  ".join(
                cell.ljust(w) if c < 2 else cell.rjust(w)
                for c, (cell, w) in enumerate(zip(row, widths, strict=True))
            ).rstrip()
        )
    return "\n".join(lines)
