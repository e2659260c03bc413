"""The planning functions: resolve, plan (with its target and success floor), layers, validate_plan.

Each works on the scene's cached resolved arrays (:mod:`relgraph._resolved`), orders with
:mod:`relgraph._order` and :mod:`relgraph._floor`, and builds its pydantic result once at the end.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from relgraph._errors import SceneError
from relgraph._floor import FLOOR_EXACT_LIMIT, check_floor, floor_choice
from relgraph._order import ORDER_EXACT_LIMIT, Choice, plain_choice
from relgraph._resolved import Resolved, check_existence, resolved, resolved_for
from relgraph._results import Plan, Resolution, Step, Violation
from relgraph._scene import Scene, _construct, _id_list, as_scene

__all__ = [
    "FLOOR_EXACT_LIMIT",
    "ORDER_EXACT_LIMIT",
    "layers",
    "plan",
    "resolve",
    "select",
    "validate_plan",
]


def select(scene: Scene, res: Resolved, target: str | None, floor: float | None) -> Choice:
    """The plan of :func:`plan` in indices: the target by id or label, under the floor.

    :data:`FLOOR_EXACT_LIMIT` is read here, at call time, so this module's value is the one
    that counts (a test forces the greedy search by setting it to -1).
    """
    if target is None:
        return plain_choice(res, None)
    if not isinstance(target, str):
        raise SceneError(f"target must be a str, got {target!r}")
    k = scene._lookup[1].get(target)
    if k is not None:
        return floor_choice(res, int(res.table.rank[k]), floor, exact_limit=FLOOR_EXACT_LIMIT)
    candidates = [(k, o) for k, o in enumerate(scene.objects) if o.label == target]
    if not candidates:
        raise scene._missing(target)
    best: tuple[Any, ...] | None = None
    for k, o in candidates:
        c = floor_choice(res, int(res.table.rank[k]), floor, exact_limit=FLOOR_EXACT_LIMIT)
        key = (len(c.order), -c.success, -o.score, o.id)
        if floor is not None:
            key = (c.success < floor, *key)
        if best is None or key < best[0]:
            best = (key, c)
    assert best is not None
    return best[1]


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
    scene = as_scene(scene)
    return resolved(scene).resolution(scene)


def plan(
    scene: Scene | Mapping[str, Any],
    target: str | None = None,
    *,
    min_success: float | None = None,
    existence: str | None = None,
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
    existence : {None, "score"}, optional
        None (the default): every object exists. ``"score"``: each object's ``score`` is the
        probability that it exists, independent of the others and of the relations, so an
        object k that may rest on x makes x's pick unsafe with probability
        score_k · P(k on x): risk = 1 − Π (1 − score_k · P(k on x)) over the objects k not yet
        picked, and the success probability (which ``min_success`` reads) is the product of
        1 − risk over the steps. The resolved scene does not change, so the steps a target
        needs do not either: an unsure object resting on a step is still picked before it
        (a grasp at an absent object fails, it does not collapse the pile), marked by its
        :attr:`Step.exists`. What changes is the risks, the order among leaf-first orders and
        the objects a floor adds. Scores of 1 give today's plan exactly.

    Returns
    -------
    Plan
        Leaf-first on the resolved scene; among leaf-first orders of its objects the one with
        the highest success probability (exact up to 12 objects, greedy lowest-risk-first
        above), ties broken by id.

    Raises
    ------
    SceneError
        If a mapping is not a valid scene, ``min_success`` is not a probability or
        ``existence`` is neither None nor ``"score"``.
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

    If the detector is only 40 % sure that the cup is there, its risk is 0.4 × 0.3:

    >>> unsure["objects"][0]["score"] = 0.4
    >>> seen = plan(unsure, target="tape", existence="score")
    >>> seen.order, round(seen.success_probability, 2)
    (('tape',), 0.88)
    """
    scene = as_scene(scene)
    floor = check_floor(min_success)
    mode = check_existence(existence)
    res = resolved_for(scene, mode)
    return _build_plan(scene, res, select(scene, res, target, floor), floor, mode)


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
    scene = as_scene(scene)
    res = resolved(scene)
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
    scene = as_scene(scene)
    res = resolved(scene)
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


def _build_plan(
    scene: Scene,
    res: Resolved,
    choice: Choice,
    floor: float | None = None,
    existence: str | None = None,
) -> Plan:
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
    exists = res.exists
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
                "exists": None if exists is None else float(exists[x]),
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
            "existence": existence,
        },
    )


def _risk_removed(res: Resolved, order: list[int], added: frozenset[int]) -> dict[int, float]:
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
