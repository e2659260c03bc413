"""The most likely consistent scene: one state per pair, the ``on`` edges forming a DAG.

A weighted feedback-arc-set problem, solved per strongly connected component on numpy arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from relgraph._probability import A_ON_B, B_ON_A, NONE, PairTable, log_probs, most_likely

__all__ = [
    "EXACT_LIMIT",
    "ResolvedPairs",
    "best_order",
    "heuristic_order",
    "order_value",
    "resolve_table",
    "strong_components",
]

#: Components of up to this many objects are resolved exactly (DP over subsets).
EXACT_LIMIT = 14
#: Relative tolerance under which two DP values count as equal (ties then go to the smaller id).
_TIE = 1e-9


@dataclass(frozen=True, eq=False)
class ResolvedPairs:
    """The chosen state of every row of a :class:`PairTable`.

    Attributes
    ----------
    likely, chosen : numpy.ndarray of int64, shape [M]
        Most likely and chosen state (``A_ON_B``, ``B_ON_A`` or ``NONE``) of each pair.
    top, bottom : numpy.ndarray of int64, shape [E]
        The resolved ``on`` edges: ``top[e]`` rests on ``bottom[e]`` (indices into ``table.ids``).
    exact : bool
        False if a component was larger than :data:`EXACT_LIMIT` and solved heuristically.
    log_likelihood : float
        Sum over the pairs with a record of log P(chosen state) (floored at 1e-6).
    """

    likely: np.ndarray
    chosen: np.ndarray
    top: np.ndarray
    bottom: np.ndarray
    exact: bool
    log_likelihood: float


def strong_components(n: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Label the strongly connected components of the graph ``src[e] -> dst[e]`` on ``n`` nodes.

    Returns
    -------
    numpy.ndarray of int64, shape [n]
        Component label of each node; nodes on no cycle get label -1.

    Examples
    --------
    >>> strong_components(4, np.array([0, 1, 2, 2]), np.array([1, 2, 0, 3])).tolist()
    [0, 0, 0, -1]
    """
    labels = np.full(n, -1, dtype=np.int64)
    if len(src) == 0:
        return labels
    # Peel sources and sinks on arrays first: piles are acyclic almost everywhere, so only a
    # small remainder (nodes between cycles) reaches the Python Tarjan below.
    alive = np.ones(n, dtype=bool)
    for _ in range(64):
        live = alive[src] & alive[dst]
        indeg = np.bincount(dst[live], minlength=n)
        outdeg = np.bincount(src[live], minlength=n)
        drop = alive & ((indeg == 0) | (outdeg == 0))
        if not drop.any():
            break
        alive &= ~drop
    if not alive.any():
        return labels
    live = alive[src] & alive[dst]
    adjacency: dict[int, list[int]] = {}
    for u, v in zip(src[live].tolist(), dst[live].tolist(), strict=True):
        adjacency.setdefault(u, []).append(v)
    # Iterative Tarjan over the remainder.
    index: dict[int, int] = {}
    low: dict[int, int] = {}
    on_stack: set[int] = set()
    stack: list[int] = []
    count = 0
    label = 0
    for root in np.flatnonzero(alive).tolist():
        if root in index:
            continue
        work = [(root, iter(adjacency.get(root, ())))]
        index[root] = low[root] = count
        count += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, it = work[-1]
            advanced = False
            for nxt in it:
                if nxt not in index:
                    index[nxt] = low[nxt] = count
                    count += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(adjacency.get(nxt, ()))))
                    advanced = True
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if advanced:
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                members = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    members.append(w)
                    if w == node:
                        break
                if len(members) > 1:
                    labels[members] = label
                    label += 1
    return labels


def order_value(gain: np.ndarray, order: list[int] | np.ndarray) -> float:
    """Return the sum of ``gain[u, v]`` over the pairs with u placed before v in ``order``."""
    order = np.asarray(order, dtype=np.int64)
    g = gain[np.ix_(order, order)]
    return float(np.triu(g, k=1).sum())


