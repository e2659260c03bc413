"""Leaf-first pick plans, target sub-plans, pick waves and plan validation.

Everything runs on the resolved scene's integer arrays; pydantic results are built once at the end.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Literal

import networkx as nx
import numpy as np
from pydantic import BaseModel, ConfigDict

from relgraph._errors import SceneError
from relgraph._probability import A_ON_B, NONE, PairTable
from relgraph._resolve import ResolvedPairs, best_order, resolve_table
from relgraph._scene import Scene, _construct, _id_list
from relgraph._types import ObjectId, Probability, RelationKind

__all__ = [
    "ORDER_EXACT_LIMIT",
    "Plan",
    "Repair",
    "Resolution",
    "Step",
    "Violation",
    "layers",
    "plan",
    "resolve",
    "validate_plan",
]

_FROZEN = ConfigDict(frozen=True, extra="forbid")
#: Pick orders of up to this many objects are optimised exactly (DP over subsets).
ORDER_EXACT_LIMIT = 12
#: Stand-in for log(0) in the order search, so that sums stay finite.
_LOG_ZERO = math.log(1e-300)


# -- models ---------------------------------------------------------------------------------
class Step(BaseModel):
    """One pick: the object, its risk, and the objects resting on it that had to go first.

    ``risk`` = 1 − Π (1 − P(k on x)) over every object k of the scene not yet picked (k ≠ x),
    with the averaged marginals and no floor. ``blocked_by`` lists, sorted by id, the objects
    resting directly on this one in the resolved scene.
    """

    model_config = _FROZEN

    object_id: ObjectId
    label: str
    risk: Probability
    blocked_by: tuple[str, ...] = ()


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
        objects). The pick order is optimal for up to 12 chosen objects and greedy above,
        whatever this flag says.
    target : str or None
        The target's object id, None for "clear the scene".
    scene : Scene
        The input scene.
    on_edges : tuple of (str, str)
        The resolved scene: ``(u, v)`` means u rests on v.
    """

    model_config = _FROZEN

    steps: tuple[Step, ...]
    repairs: tuple[Repair, ...]
    success_probability: Probability
    exact: bool
    target: str | None
    scene: Scene
    on_edges: tuple[tuple[str, str], ...]

    @property
    def order(self) -> tuple[str, ...]:
        """The object ids of the steps, in order."""
        return tuple(s.object_id for s in self.steps)

    def to_networkx(self) -> nx.DiGraph:
        """Return the resolved scene as a DiGraph: every object (attr ``label``), edge u -> v iff u on v.

        Examples
        --------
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


# -- the resolved scene, cached on the scene ------------------------------------------------
class _Resolved:
    """Resolved arrays of a scene: the pair table, the chosen states and adjacency lists."""

    __slots__ = ("table", "pairs", "above", "below", "marg_k", "marg_x", "marg_q", "_res")

    def __init__(self, scene: Scene) -> None:
        self.table: PairTable = scene._table
        self.pairs: ResolvedPairs = resolve_table(self.table)
        n = self.table.n
        self.above: list[list[int]] = [[] for _ in range(n)]
        self.below: list[list[int]] = [[] for _ in range(n)]
        for u, v in zip(self.pairs.top.tolist(), self.pairs.bottom.tolist(), strict=True):
            self.above[v].append(u)
            self.below[u].append(v)
        for lst in self.above:
            lst.sort()
        self.marg_k, self.marg_x, self.marg_q = self.table.on_marginals()
        self._res: Resolution | None = None

    def on_edges(self) -> tuple[tuple[str, str], ...]:
        ids = self.table.ids
        return tuple(
            sorted(
                (ids[u], ids[v])
                for u, v in zip(self.pairs.top.tolist(), self.pairs.bottom.tolist(), strict=True)
            )
        )

    def repairs(self) -> tuple[Repair, ...]:
        pairs, table = self.pairs, self.table
        rows = np.flatnonzero(pairs.likely != pairs.chosen)
        if len(rows) == 0:
            return ()
        p = table.p
        logs = np.log(np.maximum(p, 1e-6))
        out = []
        for r in rows.tolist():
            a, b = int(table.a[r]), int(table.b[r])
            ml, ch = int(pairs.likely[r]), int(pairs.chosen[r])
            # State the pair as its most likely record, the one an operator expects to see.
            subject, obj = (a, b) if ml in (A_ON_B, NONE) else (b, a)
            kind_of = {A_ON_B: "on", 1: "under", NONE: "no_rel"}
            if subject != a:
                kind_of = {A_ON_B: "under", 1: "on", NONE: "no_rel"}
            out.append(
                Repair(
                    subject=table.ids[subject],
                    object=table.ids[obj],
                    likely_kind=kind_of[ml],
                    likely_probability=float(p[r, ml]),
                    chosen_kind=kind_of[ch],
                    chosen_probability=float(p[r, ch]),
                    cost=float(logs[r, ml] - logs[r, ch]),
                )
            )
        out.sort(key=lambda rep: (-rep.cost, rep.subject, rep.object))
        return tuple(out)

    def resolution(self, scene: Scene) -> Resolution:
        if self._res is None:
            self._res = _construct(
                Resolution,
                {
                    "scene": scene,
                    "on_edges": self.on_edges(),
                    "repairs": self.repairs(),
                    "log_likelihood": self.pairs.log_likelihood,
                    "exact": self.pairs.exact,
                },
            )
        return self._res


def _resolved(scene: Scene) -> _Resolved:
    cached = scene.__dict__.get("_resolved")
    if cached is None:
        cached = _Resolved(scene)
        # Frozen scene: the resolution is a pure function of it, computed once.
        scene.__dict__["_resolved"] = cached
    return cached


def _as_scene(scene: Scene | Mapping[str, Any]) -> Scene:
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Mapping):
        return Scene.model_validate(scene)
    raise SceneError(f"expected a Scene or a mapping, got {type(scene).__name__}")


# -- ordering -------------------------------------------------------------------------------
def _ancestors(res: _Resolved, target: int) -> list[int]:
    """Return the target and every object resting on it directly or transitively, sorted."""
    seen = {target}
    todo = [target]
    while todo:
        for u in res.above[todo.pop()]:
            if u not in seen:
                seen.add(u)
                todo.append(u)
    return sorted(seen)


def _log_survival(q: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(1.0 - q, 1e-300))


def _order(res: _Resolved, chosen: list[int]) -> list[int]:
    """Return the best leaf-first order of ``chosen`` (sorted indices): exact, or greedy if large."""
    n = res.table.n
    c = len(chosen)
    if c <= ORDER_EXACT_LIMIT:
        local = np.full(n, -1, dtype=np.int64)
        local[chosen] = np.arange(c)
        lk, lx = local[res.marg_k], local[res.marg_x]
        inner = (lk >= 0) & (lx >= 0)
        # Picking x after the set m scores sum_{k in chosen, k not in m, k != x} log(1 - P(k on x));
        # as a pairwise objective: -log(1 - P(k on x)) for each k placed before x, plus a constant.
        gain = np.zeros((c, c))
        gain[lk[inner], lx[inner]] = -_log_survival(res.marg_q[inner])
        blockers = np.zeros(c, dtype=np.int64)
        for x_local, x in enumerate(chosen):
            for u in res.above[x]:
                blockers[x_local] |= 1 << int(local[u])
        return [chosen[i] for i in best_order(gain, blockers=blockers)]
    return _greedy(res, chosen)


def _greedy(res: _Resolved, chosen: list[int]) -> list[int]:
    """Lowest-risk-first among the pickable objects, ties to the smallest id (index).

    The risk of x is tracked as the number of unpicked k with P(k on x) = 1 (then the risk is
    1) and the sum of log(1 - P(k on x)) over the other unpicked k. That sum is updated
    incrementally, so it is compared rounded to 1e-10: equal risks stay ties despite rounding.
    """
    n = res.table.n
    member = [False] * n
    for x in chosen:
        member[x] = True
    q = res.marg_q
    certain = q >= 1.0
    logs = np.where(certain, 0.0, np.log1p(-np.where(certain, 0.0, q)))
    survival = np.bincount(res.marg_x, weights=logs, minlength=n).tolist()
    zeros = np.bincount(res.marg_x, weights=certain, minlength=n).astype(np.int64).tolist()
    # Marginals grouped by k (CSR), so that picking k updates only the objects it may rest on.
    by_k = np.argsort(res.marg_k, kind="stable")
    starts = np.searchsorted(res.marg_k[by_k], np.arange(n + 1)).tolist()
    targets = res.marg_x[by_k].tolist()
    weights = logs[by_k].tolist()
    drops = certain[by_k].tolist()
    below = res.below
    waiting = [len(a) for a in res.above]

    def key(x: int) -> tuple[bool, float, int]:
        return (zeros[x] > 0, 0.0 if zeros[x] else -round(survival[x], 10), x)

    heap = [key(x) for x in chosen if waiting[x] == 0]
    heapq.heapify(heap)
    picked = [False] * n
    order: list[int] = []
    push, pop = heapq.heappush, heapq.heappop
    while heap:
        entry = pop(heap)
        x = entry[2]
        if picked[x] or entry != key(x):
            continue
        picked[x] = True
        order.append(x)
        for e in range(starts[x], starts[x + 1]):
            y = targets[e]
            if drops[e]:
                zeros[y] -= 1
            else:
                survival[y] -= weights[e]
            if member[y] and not picked[y] and waiting[y] == 0:
                push(heap, key(y))
        for y in below[x]:
            if member[y]:
                waiting[y] -= 1
                if waiting[y] == 0:
                    push(heap, key(y))
    return order


def _risks(res: _Resolved, order: list[int]) -> np.ndarray:
    """Return the exact risk of each step of ``order`` (no floor)."""
    n = res.table.n
    position = np.full(n, n, dtype=np.int64)  # never picked: present throughout
    position[order] = np.arange(len(order))
    k, x, q = res.marg_k, res.marg_x, res.marg_q
    live = (position[x] < n) & (position[k] > position[x])
    survive = np.ones(n)
    np.multiply.at(survive, x[live], 1.0 - q[live])
    return 1.0 - survive[order]


def _build_plan(scene: Scene, res: _Resolved, target: int | None) -> Plan:
    chosen = list(range(res.table.n)) if target is None else _ancestors(res, target)
    order = _order(res, chosen)
    risks = _risks(res, order)
    ids = res.table.ids
    objects = scene.objects
    rank = res.table.rank
    label_of = [""] * len(ids)
    for k, o in enumerate(objects):
        label_of[rank[k]] = o.label
    above = res.above
    steps = tuple(
        _construct(
            Step,
            {
                "object_id": ids[x],
                "label": label_of[x],
                "risk": r,
                "blocked_by": tuple([ids[u] for u in above[x]]) if above[x] else (),
            },
        )
        for x, r in zip(order, risks.tolist(), strict=True)
    )
    success = float(np.prod(1.0 - risks))
    resolution = res.resolution(scene)
    return _construct(
        Plan,
        {
            "steps": steps,
            "repairs": resolution.repairs,
            "success_probability": success,
            "exact": res.pairs.exact,
            "target": None if target is None else ids[target],
            "scene": scene,
            "on_edges": resolution.on_edges,
        },
    )


# -- public functions -----------------------------------------------------------------------
def resolve(scene: Scene | Mapping[str, Any]) -> Resolution:
    """Return the most likely consistent scene.

    Each unordered pair takes one state (a on b, b on a, none) so that the ``on`` edges form a
    DAG and the sum of log P(state) is maximal, per strongly connected component of the
    most-likely graph; exact for components of up to 14 objects.

    Parameters
    ----------
    scene : Scene or mapping
        A mapping is validated as a Scene.

    Returns
    -------
    Resolution

    Raises
    ------
    SceneError
        If a mapping is not a valid scene.

    Examples
    --------
    >>> r = resolve({"objects": [{"id": i, "label": i} for i in "abc"],
    ...              "relations": [{"subject": "a", "object": "b", "kind": "on", "confidence": 0.9},
    ...                            {"subject": "b", "object": "c", "kind": "on", "confidence": 0.8},
    ...                            {"subject": "c", "object": "a", "kind": "on", "confidence": 0.6}]})
    >>> r.on_edges
    (('a', 'b'), ('b', 'c'))
    >>> [str(x) for x in r.repairs]
    ["dropped 'c on a' (p = 0.60)"]
    """
    scene = _as_scene(scene)
    return _resolved(scene).resolution(scene)


def plan(scene: Scene | Mapping[str, Any], target: str | None = None) -> Plan:
    """Return the safest leaf-first pick order for the scene or for one target.

    Parameters
    ----------
    scene : Scene or mapping
        A mapping is validated as a Scene.
    target : str, optional
        An object id or a label. None clears the whole scene. Otherwise the steps are exactly
        the objects resting on the target directly or transitively, then the target. An id
        wins over a label; among several objects with that label, the one with the fewest
        steps wins, then the higher success probability, the higher score, the smaller id.

    Returns
    -------
    Plan
        Leaf-first on the resolved scene; among leaf-first orders the one with the highest
        success probability (exact up to 12 objects, greedy lowest-risk-first above), ties
        broken by id.

    Raises
    ------
    SceneError
        If a mapping is not a valid scene.
    TargetNotFoundError
        If the target is neither an id nor a label of the scene (the message lists the labels).

    Examples
    --------
    >>> scene = {"objects": [{"id": "box", "label": "box"}, {"id": "toothpaste", "label": "toothpaste"},
    ...                      {"id": "tape", "label": "tape"}],
    ...          "relations": [{"subject": "box", "object": "toothpaste", "kind": "on"},
    ...                        {"subject": "tape", "object": "toothpaste", "kind": "under"}]}
    >>> plan(scene, target="tape").order
    ('box', 'toothpaste', 'tape')
    """
    scene = _as_scene(scene)
    res = _resolved(scene)
    if target is None:
        return _build_plan(scene, res, None)
    if not isinstance(target, str):
        raise SceneError(f"target must be a str, got {target!r}")
    k = scene._lookup[1].get(target)
    if k is not None:
        return _build_plan(scene, res, int(res.table.rank[k]))
    candidates = [(k, o) for k, o in enumerate(scene.objects) if o.label == target]
    if not candidates:
        raise scene._missing(target)
    best: tuple[Any, ...] | None = None
    for k, o in candidates:
        p = _build_plan(scene, res, int(res.table.rank[k]))
        key = (len(p.steps), -p.success_probability, -o.score, o.id)
        if best is None or key < best[0]:
            best = (key, p)
    assert best is not None
    return best[1]


def layers(scene: Scene | Mapping[str, Any]) -> list[list[str]]:
    """Return the objects in waves; any order within a wave is leaf-first on the resolved scene.

    Wave 0 holds every object with nothing resting on it; wave k+1 every object whose
    objects above lie in waves 0..k. Each wave is sorted by id.

    Examples
    --------
    >>> layers({"objects": [{"id": i, "label": i} for i in "abc"],
    ...         "relations": [{"subject": "a", "object": "c", "kind": "on"}]})
    [['a', 'b'], ['c']]
    """
    scene = _as_scene(scene)
    res = _resolved(scene)
    ids = res.table.ids
    waiting = [len(a) for a in res.above]
    wave = [x for x in range(len(ids)) if waiting[x] == 0]
    out: list[list[str]] = []
    while wave:
        out.append([ids[x] for x in wave])
        nxt = []
        for x in wave:
            for y in res.below[x]:
                waiting[y] -= 1
                if waiting[y] == 0:
                    nxt.append(y)
        wave = sorted(nxt)
    return out


def validate_plan(scene: Scene | Mapping[str, Any], order: Sequence[str]) -> list[Violation]:
    """Return the violations of a user's pick order on the resolved scene (empty if safe).

    The order may be partial (a sub-plan); it is checked for unknown ids, repeated ids, and
    objects picked while an object not yet picked rests on them.

    Raises
    ------
    SceneError
        If the scene is invalid, or ``order`` is not a sequence of str (a bare str is refused:
        ``"ab"`` would read as the ids ``"a"``, ``"b"``).

    Examples
    --------
    >>> s = {"objects": [{"id": "a", "label": "x"}, {"id": "b", "label": "x"}],
    ...      "relations": [{"subject": "a", "object": "b", "kind": "on"}]}
    >>> [str(v) for v in validate_plan(s, ["b", "a", "z"])]
    ["step 0 picks 'b' while a still rests on it", "step 2 picks 'z', which is not in the scene"]
    >>> validate_plan(s, ["a", "b"])
    []
    """
    scene = _as_scene(scene)
    res = _resolved(scene)
    index = scene._lookup[1]
    rank = res.table.rank
    ids = res.table.ids
    if isinstance(order, (str, bytes)) or not isinstance(order, Iterable):
        raise SceneError(
            f"order must be a sequence of object ids, got {type(order).__name__}"
            + (" (wrap one id in a list)" if isinstance(order, str) else "")
        )
    order = list(order)
    for t, obj in enumerate(order):
        if not isinstance(obj, str):
            raise SceneError(f"order[{t}] = {obj!r}: object ids are str, not {type(obj).__name__}")
    picked: dict[int, int] = {}
    out: list[Violation] = []
    for t, obj in enumerate(order):
        k = index.get(obj)
        if k is None:
            out.append(
                Violation(
                    index=t,
                    object_id=str(obj),
                    kind="unknown_object",
                    message=f"step {t} picks {obj!r}, which is not in the scene",
                )
            )
            continue
        x = int(rank[k])
        if x in picked:
            out.append(
                Violation(
                    index=t,
                    object_id=obj,
                    kind="duplicate",
                    message=f"step {t} picks {obj!r} again (first at step {picked[x]})",
                )
            )
            continue
        blocking = tuple(ids[u] for u in res.above[x] if u not in picked)
        if blocking:
            out.append(
                Violation(
                    index=t,
                    object_id=obj,
                    kind="blocked",
                    blocked_by=blocking,
                    message=f"step {t} picks {obj!r} while {_id_list(blocking)} still rest"
                    f"{'s' if len(blocking) == 1 else ''} on it",
                )
            )
        picked[x] = t
    return out
