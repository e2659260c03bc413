"""Leaf-first pick plans, target sub-plans, pick waves and plan validation.

Everything runs on the resolved scene's integer arrays; pydantic results are built once at the end.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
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
    "FLOOR_EXACT_LIMIT",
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
#: A target plan under a success floor is searched exactly (DP over subsets) when the target's
#: ancestors and the objects that may rest on them, directly or through each other, number at
#: most this many (the target not counted); above it a greedy search is used.
FLOOR_EXACT_LIMIT = 12
#: Stand-in for log(0) in the order search, so that sums stay finite.
_LOG_ZERO = math.log(1e-300)
#: Relative tolerance under which two plan values count as equal (ties then go by ids).
_TIE = 1e-9


# -- models ---------------------------------------------------------------------------------
class Step(BaseModel):
    """One pick: the object, its risk, and the objects resting on it that had to go first.

    ``risk`` = 1 − Π (1 − P(k on x)) over every object k of the scene not yet picked (k ≠ x),
    with the averaged marginals and no floor. ``blocked_by`` lists, sorted by id, the objects
    resting directly on this one in the resolved scene.

    ``added`` is True for an object that a success floor (``plan(..., min_success=p)``) added to
    a target plan although the target does not need it in the resolved scene; its
    ``risk_removed`` = 1 − Π (1 − P(x on y)) over the steps y after it is the risk that it
    rests on one of them, which the plan no longer runs (0 for every other step).
    """

    model_config = _FROZEN

    object_id: ObjectId
    label: str
    risk: Probability
    blocked_by: tuple[str, ...] = ()
    added: bool = False
    risk_removed: Probability = 0.0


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
    """Resolved arrays of a pair table: the chosen states, adjacency lists and ``on`` marginals."""

    __slots__ = ("table", "pairs", "above", "below", "marg_k", "marg_x", "marg_q", "_res", "_w")

    def __init__(self, table: PairTable) -> None:
        self.table: PairTable = table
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
        self._w: tuple[np.ndarray, np.ndarray] | None = None

    def weights(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (w, w_in): w = −log(1 − P(k on x)) per marginal, w_in[x] = Σ_k w over k.

        A plan's −log success is the sum, over its steps x, of w over the objects k not yet
        picked; the floor search works in these additive terms.
        """
        if self._w is None:
            w = -_log_survival(self.marg_q)
            self._w = (w, np.bincount(self.marg_x, weights=w, minlength=self.table.n))
        return self._w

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
        cached = _Resolved(scene._table)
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
def _reach(adjacency: list[list[int]], start: int) -> list[int]:
    """Return ``start`` and every index reachable from it through ``adjacency``, sorted."""
    seen = {start}
    todo = [start]
    while todo:
        for u in adjacency[todo.pop()]:
            if u not in seen:
                seen.add(u)
                todo.append(u)
    return sorted(seen)


def _ancestors(res: _Resolved, target: int) -> list[int]:
    """Return the target and every object resting on it directly or transitively, sorted."""
    return _reach(res.above, target)


def _log_survival(q: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(1.0 - q, 1e-300))


def _order(res: _Resolved, chosen: list[int], limit: int = ORDER_EXACT_LIMIT) -> list[int]:
    """Return the best leaf-first order of ``chosen`` (sorted indices): exact, or greedy if large.

    ``chosen`` must contain every object resting on one of its members.
    """
    n = res.table.n
    c = len(chosen)
    if c <= limit:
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


@dataclass(frozen=True, eq=False)
class _Choice:
    """A chosen pick order in indices, with its exact risks and how it was found."""

    target: int | None
    order: list[int]
    risks: np.ndarray
    success: float
    added: frozenset[int]
    #: False if the search for extra objects under a success floor was heuristic.
    exact: bool


def _choice(
    res: _Resolved, target: int | None, order: list[int], added: Any = (), exact: bool = True
) -> _Choice:
    risks = _risks(res, order)
    return _Choice(target, order, risks, float(np.prod(1.0 - risks)), frozenset(added), exact)


