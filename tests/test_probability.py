"""Tests of the probability model: kind records, mirroring, averaging, missing pairs, floor, ties."""

from __future__ import annotations

import math

import numpy as np
import pytest

from relgraph import Scene
from relgraph._probability import (
    A_ON_B,
    B_ON_A,
    FLOOR,
    NONE,
    build_table,
    kind_triple,
    log_probs,
    most_likely,
)


def _scene(relations, ids=("a", "b", "c")):
    return Scene(objects=[{"id": i, "label": "x"} for i in ids], relations=relations)


def test_kind_record_gives_confidence_to_its_state_and_splits_the_rest():
    """A kind record with confidence c: the named state gets c, the others (1 - c) / 2."""
    assert kind_triple("on", 0.7) == pytest.approx((0.7, 0.15, 0.15))
    assert kind_triple("under", 0.4) == pytest.approx((0.3, 0.4, 0.3))
    assert kind_triple("no_rel", 1.0) == (0.0, 0.0, 1.0)


def test_record_of_the_reverse_pair_is_read_mirrored():
    """A probs record for (b, a) says P(a on b) = under, P(b on a) = on."""
    m = _scene(
        [{"subject": "b", "object": "a", "probs": {"on": 0.6, "under": 0.3, "no_rel": 0.1}}]
    ).to_matrix()
    assert m[0, 1].tolist() == pytest.approx([0.3, 0.6, 0.1])
    assert m[1, 0].tolist() == pytest.approx([0.6, 0.3, 0.1])


def test_records_of_one_pair_are_averaged_whatever_their_orientation():
    """All records of one unordered pair are averaged, kinds and probs alike."""
    m = _scene(
        [
            {"subject": "a", "object": "b", "kind": "on", "confidence": 0.8},
            {"subject": "b", "object": "a", "probs": {"on": 0.0, "under": 0.6, "no_rel": 0.4}},
        ]
    ).to_matrix()
    assert m[0, 1].tolist() == pytest.approx([(0.8 + 0.6) / 2, (0.1 + 0.0) / 2, (0.1 + 0.4) / 2])


def test_pair_without_record_is_none_with_certainty():
    """A pair with no record, and the diagonal, read (0, 0, 1)."""
    m = _scene([{"subject": "a", "object": "b", "kind": "on"}]).to_matrix()
    assert m[0, 2].tolist() == [0.0, 0.0, 1.0]
    assert m[1, 1].tolist() == [0.0, 0.0, 1.0]


def test_logarithms_are_floored():
    """log_probs floors probabilities at 1e-6, so a zero costs log(1e-6), not -inf."""
    out = log_probs(np.array([0.0, 1e-9, 0.5]))
    assert out.tolist() == pytest.approx([math.log(FLOOR), math.log(FLOOR), math.log(0.5)])


def test_most_likely_breaks_ties_towards_none_then_smaller_id_on_top():
    """Ties: none wins, then 'a on b' (a the smaller id) over 'b on a'."""
    p = np.array([[0.4, 0.2, 0.4], [0.45, 0.45, 0.1], [0.1, 0.8, 0.1]])
    assert most_likely(p).tolist() == [NONE, A_ON_B, B_ON_A]


def test_table_is_indexed_by_sorted_id_whatever_the_scene_order():
    """The table sorts ids, so object and record order do not change it."""
    t1 = build_table(
        ["c", "a", "b"],
        np.array([0, 1]),
        np.array([1, 2]),
        np.array([[0.9, 0.0, 0.1], [0.2, 0.2, 0.6]]),
    )
    t2 = build_table(
        ["a", "b", "c"],
        np.array([0, 2]),
        np.array([1, 0]),
        np.array([[0.2, 0.2, 0.6], [0.9, 0.0, 0.1]]),
    )
    assert t1.ids == t2.ids == ("a", "b", "c")
    assert t1.a.tolist() == t2.a.tolist() and t1.b.tolist() == t2.b.tolist()
    np.testing.assert_allclose(t1.p, t2.p)


def test_dense_matrix_rows_are_mirrors():
    """dense()[i, j] and [j, i] are mirrors: on and under swapped."""
    t = build_table(["a", "b"], np.array([0]), np.array([1]), np.array([[0.7, 0.2, 0.1]]))
    d = t.dense()
    assert d[0, 1].tolist() == [0.7, 0.2, 0.1] and d[1, 0].tolist() == [0.2, 0.7, 0.1]
