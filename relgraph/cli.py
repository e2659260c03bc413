"""The command lines' shared plumbing, and the ``relgraph`` command line itself.

``relgraph`` plans a scene file, prints the Scene JSON Schema, exports DOT or PDDL. Bad input ends
with exit status 2 and one line on stderr naming the file and the field; an unknown target with
exit status 1 and the labels present; an unexpected exception (a bug) with status 70 and one line
saying so (``--debug`` or ``RELGRAPH_DEBUG=1`` shows its traceback); Ctrl-C with 130.

:func:`run_command` holds that exit-status contract for any command line built on argparse
(``relgraph`` and ``relgraph-vision`` both), with :class:`OneLineParser` for one-line usage
errors, :func:`add_debug_option` and :func:`last_resort`. The non-argparse helpers they use
(:class:`~relgraph.guard.InputError`, :func:`~relgraph.guard.read_json`,
:func:`~relgraph.guard.check_output_path`, ...) live in :mod:`relgraph.guard`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from typing import NoReturn

import pydantic

from relgraph._errors import RelGraphError, TargetNotFoundError
from relgraph._export import to_dot, to_pddl
from relgraph._format import format_plan
from relgraph._plan import plan
from relgraph._results import Plan
from relgraph._scene import Scene
from relgraph.guard import (
    DEBUG_ENV,
    InputError,
    check_output_path,
    debug_enabled,
    one_line,
    read_json,
    write_atomic,
)

__all__ = [
    "EXIT_BUG",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_TARGET",
    "EXIT_USAGE",
    "OneLineParser",
    "add_debug_option",
    "build_parser",
    "last_resort",
    "main",
    "run_command",
]

#: Exit statuses of both command lines (docs/cli.md has the table).
EXIT_OK = 0
EXIT_TARGET = 1
EXIT_USAGE = 2
#: An unexpected exception: a bug (``EX_SOFTWARE`` of BSD ``sysexits.h``).
EXIT_BUG = 70
#: Interrupted by Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130


# -- plumbing shared by the command lines ---------------------------------------------------
class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line on stderr (no usage block), exit 2.

    Examples
    --------
    >>> import contextlib, io
    >>> parser = OneLineParser(prog="tool")
    >>> with contextlib.redirect_stderr(io.StringIO()) as err:
    ...     try:
    ...         parser.parse_args(["--nope"])
    ...     except SystemExit as stop:
    ...         print(stop.code)
    2
    >>> err.getvalue()
    "tool: error: unrecognized arguments: --nope (try 'tool --help')\\n"
    """

    def error(self, message: str) -> NoReturn:
        self.exit(
            EXIT_USAGE, f"{self.prog}: error: {one_line(message)} (try '{self.prog} --help')\n"
        )


def add_debug_option(parser: argparse.ArgumentParser, *, top: bool = True) -> None:
    """Add ``--debug`` (tracebacks of internal errors, C-library warnings) to ``parser``.

    Add it to the top parser with ``top=True`` and to every subparser with ``top=False``, so
    it works before and after the subcommand: a subparser's own default would otherwise
    reset a ``--debug`` given before it to False.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> add_debug_option(parser)
    >>> sub = parser.add_subparsers(dest="command").add_parser("plan")
    >>> add_debug_option(sub, top=False)
    >>> parser.parse_args(["--debug", "plan"]).debug, parser.parse_args(["plan", "--debug"]).debug
    (True, True)
    """
    parser.add_argument(
        "--debug",
        action="store_true",
        default=False if top else argparse.SUPPRESS,
        help=f"print the traceback of an internal error, and C-library warnings (also: {DEBUG_ENV}=1)",
    )


def last_resort(prog: str, err: BaseException, *, debug: bool = False) -> int:
    """Report an unexpected exception and return :data:`EXIT_BUG`.

    Without ``debug`` this prints one line on stderr saying it is a bug and how to see the
    traceback; with it, the traceback itself. Call it from an ``except Exception`` block.

    Examples
    --------
    >>> import contextlib, io
    >>> with contextlib.redirect_stderr(io.StringIO()) as err:
    ...     status = last_resort("relgraph", KeyError("x"))
    >>> status, err.getvalue().count("\\n")
    (70, 1)
    """
    if debug:
        traceback.print_exception(type(err), err, err.__traceback__, file=sys.stderr)
        print(f"{prog}: internal error (a bug), exit status {EXIT_BUG}", file=sys.stderr)
    else:
        print(
            f"{prog}: internal error (a bug): {type(err).__name__}: {one_line(err)[:300]}; "
            f"rerun with --debug (or {DEBUG_ENV}=1) for the traceback and please report it",
            file=sys.stderr,
        )
    return EXIT_BUG


