"""relgraph_vision.sim: tabletop worlds where plans are executed and their safety is measured.

``World`` is the interface (observe, truth, pick); each world lives in its own module
(``physics``: PyBullet piles, which needs the ``sim`` extra only when a world is built;
``flat``: the synthetic generator's drawn piles), and ``run_episode`` / ``run_episodes`` run
the task episodes (``relgraph-vision task``) in any of them.
"""

from __future__ import annotations

from relgraph_vision.sim._world import DISTURB_DEGREES, DISTURB_METRES, PickResult, World
from relgraph_vision.sim.episodes import (
    POLICIES,
    WORLDS,
    ClosedLoopPolicy,
    Decision,
    Episode,
    NaivePolicy,
    OpenLoopPolicy,
    OraclePolicy,
    Policy,
    make_policy,
    run_episode,
    run_episodes,
    summary_table,
)
from relgraph_vision.sim.flat import FlatWorld
from relgraph_vision.sim.physics import PhysicsWorld, PileError, Placement
from relgraph_vision.sim.strip import episode_strip

__all__ = [
    "DISTURB_DEGREES",
    "DISTURB_METRES",
    "POLICIES",
    "WORLDS",
    "ClosedLoopPolicy",
    "Decision",
    "Episode",
    "FlatWorld",
    "NaivePolicy",
    "OpenLoopPolicy",
    "OraclePolicy",
    "PhysicsWorld",
    "PickResult",
    "PileError",
    "Placement",
    "Policy",
    "World",
    "episode_strip",
    "make_policy",
    "run_episode",
    "run_episodes",
    "summary_table",
]