def _plain_choice(res: _Resolved, target: int | None) -> _Choice:
    """Today's plan: the whole scene, or the target with everything resting on it."""
    chosen = list(range(res.table.n)) if target is None else _ancestors(res, target)
    return _choice(res, target, _order(res, chosen))


def _floor_choice(res: _Resolved, target: int | None, floor: float | None) -> _Choice:
    """The plan for ``target`` under the success floor ``floor`` (None: today's plan).

    The plans searched pick the target last, after a set of other objects that holds everything
    resting on its members (the target's ancestors and any extra objects with theirs), in a
    leaf-first order. Fewest steps among those reaching the floor, then the highest success;
    the highest success if none does. An extra object helps only if it may rest on a member
    (P(k on x) > 0), directly or through other extras, so only those (the pool) are searched:
    exactly when they and the ancestors number at most :data:`FLOOR_EXACT_LIMIT`. Above, the
    better of a greedy search and the exact search over the nearest part of the pool.
    """
    plain = _plain_choice(res, target)
    if floor is None or target is None or plain.success >= floor:
        return plain
    anc = _ancestors(res, target)
    excluded = np.zeros(res.table.n, dtype=bool)
    excluded[anc] = True
    # The target is picked last, so nothing it rests on can be in the plan.
    excluded[_reach(res.below, target)] = True
    pool, complete = _floor_pool(res, anc, excluded, FLOOR_EXACT_LIMIT - (len(anc) - 1))
    if complete:
        return _floor_exact(res, target, anc, pool, floor) if pool else plain
    best = _floor_greedy(res, plain, excluded, floor)
    if pool:
        near = _floor_exact(res, target, anc, pool, floor, exact=False)
        if _floor_rank(near, floor) < _floor_rank(best, floor):
            best = near
    return best


def _floor_rank(choice: _Choice, floor: float) -> tuple[Any, ...]:
    """Sort key of plans under a floor: those reaching it by steps, the others by success."""
    if choice.success >= floor:
        return (0, len(choice.order), -choice.success)
    return (1, -choice.success, len(choice.order))


def _floor_pool(
    res: _Resolved, anc: list[int], excluded: np.ndarray, room: int
) -> tuple[list[int], bool]:
    """Objects outside ``excluded`` that may rest on an ancestor, directly or through each other.

    Returns the pool and True if it has at most ``room`` objects; else its nearest part (in
    hops, then the most likely on the set found), at most ``room`` objects that hold everything
    resting on their members, and False.
    """
    n = res.table.n
    w, _ = res.weights()
    k, x = res.marg_k, res.marg_x
    found = np.zeros(n, dtype=bool)
    frontier = np.zeros(n, dtype=bool)
    frontier[anc] = True
    count = 0
    while True:
        sel = frontier[x] & ~excluded[k] & ~found[k]
        pull = np.bincount(k[sel], weights=w[sel], minlength=n)
        reached = np.zeros(n, dtype=bool)
        reached[k[sel]] = True
        hit = np.flatnonzero(reached)
        if len(hit) == 0:
            return np.flatnonzero(found).tolist(), True
        if count + len(hit) > room:
            break
        count += len(hit)
        found[hit] = True
        frontier = np.zeros(n, dtype=bool)
        frontier[hit] = True
    keep = max(room - count, 0)
    found[hit[np.argsort(-pull[hit], kind="stable")[:keep]]] = True
    # Drop what lacks an object resting on it, until the rest is closed.
    allowed = found.copy()
    allowed[anc] = True
    pool = set(np.flatnonzero(found).tolist())
    while True:
        bad = {v for v in pool if any(not allowed[u] for u in res.above[v])}
        if not bad:
            return sorted(pool), False
        pool -= bad
        allowed[list(bad)] = False