def best_order(gain: np.ndarray, blockers: np.ndarray | None = None) -> list[int]:
    """Return the order of ``n`` items maximising the sum of ``gain[u, v]`` over u before v.

    Exact dynamic programming over subsets (``2^n`` states), vectorised per subset size; among
    optimal orders the lexicographically smallest (by index) is returned.

    Parameters
    ----------
    gain : numpy.ndarray of float, shape [n, n]
        ``gain[u, v]``: value of placing u before v (diagonal ignored).
    blockers : numpy.ndarray of int64, shape [n], optional
        Bit mask per item of the items that must come before it.

    Examples
    --------
    >>> g = np.array([[0, 1.0, 0], [0, 0, 2.0], [3.0, 0, 0]])
    >>> best_order(g)
    [1, 2, 0]
    >>> best_order(g, blockers=np.array([0, 1, 0]))
    [2, 0, 1]
    """
    n = len(gain)
    if n == 0:
        return []
    g = np.array(gain, dtype=np.float64)
    np.fill_diagonal(g, 0.0)
    full = (1 << n) - 1
    masks = np.arange(1 << n, dtype=np.int64)
    # prefix[x, m] = sum of gain[u, x] over u in m: the value of placing x right after set m.
    prefix = np.zeros((n, 1 << n))
    for u in range(n):
        prefix[:, 1 << u : 1 << (u + 1)] = prefix[:, : 1 << u] + g[u][:, None]
    bits = (1 << np.arange(n, dtype=np.int64))[:, None]
    free = (masks[None, :] & bits) == 0  # [n, 2^n]: x not in m
    if blockers is not None:
        need = np.asarray(blockers, dtype=np.int64)[:, None]
        free &= (masks[None, :] & need) == need
    popcount = np.zeros(1 << n, dtype=np.int64)
    for u in range(n):
        popcount += (masks >> u) & 1
    by_size = np.argsort(popcount, kind="stable")
    starts = np.searchsorted(popcount[by_size], np.arange(n + 2))
    best = np.full(1 << n, -np.inf)
    best[full] = 0.0
    # best[m] = value of the best completion once the set m is placed first.
    for size in range(n - 1, -1, -1):
        layer = by_size[starts[size] : starts[size + 1]]
        cand = prefix[:, layer] + best[layer[None, :] | bits]
        cand[~free[:, layer]] = -np.inf
        best[layer] = cand.max(axis=0)
    order: list[int] = []
    m = 0
    while m != full:
        cand = prefix[:, m] + best[m | bits[:, 0]]
        cand[~free[:, m]] = -np.inf
        target = best[m]
        x = int(np.flatnonzero(cand >= target - _TIE * (1.0 + abs(target)))[0])
        order.append(x)
        m |= 1 << x
    return order


