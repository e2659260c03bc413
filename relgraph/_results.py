"""The result models of resolution and planning: steps, repairs, resolutions, plans, violations.

Frozen pydantic models, built once at the end of each public function from integer arrays.
"""

from __future__ import annotations

from typing import Literal

import networkx as nx
from pydantic import BaseModel, ConfigDict

from relgraph._scene import Scene
from relgraph._types import ObjectId, Probability, RelationKind

__all__ = ["Plan", "Repair", "Resolution", "Step", "Violation"]

_FROZEN = ConfigDict(frozen=True, extra="forbid")


class Step(BaseModel):
    """One pick: the object, its risk, and the objects resting on it that had to go first.

    ``risk`` = 1 − Π (1 − P(k on x)) over every object k of the scene not yet picked (k ≠ x),
    with the averaged marginals and no floor. ``blocked_by`` lists, sorted by id, the objects
    resting directly on this one in the resolved scene.

    ``added`` is True for an object that a success floor (``plan(..., min_success=p)``) added to
    a target plan although the target does not need it in the resolved scene; its
    ``risk_removed`` = 1 − Π (1 − P(x on y)) over the steps y after it is the risk that it
    rests on one of them, which the plan no longer runs (0 for every other step).

    ``exists`` is the probability that the object exists (its score) in a plan made with
    ``existence="score"``, None otherwise. Such a plan's risks weigh each object k that may
    rest on x by it: ``risk`` = 1 − Π (1 − exists_k · P(k on x)). The step's own ``exists``
    does not discount its risk: if x is absent its pick is a failed grasp, but the risk is
    the one of picking x if it is there.
    """

    model_config = _FROZEN

    object_id: ObjectId
    label: str
    risk: Probability
    blocked_by: tuple[str, ...] = ()
    added: bool = False
    risk_removed: Probability = 0.0
    exists: Probability | None = None


class Repair(BaseModel):
    """A pair whose chosen state differs from its most likely state.

    The pair is stated as its most likely record: ``likely_kind`` of (subject, object), e.g.
    "tape on box"; ``chosen_kind`` is the state kept, as a kind of the same ordered pair
    (``under`` = reversed, ``no_rel`` = dropped). ``cost`` = log P(likely) − log P(chosen) ≥ 0,
    with probabilities floored at 1e-6.

    Examples
    --------
    >>> str(Repair(subject="tape", object="box", likely_kind="on", likely_probability=0.41,
    ...            chosen_kind="no_rel", chosen_probability=0.35, cost=0.158))
    "dropped 'tape on box' (p = 0.41)"
    """

    model_config = _FROZEN

    subject: ObjectId
    object: ObjectId
    likely_kind: RelationKind
    likely_probability: Probability
    chosen_kind: RelationKind
    chosen_probability: Probability
    cost: float

    def _phrase(self, kind: str) -> str:
        if kind == "on":
            return f"'{self.subject} on {self.object}'"
        if kind == "under":
            return f"'{self.object} on {self.subject}'"
        return f"'no relation between {self.subject} and {self.object}'"

    def __str__(self) -> str:
        likely = f"{self._phrase(self.likely_kind)} (p = {self.likely_probability:.2f})"
        if self.chosen_kind == "no_rel":
            return f"dropped {likely}"
        chosen = f"{self._phrase(self.chosen_kind)} (p = {self.chosen_probability:.2f})"
        if self.likely_kind == "no_rel":
            return f"added {chosen} over {likely}"
        return f"reversed {likely} to {chosen}"


class Resolution(BaseModel):
    """The most likely consistent scene.

    Attributes
    ----------
    scene : Scene
        The input scene.
    on_edges : tuple of (str, str)
        Resolved edges, ``(u, v)`` meaning u rests on v, sorted.
    repairs : tuple of Repair
        Sorted by cost (largest first), then ids. Empty for a consistent scene.
    log_likelihood : float
        Sum of log P(chosen state) over the pairs with a record (floored at 1e-6).
    exact : bool
        False if a contradictory component had more than 14 objects (heuristic).
    """

    model_config = _FROZEN

    scene: Scene
    on_edges: tuple[tuple[str, str], ...]
    repairs: tuple[Repair, ...]
    log_likelihood: float
    exact: bool


class Plan(BaseModel):
    """A leaf-first pick order for the whole scene or for one target.

    Attributes
    ----------
    steps : tuple of Step
        The picks, in order; for a target, its ancestors then the target last.
    repairs : tuple of Repair
        What the resolution changed (see :class:`Repair`).
    success_probability : float
        Π (1 − risk) over the steps.
    exact : bool
        True if the resolution was exact (every contradictory component had at most 14
        objects) and, for a target plan with a success floor that had to search for extra
        objects, that search was exact (see :data:`FLOOR_EXACT_LIMIT`). The pick order is
        optimal for up to 12 chosen objects and greedy above, whatever this flag says.
    target : str or None
        The target's object id, None for "clear the scene".
    scene : Scene
        The input scene.
    on_edges : tuple of (str, str)
        The resolved scene: ``(u, v)`` means u rests on v.
    min_success : float or None
        The success floor asked for (``plan(..., min_success=p)``), None without one.
    min_success_met : bool or None
        Whether ``success_probability >= min_success``; None without a floor. False means no
        plan the search found reaches the floor, and this one is the safest it found.
    existence : {None, "score"}
        How the plan read the objects' existence: None, every object exists; ``"score"``, each
        object's score is the probability that it exists (see :attr:`Step.exists`).
    """

    model_config = _FROZEN

    steps: tuple[Step, ...]
    repairs: tuple[Repair, ...]
    success_probability: Probability
    exact: bool
    target: str | None
    scene: Scene
    on_edges: tuple[tuple[str, str], ...]
    min_success: Probability | None = None
    min_success_met: bool | None = None
    existence: Literal["score"] | None = None

    @property
    def order(self) -> tuple[str, ...]:
        """The object ids of the steps, in order."""
        return tuple(s.object_id for s in self.steps)

    @property
    def added(self) -> tuple[str, ...]:
        """The ids of the steps a success floor added (``Step.added``), in pick order."""
        return tuple(s.object_id for s in self.steps if s.added)

    def to_networkx(self) -> nx.DiGraph:
        """Return the resolved scene as a DiGraph: every object (attr ``label``), edge u -> v iff u on v.

        Examples
        --------
        >>> from relgraph import plan
        >>> p = plan({"objects": [{"id": "a", "label": "cup"}, {"id": "b", "label": "box"}],
        ...           "relations": [{"subject": "a", "object": "b", "kind": "on"}]})
        >>> sorted(p.to_networkx().edges), p.to_networkx().nodes["b"]["label"]
        ([('a', 'b')], 'box')
        """
        graph = nx.DiGraph()
        graph.add_nodes_from((o.id, {"label": o.label}) for o in self.scene.objects)
        graph.add_edges_from(self.on_edges)
        return graph


class Violation(BaseModel):
    """One problem of a user's pick order, found by :func:`validate_plan`.

    ``kind`` is ``unknown_object`` (not in the scene), ``duplicate`` (picked twice) or
    ``blocked`` (picked while the objects in ``blocked_by`` still rest on it).
    """

    model_config = _FROZEN

    index: int
    object_id: str
    kind: Literal["unknown_object", "duplicate", "blocked"]
    blocked_by: tuple[str, ...] = ()
    message: str

    def __str__(self) -> str:
        return self.message
