"""``relgraph-vision task``: run task episodes of one policy in a simulated world; print the table.

A covered target is retrieved from each pile; ``--json`` keeps the summary and every episode.
"""

from __future__ import annotations

import argparse
import json

from relgraph.guard import check_output_path, write_atomic
from relgraph_vision.commands._options import (
    UsageError,
    add_min_success_option,
    add_model_options,
    add_policy_option,
    add_sensor_option,
    add_world_option,
    check_min_success,
    check_model,
    check_score_threshold,
    check_seed,
    check_sensor,
    check_target,
    check_world,
)

__all__ = ["configure_task", "run_task", "world_sensor"]


def world_sensor(args: argparse.Namespace) -> str:
    """The sensor the detecting policies look with: ``--sensor``, by default the world's
    (rgbd where it has a depth camera); ``--sensor rgbd`` in a world without one is refused."""
    from relgraph_vision.sim.episodes import default_sensor, world_factory

    has_depth = default_sensor(world_factory(args.world)[1]) == "rgbd"
    return check_sensor(
        args,
        has_depth=has_depth,
        needs=f"the {args.world} world has no depth camera (use --sensor rgb)",
    )


def configure_task(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``relgraph-vision task`` to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_task(parser)
    >>> args = parser.parse_args(["--world", "flat", "--policy", "oracle", "--episodes", "3"])
    >>> args.world, args.policy, args.episodes, args.seed
    ('flat', 'oracle', 3, 0)
    """
    add_world_option(parser, default="physics", help="where to run (default physics)")
    add_policy_option(parser)
    parser.add_argument(
        "--episodes", type=int, default=100, metavar="N", help="number of piles (default 100)"
    )
    parser.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of the piles (default 0)"
    )
    parser.add_argument(
        "--target",
        metavar="LABEL",
        help="class to retrieve in every pile (default: drawn per episode from the seed)",
    )
    parser.add_argument("--json", metavar="PATH", help="write the summary and episodes here")
    add_min_success_option(parser, help="success floor for the plans, in [0, 1] (default none)")
    parser.add_argument(
        "--size", type=int, default=320, metavar="PX", help="camera image side (default 320)"
    )
    parser.add_argument(
        "--objects", type=int, metavar="N", help="objects per pile, 2 to 15 (default: the world's)"
    )
    add_model_options(parser, per_policy=True)
    add_sensor_option(
        parser, default="rgbd in the physics world, rgb in the flat world (no depth camera)"
    )
    parser.add_argument(
        "--max-looks",
        type=int,
        metavar="N",
        help="closer looks per decision of --policy careful (default 0: none; they were "
        "measured to cost success, docs/sim.md)",
    )
    parser.add_argument(
        "--existence",
        choices=("score", "none"),
        help="--policy careful: plan with each detection's score as the probability that it "
        "exists (score, the default), or every detection certain as closed does (none; "
        "detections then from 0.5 unless --score-threshold says otherwise)",
    )
    parser.add_argument(
        "--removal",
        choices=("height", "risk"),
        help="--policy careful: when no plan reaches its floor, remove the highest object over "
        "the target, read from depth (height, the default; risk without depth), or the "
        "likeliest clean removal by the relations (risk)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


#: The most closer looks per decision ``--max-looks`` takes.
MAX_LOOKS = 10


def _check_args(args: argparse.Namespace) -> None:
    """Refuse bad arguments before anything slow starts; the message names the option."""
    from relgraph_vision.datasets.synthetic import SIZE_RANGE

    if args.episodes < 1:
        raise UsageError(f"--episodes {args.episodes}: must be at least 1")
    check_seed(args)
    check_target(args)
    low, high = SIZE_RANGE
    if not low <= args.size <= high:
        raise UsageError(f"--size {args.size}: must be in [{low}, {high}]")
    if args.objects is not None and not 2 <= args.objects <= 15:
        raise UsageError(f"--objects {args.objects}: must be in [2, 15]")
    check_score_threshold(args)
    check_min_success(args)
    if args.max_looks is not None:
        if args.policy != "careful":
            raise UsageError(f"--max-looks is an option of --policy careful, not {args.policy}")
        if not 0 <= args.max_looks <= MAX_LOOKS:
            raise UsageError(f"--max-looks {args.max_looks}: must be 0 to {MAX_LOOKS}")
    for flag in ("existence", "removal"):
        if getattr(args, flag) is not None and args.policy != "careful":
            raise UsageError(f"--{flag} is an option of --policy careful, not {args.policy}")
    if args.json is not None:  # every episode would run, then the results be lost
        check_output_path(args.json, "--json")
    check_model(args)


def run_task(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision task`` with parsed ``args``: episodes, a table on stdout, ``--json``."""
    from relgraph_vision.sim import run_episodes, summary_table

    _check_args(args)
    check_world(args)
    args.sensor = world_sensor(args)
    summary = run_episodes(
        args.world,
        args.policy,
        args.episodes,
        args.seed,
        target=args.target,
        model=args.model,
        min_success=args.min_success,
        size=args.size,
        n_objects=args.objects,
        score_threshold=args.score_threshold,
        progress=not args.no_progress,
        sensor=args.sensor,
        max_looks=args.max_looks,
        existence=None if args.existence is None else args.existence == "score",
        removal=args.removal,
    )
    summary["model"] = args.model if args.policy != "oracle" else None
    print(summary_table([summary]))
    outcomes = ", ".join(f"{k} {v}" for k, v in summary["outcomes"].items())
    print(f"outcomes: {outcomes}")
    if summary["no_pile"]:
        skipped = ", ".join(map(str, summary["no_pile"]))
        print(f"no pile could be built for episodes {skipped} (not run)")
    if args.json is not None:
        write_atomic(args.json, json.dumps(summary, indent=2) + "\n", option="--json")
        print(f"wrote {args.json}")
    return 0
