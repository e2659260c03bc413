"""The ``relgraph-vision`` command line: detect, synth, train, eval, demo, ablation and task.

Each subcommand lives in its owner's module; this file only dispatches to it, importing lazily.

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
import os
import sys
from collections.abc import Sequence

from relgraph._guard import (
    DEBUG_ENV,
    EXIT_TARGET,
    EXIT_USAGE,
    OneLineParser,
    add_debug_option,
    debug_enabled,
    last_resort,
    one_line,
)

__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]

PROG = "relgraph-vision"

# Subcommand -> (module defining configure_NAME / run_NAME, one-line help).
COMMANDS: dict[str, tuple[str, str]] = {
    "detect": (
        "relgraph_vision.api",
        "detect objects, grasps and relations in an image; optionally plan to a target",
    ),
    "synth": ("relgraph_vision.datasets.synthetic", "generate a synthetic VMRD-format dataset"),
    "train": ("relgraph_vision.train", "train the network (two stages)"),
    "eval": ("relgraph_vision.evaluate", "evaluate a model on a dataset"),
    "demo": ("relgraph_vision.demo", "detect and plan on a synthetic scene, write the pictures"),
    "ablation": ("relgraph_vision.train", "train and evaluate the paper's ablation table"),
    "task": (
        "relgraph_vision.sim.episodes",
        "run task episodes in a simulated world: retrieve a covered target, count collapses",
    ),
    "calibrate": (
        "relgraph_vision.calibration",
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


class UsageError(ValueError):
    """Bad command-line input; ``main`` prints it as one line and returns 2.

    Examples
    --------
    >>> isinstance(UsageError("no such file 'x.png'"), ValueError)
    True
    """


# An ``ArgumentParser`` whose errors are one line on stderr (no usage block), exit 2.
_Parser = OneLineParser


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
    try:
        return getattr(module, f"{function}_{command}")
    except AttributeError as err:
        raise _Unavailable(
            f"subcommand '{command}' is not available: {module_name} defines no "
            f"{function}_{command}()"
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
    parser = _Parser(
        prog=PROG,
        description="Perception for manipulation relationship reasoning: image -> relgraph.Scene.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {_version()}")
    add_debug_option(parser, top=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (_, help_text) in COMMANDS.items():
        child = sub.add_parser(
            name, help=help_text, description=help_text[:1].upper() + help_text[1:] + "."
        )
        add_debug_option(child, top=False)
        if name == command:
            _load(name, "configure")(child)
    return parser


def _one_line(err: BaseException) -> str:
    return one_line(err)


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
    try:
        parser = build_parser(command)
    except _Unavailable as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as err:  # a configure_NAME that breaks is a bug too
        return last_resort(PROG, err, debug=debug_enabled("--debug" in argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help, --version and argparse errors
        return exit_.code if isinstance(exit_.code, int) else 2
    if args.command is None:
        print(
            f"{PROG}: error: missing COMMAND, one of {', '.join(COMMANDS)} (try '{PROG} --help')",
            file=sys.stderr,
        )
        return 2

    from relgraph import RelGraphError, TargetNotFoundError

    debug = debug_enabled(args.debug)
    saved_env = os.environ.get(DEBUG_ENV)
    if args.debug:  # library code (C-library warnings) reads the switch from the environment
        os.environ[DEBUG_ENV] = "1"
    try:
        run = _load(args.command, "run")
        status = run(args)
    except _Unavailable as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # output piped into e.g. `head`, which closed early
        return 0
    except TargetNotFoundError as err:  # as `relgraph plan`: a valid request with no answer
        print(f"{PROG} {args.command}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_TARGET
    except (ValueError, OSError, LookupError, RelGraphError) as err:
        if debug:
            import traceback

            traceback.print_exc()
        print(f"{PROG} {args.command}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG} {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # the last resort: whatever escaped is a bug, not bad input
        return last_resort(f"{PROG} {args.command}", err, debug=debug)
    finally:
        if args.debug:
            if saved_env is None:
                os.environ.pop(DEBUG_ENV, None)
            else:
                os.environ[DEBUG_ENV] = saved_env
    if status is not None and not isinstance(status, int):
        return last_resort(
            f"{PROG} {args.command}",
            TypeError(f"run_{args.command} returned {status!r}, not an exit status"),
            debug=False,
        )
    return 0 if status is None else int(status)
