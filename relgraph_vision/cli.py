"""The ``relgraph-vision`` command line: detect, synth, train, eval, demo, ablation, task, calibrate.

Each subcommand lives in its own module of ``relgraph_vision.commands``; this file only dispatches
to it, importing lazily.

Every subcommand ``NAME`` is defined in its module by two functions,
``configure_NAME(parser: argparse.ArgumentParser)`` and ``run_NAME(args) -> int``. Only the
module of the subcommand being run is imported, so ``relgraph-vision --help`` is fast and a
subcommand whose module is missing or broken cannot break the others. Bad input (a
:class:`UsageError`, ``ValueError``, ``OSError``, ``LookupError`` or ``relgraph.RelGraphError``
raised by ``run_NAME``) prints one line on stderr and exits with status 2, never a traceback;
a target that is not in the scene (``relgraph.TargetNotFoundError``) exits with 1, as in ``relgraph plan``.
Any other exception is a bug: one line saying so and exit status 70 (``--debug`` or
``RELGRAPH_DEBUG=1`` prints the traceback), for every subcommand, present and future.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from relgraph.cli import OneLineParser, add_debug_option, run_command
from relgraph_vision.commands import UsageError

__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]

PROG = "relgraph-vision"

# Subcommand -> (module defining configure_NAME / run_NAME, one-line help). ``UsageError``
# (bad command-line input, a ValueError) is public here as in ``relgraph_vision.commands``.
COMMANDS: dict[str, tuple[str, str]] = {
    "detect": (
        "relgraph_vision.commands.detect",
        "detect objects, grasps and relations in an image; optionally plan to a target",
    ),
    "synth": ("relgraph_vision.commands.synth", "generate a synthetic VMRD-format dataset"),
    "train": ("relgraph_vision.commands.train", "train the network (two stages)"),
    "eval": ("relgraph_vision.commands.eval", "evaluate a model on a dataset"),
    "demo": (
        "relgraph_vision.commands.demo",
        "detect and plan on a synthetic scene, write the pictures",
    ),
    "ablation": ("relgraph_vision.commands.train", "train and evaluate the paper's ablation table"),
    "train-pair": (
        "relgraph_vision.commands.train_pair",
        "train a model's pair network alone on ground-truth pair crops",
    ),
    "task": (
        "relgraph_vision.commands.task",
        "run task episodes in a simulated world: retrieve a covered target, count collapses",
    ),
    "calibrate": (
        "relgraph_vision.commands.calibrate",
        "fit the relation temperature on held-out ground truth; report ECE and accuracy",
    ),
    "relate": (
        "relgraph_vision.commands.relate",
        "relations and grasps for boxes another detector found; prints the Scene JSON",
    ),
    "export": (
        "relgraph_vision.commands.export",
        "write the whole network as ONNX, to run without PyTorch",
    ),
}


class _Unavailable(Exception):
    """The module of a subcommand cannot be imported or lacks its two functions."""


def _load(command: str, function: str):
    """Return ``function`` (e.g. ``run_detect``) from the module that owns ``command``."""
    module_name = COMMANDS[command][0]
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise _Unavailable(
            f"subcommand '{command}' is not available: cannot import {module_name} ({err})"
        ) from err
    name = f"{function}_{command.replace('-', '_')}"  # train-pair -> run_train_pair
    try:
        return getattr(module, name)
    except AttributeError as err:
        raise _Unavailable(
            f"subcommand '{command}' is not available: {module_name} defines no {name}()"
        ) from err


def _selected(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv``: its first token that is not an option."""
    for token in argv:
        if not token.startswith("-"):
            return token if token in COMMANDS else None
    return None


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("relgraph")
    except PackageNotFoundError:  # running from a checkout that was never installed
        return "unknown"


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; only ``command``'s own arguments are configured (imported).

    Parameters
    ----------
    command : str or None
        The subcommand whose module is imported to add its arguments; the others only appear
        in the help listing.

    Returns
    -------
    argparse.ArgumentParser

    Raises
    ------
    _Unavailable
        If ``command``'s module cannot be imported.

    Examples
    --------
    >>> parser = build_parser()
    >>> sorted(parser._subparsers._group_actions[0].choices) == sorted(COMMANDS)
    True
    """
    parser = OneLineParser(
        prog=PROG,
        description="Perception for manipulation relationship reasoning: image -> relgraph.Scene.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {_version()}")
    add_debug_option(parser, top=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name, (_, help_text) in COMMANDS.items():
        child = sub.add_parser(
            name, help=help_text, description=help_text[:1].upper() + help_text[1:] + "."
        )
        add_debug_option(child, top=False)
        if name == command:
            _load(name, "configure")(child)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``relgraph-vision`` with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after the program name.

    Returns
    -------
    int
        0 on success, 1 for a target not found, 2 on bad input (one line on stderr), 70 for an
        unexpected error (a bug; one line, or the traceback with ``--debug``), 130 when
        interrupted, or what the subcommand returns.

    Examples
    --------
    >>> main(["no-such-command"])
    2
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _selected(argv)

    from relgraph import RelGraphError

    def run(args: argparse.Namespace) -> int | None:
        if args.command is None:
            raise UsageError(f"missing COMMAND, one of {', '.join(COMMANDS)} (try '{PROG} --help')")
        return _load(args.command, "run")(args)

    def where(args: argparse.Namespace) -> str:
        return PROG if args.command is None else f"{PROG} {args.command}"

    return run_command(
        PROG,
        lambda: build_parser(command),
        argv,
        run=run,
        usage_errors=(UsageError, ValueError, OSError, LookupError, RelGraphError, _Unavailable),
        where=where,
    )
