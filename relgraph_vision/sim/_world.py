"""The interface every tabletop world of ``relgraph_vision.sim`` offers to the task episodes.

A world holds one pile; the robot looks (``observe``), the episode runner may peek at the truth,
and ``pick`` removes what lies under a chosen detection and reports what else moved.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

import relgraph

__all__ = ["DISTURB_DEGREES", "DISTURB_METRES", "MAX_OBJECTS", "MODES", "PickResult", "World"]

#: An object that moves farther than this during a pick (metres) is disturbed.
DISTURB_METRES = 0.01
#: An object that turns by more than this during a pick (degrees) is disturbed.
DISTURB_DEGREES = 15.0
#: How a pile is built: dropped from above (``pile``) or placed so a class lies under others.
MODES = ("pile", "stack")
#: The most objects a pile may hold (one of each synthetic class).
MAX_OBJECTS = 15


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

    def pick(self, obj: relgraph.SceneObject) -> PickResult:
        """Grasp the body under ``obj`` (a detection in ``observe()``'s image, or a truth object),
        remove it, let the rest settle and report what moved."""
        ...