def _floor_exact(
    res: _Resolved, target: int, anc: list[int], pool: list[int], floor: float, exact: bool = True
) -> _Choice:
    """Exact search over the picked sets of ``anc`` ∪ ``pool`` (DP over subsets, vectorised).

    ``f[m]`` is the least −log success of picking exactly the set ``m`` in a leaf-first order
    (every object not yet picked counts, in the plan or not); the target then comes last.
    """
    rest = sorted(set(anc) - {target} | set(pool))
    nv = len(rest)
    w, w_in = res.weights()
    local = np.full(res.table.n, -1, dtype=np.int64)
    local[rest] = np.arange(nv)
    local[target] = nv  # the target's column
    lk, lx = local[res.marg_k], local[res.marg_x]
    inner = (lk >= 0) & (lk < nv) & (lx >= 0)
    weight = np.zeros((nv, nv + 1))
    weight[lk[inner], lx[inner]] = w[inner]
    base = w_in[rest + [target]]  # cost of picking each while nothing of ``rest`` is picked
    full = 1 << nv
    # prefix[b, m] = sum of w(a on b) over a in m: the risk that picking m first removed from b.
    prefix = np.zeros((nv + 1, full))
    for a in range(nv):
        prefix[:, 1 << a : 1 << (a + 1)] = prefix[:, : 1 << a] + weight[a][:, None]
    masks = np.arange(full, dtype=np.int64)
    bits = np.left_shift(1, np.arange(nv, dtype=np.int64))
    need = np.zeros(nv, dtype=np.int64)
    for b, x in enumerate(rest):
        for u in res.above[x]:
            need[b] |= 1 << int(local[u])
    popcount = np.zeros(full, dtype=np.int64)
    for a in range(nv):
        popcount += (masks >> a) & 1
    by_size = np.argsort(popcount, kind="stable")
    starts = np.searchsorted(popcount[by_size], np.arange(nv + 2))
    f = np.full(full, np.inf)
    f[0] = 0.0
    rows = np.arange(nv)[:, None]
    for size in range(1, nv + 1):
        layer = by_size[starts[size] : starts[size + 1]]
        pred = layer[None, :] ^ bits[:, None]  # [nv, L]: the layer's sets less one object
        ok = (layer[None, :] & bits[:, None]) != 0
        ok &= (pred & need[:, None]) == need[:, None]
        cand = f[pred] + base[:nv, None] - prefix[rows, pred]
        cand[~ok] = np.inf
        f[layer] = cand.min(axis=0)
    total = f + base[nv] - prefix[nv]
    anc_mask = 0
    for a in anc:
        if a != target:
            anc_mask |= 1 << int(local[a])
    valid = np.isfinite(f) & ((masks & anc_mask) == anc_mask)
    limit = -math.log(floor)
    meets = valid & (total <= limit + 1e-12)
    steps = popcount + 1
    if meets.any():
        candidates = meets & (steps == steps[meets].min())
    else:
        candidates = valid
    best = float(total[candidates].min())
    tied = np.flatnonzero(candidates & (total <= best + _TIE * (1.0 + abs(best))))
    tied = tied[steps[tied] == steps[tied].min()]
    # Ties go to the set whose sorted ids come first (the tied sets have the same size).
    left = tied.copy()
    while len(tied) > 1 and left.any():
        lowest = left & -left
        keep = lowest == lowest.min()
        tied, left = tied[keep], left[keep] ^ lowest[keep]
    chosen = [rest[b] for b in range(nv) if (int(tied[0]) >> b) & 1]
    order = _order(res, chosen, limit=nv) + [target]
    return _choice(res, target, order, set(chosen) - set(anc), exact=exact)


#: The greedy floor search works on at most this many objects besides the plain plan: the
#: nearest in hops of "may rest on" from it (in the last hop, the most likely on the set found).
_GREEDY_CAP = 64