def heuristic_order(gain: np.ndarray, *, max_passes: int = 50) -> list[int]:
    """Return a good order for :func:`best_order`'s objective when ``n`` is too large for it.

    Weighted Eades–Lin–Smyth on the arcs u -> v of weight ``gain[u, v] - gain[v, u] > 0``
    (sinks to the back, sources to the front, else the node of largest out-weight minus
    in-weight, ties to the smallest index), then local search: move one item to its best
    position while that improves the objective.

    Examples
    --------
    >>> g = np.array([[0, 1.0, 0], [0, 0, 2.0], [3.0, 0, 0]])
    >>> heuristic_order(g)
    [1, 2, 0]
    """
    n = len(gain)
    g = np.array(gain, dtype=np.float64)
    np.fill_diagonal(g, 0.0)
    d = g - g.T
    w = np.where(d > 0.0, d, 0.0)
    arcs = w > 0.0
    out_count = arcs.sum(axis=1)
    in_count = arcs.sum(axis=0)
    out_w = w.sum(axis=1)
    in_w = w.sum(axis=0)
    alive = np.ones(n, dtype=bool)
    front: list[int] = []
    back: list[int] = []

    def remove(v: int) -> None:
        alive[v] = False
        out_count[:] -= arcs[:, v]
        in_count[:] -= arcs[v, :]
        out_w[:] -= w[:, v]
        in_w[:] -= w[v, :]

    remaining = n
    while remaining:
        sinks = np.flatnonzero(alive & (out_count == 0))
        if len(sinks):
            for v in sinks.tolist()[::-1]:
                back.append(v)
                remove(v)
            remaining -= len(sinks)
            continue
        sources = np.flatnonzero(alive & (in_count == 0))
        if len(sources):
            for v in sources.tolist():
                front.append(v)
                remove(v)
            remaining -= len(sources)
            continue
        delta = np.where(alive, out_w - in_w, -np.inf)
        v = int(np.argmax(delta))
        front.append(v)
        remove(v)
        remaining -= 1
    order = front + back[::-1]
    # Local search by insertion moves; each pass is O(n^2) on arrays.
    for _ in range(max_passes):
        improved = False
        for x in list(order):
            i = order.index(x)
            row = d[x, order]  # d[x, y]: gain of x before y over y before x
            later = -np.cumsum(row[i + 1 :])  # moving x behind order[i+1..j]
            earlier = np.cumsum(row[:i][::-1])  # moving x ahead of order[j..i-1]
            best_gain, best_pos = 1e-12, i
            if len(later) and later.max() > best_gain:
                best_gain, best_pos = float(later.max()), i + 1 + int(np.argmax(later))
            if len(earlier) and earlier.max() > best_gain:
                best_gain, best_pos = float(earlier.max()), i - 1 - int(np.argmax(earlier))
            if best_pos != i:
                order.pop(i)
                order.insert(best_pos, x)
                improved = True
        if not improved:
            break
    return order


def resolve_table(table: PairTable) -> ResolvedPairs:
    """Choose the most likely consistent state of every pair of ``table``.

    Pairs across strongly connected components of the most-likely graph keep their most likely
    state. Within a component, a total order is chosen (exactly up to :data:`EXACT_LIMIT`
    objects) and each pair takes its most likely state if the order allows it, else the better
    of the forward ``on`` edge and none; choosing none never creates a cycle, as every kept
    edge follows the order. A consistent table is returned unchanged.
    """
    p = table.p
    likely = most_likely(p)
    chosen = likely.copy()
    logs = log_probs(p)
    is_edge = likely != NONE
    top = np.where(likely == A_ON_B, table.a, table.b)
    bottom = np.where(likely == A_ON_B, table.b, table.a)
    comp = strong_components(table.n, top[is_edge], bottom[is_edge])
    exact = True
    if (comp >= 0).any():
        ca, cb = comp[table.a], comp[table.b]
        inside = (ca >= 0) & (ca == cb)
        for c in range(int(comp.max()) + 1):
            members = np.flatnonzero(comp == c)
            local = np.full(table.n, -1, dtype=np.int64)
            local[members] = np.arange(len(members))
            rows = np.flatnonzero(inside & (ca == c))
            la, lb = local[table.a[rows]], local[table.b[rows]]
            lr = logs[rows]
            gain = np.zeros((len(members), len(members)))
            gain[la, lb] = np.maximum(lr[:, A_ON_B], lr[:, NONE])
            gain[lb, la] = np.maximum(lr[:, B_ON_A], lr[:, NONE])
            if len(members) <= EXACT_LIMIT:
                order = best_order(gain)
            else:
                order = heuristic_order(gain)
                exact = False
            position = np.empty(len(members), dtype=np.int64)
            position[order] = np.arange(len(members))
            forward = np.where(position[la] < position[lb], A_ON_B, B_ON_A)
            ml = likely[rows]
            allowed = (ml == NONE) | (ml == forward)
            fwd_log = lr[np.arange(len(rows)), forward]
            pick = np.where(fwd_log > lr[:, NONE], forward, NONE)
            chosen[rows] = np.where(allowed, ml, pick)
        is_edge = chosen != NONE
        top = np.where(chosen == A_ON_B, table.a, table.b)
        bottom = np.where(chosen == A_ON_B, table.b, table.a)
    log_likelihood = float(logs[np.arange(len(chosen)), chosen].sum())
    return ResolvedPairs(likely, chosen, top[is_edge], bottom[is_edge], exact, log_likelihood)
