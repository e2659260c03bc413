"""Exports of scenes and plans to networkx graphs, Graphviz DOT text and STRIPS PDDL.

These are the embedding edges of relgraph: other stacks consume a scene as a graph or a planning task.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import networkx as nx
from pydantic import ValidationError

from relgraph._errors import SceneError
from relgraph._plan import plan
from relgraph._results import Plan
from relgraph._scene import Relation, Scene, SceneObject, _scene_error, as_scene

__all__ = ["from_networkx", "to_dot", "to_networkx", "to_pddl"]

_NODE_FIELDS = ("label", "score", "bbox", "grasps")


def to_networkx(scene: Scene | Mapping[str, Any]) -> nx.DiGraph:
    """Return the scene as a directed graph with one edge per ordered pair that has records.

    Parameters
    ----------
    scene : Scene or mapping
        The scene to export (a mapping is validated as one). It is not resolved:
        contradictions stay as they are.

    Returns
    -------
    networkx.DiGraph
        A node per object, keyed by its id, in ``scene.objects`` order, with the attributes
        ``label``, ``score``, ``bbox`` (``(x1, y1, x2, y2)`` or ``None``) and ``grasps`` (a tuple of
        :class:`Grasp`). An edge ``(subject, object)`` per ordered pair that has relation records,
        read in that direction: ``on`` is P(subject rests on object), ``under`` is P(object rests
        on subject), ``no_rel`` is P(no relation), the mean of the pair's records. The records
        themselves are kept as ``relations`` (a tuple of :class:`Relation`, usually one) with
        their indices in ``scene.relations`` as ``positions``, so that :func:`from_networkx`
        gives the same scene back. Records of ``(b, a)`` become the edge
        ``(b, a)``; they are not folded into ``(a, b)``.

    Raises
    ------
    SceneError
        If ``scene`` is neither a Scene nor a mapping that validates as one (a :class:`Plan`
        included: use ``Plan.to_networkx`` for its resolved graph).

    See Also
    --------
    from_networkx : the inverse.
    Plan.to_networkx : the resolved relationship graph (edge ``(u, v)`` iff u rests on v).

    Examples
    --------
    >>> from relgraph import Scene, to_networkx
    >>> scene = Scene.model_validate({
    ...     "objects": [{"id": "box", "label": "box"}, {"id": "tape", "label": "tape"}],
    ...     "relations": [{"subject": "box", "object": "tape", "probs": {"on": 0.8, "under": 0.1, "no_rel": 0.1}}],
    ... })
    >>> G = to_networkx(scene)
    >>> G.nodes["box"]["label"], round(G.edges["box", "tape"]["on"], 2)
    ('box', 0.8)
    """
    if isinstance(scene, Plan):
        raise SceneError(
            "to_networkx takes a Scene; for a Plan use plan.to_networkx() (the resolved graph) "
            "or to_networkx(plan.scene)"
        )
    scene = as_scene(scene)
    graph = nx.DiGraph()
    for obj in scene.objects:
        graph.add_node(obj.id, **{field: getattr(obj, field) for field in _NODE_FIELDS})
    grouped: dict[tuple[str, str], list[int]] = {}
    for position, relation in enumerate(scene.relations):
        grouped.setdefault((relation.subject, relation.object), []).append(position)
    for (subject, obj), positions in grouped.items():
        records = tuple(scene.relations[k] for k in positions)
        probs = [r.triple() for r in records]
        mean = [sum(p[i] for p in probs) / len(probs) for i in range(3)]
        graph.add_edge(
            subject,
            obj,
            on=mean[0],
            under=mean[1],
            no_rel=mean[2],
            relations=records,
            positions=tuple(positions),
        )
    return graph


def _edge_relations(u: Any, v: Any, data: Mapping[str, Any]) -> list[dict[str, Any] | Relation]:
    """Relation records of one edge: its ``relations``, else its kind or its probabilities."""
    if "relations" in data:
        try:
            records = list(data["relations"])
        except TypeError as err:
            raise SceneError(
                f"edge ({u!r}, {v!r}): 'relations' must be a sequence of relation records, "
                f"got {type(data['relations']).__name__}"
            ) from err
        for record in records:
            if not isinstance(record, (Relation, Mapping)):
                raise SceneError(
                    f"edge ({u!r}, {v!r}): relation record {record!r} is not a Relation or a "
                    "mapping"
                )
            pair = (
                (record.subject, record.object)
                if isinstance(record, Relation)
                else (record.get("subject"), record.get("object"))
            )
            if pair != (u, v):
                raise SceneError(
                    f"edge ({u!r}, {v!r}): relation record {record!r} belongs to pair {pair!r}"
                )
        return records
    if "kind" in data:
        record = {"subject": u, "object": v, "kind": data["kind"]}
        if "confidence" in data:
            record["confidence"] = data["confidence"]
        return [record]
    if all(key in data for key in ("on", "under", "no_rel")):
        probs = {key: data[key] for key in ("on", "under", "no_rel")}
        return [{"subject": u, "object": v, "probs": probs}]
    raise SceneError(
        f"edge ({u!r}, {v!r}): needs 'relations', 'kind' or all of 'on', 'under', 'no_rel'; "
        f"it has {sorted(data)}"
    )


def from_networkx(graph: nx.DiGraph) -> Scene:
    """Build a scene from a directed graph laid out as :func:`to_networkx` lays it out.

    Parameters
    ----------
    graph : networkx.DiGraph
        Nodes are object ids (``str``); node attributes ``label`` (default: the id), ``score``,
        ``bbox`` and ``grasps`` are optional. Each edge ``(subject, object)`` gives its records by
        the first of: ``relations`` (records of that ordered pair, with optional ``positions``,
        their indices in the scene's relation list), ``kind`` (with an optional
        ``confidence``), or the three probabilities ``on``, ``under``, ``no_rel`` read in the
        edge's direction. Other attributes are ignored.

    Returns
    -------
    Scene
        ``from_networkx(to_networkx(scene)) == scene``. Records are ordered by the edges'
        ``positions`` where present; the others follow in edge order.

    Raises
    ------
    SceneError
        ``graph`` is not a ``networkx.DiGraph``, an edge carries none of the relation
        attributes, a node id is not a string, or an attribute is not valid for its field
        (the message names the node or edge and the field).

    Examples
    --------
    >>> import networkx as nx
    >>> from relgraph import from_networkx
    >>> G = nx.DiGraph()
    >>> G.add_edge("box", "toothpaste", kind="on", confidence=0.9)
    >>> scene = from_networkx(G)
    >>> scene.ids, scene.relations[0].kind
    (('box', 'toothpaste'), 'on')
    """
    if not isinstance(graph, nx.DiGraph):
        hint = (
            " (an undirected graph has no subject and object)"
            if isinstance(graph, nx.Graph)
            else ""
        )
        raise SceneError(f"expected a networkx.DiGraph, got {type(graph).__name__}{hint}")
    objects = []
    for node, data in graph.nodes(data=True):
        if not isinstance(node, str):
            raise SceneError(f"node {node!r}: object ids must be str, not {type(node).__name__}")
        fields = {field: data[field] for field in _NODE_FIELDS if field in data}
        fields.setdefault("label", node)
        try:
            objects.append(SceneObject(id=node, **fields))
        except ValidationError as err:
            raise SceneError(f"node {node!r}: {_scene_error(err)}") from err
    keyed = []
    for u, v, data in graph.edges(data=True):
        records = _edge_relations(u, v, data)
        positions = data.get("positions", ())
        if not isinstance(positions, Sequence) or not all(
            isinstance(p, (int, float)) for p in positions
        ):
            positions = ()  # not positions as to_networkx writes them: treat as hand-built
        if len(positions) != len(records):
            # Hand-built edges have no positions: they follow the recorded ones in edge order.
            positions = [float("inf")] * len(records)
        keyed.extend(zip(positions, records, strict=True))
    keyed.sort(key=lambda item: item[0])  # stable, so unpositioned records keep edge order
    return Scene(objects=tuple(objects), relations=tuple(record for _, record in keyed))


def _as_plan(scene_or_plan: Scene | Plan | Mapping[str, Any], target: str | None) -> Plan:
    """The plan to draw or export: a Plan as it is, anything else planned for ``target``."""
    if isinstance(scene_or_plan, Plan):
        if target is not None:
            raise SceneError(f"target={target!r} applies to a scene; a Plan already has its target")
        return scene_or_plan
    return plan(scene_or_plan, target)


def _dot_quote(text: str) -> str:
    """A DOT double-quoted string."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _kind_edge(subject: str, obj: str, kind: str) -> tuple[str, str] | None:
    """The resolved-graph edge ``(upper, lower)`` that a relation kind denotes, if any."""
    if kind == "on":
        return (subject, obj)
    if kind == "under":
        return (obj, subject)
    return None