def run_command(
    prog: str,
    build_parser: Callable[[], argparse.ArgumentParser],
    argv: Sequence[str] | None = None,
    *,
    run: Callable[[argparse.Namespace], int | None] | None = None,
    usage_errors: tuple[type[BaseException], ...] = (InputError,),
    where: Callable[[argparse.Namespace], str] | None = None,
) -> int:
    """Parse ``argv`` and run the command it names; return the exit status, never raise.

    The exit-status contract of both command lines (docs/cli.md), in one place:

    ======  =================================================================================
    status  when (what stderr gets)
    ======  =================================================================================
    0       success, ``--help``, ``--version``; a closed output pipe (``... | head``): nothing
    1       :class:`~relgraph.TargetNotFoundError`: ``WHERE: error: MESSAGE``
    2       argparse usage errors (:class:`OneLineParser`'s one line) and ``usage_errors``:
            ``WHERE: error: MESSAGE``, after the traceback with ``--debug``
    70      any other exception (a bug), also from ``build_parser``: :func:`last_resort`'s line
    130     Ctrl-C, while the parser is built (a subcommand's module loading), parsing or
            running: ``WHERE: interrupted``
    ======  =================================================================================

    MESSAGE is the exception's text as one line (:func:`~relgraph.guard.one_line`); WHERE is
    ``prog`` until the arguments are parsed, then ``where(args)``. While ``run`` runs with
    ``--debug`` given, ``RELGRAPH_DEBUG`` is set to ``1`` so that library code sees the switch
    (:func:`~relgraph.guard.debug_enabled`); its old value is restored afterwards.

    Parameters
    ----------
    prog : str
        The program's name, the start of every message.
    build_parser : callable
        Returns the parser; called once, inside the guard, so that an import it does (a lazily
        loaded subcommand) is covered too. A ``--debug`` option (:func:`add_debug_option`)
        becomes ``args.debug``.
    argv : sequence of str, optional
        The arguments after the program name (default ``sys.argv[1:]``).
    run : callable, optional
        ``run(args) -> int | None`` runs the parsed command; None means 0. Default: the
        ``run`` attribute of the parsed arguments (``parser.set_defaults(run=...)``).
    usage_errors : tuple of exception types, default ``(InputError,)``
        The exceptions that mean bad input (exit 2), besides argparse's own.
    where : callable, optional
        ``where(args) -> str``: the start of the messages once the arguments are parsed
        (``"relgraph-vision detect"``). Default: ``prog``.

    Returns
    -------
    int
        The exit status.

    Examples
    --------
    A command line of one subcommand, ``greet``, refusing an empty name:

    >>> import contextlib, io
    >>> def greet(args):
    ...     if not args.name:
    ...         raise InputError("--name: empty")
    ...     print(f"hello {args.name}")
    >>> def parser():
    ...     top = OneLineParser(prog="hello")
    ...     add_debug_option(top)
    ...     sub = top.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    ...     child = sub.add_parser("greet")
    ...     child.add_argument("--name", default="world")
    ...     add_debug_option(child, top=False)
    ...     child.set_defaults(run=greet)
    ...     return top
    >>> def where(args):
    ...     return f"hello {args.command}"
    >>> run_command("hello", parser, ["greet"], where=where)
    hello world
    0
    >>> with contextlib.redirect_stderr(io.StringIO()) as err:
    ...     status = run_command("hello", parser, ["greet", "--name", ""], where=where)
    >>> status, err.getvalue()
    (2, 'hello greet: error: --name: empty\\n')
    >>> with contextlib.redirect_stderr(io.StringIO()) as err:
    ...     status = run_command("hello", parser, ["wave"])
    >>> status, err.getvalue().count("\\n")
    (2, 1)
    """
    arguments = list(sys.argv[1:] if argv is None else argv)
    debug = debug_enabled("--debug" in arguments)
    try:
        args = build_parser().parse_args(arguments)
    except SystemExit as stop:  # --help, --version, and argparse's errors (already printed)
        return _exit_status(stop.code)
    except KeyboardInterrupt:
        return _interrupted(prog)
    except usage_errors as err:
        return _refuse(prog, err, EXIT_USAGE, debug=debug)
    except Exception as err:  # a parser that cannot be built is a bug too
        return last_resort(prog, err, debug=debug)
    label = prog if where is None else where(args)
    flag = bool(getattr(args, "debug", False))
    debug = debug_enabled(flag)
    command = run if run is not None else getattr(args, "run", None)
    saved = os.environ.get(DEBUG_ENV)
    if flag:  # library code (C-library warnings) reads the switch from the environment
        os.environ[DEBUG_ENV] = "1"
    try:
        if command is None:
            raise TypeError(f"{prog}: the parsed arguments name nothing to run")
        status = command(args)
    except BrokenPipeError:  # the reader went away (``relgraph plan x | head``)
        _silence_stdout()
        return EXIT_OK
    except KeyboardInterrupt:
        return _interrupted(label)
    except TargetNotFoundError as err:  # a valid request with no answer
        return _refuse(label, err, EXIT_TARGET)
    except usage_errors as err:
        return _refuse(label, err, EXIT_USAGE, debug=debug)
    except Exception as err:  # the last resort: whatever escaped is a bug, not bad input
        return last_resort(label, err, debug=debug)
    finally:
        if flag:
            if saved is None:
                os.environ.pop(DEBUG_ENV, None)
            else:
                os.environ[DEBUG_ENV] = saved
    if status is None:
        return EXIT_OK
    if isinstance(status, bool) or not isinstance(status, int):
        error = TypeError(f"the command returned {status!r}, not an exit status")
        return last_resort(label, error, debug=False)
    return int(status)