def _working_set(res: _Resolved, anc: list[int], excluded: np.ndarray) -> list[int]:
    """The objects the greedy search may add, with ``anc`` first; closed under "rests on"."""
    n = res.table.n
    w, _ = res.weights()
    k, x = res.marg_k, res.marg_x
    found = np.zeros(n, dtype=bool)
    found[anc] = True
    frontier = found.copy()
    extra: list[int] = []
    while len(extra) < _GREEDY_CAP:
        sel = frontier[x] & ~excluded[k] & ~found[k]
        pull = np.bincount(k[sel], weights=w[sel], minlength=n)
        hit = np.flatnonzero(pull > 0)
        room = _GREEDY_CAP - len(extra)
        if len(hit) > room:
            hit = hit[np.argsort(-pull[hit], kind="stable")[:room]]
        if len(hit) == 0:
            break
        found[hit] = True
        extra.extend(hit.tolist())
        frontier = np.zeros(n, dtype=bool)
        frontier[hit] = True
    # A unit needs everything resting on its object (never excluded, see _floor_choice).
    todo = list(extra)
    while todo:
        for u in res.above[todo.pop()]:
            if not found[u]:
                found[u] = True
                extra.append(u)
                todo.append(u)
    return list(anc) + sorted(extra)


def _floor_greedy(res: _Resolved, plain: _Choice, excluded: np.ndarray, floor: float) -> _Choice:
    """Greedy search for extra objects when the exact search would be too large.

    Works on the 64 objects nearest to the plain plan in hops of "may rest on" (with what
    rests on them in the resolved scene), two ways, and returns the better plan
    (:func:`_floor_rank`). Growing: each round inserts one unit — an object that may rest on
    a member, with the objects resting on it that are not yet in the plan — as a block at its
    best place before the target: a unit that alone reaches the floor with the fewest objects,
    else the one that raises the success probability most; it stops at the floor or when no
    unit helps, then drops added objects no member needs while the floor (or the success)
    holds, and is reordered exactly if at most 12 objects precede the target. If that misses
    the floor, shrinking: all of them in the lowest-risk-first order, then
    :func:`_floor_shrink`.
    """
    target = plain.target
    assert target is not None
    work = _working_set(res, plain.order, excluded)
    h = len(work)
    w, w_in = res.weights()
    local = np.full(res.table.n, -1, dtype=np.int64)
    local[work] = np.arange(h)
    lk, lx = local[res.marg_k], local[res.marg_x]
    sel = (lk >= 0) & (lx >= 0)
    weight = np.zeros((h, h))
    weight[lk[sel], lx[sel]] = w[sel]  # weight[u, v] = w(u on v)
    own = w_in[work]  # the cost of picking v while nothing else is picked
    above = [[int(local[u]) for u in res.above[v]] for v in work]
    below = [[int(local[u]) for u in res.below[v] if local[u] >= 0] for v in work]
    free = ~excluded[work]
    t = len(plain.order) - 1  # the target's local index (work starts with the plain order)
    limit = -math.log(floor)
    order = list(range(t))  # the plain order, in local indices
    in_plan = np.zeros(h, dtype=bool)
    in_plan[: t + 1] = True
    cost = float(-_log_survival(plain.risks).sum())
    added: list[int] = []
    while cost > limit:
        candidates = np.flatnonzero(free & ~in_plan & (weight[:, in_plan].max(axis=1) > 0))
        if len(candidates) == 0:
            break
        units = [_unit(above, below, c, in_plan) for c in candidates.tolist()]
        members = np.array(sorted(set().union(*units)), dtype=np.int64)
        mloc = np.full(h, -1, dtype=np.int64)
        mloc[members] = np.arange(len(members))
        length = len(order)
        position = [-1] * h
        for i, v in enumerate(order):
            position[v] = i
        # a[u, j]: w(order[j] on u), gone if order[j] goes first; b[u, j]: w(u on order[j]),
        # gone if u goes first (the target is column ``length``).
        a = weight[order][:, members].T
        b = weight[members][:, order + [t]]
        unit_of = np.fromiter((i for i, u in enumerate(units) for _ in u), np.int64)
        flat = np.fromiter((v for u in units for v in u), np.int64, len(unit_of))
        member_of = np.zeros((len(units), len(members)))
        member_of[unit_of, mloc[flat]] = 1.0
        const = np.bincount(unit_of, weights=own[flat], minlength=len(units))
        low = np.zeros(len(units), dtype=np.int64)
        for i, unit in enumerate(units):
            if len(unit) > 1:  # the unit's own members picked before one another
                const[i] -= sum(
                    float(weight[u, v]) for j, u in enumerate(unit) for v in unit[j + 1 :]
                )
            # The block goes after every plan member resting on one of its objects.
            tops = [position[v] for u in unit for v in above[u] if in_plan[v]]
            low[i] = max(tops) + 1 if tops else 0
        a_u, b_u = member_of @ a, member_of @ b
        before = np.concatenate([np.zeros((len(units), 1)), np.cumsum(a_u, axis=1)], axis=1)
        after = np.cumsum(b_u[:, ::-1], axis=1)[:, ::-1]  # after[:, i] = sum of b over j >= i
        delta = const[:, None] - before - after
        delta[np.arange(length + 1)[None, :] < low[:, None]] = np.inf
        place = np.argmin(delta, axis=1)
        gain = delta[np.arange(len(units)), place]
        reach = np.flatnonzero(cost + gain <= limit)
        if len(reach):
            pick = min(reach.tolist(), key=lambda i: (len(units[i]), gain[i], i))
        else:
            pick = min(range(len(units)), key=lambda i: (gain[i], len(units[i]), i))
            if gain[pick] >= -1e-12:
                break
        at = int(place[pick])
        order[at:at] = units[pick]
        in_plan[units[pick]] = True
        added.extend(units[pick])
        cost += float(gain[pick])
    met = cost <= limit + 1e-12
    for x in reversed(added):
        if any(in_plan[v] for v in below[x]):
            continue  # x rests on a member, so the plan must pick it
        i = order.index(x)
        without = (
            cost - (own[x] - weight[order[:i], x].sum()) + weight[x, order[i + 1 :] + [t]].sum()
        )
        if without <= (limit + 1e-12 if met else cost + 1e-12 * (1.0 + cost)):
            order.pop(i)
            in_plan[x] = False
            cost = float(without)
    tries = [[work[v] for v in order]]
    if len(tries[0]) <= ORDER_EXACT_LIMIT:
        tries.append(_order(res, sorted(tries[0])))
    plain_set = set(plain.order)
    choices = [_choice(res, target, c + [target], set(c) - plain_set, exact=False) for c in tries]
    best = min(choices, key=lambda c: _floor_rank(c, floor))
    if best.success >= floor:
        return best
    # The other way round: everything first, then drop what the floor (or success) spares.
    everything = _order(res, sorted(set(work) - {target}))
    rests = np.zeros((h, h), dtype=bool)
    top, bottom = local[res.pairs.top], local[res.pairs.bottom]
    inside = (top >= 0) & (bottom >= 0)
    rests[top[inside], bottom[inside]] = True
    kept = _floor_shrink(weight, own, rests, t, [int(local[x]) for x in everything], limit)
    shrunk = [work[v] for v in kept]
    other = _choice(res, target, shrunk + [target], set(shrunk) - plain_set, exact=False)
    return min((best, other), key=lambda c: _floor_rank(c, floor))


