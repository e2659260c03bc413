"""relgraph: manipulation-relationship reasoning for robotic grasping.

Typed scene graphs, the most likely consistent scene, and safe leaf-first pick plans.
"""

from __future__ import annotations

from relgraph._errors import RelGraphError, SceneError, TargetNotFoundError
from relgraph._export import from_networkx, to_dot, to_networkx, to_pddl
from relgraph._format import format_plan
from relgraph._plan import layers, plan, resolve, validate_plan
from relgraph._results import Plan, Repair, Resolution, Step, Violation
from relgraph._scene import Grasp, Mask, Relation, RelationProbs, Scene, SceneObject
from relgraph._value import UncertainPair, uncertain_pairs

__all__ = [
    "Grasp",
    "Mask",
    "Plan",
    "RelGraphError",
    "Relation",
    "RelationProbs",
    "Repair",
    "Resolution",
    "Scene",
    "SceneError",
    "SceneObject",
    "Step",
    "TargetNotFoundError",
    "UncertainPair",
    "Violation",
    "format_plan",
    "from_networkx",
    "layers",
    "plan",
    "resolve",
    "to_dot",
    "to_networkx",
    "to_pddl",
    "uncertain_pairs",
    "validate_plan",
]

__version__ = "0.1.0"
