"""Value of information per pair: which relation is worth a second look before the robot acts.

Each state of a pair is fixed in turn on the numpy pair table and the plan chosen again; pydantic
results are built once at the end.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from relgraph._errors import SceneError
from relgraph._floor import check_floor
from relgraph._order import step_risks
from relgraph._plan import select
from relgraph._probability import PairTable
from relgraph._resolved import Resolved, check_existence, resolved_for
from relgraph._scene import RelationProbs, Scene, _construct, as_scene
from relgraph._types import ObjectId, Probability

__all__ = ["UncertainPair", "uncertain_pairs"]


class UncertainPair(BaseModel):
    """One pair with a record and the value of knowing its state before planning.

    Attributes
    ----------
    subject, object : str
        The pair, the smaller id first.
    probs : RelationProbs
        The scene's averaged probabilities of (subject on object, object on subject, none).
    value : float
        Σ over the states s of P(s) × [success of the plan chosen knowing s − success of the
        plan chosen without knowing], both evaluated with the pair fixed to s. Exactly 0 when
        the pair is certain or no state changes the plan.
    success : float
        The success probability of the plan chosen without knowing (the scene's belief).
    success_if_known : float
        Σ over the states s of P(s) × success of the plan chosen knowing s; equal to
        ``success + value`` up to rounding.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    subject: ObjectId
    object: ObjectId
    probs: RelationProbs
    value: float
    success: Probability
    success_if_known: Probability


def uncertain_pairs(
    scene: Scene | Mapping[str, Any],
    target: str | None = None,
    *,
    min_success: float | None = None,
    top: int | None = None,
    existence: str | None = None,
) -> list[UncertainPair]:
    """Return the pairs whose true state matters most to the plan, largest value first.

    The plan is ``plan(scene, target, min_success=min_success, existence=existence)``. For a pair with states s
    (i on j, j on i, none) of probabilities P(s), let the scene with the pair fixed to s be the
    scene whose averaged probabilities give s probability 1. Then

    value = Σ_s P(s) × [S_s(plan chosen on the fixed scene) − S_s(plan chosen on the scene)],

    where S_s is the success probability (the usual formula) on the scene with the pair fixed
    to s. Since a plan's success probability is linear in each pair's probabilities, the second
    term averages to the plan's own success probability: the value is how much the expected
    success would rise if the pair were looked at again (or a person asked) before planning.
    A pair that is certain, or whose states all give the same plan, scores exactly 0. A value
    can be negative: the planner does not maximise success over every plan (the resolved
    scene decides which objects a target needs, knowing a state can change how a
    contradiction is repaired, and a floor prefers fewer steps to more safety above it).

    Parameters
    ----------
    scene : Scene or mapping
        A mapping is validated as a Scene.
    target : str, optional
        As for :func:`plan`: an object id or label, None for the whole scene.
    min_success : float in [0, 1], optional
        As for :func:`plan`; the same floor is used with and without the knowledge.
    top : int, optional
        Return only the first ``top`` pairs.
    existence : {None, "score"}, optional
        As for :func:`plan`: with ``"score"`` every success probability (with the pair fixed
        or not) weighs each object by its score, the probability that it exists. Fixing a
        pair fixes its relation, not the existence of its objects.

    Returns
    -------
    list of UncertainPair
        One per pair with a record (a pair without one is "none" for certain, so worth
        nothing), sorted by value (largest first), then by ids. Each uncertain pair costs one
        re-plan per state of non-zero probability.

    Raises
    ------
    SceneError
        If a mapping is not a valid scene, ``min_success`` is not a probability, ``top`` is
        not a non-negative int or ``existence`` is neither None nor ``"score"``.
    TargetNotFoundError
        If the target is neither an id nor a label of the scene.

    Examples
    --------
    The box may lie on the tape (30 %), so may the cup (10 %); the box and the cup certainly
    do not touch. The plain plan takes the tape alone, with success 0.7 × 0.9 = 0.63:

    >>> scene = {"objects": [{"id": i, "label": i} for i in ("box", "cup", "tape")],
    ...          "relations": [
    ...              {"subject": "box", "object": "tape", "probs": {"on": 0.3, "under": 0.1, "no_rel": 0.6}},
    ...              {"subject": "cup", "object": "tape", "probs": {"on": 0.1, "under": 0.05, "no_rel": 0.85}},
    ...              {"subject": "box", "object": "cup", "kind": "no_rel"}]}
    >>> [(p.subject, p.object, round(p.value, 4)) for p in uncertain_pairs(scene, "tape")]
    [('box', 'tape', 0.27), ('cup', 'tape', 0.07), ('box', 'cup', 0.0)]

    Knowing "box on tape" (30 %) the plan picks the box first and succeeds with 0.9 where
    the plain plan fails; the other states keep the plan: 0.3 × 0.9 = 0.27.
    """
    scene = as_scene(scene)
    floor = check_floor(min_success)
    if top is not None and (isinstance(top, bool) or not isinstance(top, (int, np.integer))):
        raise SceneError(f"top must be a non-negative int, got {top!r}")
    if top is not None and top < 0:
        raise SceneError(f"top must be a non-negative int, got {top!r}")
    res = resolved_for(scene, check_existence(existence))
    base = select(scene, res, target, floor)
    table = res.table
    ids = table.ids
    rows: list[tuple[float, str, str, int, float]] = []
    for r, probs in enumerate(table.p.tolist()):
        value, known = 0.0, 0.0
        if max(probs) < 1.0:
            for state, weight in enumerate(probs):
                if weight <= 0.0:
                    continue
                fixed = _fixed(res, r, state)
                choice = select(scene, fixed, target, floor)
                before = float(np.prod(1.0 - step_risks(fixed, base.order)))
                value += weight * (choice.success - before)
                known += weight * choice.success
        else:
            known = base.success
        rows.append((value, ids[table.a[r]], ids[table.b[r]], r, known))
    rows.sort(key=lambda row: (-row[0], row[1], row[2]))
    if top is not None:
        rows = rows[:top]
    out = []
    for value, subject, obj, r, known in rows:
        on, under, none = table.p[r].tolist()
        out.append(
            _construct(
                UncertainPair,
                {
                    "subject": subject,
                    "object": obj,
                    "probs": _construct(RelationProbs, {"on": on, "under": under, "no_rel": none}),
                    "value": value,
                    "success": base.success,
                    "success_if_known": min(max(known, 0.0), 1.0),
                },
            )
        )
    return out


def _fixed(res: Resolved, row: int, state: int) -> Resolved:
    """The resolved arrays of the table with pair ``row`` fixed to ``state``."""
    table = res.table
    p = table.p.copy()
    p[row] = 0.0
    p[row, state] = 1.0
    return Resolved(PairTable(table.ids, table.rank, table.a, table.b, p), res.exists)