def _floor_shrink(
    weight: np.ndarray, own: np.ndarray, rests: np.ndarray, t: int, order: list[int], limit: float
) -> list[int]:
    """Drop extra objects (local index > ``t``) from a leaf-first ``order`` ending before ``t``.

    Each round drops the extra that rests on no member and whose removal raises the −log
    success least, while the result stays within ``limit`` (if it was) or does not get worse.
    ``weight[u, v]`` = w(u on v), ``own[v]`` = w_in(v), ``rests[u, v]``: u rests on v.
    """
    seq = np.array(order, dtype=np.int64)
    xs = np.append(seq, t)
    upper = np.triu(weight[np.ix_(xs, xs)], 1)
    step = own[seq] - upper.sum(axis=0)[:-1]  # each pick's −log survival
    after = upper.sum(axis=1)[:-1]  # what it removes from the later picks (and the target)
    blocked = rests[np.ix_(seq, seq)].sum(axis=1)  # members each one rests on
    cost = float(step.sum() + own[t] - weight[seq, t].sum())
    met = cost <= limit + 1e-12
    alive = seq > t  # the extras still in the plan (the plain plan's objects stay)
    kept = np.ones(len(seq), dtype=bool)
    while True:
        delta = after - step
        ok = alive & (blocked == 0)
        ok &= (cost + delta <= limit + 1e-12) if met else (delta <= 1e-12 * (1.0 + abs(cost)))
        if not ok.any():
            break
        j = int(np.flatnonzero(ok)[np.argmin(delta[ok])])
        x = int(seq[j])
        cost += float(delta[j])
        # Entries of dropped objects go stale; they are never read again.
        after[:j] -= weight[seq[:j], x]
        step[j + 1 :] += weight[x, seq[j + 1 :]]
        blocked -= rests[seq, x]
        alive[j] = kept[j] = False
    return seq[kept].tolist()


