"""relgraph_vision.sim: tabletop worlds where plans are executed and their safety is measured.

``World`` is the interface (observe, truth, pick); each world lives in its own module
(``physics``: PyBullet piles, which needs the ``sim`` extra only when a world is built).
"""

from __future__ import annotations

from relgraph_vision.sim._world import DISTURB_DEGREES, DISTURB_METRES, PickResult, World
from relgraph_vision.sim.physics import PhysicsWorld, PileError, Placement

__all__ = [
    "DISTURB_DEGREES",
    "DISTURB_METRES",
    "PhysicsWorld",
    "PickResult",
    "PileError",
    "Placement",
    "World",
]
