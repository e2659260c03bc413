"""The resolved scene as integer arrays, computed once per scene and cached on it.

Chosen pair states, adjacency lists and ``on`` marginals: what ordering and the floor search read.
"""

from __future__ import annotations

import numpy as np

from relgraph._probability import A_ON_B, NONE, PairTable
from relgraph._resolve import ResolvedPairs, resolve_table
from relgraph._results import Repair, Resolution
from relgraph._scene import Scene, _construct

__all__ = ["Resolved", "log_survival", "resolved"]


class Resolved:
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
            w = -log_survival(self.marg_q)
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


def resolved(scene: Scene) -> Resolved:
    cached = scene.__dict__.get("_resolved")
    if cached is None:
        cached = Resolved(scene._table)
        # Frozen scene: the resolution is a pure function of it, computed once.
        scene.__dict__["_resolved"] = cached
    return cached


def log_survival(q: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(1.0 - q, 1e-300))
