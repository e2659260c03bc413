"""``relgraph-vision detect``: an image in; its scene (or, with ``--target``, the plan) as text or JSON.

``--out`` writes the annotated image and ``--tree`` the relationship tree.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import relgraph
from relgraph_vision.commands._options import (
    UsageError,
    add_model_options,
    add_sensor_option,
    check_sensor,
)
from relgraph_vision.images import write_rgb

__all__ = ["configure_detect", "run_detect"]


def configure_detect(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``relgraph-vision detect`` to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_detect(parser)
    >>> parser.parse_args(["pile.png", "--target", "tape"]).target
    'tape'
    """
    parser.add_argument("image", metavar="IMAGE", help="image file (PNG, JPEG, ...)")
    parser.add_argument(
        "--target", metavar="LABEL", help="plan a safe pick order to this object (label or id)"
    )
    parser.add_argument("--out", metavar="PNG", help="write the annotated image here")
    parser.add_argument("--tree", metavar="PNG", help="write the relationship tree image here")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument(
        "--depth",
        metavar="PNG",
        help="depth aligned with IMAGE: a 16-bit PNG of millimetres, 0 = no reading",
    )
    add_sensor_option(parser, default="rgbd with --depth, else rgb")
    add_model_options(parser)
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")


def run_detect(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision detect`` with parsed ``args``; return the exit status.

    Prints the scene (or with ``--target`` the plan) as text or ``--json``; ``--out`` writes
    the annotated image, ``--tree`` the relationship tree.
    """
    from relgraph_vision.api import check_image_output, detect, load_image, scene_text

    image = load_image(args.image)
    sensor = check_sensor(args, has_depth=args.depth is not None, needs="give --depth PNG")
    if sensor == "rgb" and args.depth is not None:
        raise UsageError("--sensor rgb runs without depth: drop --depth or use --sensor rgbd")
    depth = None
    if sensor == "rgbd":
        from relgraph_vision.images import check_depth, load_depth

        try:
            depth = check_depth(load_depth(args.depth), image.shape)
        except (ValueError, OSError) as err:
            raise UsageError(f"--depth {args.depth}: {err}") from err
    for option in ("out", "tree"):  # fail before the slow part, not after it
        if getattr(args, option) is not None:
            check_image_output(getattr(args, option), f"--{option}")
    if args.out is not None and args.out == args.tree:
        raise UsageError("--out and --tree name the same file")
    from relgraph_vision.device import check_device
    from relgraph_vision.io import load_model  # imports torch: only once the input is good

    device = check_device(args.device, what="--device")
    model = load_model(args.model, device=device)
    scene = detect(image, model, depth=depth, score_threshold=args.score_threshold)
    plan = relgraph.plan(scene, target=args.target) if args.target is not None else None

    if args.json:
        payload: dict[str, Any] = {"scene": json.loads(scene.model_dump_json())}
        if plan is not None:
            # The Plan's own JSON, less the scene printed just above it.
            payload["plan"] = json.loads(plan.model_dump_json(exclude={"scene"}))
        print(json.dumps(payload, indent=2))
    else:
        print(scene_text(scene))
        if plan is not None:
            print(relgraph.format_plan(plan), end="")

    if args.out is not None or args.tree is not None:
        from relgraph_vision.draw import draw, draw_tree

        for option, picture in (
            ("out", lambda: draw(image, scene, plan)),
            ("tree", lambda: draw_tree(plan if plan is not None else scene)),
        ):
            path = getattr(args, option)
            if path is None:
                continue
            write_rgb(path, picture(), f"--{option} {path}")
            print(f"wrote {path}", file=sys.stderr if args.json else sys.stdout)
    return 0
