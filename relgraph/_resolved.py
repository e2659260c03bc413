"""The resolved scene as integer arrays, computed once per scene and cached on it.

Chosen pair states, adjacency lists and ``on`` marginals: what ordering and the floor search read.
"""

from __future__ import annotations

import numpy as np

from relgraph._errors import SceneError
from relgraph._probability import A_ON_B, NONE, PairTable
from relgraph._resolve import ResolvedPairs, resolve_table
from relgraph._results import Repair, Resolution
from relgraph._scene import Scene, _construct

__all__ = [
    "EXISTENCE_MODES",
    "Resolved",
    "check_existence",
    "log_survival",
    "resolved",
    "resolved_for",
]

#: The values of ``existence`` that :func:`relgraph.plan` and :func:`relgraph.uncertain_pairs` accept.
EXISTENCE_MODES = (None, "score")


class Resolved:
    """Resolved arrays of a pair table: the chosen states, adjacency lists and ``on`` marginals."""

    __slots__ = (
        "table",
        "pairs",
        "above",
        "below",
        "marg_k",
        "marg_x",
        "marg_q",
        "exists",
        "_res",
        "_w",
    )

    def __init__(self, table: PairTable, exists: np.ndarray | None = None) -> None:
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
        #: P(object exists) by index under ``existence="score"``, None without existence.
        self.exists: np.ndarray | None = None
        self._res: Resolution | None = None
        self._w: tuple[np.ndarray, np.ndarray] | None = None
        if exists is not None:
            self._weigh(exists)

    def _weigh(self, exists: np.ndarray) -> None:
        """Read each ``on`` marginal as P(k exists) · P(k on x).

        A marginal that becomes 0 (an absent k) is kept: the floor search reaches the objects
        resting on the plan in the resolved scene through the marginals. With every score 1
        the product is exact, so the arrays (and plans) are today's.
        """
        self.exists = exists
        self.marg_q = self.marg_q * exists[self.marg_k]

    def with_existence(self, exists: np.ndarray) -> Resolved:
        """A copy sharing the resolved scene, with the marginals weighted by ``exists``.

        The resolution (chosen states, adjacency, repairs) does not read existence: which
        objects rest on which, if they exist, is the relations' business.
        """
        out = Resolved.__new__(Resolved)
        out.table, out.pairs, out.above, out.below = self.table, self.pairs, self.above, self.below
        out.marg_k, out.marg_x, out.marg_q = self.marg_k, self.marg_x, self.marg_q
        out._res, out._w = self._res, None
        out._weigh(exists)
        return out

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


def resolved_for(scene: Scene, existence: str | None) -> Resolved:
    """The scene's resolved arrays, weighted by each object's score under ``"score"`` (cached)."""
    base = resolved(scene)
    if existence is None:
        return base
    cached = scene.__dict__.get("_resolved_score")
    if cached is None:
        exists = np.empty(base.table.n)
        exists[base.table.rank] = [o.score for o in scene.objects]
        cached = base.with_existence(exists)
        scene.__dict__["_resolved_score"] = cached
    return cached


def check_existence(existence: object) -> str | None:
    """Return ``existence`` if it is one of :data:`EXISTENCE_MODES`, else raise SceneError."""
    if existence is None or (isinstance(existence, str) and existence == "score"):
        return existence
    raise SceneError(f"existence must be None or 'score', got {existence!r}")


def log_survival(q: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(1.0 - q, 1e-300))
