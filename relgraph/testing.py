"""Hypothesis strategies that draw relgraph scenes, for property tests of code that embeds the planner.

Scenes are valid by construction: a random height order, and records only along it (plus cycles).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from hypothesis import strategies as st

from relgraph._scene import Scene

__all__ = ["consistent_scenes", "large_scenes", "noisy_scenes", "scored_scenes", "unsure_scenes"]

_LABELS = ("box", "tape", "toothpaste", "cup", "can")


@st.composite
def _on_record(draw: st.DrawFn, top: str, bottom: str, *, deterministic: bool) -> dict[str, Any]:
    """A record whose most likely state is "top on bottom", in either orientation or format."""
    flip = draw(st.booleans())
    subject, obj = (bottom, top) if flip else (top, bottom)
    kind = "under" if flip else "on"
    if deterministic:
        if draw(st.booleans()):
            return {"subject": subject, "object": obj, "kind": kind}
        on, under = (0.0, 1.0) if flip else (1.0, 0.0)
        return {
            "subject": subject,
            "object": obj,
            "probs": {"on": on, "under": under, "no_rel": 0.0},
        }
    if draw(st.booleans()):
        confidence = draw(st.floats(0.5, 1.0))
        return {"subject": subject, "object": obj, "kind": kind, "confidence": confidence}
    p_on = draw(st.floats(0.55, 0.99))
    p_back = draw(st.floats(0.0, 1.0 - p_on))
    p_none = 1.0 - p_on - p_back
    on, under = (p_back, p_on) if flip else (p_on, p_back)
    return {
        "subject": subject,
        "object": obj,
        "probs": {"on": on, "under": under, "no_rel": p_none},
    }


@st.composite
def _none_record(draw: st.DrawFn, a: str, b: str, *, deterministic: bool) -> dict[str, Any]:
    """A record whose most likely state is "no relation"."""
    if deterministic:
        return {"subject": a, "object": b, "kind": "no_rel"}
    p_none = draw(st.floats(0.55, 1.0))
    p_on = draw(st.floats(0.0, 1.0 - p_none))
    return {
        "subject": a,
        "object": b,
        "probs": {"on": p_on, "under": 1.0 - p_none - p_on, "no_rel": p_none},
    }


@st.composite
def _records(
    draw: st.DrawFn,
    *,
    min_objects: int,
    max_objects: int,
    labels: Sequence[str],
    deterministic: bool | None,
) -> tuple[list[dict[str, Any]], dict[tuple[int, int], dict[str, Any]], list[str], list[int]]:
    """Objects, records keyed by (top, bottom) index, the ids, and the height order drawn.

    ``deterministic=None`` draws, per record, whether it is certain.
    """
    n = draw(st.integers(min_objects, max_objects))
    ids = [f"o{k}" for k in range(n)]
    objects = [
        {"id": i, "label": draw(st.sampled_from(list(labels))), "score": draw(st.floats(0.5, 1.0))}
        for i in ids
    ]
    height = draw(st.permutations(range(n)))  # height[0] is the top of every pile
    records: dict[tuple[int, int], dict[str, Any]] = {}
    for i in range(n):
        for j in range(i + 1, n):
            top, bottom = height[i], height[j]
            what = draw(st.sampled_from(("missing", "missing", "on", "no_rel")))
            if what == "missing":
                continue
            certain = draw(st.booleans()) if deterministic is None else deterministic
            make = _on_record if what == "on" else _none_record
            records[(top, bottom)] = draw(make(ids[top], ids[bottom], deterministic=certain))
    return objects, records, ids, list(height)


def consistent_scenes(
    *,
    min_objects: int = 1,
    max_objects: int = 8,
    labels: Sequence[str] = _LABELS,
    deterministic: bool = False,
) -> st.SearchStrategy[Scene]:
    """Draw scenes whose most likely graph is acyclic, so the planner repairs nothing.

    Parameters
    ----------
    min_objects, max_objects : int
        Bounds on the number of objects (ids ``"o0"``, ``"o1"``, ...).
    labels : sequence of str
        Labels to draw from (repeats allowed, so targets by label may be ambiguous).
    deterministic : bool
        If True, every record is certain (``kind`` with confidence 1, or 0/1 probabilities).

    Examples
    --------
    >>> from hypothesis import given
    >>> from relgraph import plan
    >>> @given(consistent_scenes(max_objects=5))
    ... def test_no_repairs(scene):
    ...     assert plan(scene).repairs == ()
    >>> test_no_repairs()
    """

    @st.composite
    def build(draw: st.DrawFn) -> Scene:
        objects, records, _, _ = draw(
            _records(
                min_objects=min_objects,
                max_objects=max_objects,
                labels=labels,
                deterministic=deterministic,
            )
        )
        relations = list(records.values())
        return Scene.model_validate(
            {"objects": objects, "relations": draw(st.permutations(relations))}
        )

    return build()


def noisy_scenes(
    *,
    min_objects: int = 3,
    max_objects: int = 8,
    max_cycles: int = 2,
    labels: Sequence[str] = _LABELS,
) -> st.SearchStrategy[Scene]:
    """Draw scenes whose most likely graph has at least one cycle (a contradiction to repair).

    A consistent scene, then 1 to ``max_cycles`` cycles of 3 to 5 objects whose records say
    "c0 on c1", "c1 on c2", ..., "c_last on c0" (replacing the pairs' earlier records).

    Parameters
    ----------
    min_objects, max_objects : int
        Bounds on the number of objects; ``min_objects`` is at least 3.
    max_cycles : int
        At most this many cycles are planted (at least one).
    labels : sequence of str
        Labels to draw from.

    Examples
    --------
    >>> from hypothesis import given
    >>> from relgraph import resolve
    >>> @given(noisy_scenes(max_objects=6))
    ... def test_repaired(scene):
    ...     assert resolve(scene).repairs
    >>> test_repaired()
    """
    if min_objects < 3:
        raise ValueError(f"noisy_scenes needs min_objects >= 3 for a cycle, got {min_objects}")

    @st.composite
    def build(draw: st.DrawFn) -> Scene:
        objects, records, ids, _ = draw(
            _records(
                min_objects=min_objects,
                max_objects=max_objects,
                labels=labels,
                deterministic=False,
            )
        )
        n = len(ids)
        for _ in range(draw(st.integers(1, max(1, max_cycles)))):
            length = draw(st.integers(3, min(n, 5)))
            members = draw(st.permutations(range(n)))[:length]
            for k in range(length):
                top, bottom = members[k], members[(k + 1) % length]
                records.pop((bottom, top), None)
                records[(top, bottom)] = draw(
                    _on_record(ids[top], ids[bottom], deterministic=False)
                )
        relations = list(records.values())
        return Scene.model_validate(
            {"objects": objects, "relations": draw(st.permutations(relations))}
        )

    return build()


def unsure_scenes(
    *,
    min_objects: int = 2,
    max_objects: int = 8,
    labels: Sequence[str] = _LABELS,
) -> st.SearchStrategy[Scene]:
    """Draw consistent scenes with weak "maybe on" records, as from a detector unsure of blockers.

    A consistent scene whose records are each certain or not (drawn per record), then each pair
    it left without a record gets, with probability one half, a record whose most likely state
    is "no relation" but which gives the higher object P(on) in [0.05, 0.45] (and the lower
    one at most 0.05). The plain target plan leaves those objects where they are; a success
    floor (``plan(..., min_success=p)``) may pick them first. Certain records make pairs whose
    value of information is 0.

    Parameters
    ----------
    min_objects, max_objects : int
        Bounds on the number of objects (ids ``"o0"``, ``"o1"``, ...).
    labels : sequence of str
        Labels to draw from.

    Examples
    --------
    >>> from hypothesis import given
    >>> from relgraph import plan
    >>> @given(unsure_scenes(max_objects=5))
    ... def test_floor_never_lowers_success(scene):
    ...     target = scene.ids[-1]
    ...     floor = plan(scene, target, min_success=0.95)
    ...     assert floor.success_probability >= plan(scene, target).success_probability
    >>> test_floor_never_lowers_success()
    """

    @st.composite
    def build(draw: st.DrawFn) -> Scene:
        objects, records, ids, height = draw(
            _records(
                min_objects=min_objects,
                max_objects=max_objects,
                labels=labels,
                deterministic=None,
            )
        )
        n = len(ids)
        for i in range(n):
            for j in range(i + 1, n):
                top, bottom = height[i], height[j]
                if (top, bottom) in records or (bottom, top) in records:
                    continue
                if not draw(st.booleans()):
                    continue
                p_on = draw(st.floats(0.05, 0.45))
                p_back = draw(st.floats(0.0, 0.05))
                records[(top, bottom)] = {
                    "subject": ids[top],
                    "object": ids[bottom],
                    "probs": {"on": p_on, "under": p_back, "no_rel": 1.0 - p_on - p_back},
                }
        relations = list(records.values())
        return Scene.model_validate(
            {"objects": objects, "relations": draw(st.permutations(relations))}
        )

    return build()


def large_scenes(
    *,
    min_objects: int = 13,
    max_objects: int = 40,
    cycle_objects: tuple[int, int] | None = None,
    unsure: bool = False,
    labels: Sequence[str] = _LABELS,
) -> st.SearchStrategy[Scene]:
    """Draw scenes above the planner's exact limits: many objects, optionally one long cycle.

    A random height order with "on" records along it (a density drawn per scene), some
    "no relation" records, and optionally weak "maybe on" records on the other pairs (as
    :func:`unsure_scenes`) and one cycle "c0 on c1 on ... on c0" through ``cycle_objects``
    objects. Orders of more than 12 objects are chosen greedily, components of more than 14
    heuristically: these scenes reach both paths. Hypothesis draws the sizes, the density and
    a seed; a numpy generator of that seed draws the records, so a failure shrinks to a smaller
    scene but not to fewer records.

    Parameters
    ----------
    min_objects, max_objects : int
        Bounds on the number of objects (ids ``"o00"``, ``"o01"``, ...).
    cycle_objects : (int, int), optional
        Bounds on the length of the planted cycle (at least 3, and ``min_objects`` at least
        the lower bound); None plants none, so the scene is consistent.
    unsure : bool
        Give each pair without a record, with probability 0.3, P(on) in [0.05, 0.45] for the
        higher object.
    labels : sequence of str
        Labels to draw from.

    Examples
    --------
    >>> from hypothesis import given, settings
    >>> from relgraph import plan, resolve
    >>> @settings(max_examples=5)
    ... @given(large_scenes(min_objects=15, max_objects=20, cycle_objects=(15, 15)))
    ... def test_heuristic(scene):
    ...     assert not resolve(scene).exact and len(plan(scene).steps) == len(scene.ids)
    >>> test_heuristic()
    """
    if cycle_objects is not None:
        low, high = cycle_objects
        if not 3 <= low <= high or low > min_objects:
            raise ValueError(
                f"cycle_objects must be (low, high) with 3 <= low <= high and low <= "
                f"min_objects={min_objects}, got {cycle_objects!r}"
            )
    if not 1 <= min_objects <= max_objects:
        raise ValueError(f"need 1 <= min_objects <= max_objects, got {min_objects}, {max_objects}")

    @st.composite
    def build(draw: st.DrawFn) -> Scene:
        n = draw(st.integers(min_objects, max_objects))
        density = draw(st.sampled_from((0.05, 0.15, 0.3)))
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        m = np.zeros((n, n, 3))
        m[:, :, 2] = 1.0
        height = rng.permutation(n)  # height[0] is the top of every pile
        for a in range(n):
            for b in range(a + 1, n):
                top, bottom = int(height[a]), int(height[b])
                roll = rng.random()
                if roll < density:
                    on = rng.uniform(0.55, 0.99)
                    back = rng.uniform(0.0, 1.0 - on)
                    m[top, bottom] = (on, back, 1.0 - on - back)
                elif roll < density + 0.1:
                    none = rng.uniform(0.55, 1.0)
                    on = rng.uniform(0.0, 1.0 - none)
                    m[top, bottom] = (on, 1.0 - none - on, none)
                elif unsure and roll < density + 0.4:
                    on, back = rng.uniform(0.05, 0.45), rng.uniform(0.0, 0.05)
                    m[top, bottom] = (on, back, 1.0 - on - back)
                m[bottom, top] = m[top, bottom][[1, 0, 2]]
        if cycle_objects is not None:
            length = draw(st.integers(cycle_objects[0], min(cycle_objects[1], n)))
            members = rng.permutation(n)[:length].tolist()
            for k, top in enumerate(members):
                bottom = members[(k + 1) % length]
                on = rng.uniform(0.55, 0.95)
                back = rng.uniform(0.0, 1.0 - on)
                m[top, bottom] = (on, back, 1.0 - on - back)
                m[bottom, top] = m[top, bottom][[1, 0, 2]]
        names = [str(label) for label in rng.choice(list(labels), size=n)]
        return Scene.from_matrix(names, m, ids=[f"o{k:02d}" for k in range(n)])

    return build()


#: Existence scores worth drawing often: absent, barely there, unsure, certain.
_SCORES = st.one_of(st.floats(0.0, 1.0), st.sampled_from([0.0, 0.05, 0.4, 1.0]))


@st.composite
def scored_scenes(
    draw: st.DrawFn, *, scenes: st.SearchStrategy[Scene], certain: bool = False
) -> Scene:
    """Draw a scene of ``scenes`` and give each object a new score, for ``existence="score"``.

    Parameters
    ----------
    scenes : strategy of Scene
        The scenes to rescore (their relations are kept).
    certain : bool, default False
        Give every object score 1 (a plan with ``existence="score"`` is then today's plan).

    Examples
    --------
    >>> from hypothesis import given
    >>> from relgraph import plan
    >>> @given(scored_scenes(scenes=unsure_scenes(max_objects=5)))
    ... def test_existence_never_lowers_success(scene):
    ...     seen = plan(scene, existence="score")
    ...     assert seen.success_probability >= plan(scene).success_probability - 1e-12
    >>> test_existence_never_lowers_success()
    """
    scene = draw(scenes)
    data = scene.model_dump()
    for obj in data["objects"]:
        obj["score"] = 1.0 if certain else draw(_SCORES)
    return Scene.model_validate(data)
