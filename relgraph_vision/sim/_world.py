"""The interface every tabletop world of ``relgraph_vision.sim`` offers to the task episodes.

A world holds one pile; the robot looks (``observe``, and closer with ``look`` where the world
has a movable camera), the episode runner may peek at the truth, and ``pick`` removes what lies
under a chosen detection and reports what else moved. The errors the worlds raise for bad
calls are here too, so every world raises the same types.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

import relgraph
from relgraph import RelGraphError
from relgraph_vision.datasets.tabletop import check_size

__all__ = [
    "DISTURB_DEGREES",
    "DISTURB_METRES",
    "MAX_OBJECTS",
    "MODES",
    "LookNotSupportedError",
    "PickResult",
    "World",
    "WorldClosedError",
    "WorldTypeError",
    "WorldValueError",
    "check_pick_object",
    "check_world_size",
    "view_number",
]

#: An object that moves farther than this during a pick (metres) is disturbed.
DISTURB_METRES = 0.01
#: An object that turns by more than this during a pick (degrees) is disturbed.
DISTURB_DEGREES = 15.0
#: How a pile is built: dropped from above (``pile``) or placed so a class lies under others.
MODES = ("pile", "stack")
#: The most objects a pile may hold (one of each synthetic class).
MAX_OBJECTS = 15


class WorldTypeError(RelGraphError, TypeError):
    """A world's method was given an argument of the wrong type (the message names it)."""


class WorldValueError(RelGraphError, ValueError):
    """A world's method was given an argument of the right type but a value it cannot take."""


class WorldClosedError(RelGraphError, RuntimeError):
    """The world was closed (``close()``, or its ``with`` block ended): it can do nothing more."""


class LookNotSupportedError(RelGraphError, NotImplementedError):
    """The world has one fixed camera: it cannot take a closer look."""


def check_world_size(size: object) -> tuple[int, int]:
    """A world's image ``size`` (an int side or ``(height, width)`` of ints) as ``(height, width)``.

    Strings, floats and bools are refused, not converted (``"64"`` and ``64.9`` are not sizes).

    Examples
    --------
    >>> check_world_size(64), check_world_size((64, 96))
    ((64, 64), (64, 96))
    >>> check_world_size(64.9)
    Traceback (most recent call last):
    ...
    relgraph_vision.sim._world.WorldTypeError: size must be an int or (height, width) of ints; got 64.9
    """
    sides = size if isinstance(size, (tuple, list)) else (size,)
    if not sides or any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) for s in sides):
        raise WorldTypeError(f"size must be an int or (height, width) of ints; got {size!r}")
    try:
        return check_size(tuple(sides) if len(sides) > 1 else sides[0])
    except ValueError as err:
        raise WorldValueError(str(err)) from None


def check_pick_object(obj: object) -> relgraph.SceneObject:
    """``obj`` if it is a ``relgraph.SceneObject``, else the error every world's pick raises.

    Examples
    --------
    >>> check_pick_object("1")
    Traceback (most recent call last):
    ...
    relgraph_vision.sim._world.WorldTypeError: pick takes a relgraph.SceneObject; got str '1'
    """
    if not isinstance(obj, relgraph.SceneObject):
        raise WorldTypeError(
            f"pick takes a relgraph.SceneObject; got {type(obj).__name__} {obj!r}"[:200]
        )
    return obj


def view_number(view: object) -> int:
    """The number of the view a detection was made in: ``None`` is the world's own camera
    (view 0), an int is itself, an observation of ``look`` / ``observe_rgbd`` its ``view``.

    Examples
    --------
    >>> view_number(None), view_number(2)
    (0, 2)
    """
    number = getattr(view, "view", view) if view is not None else 0
    if isinstance(number, bool) or not isinstance(number, (int, np.integer)) or number < 0:
        raise WorldTypeError(
            f"view must be None, a non-negative int or an Observation; got {view!r}"[:200]
        )
    return int(number)


def check_pile_arguments(
    seed: object, index: object, n_objects: object, mode: object, under: object, classes
) -> None:
    """Refuse a world's constructor arguments that no pile can have; the message names them.

    Shared by every world, so all of them accept and refuse the same arguments.

    Examples
    --------
    >>> check_pile_arguments(0, 1, None, "stack", "tape", ("box", "tape"))
    >>> check_pile_arguments(0, -1, None, "stack", None, ("box", "tape"))
    Traceback (most recent call last):
    ...
    ValueError: index must be a non-negative integer; got -1
    """
    for name, value in (("seed", seed), ("index", index)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be a non-negative integer; got {value!r}")
    if n_objects is not None and (
        isinstance(n_objects, bool)
        or not isinstance(n_objects, (int, np.integer))
        or not 2 <= n_objects <= MAX_OBJECTS
    ):
        raise ValueError(
            f"n_objects must be None or an integer from 2 to {MAX_OBJECTS}; got {n_objects!r}"
        )
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}; got {mode!r}")
    if under is not None and under not in classes:
        raise ValueError(
            f"under={under!r} is not a synthetic class; expected one of " + ", ".join(classes)
        )


@dataclass(frozen=True)
class PickResult:
    """What one pick did.

    Parameters
    ----------
    picked : str or None
        Truth id of the body that was grasped and removed; ``None`` when the chosen detection
        lay over no object (a failed grasp: nothing is removed, nothing moves).
    disturbed : tuple of str
        Truth ids of the other objects that moved more than ``DISTURB_METRES`` or turned more
        than ``DISTURB_DEGREES`` (in the flat world: the objects that rested on the picked one).
    moved : mapping of str to (float, float)
        For every object still in the world: (displacement in metres, rotation in degrees)
        during the pick. Empty in the flat world.
    """

    picked: str | None
    disturbed: tuple[str, ...] = ()
    moved: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        """True when the grasp found no object."""
        return self.picked is None

    @property
    def collapse(self) -> bool:
        """True when the pick disturbed any other object."""
        return bool(self.disturbed)


@runtime_checkable
class World(Protocol):
    """A tabletop pile that a policy observes and picks from.

    ``truth()`` is in the pixel coordinates of ``observe()``'s image; ids are stable for the
    life of the world (a picked object disappears, the others keep their ids).
    """

    def observe(self) -> np.ndarray:
        """An RGB image of the pile as it is now: uint8, shape (H, W, 3)."""
        ...

    def truth(self) -> relgraph.Scene:
        """The pile as it is now: objects (visible boxes, grasps) and the true on/under relations."""
        ...

    def pick(self, obj: relgraph.SceneObject, view: object = None) -> PickResult:
        """Grasp the body under ``obj`` (a detection in the image of ``view``, default
        ``observe()``'s, or a truth object), remove it, let the rest settle and report what
        moved. Wrong types raise :class:`WorldTypeError`, an object with neither grasp nor box
        :class:`WorldValueError`."""
        ...

    def look(self, u: float, v: float, *, view: object = None, distance: float | None = None):
        """A closer view centred on the point seen at pixel ``(u, v)`` of ``view``: an
        :class:`~relgraph_vision.sim.depth.Observation` whose ``view`` number ``pick`` takes;
        :class:`LookNotSupportedError` in a world with one fixed camera."""
        ...
