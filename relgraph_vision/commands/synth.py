"""``relgraph-vision synth``: write a synthetic dataset in the VMRD layout (flat or PyBullet piles).

The options are :func:`relgraph_vision.sim.generate_dataset`'s arguments.
"""

from __future__ import annotations

import argparse
import json

from relgraph_vision.commands._options import UsageError, add_world_option, check_folder_option

__all__ = ["configure_synth", "run_synth"]


def configure_synth(parser: argparse.ArgumentParser) -> None:
    """Add the ``relgraph-vision synth`` options to ``parser``."""
    parser.add_argument("--out", required=True, help="dataset folder to write")
    parser.add_argument("--n", type=int, default=2000, help="number of scenes (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument("--size", type=int, default=320, help="image side in pixels (default 320)")
    parser.add_argument(
        "--test-fraction",
        type=float,
        default=0.1,
        help="share of scenes in the test split (default 0.1)",
    )
    parser.add_argument(
        "--jobs", type=int, default=1, help="worker processes (default 1; at most 4 per core)"
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="replace a synthetic dataset already in --out (never another folder's files)",
    )
    add_world_option(
        parser,
        default="flat",
        help="flat drawings (default) or PyBullet piles (needs the 'sim' extra)",
    )
    parser.add_argument(
        "--at-rest",
        action="store_true",
        help="--world physics: keep the task worlds' 3-s at-rest check of each pile (about "
        "twice the time; the scenes of PHYSICS_VERSION 1.1, which the v4 data used)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_synth(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision synth``: generate the dataset and print where it is."""
    from relgraph_vision.datasets.writer import check_dataset_folder, max_jobs
    from relgraph_vision.sim.worlds import generate_dataset

    if not 1 <= args.jobs <= max_jobs():
        raise UsageError(f"--jobs {args.jobs}: must be 1 to {max_jobs()} (4 per CPU core)")
    if args.n < 1:
        raise UsageError(f"--n {args.n}: must be at least 1")
    if args.at_rest and args.world != "physics":
        raise UsageError(f"--at-rest is an option of --world physics, not {args.world}")
    check_folder_option(args.out)
    try:
        check_dataset_folder(args.out, replace=args.force)
    except OSError as err:
        raise UsageError(f"--out {err}") from err
    options = {"at_rest": True} if args.at_rest else {}
    root = generate_dataset(
        args.world,
        args.out,
        args.n,
        args.seed,
        size=args.size,
        test_fraction=args.test_fraction,
        jobs=args.jobs,
        progress=not args.no_progress,
        replace=args.force,
        **options,
    )
    meta = json.loads((root / "synthetic.json").read_text())
    print(f"wrote {meta['n']} scenes ({meta['trainval']} trainval, {meta['test']} test) to {root}")
    return 0
