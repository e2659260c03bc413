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

__all__ = ["DISTURB_DEGREES", "DISTURB_METRES", "PickResult", "World"]

#: An object that moves farther than this during a pick (metres) is disturbed.
DISTURB_METRES = 0.01
#: An object that turns by more than this during a pick (degrees) is disturbed.
DISTURB_DEGREES = 15.0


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
