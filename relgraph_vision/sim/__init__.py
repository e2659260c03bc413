"""relgraph_vision.sim: tabletop worlds where plans are executed and their safety is measured.

``World`` is the interface (observe, truth, pick); each world lives in its own module.
"""

from __future__ import annotations

from relgraph_vision.sim._world import DISTURB_DEGREES, DISTURB_METRES, PickResult, World
from relgraph_vision.sim.flat import FlatWorld

__all__ = ["DISTURB_DEGREES", "DISTURB_METRES", "FlatWorld", "PickResult", "World"]
