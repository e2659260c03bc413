"""Options shared by several ``relgraph-vision`` subcommands, their checks, and ``UsageError``.

Each ``add_*`` adds one option with the same name, default and help wherever it appears; each
``check_*`` refuses a bad value before anything slow starts, in one line naming the option.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = [
    "UsageError",
    "add_min_success_option",
    "add_model_options",
    "add_policy_option",
    "add_sensor_option",
    "add_world_option",
    "check_data_sensor",
    "check_folder_option",
    "check_min_success",
    "check_model",
    "check_score_threshold",
    "check_seed",
    "check_sensor",
    "check_target",
    "check_world",
]


class UsageError(ValueError):
    """Bad command-line input; ``main`` prints it as one line and returns 2.

    Examples
    --------
    >>> isinstance(UsageError("no such file 'x.png'"), ValueError)
    True
    """


def add_model_options(parser: argparse.ArgumentParser, *, per_policy: bool = False) -> None:
    """``--model`` and ``--score-threshold``, shared by the subcommands that run detection.

    With ``per_policy`` the threshold's default is None: each policy's own (0.5; 0.05 for
    ``careful``).

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> add_model_options(parser)
    >>> args = parser.parse_args(["--score-threshold", "0.3"])
    >>> args.model, args.score_threshold
    (None, 0.3)
    """
    parser.add_argument(
        "--model", metavar="PATH", help="model file from save_model (default: the shipped model)"
    )
    parser.add_argument(
        "--score-threshold",
        type=float,
        default=None if per_policy else 0.5,
        metavar="P",
        help="minimum detection score (default 0.5"
        + ("; 0.05 for --policy careful)" if per_policy else ")"),
    )


def add_sensor_option(parser: argparse.ArgumentParser, *, default: str) -> None:
    """``--sensor rgb|rgbd``: run with the colour image alone or with depth; ``default`` says
    which when it is not given (checked by :func:`check_sensor`).

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> add_sensor_option(parser, default="rgbd with --depth, else rgb")
    >>> parser.parse_args([]).sensor, parser.parse_args(["--sensor", "rgb"]).sensor
    (None, 'rgb')
    """
    parser.add_argument(
        "--sensor",
        choices=("rgb", "rgbd"),
        help=f"colour image alone (rgb) or with depth (rgbd); default: {default}",
    )


def check_sensor(args: argparse.Namespace, *, has_depth: bool, needs: str) -> str:
    """The sensor to run with: ``--sensor``, or by default rgbd when ``has_depth`` (the input
    has depth a model can use), else rgb. ``--sensor rgbd`` without depth is refused with
    ``needs`` saying what would give it.

    Examples
    --------
    >>> check_sensor(argparse.Namespace(sensor=None), has_depth=True, needs="--depth")
    'rgbd'
    >>> check_sensor(argparse.Namespace(sensor="rgbd"), has_depth=False, needs="--depth PNG")
    Traceback (most recent call last):
    ...
    relgraph_vision.commands._options.UsageError: --sensor rgbd needs depth: --depth PNG
    """
    if args.sensor is None:
        return "rgbd" if has_depth else "rgb"
    if args.sensor == "rgbd" and not has_depth:
        raise UsageError(f"--sensor rgbd needs depth: {needs}")
    return args.sensor


def check_data_sensor(args: argparse.Namespace, dataset: Any) -> str:
    """:func:`check_sensor` for a dataset (``--data``): it has depth when its first image has
    (a dataset without ``load_depth`` has none).

    Examples
    --------
    >>> class NoDepth:
    ...     def __len__(self): return 1
    ...     def load_depth(self, i): return None
    >>> check_data_sensor(argparse.Namespace(sensor=None, data="d"), NoDepth())
    'rgb'
    """
    load = getattr(dataset, "load_depth", None)
    has = load is not None and len(dataset) > 0 and load(0) is not None
    return check_sensor(args, has_depth=has, needs=f"--data {args.data} has no depth/ folder")


def add_world_option(parser: argparse.ArgumentParser, *, default: str, help: str) -> None:
    """``--world``, one of :data:`relgraph_vision.sim.WORLDS`."""
    from relgraph_vision.sim import WORLDS

    parser.add_argument("--world", choices=WORLDS, default=default, help=help)


def add_policy_option(parser: argparse.ArgumentParser) -> None:
    """``--policy``, one of :data:`relgraph_vision.sim.POLICIES` (default closed)."""
    from relgraph_vision.sim import POLICIES

    parser.add_argument(
        "--policy", choices=POLICIES, default="closed", help="who picks (default closed)"
    )


def add_min_success_option(parser: argparse.ArgumentParser, *, help: str) -> None:
    """``--min-success P``, the plans' success floor (default none)."""
    parser.add_argument("--min-success", type=float, metavar="P", help=help)


def check_model(args: argparse.Namespace) -> None:
    """``--model`` names a file (or is left out: the shipped model)."""
    if args.model is not None and not Path(args.model).is_file():
        raise UsageError(f"--model {args.model}: no such file")


def check_folder_option(value: str | Path, option: str = "--out") -> Path:
    """An output folder option: not empty (``""`` would mean the current folder), not a file,
    and not under a file; returned as a Path.

    Examples
    --------
    >>> check_folder_option("")
    Traceback (most recent call last):
    ...
    relgraph_vision.commands._options.UsageError: --out: empty path
    """
    text = str(value)
    if not text:
        raise UsageError(f"{option}: empty path")
    folder = Path(text)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{option} {text}: exists and is not a folder")
    parent = folder.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise UsageError(f"{option} {text}: '{parent}' is not a folder")
    return folder


def check_score_threshold(args: argparse.Namespace) -> None:
    """``--score-threshold`` is in [0, 1].

    Examples
    --------
    >>> check_score_threshold(argparse.Namespace(score_threshold=2.0))
    Traceback (most recent call last):
    ...
    relgraph_vision.commands._options.UsageError: --score-threshold 2.0: must be in [0, 1]
    """
    if args.score_threshold is not None and not 0.0 <= args.score_threshold <= 1.0:
        raise UsageError(f"--score-threshold {args.score_threshold}: must be in [0, 1]")


def check_seed(args: argparse.Namespace) -> None:
    """``--seed`` is 0 or more."""
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: must be 0 or more")


def check_min_success(args: argparse.Namespace) -> None:
    """``--min-success``, when given, is in [0, 1]."""
    if args.min_success is not None and not 0.0 <= args.min_success <= 1.0:
        raise UsageError(f"--min-success {args.min_success}: must be in [0, 1]")


def check_target(args: argparse.Namespace) -> None:
    """``--target``, when given, is a class the synthetic generator draws.

    Examples
    --------
    >>> check_target(argparse.Namespace(target="tape"))
    >>> check_target(argparse.Namespace(target="sofa"))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    relgraph_vision.commands._options.UsageError: --target 'sofa': not drawn by the synthetic generator; choose one of ...
    """
    from relgraph_vision.datasets import SYNTHETIC_CLASSES

    if args.target is not None and args.target not in SYNTHETIC_CLASSES:
        raise UsageError(
            f"--target {args.target!r}: not drawn by the synthetic generator; choose one of "
            + ", ".join(sorted(SYNTHETIC_CLASSES))
        )


def check_world(args: argparse.Namespace, hint: str = "") -> None:
    """``--world`` can be built here (the physics world needs pybullet); ``hint`` ends the line."""
    # The world table lives with the worlds; it says what a world needs to be built.
    from relgraph_vision.sim.episodes import world_factory

    try:
        world_factory(args.world)
    except ImportError as err:
        raise UsageError(f"--world {args.world}: {err}{hint}") from err
