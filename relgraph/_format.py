"""Plans as text for people: the one formatter every command line and demo prints a plan with.

A block (a header, numbered steps, the repairs) or one line (the steps joined by arrows).
"""

from __future__ import annotations

from relgraph._results import Plan, Step

__all__ = ["format_plan"]


def format_plan(
    plan: Plan,
    *,
    digits: int = 3,
    oneline: bool = False,
    summary: bool = True,
    repairs: bool = True,
) -> str:
    """Return a plan as text: a header, numbered steps with their risk, then the repairs.

    A step is named by its label, followed by ``[id]`` when the id differs. Every step shows its
    risk; a step with objects resting on it says ``after`` them; a step a success floor added
    says how much risk it takes off the later steps (:attr:`Step.risk_removed`); a step whose
    object may not exist (a plan with ``existence="score"``, :attr:`Step.exists` below 1) shows
    ``exists p = …``, with the same digits as a risk. The header
    gives the goal, the number of steps, the success probability, whether it is exact and,
    with a floor, whether it is met.

    Parameters
    ----------
    plan : Plan
        The plan to show.
    digits : int, default 3
        Decimals of every probability shown (risks, success, floor); at least 0.
    oneline : bool, default False
        One line instead of a block: the steps joined by ``" -> "`` with their risks (the
        ``after`` lists are left out: the order already respects them), then the summary and
        the number of repairs, separated by ``"; "``. No final newline.
    summary : bool, default True
        Show the header (block) or the success probability and floor (one line).
    repairs : bool, default True
        Show the repairs (block: one line each, or ``repairs: none``; one line: their number
        when there are any).

    Returns
    -------
    str
        The block, each line ending in a newline; or the line, without one.

    Raises
    ------
    TypeError
        If ``plan`` is not a :class:`Plan`.
    ValueError
        If ``digits`` is not a non-negative int.

    Examples
    --------
    >>> from relgraph import plan
    >>> scene = {"objects": [{"id": "box", "label": "box"}, {"id": "tape", "label": "tape"}],
    ...          "relations": [{"subject": "box", "object": "tape", "kind": "on"}]}
    >>> print(format_plan(plan(scene, "tape")), end="")
    plan for 'tape': 2 steps, success probability 1.000 (exact)
      1. box   risk 0.000
      2. tape  risk 0.000  after box
    repairs: none

    With a success floor, the header says whether it is met and each object the floor added
    says how much risk it took off the later steps:

    >>> unsure = {"objects": [{"id": "cup", "label": "cup"}, {"id": "tape", "label": "tape"}],
    ...           "relations": [{"subject": "cup", "object": "tape",
    ...                          "probs": {"on": 0.3, "under": 0.0, "no_rel": 0.7}}]}
    >>> safe = plan(unsure, "tape", min_success=0.9)
    >>> print(format_plan(safe), end="")
    plan for 'tape': 2 steps, success probability 1.000 (exact), floor 0.900 met
      1. cup   risk 0.000  added: removes risk 0.300
      2. tape  risk 0.000
    repairs: none

    On one line, with two decimals, as a progress report prints it:

    >>> format_plan(safe, digits=2, oneline=True)
    'cup (risk 0.00, added: removes risk 0.30) -> tape (risk 0.00); success probability 1.00 (exact), floor 0.90 met'
    >>> format_plan(plan(unsure, "tape"), digits=2, oneline=True, summary=False)
    'tape (risk 0.30)'

    With ``existence="score"`` an object the detector is unsure of says so:

    >>> pile = {"objects": [{"id": "card", "label": "card", "score": 0.4},
    ...                     {"id": "tape", "label": "tape"}],
    ...         "relations": [{"subject": "card", "object": "tape", "kind": "on"}]}
    >>> print(format_plan(plan(pile, "tape", existence="score"), repairs=False), end="")
    plan for 'tape': 2 steps, success probability 1.000 (exact)
      1. card  risk 0.000  exists p = 0.400
      2. tape  risk 0.000  after card
    """
    if not isinstance(plan, Plan):
        raise TypeError(f"format_plan takes a relgraph.Plan, got {type(plan).__name__}")
    if isinstance(digits, bool) or not isinstance(digits, int) or digits < 0:
        raise ValueError(f"digits must be a non-negative int, got {digits!r}")
    names = [_name(step) for step in plan.steps]
    if oneline:
        parts = [
            " -> ".join(
                f"{name} (risk {step.risk:.{digits}f}"
                + "".join(f", {note}" for note in _notes(step, digits))
                + ")"
                for step, name in zip(plan.steps, names, strict=True)
            )
            or "no steps"
        ]
        if summary:
            parts.append(_summary(plan, digits))
        if repairs and plan.repairs:
            count = len(plan.repairs)
            parts.append(f"{count} repair{'s' if count != 1 else ''}")
        return "; ".join(parts)
    lines = []
    if summary:
        goal = "clear the scene" if plan.target is None else f"plan for {plan.target!r}"
        count = len(plan.steps)
        lines.append(f"{goal}: {count} step{'s' if count != 1 else ''}, {_summary(plan, digits)}")
    width = max((len(name) for name in names), default=0)
    number_width = len(str(len(plan.steps)))
    for number, (step, name) in enumerate(zip(plan.steps, names, strict=True), start=1):
        line = f"  {number:>{number_width}}. {name:<{width}}  risk {step.risk:.{digits}f}"
        if step.blocked_by:
            line += "  after " + ", ".join(step.blocked_by)
        line += "".join(f"  {note}" for note in _notes(step, digits))
        lines.append(line)
    if repairs:
        if plan.repairs:
            lines.append(f"repairs: {len(plan.repairs)}")
            lines.extend(f"  {repair}" for repair in plan.repairs)
        else:
            lines.append("repairs: none")
    return "".join(line + "\n" for line in lines)


def _name(step: Step) -> str:
    """The step's label, with its id in brackets when the two differ."""
    return step.label if step.label == step.object_id else f"{step.label} [{step.object_id}]"


def _notes(step: Step, digits: int) -> list[str]:
    """What a step says besides its risk: what a floor's addition removes, an unsure existence."""
    notes = []
    if step.added:
        notes.append(f"added: removes risk {step.risk_removed:.{digits}f}")
    if step.exists is not None and step.exists < 1.0:
        notes.append(f"exists p = {step.exists:.{digits}f}")
    return notes


def _summary(plan: Plan, digits: int) -> str:
    """``success probability P (exact)``, and the floor with whether it is met."""
    if plan.exact:
        exact = "exact"
    else:
        exact = "heuristic resolution" if plan.min_success is None else "heuristic"
    text = f"success probability {plan.success_probability:.{digits}f} ({exact})"
    if plan.min_success is not None:
        met = "met" if plan.min_success_met else "not met (the safest plan found)"
        text += f", floor {plan.min_success:.{digits}f} {met}"
    return text