def to_dot(scene_or_plan: Scene | Plan | Mapping[str, Any], *, target: str | None = None) -> str:
    """Return Graphviz DOT text of the resolved manipulation relationship tree.

    Parameters
    ----------
    scene_or_plan : Scene, Plan or mapping
        A :class:`Plan` is drawn as it is; a scene (or a mapping that validates as one) is first
        planned with ``plan(scene, target)``.
    target : str, optional
        Object id or label to plan for when a scene is given (default: clear the whole scene).

    Returns
    -------
    str
        A ``digraph``: one node per object, labelled ``"<n>. <label>"`` with ``n`` its place in
        the pick order (objects the plan does not pick are dashed and grey; the target has a bold
        border; an id that differs from the label is shown in brackets). An arrow ``u -> v``
        means u rests on v in the resolved scene (``Plan.on_edges``). An arrow chosen against the
        predictions is red and dashed; a predicted ``on`` that the resolution dropped or
        reversed is drawn dotted and grey with its probability.

    Raises
    ------
    SceneError
        ``target`` given together with a Plan, or the scene is invalid.
    TargetNotFoundError
        ``target`` is neither an id nor a label of the scene.

    Examples
    --------
    >>> from relgraph import Scene, to_dot
    >>> scene = Scene.model_validate({
    ...     "objects": [{"id": "box", "label": "box"}, {"id": "tape", "label": "tape"}],
    ...     "relations": [{"subject": "box", "object": "tape", "kind": "on"}],
    ... })
    >>> print(to_dot(scene))  # doctest: +NORMALIZE_WHITESPACE
    digraph relgraph {
      // an arrow u -> v means u rests on v; numbers give the pick order
      rankdir=TB;
      node [shape=box, style=rounded];
      "box" [label="1. box"];
      "tape" [label="2. tape"];
      "box" -> "tape";
    }
    """
    the_plan = _as_plan(scene_or_plan, target)
    order = {step.object_id: n for n, step in enumerate(the_plan.steps, start=1)}
    lines = [
        "digraph relgraph {",
        "  // an arrow u -> v means u rests on v; numbers give the pick order",
        "  rankdir=TB;",
        "  node [shape=box, style=rounded];",
    ]
    for obj in the_plan.scene.objects:
        text = obj.label if obj.label == obj.id else f"{obj.label} [{obj.id}]"
        attrs = []
        if obj.id in order:
            text = f"{order[obj.id]}. {text}"
        else:
            attrs.append('style="rounded,dashed", color=gray, fontcolor=gray')
        if obj.id == the_plan.target:
            attrs.append("penwidth=2")
        lines.append(
            f"  {_dot_quote(obj.id)} [label={_dot_quote(text)}{''.join(', ' + a for a in attrs)}];"
        )
    chosen: dict[tuple[str, str], float] = {}
    dropped: dict[tuple[str, str], float] = {}
    for repair in the_plan.repairs:
        edge = _kind_edge(repair.subject, repair.object, repair.chosen_kind)
        if edge is not None:
            chosen[edge] = repair.chosen_probability
        edge = _kind_edge(repair.subject, repair.object, repair.likely_kind)
        if edge is not None:
            dropped[edge] = repair.likely_probability
    for u, v in the_plan.on_edges:
        attrs = ""
        if (u, v) in chosen:
            attrs = f' [style=dashed, color=red, label="repaired p = {chosen[(u, v)]:.2f}"]'
        lines.append(f"  {_dot_quote(u)} -> {_dot_quote(v)}{attrs};")
    for (u, v), probability in dropped.items():
        lines.append(
            f"  {_dot_quote(u)} -> {_dot_quote(v)} "
            f'[style=dotted, color=gray, constraint=false, label="dropped p = {probability:.2f}"];'
        )
    lines.append("}")
    return "\n".join(lines) + "\n"