def _unit(above: list[list[int]], below: list[list[int]], c: int, in_plan: np.ndarray) -> list[int]:
    """``c`` and the objects resting on it, transitively, not in the plan; in a leaf-first order."""
    seen = {c}
    todo = [c]
    while todo:
        for u in above[todo.pop()]:
            if u not in seen and not in_plan[u]:
                seen.add(u)
                todo.append(u)
    if len(seen) == 1:
        return [c]
    # Kahn's algorithm on the unit alone (its members' other tops are already in the plan).
    waiting = {x: sum(1 for u in above[x] if u in seen) for x in seen}
    heap = [x for x, count in waiting.items() if count == 0]
    heapq.heapify(heap)
    out: list[int] = []
    while heap:
        x = heapq.heappop(heap)
        out.append(x)
        for y in below[x]:
            if y in seen:
                waiting[y] -= 1
                if waiting[y] == 0:
                    heapq.heappush(heap, y)
    return out


def _build_plan(scene: Scene, res: _Resolved, choice: _Choice, floor: float | None = None) -> Plan:
    order, risks, target = choice.order, choice.risks, choice.target
    ids = res.table.ids
    objects = scene.objects
    rank = res.table.rank
    label_of = [""] * len(ids)
    for k, o in enumerate(objects):
        label_of[rank[k]] = o.label
    above = res.above
    added = choice.added
    removed = _risk_removed(res, order, added) if added else {}
    steps = tuple(
        _construct(
            Step,
            {
                "object_id": ids[x],
                "label": label_of[x],
                "risk": r,
                "blocked_by": tuple([ids[u] for u in above[x]]) if above[x] else (),
                "added": x in added,
                "risk_removed": removed.get(x, 0.0),
            },
        )
        for x, r in zip(order, risks.tolist(), strict=True)
    )
    success = choice.success
    resolution = res.resolution(scene)
    return _construct(
        Plan,
        {
            "steps": steps,
            "repairs": resolution.repairs,
            "success_probability": success,
            "exact": res.pairs.exact and choice.exact,
            "target": None if target is None else ids[target],
            "scene": scene,
            "on_edges": resolution.on_edges,
            "min_success": floor,
            "min_success_met": None if floor is None else success >= floor,
        },
    )


def _risk_removed(res: _Resolved, order: list[int], added: frozenset[int]) -> dict[int, float]:
    """1 − Π (1 − P(x on y)) over the steps y after x, for each added object x."""
    n = res.table.n
    position = np.full(n, n, dtype=np.int64)
    position[order] = np.arange(len(order))
    is_added = np.zeros(n, dtype=bool)
    is_added[list(added)] = True
    k, x, q = res.marg_k, res.marg_x, res.marg_q
    live = is_added[k] & (position[x] < n) & (position[x] > position[k])
    survive = np.ones(n)
    np.multiply.at(survive, k[live], 1.0 - q[live])
    return {a: float(1.0 - survive[a]) for a in added}