def _exit_status(code: object) -> int:
    """The status of a ``SystemExit``: None is 0, an int itself, anything else 2."""
    if code is None:
        return EXIT_OK
    return code if isinstance(code, int) and not isinstance(code, bool) else EXIT_USAGE


def _refuse(label: str, err: BaseException, status: int, *, debug: bool = False) -> int:
    """Print ``LABEL: error: MESSAGE`` (after the traceback with ``debug``) and return ``status``."""
    if debug:  # --debug shows where the input was refused
        traceback.print_exception(type(err), err, err.__traceback__, file=sys.stderr)
    print(f"{label}: error: {one_line(err)}", file=sys.stderr)
    return status


def _interrupted(label: str) -> int:
    print(f"{label}: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


def _silence_stdout() -> None:
    """Point stdout at the null device, so the flush at exit cannot fail on the closed pipe."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)
    except (OSError, ValueError, AttributeError):  # no real descriptor (captured in-process)
        pass


# -- the relgraph command line --------------------------------------------------------------


def _format_validation(error: pydantic.ValidationError) -> str:
    """The first validation problem as ``field: message`` (``objects.1.id: ...``)."""
    first = error.errors()[0]
    where = ".".join(str(part) for part in first.get("loc", ())) or "scene"
    problems = error.error_count()
    more = f" (and {problems - 1} more)" if problems > 1 else ""
    return f"{where}: {first.get('msg', 'invalid')}{more}"


def _load_scene(source: str) -> Scene:
    """Read and validate a Scene from a JSON file, or from stdin for ``-``."""
    name = "<stdin>" if source == "-" else source
    # Bounded nesting and number size: hostile but valid JSON is an error, not a RecursionError.
    data = read_json(source, what="Scene JSON object")
    if not isinstance(data, dict):
        raise InputError(
            f"{name}: expected a JSON object with 'objects' and 'relations', "
            f"got {type(data).__name__}"
        )
    try:
        return Scene.model_validate(data)
    except pydantic.ValidationError as err:
        raise InputError(f"{name}: {one_line(_format_validation(err))}") from err
    except (RelGraphError, ValueError) as err:
        raise InputError(f"{name}: {one_line(err)}") from err


def _plan_for(
    source: str,
    target: str | None,
    min_success: float | None = None,
    existence: str | None = None,
) -> Plan:
    """Load ``source`` and plan it: bad input is an InputError, an unknown target a
    TargetNotFoundError, and both messages start with the file name."""
    scene = _load_scene(source)
    name = "<stdin>" if source == "-" else source
    try:
        return plan(scene, target, min_success=min_success, existence=existence)
    except TargetNotFoundError as err:
        raise TargetNotFoundError(f"{name}: {err}") from err
    except (RelGraphError, ValueError) as err:
        raise InputError(f"{name}: {one_line(err)}") from err


def _run_plan(args: argparse.Namespace) -> int:
    """``relgraph plan``."""
    the_plan = _plan_for(args.file, args.target, args.min_success, args.existence)
    if args.format == "json":
        sys.stdout.write(the_plan.model_dump_json(indent=2) + "\n")
    else:
        sys.stdout.write(format_plan(the_plan))
    return EXIT_OK


def _run_schema(args: argparse.Namespace) -> int:
    """``relgraph schema``."""
    sys.stdout.write(json.dumps(Scene.model_json_schema(), indent=2) + "\n")
    return EXIT_OK


def _write(path: str, text: str) -> None:
    """Write an output file (checked before planning), reporting failures as input errors."""
    write_atomic(path, text)  # whole or not at all; failures are InputErrors naming the file


def _run_export(args: argparse.Namespace) -> int:
    """``relgraph export``."""
    if args.to == "dot" and (args.domain_out or args.problem_out):
        raise InputError("--domain-out/--problem-out apply to --to pddl only")
    for option, path in (("--domain-out", args.domain_out), ("--problem-out", args.problem_out)):
        if path is not None:  # before any work: a bad path fails fast, not after planning
            check_output_path(path, option)
    if args.domain_out is not None and args.domain_out == args.problem_out:
        raise InputError("--domain-out and --problem-out name the same file")
    the_plan = _plan_for(args.file, args.target)
    if args.to == "dot":
        sys.stdout.write(to_dot(the_plan))
        return EXIT_OK
    domain, problem = to_pddl(the_plan)
    if args.domain_out:
        _write(args.domain_out, domain)
    if args.problem_out:
        _write(args.problem_out, problem)
    # Whatever is not written to a file goes to stdout: the domain, a blank line, the problem.
    shown = [
        text for text, out in ((domain, args.domain_out), (problem, args.problem_out)) if not out
    ]
    sys.stdout.write("\n".join(shown))
    return EXIT_OK


def _probability(text: str) -> float:
    """An argparse type: a number in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The ``relgraph`` argument parser (subcommands ``plan``, ``schema``, ``export``)."""
    parser = OneLineParser(
        prog="relgraph",
        description="Safe pick orders from manipulation relationships (on / under / no_rel).",
    )
    add_debug_option(parser, top=True)
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=OneLineParser
    )

    p_plan = sub.add_parser(
        "plan",
        help="plan a scene: leaf-first steps with risk, then repairs",
        description=(
            "Resolve the scene to its most likely consistent form and print a leaf-first plan."
        ),
    )
    p_plan.add_argument("file", metavar="FILE", help="Scene JSON file, or - for stdin")
    p_plan.add_argument("--target", "-t", help="object id or label to fetch (default: clear all)")
    p_plan.add_argument("--format", "-f", choices=("text", "json"), default="text")
    p_plan.add_argument(
        "--min-success",
        type=_probability,
        metavar="P",
        help="with --target: the fewest steps whose success probability is at least P, "
        "picking objects that may rest on the way first (default: no floor)",
    )
    p_plan.add_argument(
        "--existence",
        choices=("score",),
        help="score: read each object's score as the probability that it exists; the text "
        "marks unsure objects with 'exists p = ...' (default: every object exists)",
    )
    add_debug_option(p_plan, top=False)
    p_plan.set_defaults(run=_run_plan)

    p_schema = sub.add_parser("schema", help="print the Scene JSON Schema")
    add_debug_option(p_schema, top=False)
    p_schema.set_defaults(run=_run_schema)

    p_export = sub.add_parser(
        "export", help="export the resolved scene as Graphviz DOT or STRIPS PDDL"
    )
    p_export.add_argument("file", metavar="FILE", help="Scene JSON file, or - for stdin")
    p_export.add_argument("--to", required=True, choices=("dot", "pddl"))
    p_export.add_argument("--target", "-t", help="object id or label (default: all objects)")
    p_export.add_argument("--domain-out", metavar="PATH", help="write the PDDL domain here")
    p_export.add_argument("--problem-out", metavar="PATH", help="write the PDDL problem here")
    add_debug_option(p_export, top=False)
    p_export.set_defaults(run=_run_export)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``relgraph`` command line and return its exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, 1 for an unknown target, 2 for bad input or usage, 70 for an unexpected
        error (a bug: one line on stderr; ``--debug`` or ``RELGRAPH_DEBUG=1`` prints the
        traceback), 130 when interrupted (:func:`run_command`).

    Examples
    --------
    >>> main(["plan", "no-such-scene.json"])  # stderr: relgraph: error: no-such-scene.json: no such file
    2
    """
    return run_command("relgraph", build_parser, argv)