# Names PDDL reserves or that read badly as objects; ids equal to them get a prefix.
_PDDL_RESERVED = frozenset(
    {"and", "or", "not", "either", "object", "define", "domain", "problem", "forall", "exists"}
)
_PDDL_NAME = re.compile(r"[a-z][a-z0-9_-]*\Z")


def _pddl_names(ids: tuple[str, ...]) -> dict[str, str]:
    """A unique, valid, case-insensitive PDDL name per object id, kept readable where possible."""
    names: dict[str, str] = {}
    taken: set[str] = set()
    for index, object_id in enumerate(ids):
        name = re.sub(r"[^a-z0-9_-]+", "_", object_id.lower()).strip("_") or "obj"
        if not _PDDL_NAME.match(name) or name in _PDDL_RESERVED:
            name = f"o-{name}"
        if name in taken:
            name = f"{name}-{index}"
        while name in taken:
            name = f"{name}_"
        taken.add(name)
        names[object_id] = name
    return names


def to_pddl(scene: Scene | Plan | Mapping[str, Any], target: str | None = None) -> tuple[str, str]:
    """Return a STRIPS PDDL domain and problem for picking from the resolved scene.

    Parameters
    ----------
    scene : Scene, Plan or mapping
        The scene; it is resolved with :func:`plan` (a :class:`Plan` is used as it is, with its
        own target), so contradictory predictions become the most likely consistent scene.
    target : str, optional
        Object id or label; the goal is ``(picked <target>)``. Default: every object picked.

    Returns
    -------
    domain, problem : str
        PDDL with ``:requirements :strips`` only. Predicates: ``(on ?x ?y)`` (x rests directly on
        y, for readers; the actions do not need it), ``(not-picked ?x)`` / ``(picked ?x)``, and the
        static bookkeeping that stands in for the negative precondition STRIPS lacks:
        ``(clear ?x)`` (nothing rests on x) and ``(blocked-by-K ?x ?b1 ... ?bK)`` (exactly b1..bK
        rest directly on x, in the transitive reduction of the resolved graph). Action ``pick``
        takes a clear object; action ``pick-K`` takes x once its K blockers are picked. So an
        object can be picked only after everything above it, and an optimal plan has exactly
        ``len(plan(scene, target).steps)`` actions (for a target: the objects above it, then it).
        Object names are the ids lowered and made PDDL-safe; a comment in the problem maps them.

    Raises
    ------
    SceneError, TargetNotFoundError
        As :func:`plan` raises them.

    Examples
    --------
    >>> from relgraph import Scene, to_pddl
    >>> scene = Scene.model_validate({
    ...     "objects": [{"id": "box", "label": "box"}, {"id": "tape", "label": "tape"}],
    ...     "relations": [{"subject": "box", "object": "tape", "kind": "on"}],
    ... })
    >>> domain, problem = to_pddl(scene, target="tape")
    >>> "(:action pick-1" in domain, "(blocked-by-1 tape box)" in problem
    (True, True)
    >>> problem.splitlines()[-1].strip()
    '(:goal (and (picked tape))))'
    """
    the_plan = _as_plan(scene, target)
    ids = the_plan.scene.ids
    names = _pddl_names(ids)
    resolved = nx.DiGraph()
    resolved.add_nodes_from(ids)
    resolved.add_edges_from(the_plan.on_edges)
    # Only direct blockers need checking: each was itself picked only after its own blockers.
    reduced = nx.transitive_reduction(resolved)
    blockers = {x: sorted(reduced.predecessors(x), key=ids.index) for x in ids}
    arities = sorted({len(b) for b in blockers.values()} | {0})

    predicates = ["(on ?x ?y)", "(not-picked ?x)", "(picked ?x)", "(clear ?x)"]
    actions = [
        "  (:action pick\n"
        "    :parameters (?x)\n"
        "    :precondition (and (clear ?x) (not-picked ?x))\n"
        "    :effect (and (picked ?x) (not (not-picked ?x))))"
    ]
    for k in arities[1:]:
        params = " ".join(f"?b{i}" for i in range(1, k + 1))
        predicates.append(f"(blocked-by-{k} ?x {params})")
        picked = " ".join(f"(picked ?b{i})" for i in range(1, k + 1))
        actions.append(
            f"  (:action pick-{k}\n"
            f"    :parameters (?x {params})\n"
            f"    :precondition (and (blocked-by-{k} ?x {params}) {picked} (not-picked ?x))\n"
            f"    :effect (and (picked ?x) (not (not-picked ?x))))"
        )
    domain = (
        "; relgraph: pick objects of a resolved scene, never one with an unpicked object on it\n"
        "(define (domain relgraph-pick)\n"
        "  (:requirements :strips)\n"
        f"  (:predicates {' '.join(predicates)})\n" + "\n".join(actions) + ")\n"
    )

    init = [f"(on {names[u]} {names[v]})" for u, v in the_plan.on_edges]
    init += [f"(not-picked {names[x]})" for x in ids]
    for x in ids:
        if blockers[x]:
            args = " ".join(names[b] for b in blockers[x])
            init.append(f"(blocked-by-{len(blockers[x])} {names[x]} {args})")
        else:
            init.append(f"(clear {names[x]})")
    goal_ids = ids if the_plan.target is None else (the_plan.target,)
    mapping = "".join(f"; {names[x]} = {x!r}\n" for x in ids if names[x] != x)
    problem = (
        f"; relgraph scene of {len(ids)} objects, "
        f"goal: {'clear the scene' if the_plan.target is None else repr(the_plan.target)}\n"
        + mapping
        + "(define (problem relgraph-scene)\n"
        "  (:domain relgraph-pick)\n"
        f"  (:objects {' '.join(names[x] for x in ids)})\n"
        f"  (:init {' '.join(init)})\n"
        f"  (:goal (and {' '.join(f'(picked {names[x]})' for x in goal_ids)})))\n"
    )
    return domain, problem