def _check_floor(min_success: Any) -> float | None:
    """Return ``min_success`` as a float in [0, 1] (None stays None), else raise SceneError."""
    if min_success is None:
        return None
    if isinstance(min_success, bool) or not isinstance(
        min_success, (int, float, np.integer, np.floating)
    ):
        raise SceneError(f"min_success must be a probability in [0, 1], got {min_success!r}")
    value = float(min_success)
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise SceneError(f"min_success must be a probability in [0, 1], got {min_success!r}")
    return value


def _select(scene: Scene, res: _Resolved, target: str | None, floor: float | None) -> _Choice:
    """The plan of :func:`plan` in indices: the target by id or label, under the floor."""
    if target is None:
        return _plain_choice(res, None)
    if not isinstance(target, str):
        raise SceneError(f"target must be a str, got {target!r}")
    k = scene._lookup[1].get(target)
    if k is not None:
        return _floor_choice(res, int(res.table.rank[k]), floor)
    candidates = [(k, o) for k, o in enumerate(scene.objects) if o.label == target]
    if not candidates:
        raise scene._missing(target)
    best: tuple[Any, ...] | None = None
    for k, o in candidates:
        c = _floor_choice(res, int(res.table.rank[k]), floor)
        key = (len(c.order), -c.success, -o.score, o.id)
        if floor is not None:
            key = (c.success < floor, *key)
        if best is None or key < best[0]:
            best = (key, c)
    assert best is not None
    return best[1]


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


def plan(
    scene: Scene | Mapping[str, Any],
    target: str | None = None,
    *,
    min_success: float | None = None,
) -> Plan:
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
    min_success : float in [0, 1], optional
        A success floor for a target plan. The plans considered pick the target last, after
        any set of other objects that holds everything resting on its members in the resolved
        scene (so at least the plain plan's objects), in a leaf-first order. Returned: the
        one with the fewest steps whose success probability is at least ``min_success``,
        ties to the higher success probability; if none reaches it, the one with the highest
        success probability (``Plan.min_success_met`` is then False). Extra objects are those
        that may rest on a member (``Step.added``, ``Step.risk_removed``). For a label, the
        candidates that reach the floor come first, then the rule above. The search is exact
        while the target's ancestors and the objects that may rest on them number at most
        :data:`FLOOR_EXACT_LIMIT`, greedy above (``Plan.exact`` is then False). None (the
        default) and 0 give the plain plan. Without a target the floor changes nothing: the
        plan must pick every object, and its order already has the highest success
        probability; ``min_success_met`` still says whether it reaches the floor.

    Returns
    -------
    Plan
        Leaf-first on the resolved scene; among leaf-first orders of its objects the one with
        the highest success probability (exact up to 12 objects, greedy lowest-risk-first
        above), ties broken by id.

    Raises
    ------
    SceneError
        If a mapping is not a valid scene, or ``min_success`` is not a probability.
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

    A cup that may lie on the tape (30 %) is not in the plain plan; a 0.9 floor adds it:

    >>> unsure = {"objects": [{"id": "cup", "label": "cup"}, {"id": "tape", "label": "tape"}],
    ...           "relations": [{"subject": "cup", "object": "tape",
    ...                          "probs": {"on": 0.3, "under": 0.0, "no_rel": 0.7}}]}
    >>> plain = plan(unsure, target="tape")
    >>> plain.order, round(plain.success_probability, 2)
    (('tape',), 0.7)
    >>> safe = plan(unsure, target="tape", min_success=0.9)
    >>> safe.order, safe.added, safe.success_probability, safe.min_success_met
    (('cup', 'tape'), ('cup',), 1.0, True)
    >>> round(safe.steps[0].risk_removed, 2)
    0.3
    """
    scene = _as_scene(scene)
    floor = _check_floor(min_success)
    res = _resolved(scene)
    return _build_plan(scene, res, _select(scene, res, target, floor), floor)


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
