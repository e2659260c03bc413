"""The probability model of relgraph: records of a pair, mirrored, averaged, on numpy arrays.

A scene becomes a :class:`PairTable`: one row per unordered pair {a, b} that has a record.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FLOOR",
    "NONE",
    "A_ON_B",
    "B_ON_A",
    "PairTable",
    "build_table",
    "kind_triple",
    "log_probs",
    "most_likely",
]

#: Probabilities are floored at this value before taking logarithms.
FLOOR = 1e-6
#: Column of the state "a on b" (a is the pair's lower index, i.e. the smaller id).
A_ON_B = 0
#: Column of the state "b on a".
B_ON_A = 1
#: Column of the state "no relation".
NONE = 2

_KIND_COLUMN = {"on": A_ON_B, "under": B_ON_A, "no_rel": NONE}


def kind_triple(kind: str, confidence: float) -> tuple[float, float, float]:
    """Return (on, under, no_rel) of a ``kind`` record: the named state gets ``confidence``.

    The two other states share the rest equally.

    Examples
    --------
    >>> kind_triple("on", 0.8)
    (0.8, 0.09999999999999998, 0.09999999999999998)
    """
    rest = (1.0 - confidence) / 2.0
    triple = [rest, rest, rest]
    triple[_KIND_COLUMN[kind]] = confidence
    return (triple[0], triple[1], triple[2])


@dataclass(frozen=True, eq=False)
class PairTable:
    """The averaged probability model of a scene, indexed by the rank of each id.

    Attributes
    ----------
    ids : tuple of str
        The object ids sorted; index ``i`` of every array below means ``ids[i]``. Sorting makes
        every tie broken by index a tie broken by id, whatever the order of ``scene.objects``.
    rank : numpy.ndarray of int64, shape [N]
        ``rank[k]`` is the index of ``scene.objects[k]``.
    a, b : numpy.ndarray of int64, shape [M]
        The pairs with at least one record, ``a < b``, sorted by (a, b).
    p : numpy.ndarray of float64, shape [M, 3]
        (P(a on b), P(b on a), P(none)) of each pair, averaged over its records.
    """

    ids: tuple[str, ...]
    rank: np.ndarray
    a: np.ndarray
    b: np.ndarray
    p: np.ndarray

    @property
    def n(self) -> int:
        """Number of objects."""
        return len(self.ids)

    def on_marginals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (k, x, P(k on x)) for every ordered pair with P(k on x) > 0."""
        k = np.concatenate([self.a, self.b])
        x = np.concatenate([self.b, self.a])
        q = np.concatenate([self.p[:, A_ON_B], self.p[:, B_ON_A]])
        keep = q > 0.0
        return k[keep], x[keep], q[keep]

    def dense(self) -> np.ndarray:
        """Return the [N, N, 3] matrix (on, under, no_rel) of ordered pair (i, j) by index."""
        n = self.n
        out = np.zeros((n, n, 3))
        out[:, :, NONE] = 1.0
        out[self.a, self.b] = self.p
        out[self.b, self.a] = self.p[:, [B_ON_A, A_ON_B, NONE]]
        return out


def build_table(
    ids: Sequence[str],
    subject: np.ndarray,
    obj: np.ndarray,
    triples: np.ndarray,
) -> PairTable:
    """Aggregate records into a :class:`PairTable`.

    Parameters
    ----------
    ids : sequence of str
        Object ids in scene order.
    subject, obj : numpy.ndarray of int, shape [R]
        Scene-order indices of each record's subject and object (distinct).
    triples : numpy.ndarray of float, shape [R, 3]
        (on, under, no_rel) of each record for its ordered pair (subject, object).

    Returns
    -------
    PairTable
        A record for (b, a) is read mirrored, all records of one unordered pair are averaged.

    Examples
    --------
    >>> t = build_table(["y", "x"], np.array([0, 1]), np.array([1, 0]),
    ...                 np.array([[0.8, 0.1, 0.1], [0.2, 0.6, 0.2]]))
    >>> t.ids, t.a.tolist(), t.b.tolist(), t.p.round(3).tolist()
    (('x', 'y'), [0], [1], [[0.15, 0.7, 0.15]])
    """
    order = sorted(range(len(ids)), key=ids.__getitem__)
    rank = np.empty(len(ids), dtype=np.int64)
    rank[order] = np.arange(len(ids), dtype=np.int64)
    sorted_ids = tuple(ids[k] for k in order)
    n = len(ids)
    if len(subject) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return PairTable(sorted_ids, rank, empty, empty.copy(), np.zeros((0, 3)))
    s = rank[np.asarray(subject, dtype=np.int64)]
    o = rank[np.asarray(obj, dtype=np.int64)]
    t = np.asarray(triples, dtype=np.float64)
    # A record whose subject has the larger index is the mirror: swap its on and under.
    flip = s > o
    t = np.where(flip[:, None], t[:, [B_ON_A, A_ON_B, NONE]], t)
    lo = np.where(flip, o, s)
    hi = np.where(flip, s, o)
    keys, inverse, counts = np.unique(lo * n + hi, return_inverse=True, return_counts=True)
    sums = np.zeros((len(keys), 3))
    np.add.at(sums, inverse.ravel(), t)
    return PairTable(sorted_ids, rank, keys // n, keys % n, sums / counts[:, None])


def log_probs(p: np.ndarray) -> np.ndarray:
    """Return ``log(max(p, FLOOR))`` elementwise."""
    return np.log(np.maximum(p, FLOOR))


def most_likely(p: np.ndarray) -> np.ndarray:
    """Return the most likely state (column) of each row of ``p`` [M, 3].

    Ties go to ``NONE`` first, then to "a on b" (the smaller id on top), so the result depends
    only on the ids, never on the order of objects or records.

    Examples
    --------
    >>> most_likely(np.array([[0.4, 0.4, 0.2], [0.4, 0.2, 0.4], [0.1, 0.5, 0.4]])).tolist()
    [0, 2, 1]
    """
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    ranked = p[:, [NONE, A_ON_B, B_ON_A]]
    return np.array([NONE, A_ON_B, B_ON_A])[np.argmax(ranked, axis=1)]
