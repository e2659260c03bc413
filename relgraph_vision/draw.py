"""Pictures of a detected scene: the annotated image and the manipulation relationship tree.

Both are drawn with OpenCV into uint8 RGB arrays (no graphviz, no display needed).
"""

from __future__ import annotations

import colorsys
from typing import Any

import cv2
import networkx as nx
import numpy as np

import relgraph
from relgraph_vision.geometry import grasps_to_corners
from relgraph_vision.images import ImageLike, load_image

__all__ = ["draw", "draw_tree", "grasp_corners"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_WHITE = (255, 255, 255)
_BLACK = (0, 0, 0)
_ARROW = (255, 215, 0)  # relation arrows: gold, visible on most scenes
_TARGET = (230, 30, 30)


def _palette(n: int) -> list[tuple[int, int, int]]:
    """``n`` well-separated saturated RGB colours (golden-ratio hues), the same every run."""
    colours = []
    for i in range(n):
        r, g, b = colorsys.hsv_to_rgb((0.58 + i * 0.618034) % 1.0, 0.85, 0.95)
        colours.append((int(r * 255), int(g * 255), int(b * 255)))
    return colours


def grasp_corners(x: float, y: float, w: float, h: float, theta: float) -> np.ndarray:
    """Corners of a grasp rectangle, float (4, 2) pixels, in order p1, p2, p3, p4.

    ``w`` runs along edge p1 -> p2, whose direction is ``theta`` degrees in image coordinates
    (x right, y down; VMRD's convention); ``h`` along p2 -> p3. The jaws close along p1 -> p2,
    so edges p2 -> p3 and p4 -> p1 are the gripper plates.

    Examples
    --------
    >>> grasp_corners(10, 20, 8, 4, 0).round(1).tolist()
    [[6.0, 18.0], [14.0, 18.0], [14.0, 22.0], [6.0, 22.0]]
    """
    return grasps_to_corners(np.array([[x, y, w, h, theta]], dtype=float)).reshape(4, 2)


def _text(
    img: np.ndarray, text: str, org: tuple[int, int], scale: float, fg, bg, above: bool = False
) -> None:
    """``text`` on a filled box whose top-left is ``org`` (bottom-left if ``above`` and it
    fits there), kept inside the image."""
    thickness = max(1, round(scale * 2))
    (tw, th), base = cv2.getTextSize(text, _FONT, scale, thickness)
    y = org[1] - (th + base + 4) if above and org[1] >= th + base + 4 else org[1]
    x = int(min(max(org[0], 0), max(img.shape[1] - tw - 4, 0)))
    y = int(min(max(y, 0), max(img.shape[0] - th - base - 4, 0)))
    cv2.rectangle(img, (x, y), (x + tw + 4, y + th + base + 4), bg, -1)
    cv2.putText(img, text, (x + 2, y + th + 2), _FONT, scale, fg, thickness, cv2.LINE_AA)


def _centre(bbox) -> tuple[int, int]:
    return (round((bbox[0] + bbox[2]) / 2), round((bbox[1] + bbox[3]) / 2))


def _on_edges(scene: relgraph.Scene, plan: Any) -> list[tuple[str, str]]:
    """(u, v) pairs "u on v": the plan's resolved ones, else each pair's most likely reading."""
    if plan is not None:
        return [tuple(edge) for edge in plan.on_edges]
    matrix = scene.to_matrix()
    ids = scene.ids
    return [
        (ids[i], ids[j])
        for i in range(len(ids))
        for j in range(len(ids))
        if i != j and int(np.argmax(matrix[i, j])) == 0
    ]


def draw(
    image: ImageLike,
    scene: relgraph.Scene,
    plan: relgraph.Plan | None = None,
    *,
    max_grasps: int = 1,
) -> np.ndarray:
    """Annotate ``image`` with ``scene``: boxes, labels, grasps, relations and pick order.

    Each object gets a colour, its box and a label "id score"; its best ``max_grasps`` grasp
    rectangles are drawn with the gripper plates thick. A gold arrow runs from each object to
    the one it rests on ("a on b": a -> b): the plan's resolved relations when ``plan`` is
    given, else each pair's most likely reading. With a plan, each object to pick carries its
    step number in a circle and the target is outlined in red.

    Parameters
    ----------
    image : str, os.PathLike or numpy.ndarray
        The image the scene was detected in, as :func:`relgraph_vision.detect` accepts it.
        It is not modified.
    scene : relgraph.Scene
        Boxes in ``image``'s pixels; objects without a box are listed nowhere on the picture.
    plan : relgraph.Plan, optional
        A plan over ``scene`` (``relgraph.plan(scene, target=...)``).
    max_grasps : int, default 1
        Grasps drawn per object (the best ones; objects list them best first).

    Returns
    -------
    numpy.ndarray
        uint8 RGB, the same height and width as ``image``.

    Examples
    --------
    >>> scene = relgraph.Scene.from_matrix(
    ...     ["box", "tape"], np.array([[[0, 0, 1], [0.9, 0.05, 0.05]],
    ...                                [[0.05, 0.9, 0.05], [0, 0, 1]]]),
    ...     ids=["box-0", "tape-0"], boxes=[(10, 10, 60, 50), (30, 30, 90, 70)])
    >>> picture = draw(np.zeros((80, 100, 3), np.uint8), scene, relgraph.plan(scene, "tape-0"))
    >>> picture.shape, picture.dtype, bool(picture.any())
    ((80, 100, 3), dtype('uint8'), True)
    """
    canvas = load_image(image).copy()
    height, width = canvas.shape[:2]
    scale = float(np.clip(max(height, width) / 800, 0.35, 2.0))
    line = max(1, round(2 * scale))
    objects = list(scene.objects)
    colours = dict(zip((o.id for o in objects), _palette(len(objects)), strict=True))
    boxes = {o.id: o.bbox for o in objects if o.bbox is not None}

    for obj in objects:
        colour = colours[obj.id]
        if obj.id in boxes:
            x1, y1, x2, y2 = (round(c) for c in boxes[obj.id])
            is_target = plan is not None and obj.id == plan.target
            if is_target:
                cv2.rectangle(canvas, (x1, y1), (x2, y2), _TARGET, line * 3, cv2.LINE_AA)
            cv2.rectangle(canvas, (x1, y1), (x2, y2), colour, line, cv2.LINE_AA)
        for grasp in obj.grasps[: max(0, max_grasps)]:
            corners = np.round(grasp_corners(grasp.x, grasp.y, grasp.w, grasp.h, grasp.theta))
            p = [tuple(int(v) for v in corner) for corner in corners]
            cv2.line(canvas, p[0], p[1], colour, line, cv2.LINE_AA)
            cv2.line(canvas, p[2], p[3], colour, line, cv2.LINE_AA)
            cv2.line(canvas, p[1], p[2], _WHITE, line * 2, cv2.LINE_AA)  # the gripper plates
            cv2.line(canvas, p[3], p[0], _WHITE, line * 2, cv2.LINE_AA)

    for u, v in _on_edges(scene, plan):
        if u in boxes and v in boxes:
            start, end = _centre(boxes[u]), _centre(boxes[v])
            cv2.arrowedLine(canvas, start, end, _BLACK, line + 2, cv2.LINE_AA, tipLength=0.15)
            cv2.arrowedLine(canvas, start, end, _ARROW, line, cv2.LINE_AA, tipLength=0.15)

    for obj in objects:
        if obj.id in boxes:
            x1, y1 = round(boxes[obj.id][0]), round(boxes[obj.id][1])
            label = f"{obj.id} {obj.score:.2f}"
            _text(
                canvas,
                label,
                (x1, y1),
                0.5 * scale + 0.1,
                _BLACK,
                colours[obj.id],
                above=True,
            )

    if plan is not None:
        radius = max(7, round(12 * scale))
        for number, step in enumerate(plan.steps, 1):
            if step.object_id not in boxes:
                continue
            _, y1, x2, _ = (round(c) for c in boxes[step.object_id])
            cx = int(np.clip(x2 - radius, radius, width - radius))
            cy = int(np.clip(y1 + radius, radius, height - radius))
            fill = _TARGET if step.object_id == plan.target else _WHITE
            cv2.circle(canvas, (cx, cy), radius, fill, -1, cv2.LINE_AA)
            cv2.circle(canvas, (cx, cy), radius, _BLACK, 1, cv2.LINE_AA)
            text = str(number)
            fs = radius / 16
            (tw, th), _ = cv2.getTextSize(text, _FONT, fs, 1)
            cv2.putText(
                canvas,
                text,
                (cx - tw // 2, cy + th // 2),
                _FONT,
                fs,
                _BLACK,
                1 + (radius > 12),
                cv2.LINE_AA,
            )
    return canvas


def _tree_layers(graph: nx.DiGraph, scene: relgraph.Scene) -> list[list[str]]:
    """Rows of the tree, top first: objects nothing rests on, then what they rest on, ...

    Within a row, objects are ordered by the mean position of the ones above them that rest on
    them (one barycentre sweep), which removes most edge crossings in piles this small.
    """
    if nx.is_directed_acyclic_graph(graph):
        rows = [list(row) for row in nx.topological_generations(graph)]
    else:  # a plan always resolves cycles; an unresolved scene goes through the core
        rows = [list(row) for row in relgraph.layers(scene)]
    order = {node: i for i, node in enumerate(scene.ids)}
    rows = [sorted(row, key=order.get) for row in rows]
    for above, row in zip(rows, rows[1:], strict=False):
        x = {node: i for i, node in enumerate(above)}

        def barycentre(node: str, x=x) -> float:
            ups = [x[u] for u in graph.predecessors(node) if u in x]
            return sum(ups) / len(ups) if ups else float("inf")

        row.sort(key=lambda node: (barycentre(node), order[node]))
    return rows


def draw_tree(scene_or_plan: relgraph.Scene | relgraph.Plan) -> np.ndarray:
    """Draw the manipulation relationship tree of a scene (or plan) as an RGB image.

    One node per object, in rows: the top row holds the objects nothing rests on, and an
    arrow "on" runs from each object down to the one it rests on. For a plan, nodes show
    their pick step ("#1", ...) and the target is outlined in red; a scene is first planned
    with ``relgraph.plan(scene)`` so its relations are the resolved, consistent ones. Arrows
    implied by others ("a on c" when "a on b" and "b on c") are left out, as in a Hasse diagram;
    :func:`draw` shows every relation.

    Parameters
    ----------
    scene_or_plan : relgraph.Scene or relgraph.Plan

    Returns
    -------
    numpy.ndarray
        uint8 RGB on a white background, sized to fit the tree.

    Examples
    --------
    >>> scene = relgraph.Scene.from_matrix(
    ...     ["box", "tape"], np.array([[[0, 0, 1], [0.9, 0.05, 0.05]],
    ...                                [[0.05, 0.9, 0.05], [0, 0, 1]]]), ids=["box-0", "tape-0"])
    >>> picture = draw_tree(scene)
    >>> picture.dtype, picture.ndim, bool((picture < 255).any())
    (dtype('uint8'), 3, True)
    """
    if isinstance(scene_or_plan, relgraph.Scene):
        plan = relgraph.plan(scene_or_plan)
        show_steps = False
    elif hasattr(scene_or_plan, "on_edges") and hasattr(scene_or_plan, "scene"):
        plan = scene_or_plan
        show_steps = True
    else:
        raise TypeError(
            f"draw_tree takes a relgraph.Scene or relgraph.Plan; got {type(scene_or_plan).__name__}"
        )
    scene = plan.scene
    graph = plan.to_networkx()
    steps = {step.object_id: n for n, step in enumerate(plan.steps, 1)} if show_steps else {}
    rows = _tree_layers(graph, scene)
    if nx.is_directed_acyclic_graph(graph):
        # "a on b on c" already says a is above c: an a -> c arrow would only add clutter
        graph = nx.transitive_reduction(graph)

    scale, thickness = 0.55, 1
    pad, gap_x, gap_y, node_h = 16, 24, 56, 46
    labels = {}
    for obj in scene.objects:
        second = "" if obj.id.startswith(obj.label) else obj.label
        if obj.id in steps:
            second = f"#{steps[obj.id]}  {second}".rstrip()
        labels[obj.id] = (obj.id, second)
    text_w = max(
        (
            cv2.getTextSize(t, _FONT, scale, thickness)[0][0]
            for pair in labels.values()
            for t in pair
        ),
        default=40,
    )
    node_w = text_w + 20
    columns = max((len(row) for row in rows), default=0)
    title = "manipulation relationship tree" + (
        f" (target {plan.target})" if getattr(plan, "target", None) else ""
    )
    title_w = cv2.getTextSize(title, _FONT, scale, thickness)[0][0]
    bow_step = 22
    row_of = {node: r for r, row in enumerate(rows) for node in row}
    spans = [row_of[v] - row_of[u] for u, v in graph.edges]
    long_count = sum(1 for s in spans if s != 1)
    bulge = bow_step * (
        min(max((abs(s) for s in spans if s != 1), default=0), 3) + min(long_count, 4)
    )
    width = max(
        columns * node_w + (columns - 1) * gap_x + 2 * pad + 2 * bulge, title_w + 2 * pad, 160
    )
    height = 2 * pad + 24 + max(len(rows), 1) * node_h + max(len(rows) - 1, 0) * gap_y
    canvas = np.full((height, width, 3), 255, np.uint8)
    cv2.putText(canvas, title, (pad, pad + 12), _FONT, scale, _BLACK, thickness, cv2.LINE_AA)
    if not rows:
        cv2.putText(canvas, "(no objects)", (pad, pad + 50), _FONT, scale, _BLACK, 1, cv2.LINE_AA)
        return canvas

    position: dict[str, tuple[int, int]] = {}  # top-left corner of each node
    for r, row in enumerate(rows):
        row_w = len(row) * node_w + (len(row) - 1) * gap_x
        x0 = (width - row_w) // 2
        for c, node in enumerate(row):
            position[node] = (x0 + c * (node_w + gap_x), pad + 24 + r * (node_h + gap_y))

    grey = (90, 90, 90)
    long_edges = 0
    for u, v in graph.edges:
        (ux, uy), (vx, vy) = position[u], position[v]
        span = row_of[v] - row_of[u]
        if span == 1:
            start, end = (ux + node_w // 2, uy + node_h), (vx + node_w // 2, vy)
            cv2.arrowedLine(canvas, start, end, grey, 2, cv2.LINE_AA, tipLength=0.12)
            label_at = ((start[0] + end[0]) // 2 + 4, (start[1] + end[1]) // 2)
        else:
            # A straight line would run through the rows between; bow out to the right instead
            start, end = (
                np.array([ux + node_w, uy + node_h // 2]),
                np.array([vx + node_w, vy + node_h // 2]),
            )
            bow = np.array(
                [
                    max(ux, vx) + node_w + bow_step * (max(1, min(abs(span), 3)) + long_edges % 4),
                    (uy + vy) / 2,
                ]
            )
            long_edges += 1  # the next few long edges bow wider, so they overlap less
            t = np.linspace(0.0, 1.0, 24)[:, None]
            curve = (
                ((1 - t) ** 2 * start + 2 * (1 - t) * t * bow + t**2 * end).round().astype(np.int32)
            )
            cv2.polylines(canvas, [curve[:-1]], False, grey, 2, cv2.LINE_AA)
            tip = tuple(int(c) for c in curve[-1])
            cv2.arrowedLine(
                canvas, tuple(int(c) for c in curve[-4]), tip, grey, 2, cv2.LINE_AA, tipLength=0.6
            )
            label_at = (int(curve[12][0]) + 4, int(curve[12][1]))
        cv2.putText(canvas, "on", label_at, _FONT, 0.45, grey, 1, cv2.LINE_AA)

    colours = dict(zip(scene.ids, _palette(len(scene.ids)), strict=True))
    for node, (x, y) in position.items():
        fill = tuple(int(255 - (255 - c) * 0.35) for c in colours[node])  # pale tint
        cv2.rectangle(canvas, (x, y), (x + node_w, y + node_h), fill, -1)
        is_target = node == getattr(plan, "target", None)
        border, bw = (_TARGET, 3) if is_target else (_BLACK, 1)
        cv2.rectangle(canvas, (x, y), (x + node_w, y + node_h), border, bw, cv2.LINE_AA)
        first, second = labels[node]
        cv2.putText(canvas, first, (x + 10, y + 19), _FONT, scale, _BLACK, thickness, cv2.LINE_AA)
        cv2.putText(
            canvas, second, (x + 10, y + 39), _FONT, scale, (70, 70, 70), thickness, cv2.LINE_AA
        )
    return canvas
