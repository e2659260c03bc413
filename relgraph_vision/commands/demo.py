"""``relgraph-vision demo``: one task episode on a synthetic pile, told step by step, with pictures.

Writes ``episode.png`` and ``episode.gif`` in ``--out``; exit status 0 whatever the outcome.
"""

from __future__ import annotations

import argparse

from relgraph_vision.commands._options import (
    add_min_success_option,
    add_model_options,
    add_policy_option,
    add_sensor_option,
    add_world_option,
    check_min_success,
    check_model,
    check_score_threshold,
    check_seed,
    check_target,
    check_world,
)
from relgraph_vision.commands.task import world_sensor
from relgraph_vision.demo import check_output_folder, demo, demo_report

__all__ = ["configure_demo", "run_demo"]


def configure_demo(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``relgraph-vision demo`` to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_demo(parser)
    >>> args = parser.parse_args(["--seed", "3"])
    >>> args.target, args.seed, args.out, args.world, args.policy, args.min_success
    ('tape', 3, 'demo-out', 'physics', 'closed', None)
    """
    parser.add_argument(
        "--target", default="tape", metavar="LABEL", help="object to retrieve (default tape)"
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="pile seed (default 0)")
    parser.add_argument(
        "--out",
        default="demo-out",
        metavar="DIR",
        help="folder for episode.png and episode.gif (default demo-out)",
    )
    add_world_option(
        parser,
        default="physics",
        help="physics (PyBullet, the sim extra) or flat (no extra) (default physics)",
    )
    add_policy_option(parser)
    add_min_success_option(parser, help="success floor for the plans, in [0, 1] (default none)")
    add_model_options(parser, per_policy=True)
    add_sensor_option(
        parser, default="rgbd in the physics world, rgb in the flat world (no depth camera)"
    )
    parser.add_argument(
        "--force", action="store_true", help="replace the pictures of an earlier demo in --out"
    )


def _check_args(args: argparse.Namespace) -> None:
    """Refuse bad arguments before the slow model load; the message names the option."""
    check_seed(args)
    check_score_threshold(args)
    check_min_success(args)
    check_model(args)
    check_target(args)
    check_output_folder(args.out, "--out", replace=args.force)
    check_world(args, "; or run with --world flat")
    args.sensor = world_sensor(args)


def run_demo(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision demo`` with parsed ``args``: print the episode; 0 whatever its outcome."""
    _check_args(args)
    model = None
    if args.policy != "oracle":
        from relgraph_vision.io import load_model

        model = load_model(args.model)
    result = demo(
        target=args.target,
        seed=args.seed,
        out=args.out,
        model=model,
        world=args.world,
        policy=args.policy,
        min_success=args.min_success,
        score_threshold=args.score_threshold,
        sensor=args.sensor,
        replace=args.force,
    )
    for line in demo_report(result):
        print(line)
    names = {"strip": "picture strip", "gif": "animation"}
    for name, path in result.files.items():
        print(f"wrote {path} ({names[name]})")
    if "gif" not in result.files:
        print("no animation: Pillow is not installed (pip install pillow)")
    return 0
