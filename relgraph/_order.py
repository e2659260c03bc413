"""Leaf-first pick orders on the resolved arrays: exact up to a size, greedy above, and their risks.

A :class:`Choice` is a chosen order in indices with its exact risks; plans are built from it.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from typing import Any

import numpy as np

from relgraph._resolve import best_order
from relgraph._resolved import Resolved, log_survival

__all__ = [
    "ORDER_EXACT_LIMIT",
    "Choice",
    "ancestors",
    "greedy_order",
    "leaf_first_order",
    "make_choice",
    "plain_choice",
    "reachable",
    "step_risks",
]

#: Pick orders of up to this many objects are optimised exactly (DP over subsets).
ORDER_EXACT_LIMIT = 12


def reachable(adjacency: list[list[int]], start: int) -> list[int]:
    """Return ``start`` and every index reachable from it through ``adjacency``, sorted."""
    seen = {start}
    todo = [start]
    while todo:
        for u in adjacency[todo.pop()]:
            if u not in seen:
                seen.add(u)
                todo.append(u)
    return sorted(seen)


def ancestors(res: Resolved, target: int) -> list[int]:
    """Return the target and every object resting on it directly or transitively, sorted."""
    return reachable(res.above, target)


def leaf_first_order(res: Resolved, chosen: list[int], limit: int = ORDER_EXACT_LIMIT) -> list[int]:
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
        gain[lk[inner], lx[inner]] = -log_survival(res.marg_q[inner])
        blockers = np.zeros(c, dtype=np.int64)
        for x_local, x in enumerate(chosen):
            for u in res.above[x]:
                blockers[x_local] |= 1 << int(local[u])
        return [chosen[i] for i in best_order(gain, blockers=blockers)]
    return greedy_order(res, chosen)


def greedy_order(res: Resolved, chosen: list[int]) -> list[int]:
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


def step_risks(res: Resolved, order: list[int]) -> np.ndarray:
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
class Choice:
    """A chosen pick order in indices, with its exact risks and how it was found."""

    target: int | None
    order: list[int]
    risks: np.ndarray
    success: float
    added: frozenset[int]
    #: False if the search for extra objects under a success floor was heuristic.
    exact: bool


def make_choice(
    res: Resolved, target: int | None, order: list[int], added: Any = (), exact: bool = True
) -> Choice:
    risks = step_risks(res, order)
    return Choice(target, order, risks, float(np.prod(1.0 - risks)), frozenset(added), exact)


def plain_choice(res: Resolved, target: int | None) -> Choice:
    """Today's plan: the whole scene, or the target with everything resting on it."""
    chosen = list(range(res.table.n)) if target is None else ancestors(res, target)
    return make_choice(res, target, leaf_first_order(res, chosen))
