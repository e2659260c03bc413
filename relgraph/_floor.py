"""The ``min_success`` search: the fewest extra objects that lift a target plan over a floor.

Exact (DP over subsets) while the pool of objects that may rest on the target's ancestors is
small, greedy (grow, then shrink) above; both on the resolved arrays.
"""

from __future__ import annotations

import heapq
import math
from typing import Any

import numpy as np

from relgraph._errors import SceneError
from relgraph._order import (
    ORDER_EXACT_LIMIT,
    Choice,
    ancestors,
    leaf_first_order,
    make_choice,
    plain_choice,
    reachable,
)
from relgraph._resolved import Resolved, log_survival

__all__ = ["FLOOR_EXACT_LIMIT", "check_floor", "floor_choice", "floor_rank"]

#: A target plan under a success floor is searched exactly (DP over subsets) when the target's
#: ancestors and the objects that may rest on them, directly or through each other, number at
#: most this many (the target not counted); above it a greedy search is used.
FLOOR_EXACT_LIMIT = 12
#: Relative tolerance under which two plan values count as equal (ties then go by ids).
_TIE = 1e-9


def floor_choice(
    res: Resolved,
    target: int | None,
    floor: float | None,
    *,
    exact_limit: int = FLOOR_EXACT_LIMIT,
) -> Choice:
    """The plan for ``target`` under the success floor ``floor`` (None: today's plan).

    The plans searched pick the target last, after a set of other objects that holds everything
    resting on its members (the target's ancestors and any extra objects with theirs), in a
    leaf-first order. Fewest steps among those reaching the floor, then the highest success;
    the highest success if none does. An extra object helps only if it may rest on a member
    (P(k on x) > 0), directly or through other extras, so only those (the pool) are searched:
    exactly when they and the ancestors number at most ``exact_limit`` (default
    :data:`FLOOR_EXACT_LIMIT`). Above, the better of a greedy search and the exact search over
    the nearest part of the pool.
    """
    plain = plain_choice(res, target)
    if floor is None or target is None or plain.success >= floor:
        return plain
    anc = ancestors(res, target)
    excluded = np.zeros(res.table.n, dtype=bool)
    excluded[anc] = True
    # The target is picked last, so nothing it rests on can be in the plan.
    excluded[reachable(res.below, target)] = True
    pool, complete = _floor_pool(res, anc, excluded, exact_limit - (len(anc) - 1))
    if complete:
        return _floor_exact(res, target, anc, pool, floor) if pool else plain
    best = _floor_greedy(res, plain, excluded, floor)
    if pool:
        near = _floor_exact(res, target, anc, pool, floor, exact=False)
        if floor_rank(near, floor) < floor_rank(best, floor):
            best = near
    return best


def floor_rank(choice: Choice, floor: float) -> tuple[Any, ...]:
    """Sort key of plans under a floor: those reaching it by steps, the others by success."""
    if choice.success >= floor:
        return (0, len(choice.order), -choice.success)
    return (1, -choice.success, len(choice.order))


def _floor_pool(
    res: Resolved, anc: list[int], excluded: np.ndarray, room: int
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
    res: Resolved, target: int, anc: list[int], pool: list[int], floor: float, exact: bool = True
) -> Choice:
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
    order = leaf_first_order(res, chosen, limit=nv) + [target]
    return make_choice(res, target, order, set(chosen) - set(anc), exact=exact)


#: The greedy floor search works on at most this many objects besides the plain plan: the
#: nearest in hops of "may rest on" from it (in the last hop, the most likely on the set found).
_GREEDY_CAP = 64


def _working_set(res: Resolved, anc: list[int], excluded: np.ndarray) -> list[int]:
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
    # A unit needs everything resting on its object (never excluded, see floor_choice).
    todo = list(extra)
    while todo:
        for u in res.above[todo.pop()]:
            if not found[u]:
                found[u] = True
                extra.append(u)
                todo.append(u)
    return list(anc) + sorted(extra)


def _floor_greedy(res: Resolved, plain: Choice, excluded: np.ndarray, floor: float) -> Choice:
    """Greedy search for extra objects when the exact search would be too large.

    Works on the 64 objects nearest to the plain plan in hops of "may rest on" (with what
    rests on them in the resolved scene), two ways, and returns the better plan
    (:func:`floor_rank`). Growing: each round inserts one unit — an object that may rest on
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
    cost = float(-log_survival(plain.risks).sum())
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
        tries.append(leaf_first_order(res, sorted(tries[0])))
    plain_set = set(plain.order)
    choices = [
        make_choice(res, target, c + [target], set(c) - plain_set, exact=False) for c in tries
    ]
    best = min(choices, key=lambda c: floor_rank(c, floor))
    if best.success >= floor:
        return best
    # The other way round: everything first, then drop what the floor (or success) spares.
    everything = leaf_first_order(res, sorted(set(work) - {target}))
    rests = np.zeros((h, h), dtype=bool)
    top, bottom = local[res.pairs.top], local[res.pairs.bottom]
    inside = (top >= 0) & (bottom >= 0)
    rests[top[inside], bottom[inside]] = True
    kept = _floor_shrink(weight, own, rests, t, [int(local[x]) for x in everything], limit)
    shrunk = [work[v] for v in kept]
    other = make_choice(res, target, shrunk + [target], set(shrunk) - plain_set, exact=False)
    return min((best, other), key=lambda c: floor_rank(c, floor))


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


def check_floor(min_success: Any) -> float | None:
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
