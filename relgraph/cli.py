"""The ``relgraph`` command line: plan a scene file, print the Scene JSON Schema, export DOT or PDDL.

Bad input ends with exit status 2 and one line on stderr naming the file and the field; an
unknown target ends with exit status 1 and the labels present; an unexpected exception (a bug)
with status 70 and one line saying so (``--debug`` or ``RELGRAPH_DEBUG=1`` shows its traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

import pydantic

from relgraph._errors import RelGraphError, TargetNotFoundError
from relgraph._export import to_dot, to_pddl
from relgraph._guard import (
    EXIT_OK,
    EXIT_TARGET,
    EXIT_USAGE,
    InputError,
    OneLineParser,
    add_debug_option,
    check_output_path,
    debug_enabled,
    last_resort,
    one_line,
    read_json,
)
from relgraph._plan import plan
from relgraph._results import Plan
from relgraph._scene import Scene

__all__ = ["main"]

# Bad input for the CLI; the message is already one line that names the file.
_InputError = InputError
_one_line = one_line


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
        raise _InputError(
            f"{name}: expected a JSON object with 'objects' and 'relations', "
            f"got {type(data).__name__}"
        )
    try:
        return Scene.model_validate(data)
    except pydantic.ValidationError as err:
        raise _InputError(f"{name}: {_one_line(_format_validation(err))}") from err
    except (RelGraphError, ValueError) as err:
        raise _InputError(f"{name}: {_one_line(err)}") from err


def _plan_for(source: str, target: str | None, min_success: float | None = None) -> Plan:
    """Load ``source`` and plan it, turning bad input into :class:`_InputError`."""
    scene = _load_scene(source)
    try:
        return plan(scene, target, min_success=min_success)
    except TargetNotFoundError:
        raise
    except (RelGraphError, ValueError) as err:
        name = "<stdin>" if source == "-" else source
        raise _InputError(f"{name}: {_one_line(err)}") from err


def format_plan(the_plan: Plan) -> str:
    """Human-readable text of a plan: a header, numbered steps with risk, then the repairs.

    Parameters
    ----------
    the_plan : Plan
        The plan to print.

    Returns
    -------
    str
        Lines ending in a newline.

    Examples
    --------
    >>> from relgraph import plan
    >>> scene = {"objects": [{"id": "box", "label": "box"}, {"id": "tape", "label": "tape"}],
    ...          "relations": [{"subject": "box", "object": "tape", "kind": "on"}]}
    >>> print(format_plan(plan(scene, "tape")), end="")
    plan for 'tape': 2 steps, success probability 1.000 (exact)
      1. box   risk 0.000
      2. tape  risk 0.000  after box
    repairs: none

    With a success floor, the header says whether it is met and each object the floor added
    says how much risk it took off the later steps:

    >>> unsure = {"objects": [{"id": "cup", "label": "cup"}, {"id": "tape", "label": "tape"}],
    ...           "relations": [{"subject": "cup", "object": "tape",
    ...                          "probs": {"on": 0.3, "under": 0.0, "no_rel": 0.7}}]}
    >>> print(format_plan(plan(unsure, "tape", min_success=0.9)), end="")
    plan for 'tape': 2 steps, success probability 1.000 (exact), floor 0.900 met
      1. cup   risk 0.000  added: removes risk 0.300
      2. tape  risk 0.000
    repairs: none
    """
    goal = "clear the scene" if the_plan.target is None else f"plan for {the_plan.target!r}"
    if the_plan.exact:
        exact = "exact"
    else:
        exact = "heuristic resolution" if the_plan.min_success is None else "heuristic"
    count = len(the_plan.steps)
    header = (
        f"{goal}: {count} step{'s' if count != 1 else ''}, "
        f"success probability {the_plan.success_probability:.3f} ({exact})"
    )
    if the_plan.min_success is not None:
        met = "met" if the_plan.min_success_met else "not met (the safest plan found)"
        header += f", floor {the_plan.min_success:.3f} {met}"
    lines = [header]
    names = []
    for step in the_plan.steps:
        name = step.label if step.label == step.object_id else f"{step.label} [{step.object_id}]"
        names.append(name)
    width = max((len(name) for name in names), default=0)
    digits = len(str(count))
    for number, (step, name) in enumerate(zip(the_plan.steps, names, strict=True), start=1):
        line = f"  {number:>{digits}}. {name:<{width}}  risk {step.risk:.3f}"
        if step.blocked_by:
            line += "  after " + ", ".join(step.blocked_by)
        if step.added:
            line += f"  added: removes risk {step.risk_removed:.3f}"
        lines.append(line)
    if the_plan.repairs:
        lines.append(f"repairs: {len(the_plan.repairs)}")
        lines.extend(f"  {repair}" for repair in the_plan.repairs)
    else:
        lines.append("repairs: none")
    return "\n".join(lines) + "\n"


def _run_plan(args: argparse.Namespace) -> int:
    """``relgraph plan``."""
    the_plan = _plan_for(args.file, args.target, args.min_success)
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
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as err:
        raise _InputError(f"{path}: cannot write: {_one_line(err.strerror or err)}") from err


def _run_export(args: argparse.Namespace) -> int:
    """``relgraph export``."""
    if args.to == "dot" and (args.domain_out or args.problem_out):
        raise _InputError("--domain-out/--problem-out apply to --to pddl only")
    for option, path in (("--domain-out", args.domain_out), ("--problem-out", args.problem_out)):
        if path is not None:  # before any work: a bad path fails fast, not after planning
            check_output_path(path, option)
    if args.domain_out is not None and args.domain_out == args.problem_out:
        raise _InputError("--domain-out and --problem-out name the same file")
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
        traceback), 130 when interrupted.

    Examples
    --------
    >>> main(["plan", "no-such-scene.json"])  # stderr: relgraph: error: no-such-scene.json: no such file
    2
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its usage message
        return int(exc.code or 0)
    try:
        return args.run(args)
    except _InputError as err:
        if debug_enabled(args.debug):  # as relgraph-vision: --debug shows where it was refused
            traceback.print_exc()
        print(f"relgraph: error: {one_line(err)}", file=sys.stderr)
        return EXIT_USAGE
    except TargetNotFoundError as err:
        name = "<stdin>" if args.file == "-" else args.file
        print(f"relgraph: {name}: {_one_line(err)}", file=sys.stderr)
        return EXIT_TARGET
    except BrokenPipeError:
        # The reader went away (``relgraph plan x | head``); nothing left to say.
        sys.stderr.close()
        return EXIT_OK
    except KeyboardInterrupt:
        print("relgraph: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # the last resort: a bug, not bad input
        return last_resort("relgraph", err, debug=debug_enabled(args.debug))
