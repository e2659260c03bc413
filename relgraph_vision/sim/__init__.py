"""relgraph_vision.sim: tabletop worlds where plans are executed and their safety is measured.

``World`` is the interface (observe, truth, pick); each world lives in its own module
(``physics``: PyBullet piles with an RGB-D camera, which needs the ``sim`` extra only when a
world is built; ``flat``: the synthetic generator's drawn piles), ``worlds`` names them
(``WORLDS``, ``world_class``, ``generate_dataset``), and ``run_episode`` / ``run_episodes`` run
the task episodes (``relgraph-vision task``) in any of them.
"""

from __future__ import annotations

from relgraph_vision.sim._world import (
    DISTURB_DEGREES,
    DISTURB_METRES,
    LookNotSupportedError,
    PickResult,
    World,
    WorldClosedError,
    WorldTypeError,
    WorldValueError,
)
from relgraph_vision.sim.dataset import generate_physics
from relgraph_vision.sim.depth import D435, DepthNoise, Observation
from relgraph_vision.sim.episodes import (
    POLICIES,
    SENSORS,
    CarefulPolicy,
    ClosedLoopPolicy,
    Decision,
    Episode,
    NaivePolicy,
    OpenLoopPolicy,
    OraclePolicy,
    Policy,
    highest_over,
    make_policy,
    run_episode,
    run_episodes,
    summary_table,
)
from relgraph_vision.sim.flat import FlatWorld
from relgraph_vision.sim.physics import PhysicsWorld, PileError, Placement
from relgraph_vision.sim.strip import episode_strip
from relgraph_vision.sim.worlds import WORLDS, generate_dataset, world_class

__all__ = [
    "CarefulPolicy",
    "ClosedLoopPolicy",
    "D435",
    "DISTURB_DEGREES",
    "DISTURB_METRES",
    "Decision",
    "DepthNoise",
    "Episode",
    "FlatWorld",
    "LookNotSupportedError",
    "NaivePolicy",
    "Observation",
    "OpenLoopPolicy",
    "OraclePolicy",
    "POLICIES",
    "PhysicsWorld",
    "SENSORS",
    "PickResult",
    "PileError",
    "Placement",
    "Policy",
    "WORLDS",
    "World",
    "WorldClosedError",
    "WorldTypeError",
    "WorldValueError",
    "episode_strip",
    "generate_dataset",
    "generate_physics",
    "highest_over",
    "make_policy",
    "run_episode",
    "run_episodes",
    "summary_table",
    "world_class",
]
