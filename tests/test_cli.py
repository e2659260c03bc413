"""Tests of relgraph.cli: `relgraph plan`, `schema` and `export`, in-process and as a subprocess."""

from __future__ import annotations

import ast
import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import relgraph.cli as cli
from relgraph import Scene, TargetNotFoundError, plan
from relgraph.cli import (
    EXIT_BUG,
    OneLineParser,
    add_debug_option,
    last_resort,
    main,
    run_command,
)
from relgraph.guard import InputError

ROOT = Path(__file__).resolve().parents[1]
TAPE = ROOT / "examples" / "tape.json"


def _run(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    """Run `python -m relgraph ARGS` in the repository root."""
    return subprocess.run(
        [sys.executable, "-m", "relgraph", *args],
        input=stdin,
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )


def _write(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _tape_data() -> dict:
    return json.loads(TAPE.read_text())


def test_subprocess_plan_text() -> None:
    """`relgraph plan examples/tape.json --target tape` prints box, toothpaste, tape."""
    result = _run("plan", "examples/tape.json", "--target", "tape")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("plan for 'tape': 3 steps, success probability ")
    steps = [line.split()[1] for line in lines[1:4]]
    assert steps == ["box", "toothpaste", "tape"]
    assert all("risk " in line for line in lines[1:4])
    assert "after box" in lines[2]
    assert lines[-1].startswith("repairs")
    assert result.stderr == ""


def test_plan_text_lists_repairs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A contradictory scene's text output ends with one line per repair."""
    data = {
        "objects": [{"id": x, "label": x} for x in "abc"],
        "relations": [
            {"subject": "a", "object": "b", "kind": "on", "confidence": 0.9},
            {"subject": "b", "object": "c", "kind": "on", "confidence": 0.9},
            {"subject": "c", "object": "a", "kind": "on", "confidence": 0.6},
        ],
    }
    path = _write(tmp_path, "cycle.json", json.dumps(data))
    assert main(["plan", path]) == 0
    out = capsys.readouterr().out
    the_plan = plan(data)
    assert f"repairs: {len(the_plan.repairs)}" in out
    for repair in the_plan.repairs:
        assert f"  {repair}" in out


def test_plan_json_matches_plan(capsys: pytest.CaptureFixture[str]) -> None:
    """`--format json` prints the Plan's JSON."""
    assert main(["plan", str(TAPE), "--target", "tape", "--format", "json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    expected = json.loads(plan(Scene.model_validate(_tape_data()), "tape").model_dump_json())
    assert printed == expected
    assert [s["object_id"] for s in printed["steps"]] == ["box", "toothpaste", "tape"]


def test_plan_from_stdin() -> None:
    """`-` reads the scene from stdin."""
    result = _run("plan", "-", "--format", "json", stdin=TAPE.read_text())
    assert result.returncode == 0, result.stderr
    assert len(json.loads(result.stdout)["steps"]) == 3


def test_schema_prints_live_schema(capsys: pytest.CaptureFixture[str]) -> None:
    """`relgraph schema` prints Scene.model_json_schema()."""
    assert main(["schema"]) == 0
    assert json.loads(capsys.readouterr().out) == Scene.model_json_schema()


def test_export_dot(capsys: pytest.CaptureFixture[str]) -> None:
    """`export --to dot` prints the numbered tree."""
    assert main(["export", str(TAPE), "--to", "dot", "--target", "tape"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("digraph relgraph {")
    assert '"box" -> "toothpaste";' in out and "3. tape" in out


def test_export_pddl_stdout_and_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`export --to pddl` prints domain then problem, or writes them to the files named."""
    assert main(["export", str(TAPE), "--to", "pddl", "--target", "tape"]) == 0
    out = capsys.readouterr().out
    assert out.index("(define (domain") < out.index("(define (problem")
    domain_out, problem_out = tmp_path / "d.pddl", tmp_path / "p.pddl"
    args = ["export", str(TAPE), "--to", "pddl", "--domain-out", str(domain_out)]
    assert main([*args, "--problem-out", str(problem_out)]) == 0
    assert capsys.readouterr().out == ""
    assert "(define (domain" in domain_out.read_text()
    assert "(:goal (and (picked box)" in problem_out.read_text()


@pytest.mark.parametrize(
    ("content", "field"),
    [
        ("{not json", "not JSON"),
        ("", "empty file"),
        ("   \n", "empty file"),
        ("[1, 2]", "expected a JSON object"),
        (
            json.dumps(
                {
                    "objects": [{"id": "box", "label": "box"}],
                    "relations": [{"subject": "box", "object": "tpae", "kind": "on"}],
                }
            ),
            "tpae",
        ),
        (
            json.dumps(
                {
                    "objects": [{"id": "a", "label": "a"}, {"id": "b", "label": "b"}],
                    "relations": [
                        {
                            "subject": "a",
                            "object": "b",
                            "probs": {"on": 0.9, "under": 0.9, "no_rel": 0.1},
                        }
                    ],
                }
            ),
            "relations",
        ),
        (
            json.dumps(
                {
                    "objects": [{"id": "a", "label": "a"}, {"id": "b", "label": "b"}],
                    "relations": [
                        {
                            "subject": "a",
                            "object": "b",
                            "probs": {"on": -0.1, "under": 1.1, "no_rel": 0},
                        }
                    ],
                }
            ),
            "relations.0",
        ),
        (json.dumps({"objects": [{"id": "a"}]}), "objects.0.label"),
        (json.dumps({"objects": [], "relations": [], "colour": 1}), "colour"),
    ],
    ids=[
        "not-json",
        "empty",
        "blank",
        "array",
        "unknown-id",
        "bad-sum",
        "negative",
        "missing-field",
        "extra-field",
    ],
)
def test_bad_input_exit_2_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, field: str
) -> None:
    """Bad scene files exit 2 with one stderr line naming the file and the field."""
    path = _write(tmp_path, "scene.json", content)
    for command in (["plan", path], ["export", path, "--to", "dot"]):
        assert main(command) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1, err
        assert path in err and field in err


def test_missing_file_and_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A missing file or a directory exits 2 with one line naming it."""
    missing = str(tmp_path / "nope.json")
    assert main(["plan", missing]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and missing in err and "no such file" in err
    assert main(["plan", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(tmp_path) in err and "directory" in err


def test_unknown_target_exit_1_lists_labels() -> None:
    """An unknown target exits 1 with one line listing the labels present, no traceback."""
    result = _run("plan", "examples/tape.json", "--target", "hammer")
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1
    assert result.stderr.startswith("relgraph: error: examples/tape.json: unknown object 'hammer'")
    for label in ("box", "toothpaste", "tape"):
        assert label in result.stderr
    assert "Traceback" not in result.stderr
    assert result.stdout == ""


def test_subprocess_bad_input_no_traceback(tmp_path: Path) -> None:
    """Through a subprocess, bad JSON exits 2 with a single line and no traceback."""
    path = _write(tmp_path, "bad.json", "{")
    result = _run("export", path, "--to", "pddl")
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and path in result.stderr
    assert "Traceback" not in result.stderr


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    """Unknown commands or formats, and PDDL file options with dot, exit 2."""
    assert main([]) == 2
    assert main(["plan", str(TAPE), "--format", "yaml"]) == 2
    assert main(["export", str(TAPE)]) == 2
    assert main(["export", str(TAPE), "--to", "dot", "--domain-out", "x.pddl"]) == 2
    assert "--domain-out" in capsys.readouterr().err


def test_help_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    """`--help` returns 0 and names the subcommands."""
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in ("plan", "schema", "export"))


# -- hardening: hostile input, output paths, the last resort, fuzzed arguments ------------------

HOSTILE = {
    "deep-array": "[" * 100_000 + "]" * 100_000,
    "deep-in-scene": '{"objects": [], "x": ' + "[" * 5000 + "]" * 5000 + "}",
    "huge-int": '{"objects": [{"id": "a", "label": "a", "score": ' + "9" * 5000 + "}]}",
    "huge-exponent": '{"objects": [{"id": "a", "label": "a", "score": 1e999999}]}',
}


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_hostile_json_file_and_stdin_exit_2(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Nesting thousands deep or numbers of thousands of digits: exit 2, one line, file or stdin."""
    path = _write(tmp_path, f"{name}.json", HOSTILE[name])
    assert main(["plan", path]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and path in err
    monkeypatch.setattr(sys, "stdin", io.StringIO(HOSTILE[name]))
    assert main(["export", "-", "--to", "dot"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "<stdin>" in err


def test_hostile_json_on_real_stdin_subprocess() -> None:
    """Through a real pipe, deep nesting on stdin exits 2 with one line and no traceback."""
    result = _run("plan", "-", stdin=HOSTILE["deep-array"])
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "recursion limit" in result.stderr


@pytest.mark.parametrize("bad", ["x\n  2. forged  risk 0.000", "nul\x00", "esc\x1b[2J"])
def test_control_characters_cannot_forge_output(
    bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A label or id with a newline, NUL or escape exits 2: no forged step line, no broken DOT."""
    for field in ("id", "label"):
        obj = {"id": "a", "label": "a", field: bad}
        path = _write(tmp_path, "scene.json", json.dumps({"objects": [obj]}))
        for command in (
            ["plan", path],
            ["export", path, "--to", "dot"],
            ["export", path, "--to", "pddl"],
        ):
            assert main(command) == 2
            captured = capsys.readouterr()
            assert captured.out == ""
            assert captured.err.count("\n") == 1 and "control character" in captured.err
            assert "\x00" not in captured.err and "\x1b" not in captured.err


def test_output_paths_are_checked_before_planning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A PDDL output in a missing folder, a folder, or twice the same file: exit 2 before planning."""

    def no_planning(*args: object, **kwargs: object) -> None:
        raise AssertionError("planned before checking the output paths")

    monkeypatch.setattr(cli, "plan", no_planning)
    (tmp_path / "file").write_text("x")
    for options in (
        ["--domain-out", str(tmp_path / "missing" / "d.pddl")],
        ["--problem-out", str(tmp_path)],
        ["--domain-out", str(tmp_path / "file" / "d.pddl")],
        ["--domain-out", str(tmp_path / "x.pddl"), "--problem-out", str(tmp_path / "x.pddl")],
    ):
        assert main(["export", str(TAPE), "--to", "pddl", *options]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and ("--domain-out" in err or "--problem-out" in err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_usage_errors_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    """argparse errors are one line with a --help hint, not a usage block."""
    for argv in (
        [],
        ["plan"],
        ["plan", str(TAPE), "--format", "xml"],
        ["nope"],
        ["plan", "--bogus"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--help" in err, err


def test_unexpected_exception_exits_70_with_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A bug exits 70 with one line naming --debug; --debug (either place) or the variable shows it."""

    def broken(*args: object, **kwargs: object) -> None:
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(cli, "plan", broken)
    monkeypatch.delenv("RELGRAPH_DEBUG", raising=False)
    assert main(["plan", str(TAPE)]) == 70
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bug" in err and "--debug" in err and "RELGRAPH_DEBUG=1" in err
    assert "Traceback" not in err
    for argv in (["--debug", "plan", str(TAPE)], ["plan", str(TAPE), "--debug"]):
        assert main(argv) == 70
        assert "Traceback (most recent call last)" in capsys.readouterr().err
    monkeypatch.setenv("RELGRAPH_DEBUG", "1")
    assert main(["export", str(TAPE), "--to", "dot"]) == 70
    assert "ZeroDivisionError" in capsys.readouterr().err


_TOKENS = st.sampled_from(
    [
        "plan",
        "export",
        "schema",
        "-",
        "--to",
        "dot",
        "pddl",
        "xml",
        "--target",
        "-t",
        "tape",
        "hammer",
        "--format",
        "-f",
        "json",
        "text",
        "--domain-out",
        "--problem-out",
        "--debug",
        "--help",
        "-h",
        "TAPE",
        "BAD",
        "DEEP",
        "MISSING",
        "DIR",
        "OUT",
        "",
        "\x00",
        "--",
    ]
)


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    argv=st.lists(_TOKENS | st.text(max_size=8), max_size=7),
    stdin=st.sampled_from(["", "{", "[]", "TAPE"]),
)
def test_fuzz_arguments_give_documented_exit_codes(
    argv: list[str], stdin: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Any argument list exits 0, 1 or 2 (never 70, never a raise); failures are one stderr line.

    Unless ``--debug`` is among the arguments: it prints tracebacks of bad input as well.
    """
    files = {
        "TAPE": str(TAPE),
        "BAD": _write(tmp_path, "bad.json", '{"objects": [{"id": "a"}]}'),
        "DEEP": _write(tmp_path, "deep.json", "[" * 3000),
        "MISSING": str(tmp_path / "missing.json"),
        "DIR": str(tmp_path),
        "OUT": str(tmp_path / "out" / "x.pddl"),
    }
    argv = [files.get(token, token) for token in argv]
    text = TAPE.read_text() if stdin == "TAPE" else stdin
    monkeypatch.setattr(sys, "stdin", io.StringIO(text))
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(argv)
    assert status in (0, 1, 2), (argv, err.getvalue())
    if "--debug" not in argv:  # --debug asks for tracebacks, of bad input too
        if status != 0:
            assert err.getvalue().count("\n") == 1, (argv, err.getvalue())
        assert "Traceback" not in err.getvalue()


UNSURE = {
    "objects": [{"id": "cup", "label": "cup"}, {"id": "tape", "label": "tape"}],
    "relations": [
        {"subject": "cup", "object": "tape", "probs": {"on": 0.3, "under": 0.0, "no_rel": 0.7}}
    ],
}


def test_plan_min_success_text_shows_added_objects(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--min-success` adds the cup, says the floor is met and what risk the cup removed."""
    path = _write(tmp_path, "unsure.json", json.dumps(UNSURE))
    assert main(["plan", path, "--target", "tape", "--min-success", "0.9"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith(", floor 0.900 met")
    assert lines[1].split() == ["1.", "cup", "risk", "0.000", "added:", "removes", "risk", "0.300"]
    assert "added" not in lines[2]
    assert main(["plan", path, "--target", "tape", "--min-success", "1"]) == 0
    assert "floor 1.000 met" in capsys.readouterr().out
    assert main(["plan", str(TAPE), "--target", "tape", "--min-success", "0.95"]) == 0
    assert "floor 0.950 not met" in capsys.readouterr().out


def test_plan_min_success_json_matches_plan(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The JSON output is the floor plan: min_success, min_success_met and the added step."""
    path = _write(tmp_path, "unsure.json", json.dumps(UNSURE))
    assert main(["plan", path, "-t", "tape", "--min-success", "0.9", "-f", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out == json.loads(plan(UNSURE, "tape", min_success=0.9).model_dump_json())
    assert out["min_success"] == 0.9 and out["min_success_met"] is True
    assert out["steps"][0]["added"] is True and out["steps"][0]["risk_removed"] == pytest.approx(
        0.3
    )


def test_plan_existence_score_marks_unsure_objects(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--existence score` weighs the cup by its score (risk 0.4 x 0.3) and marks it unsure;
    the JSON is plan(..., existence="score"); a bad value exits 2 naming the choice."""
    data = json.loads(json.dumps(UNSURE))
    data["objects"][0]["score"] = 0.4
    path = _write(tmp_path, "unsure.json", json.dumps(data))
    assert main(["plan", path, "-t", "tape", "--existence", "score"]) == 0
    text = capsys.readouterr().out
    assert "success probability 0.880" in text and "exists p" not in text  # the cup is no step
    assert main(["plan", path, "--existence", "score"]) == 0
    assert "1. cup   risk 0.000  exists p = 0.400" in capsys.readouterr().out
    assert main(["plan", path, "-t", "tape", "--existence", "score", "-f", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out == json.loads(plan(data, "tape", existence="score").model_dump_json())
    assert out["existence"] == "score"
    assert main(["plan", path, "--existence", "scores"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'score'" in err


@pytest.mark.parametrize("bad", ["1.5", "-0.1", "nan", "high"])
def test_plan_bad_min_success_exits_2(bad: str, capsys: pytest.CaptureFixture[str]) -> None:
    """A --min-success outside [0, 1] or not a number is a usage error."""
    assert main(["plan", str(TAPE), "--target", "tape", "--min-success", bad]) == 2
    assert "--min-success" in capsys.readouterr().err


# -- the shared plumbing: parser, last resort, run_command ---------------------------------------


def test_one_line_parser_errors() -> None:
    """A usage error is one line ending in a --help hint, exit status 2."""
    parser = OneLineParser(prog="tool")
    parser.add_argument("--n", type=int)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as stop:
        parser.parse_args(["--n", "x\ny"])
    assert stop.value.code == 2
    assert err.getvalue().count("\n") == 1 and "tool --help" in err.getvalue()


def test_last_resort_one_line_or_traceback() -> None:
    """Without debug one line naming --debug and RELGRAPH_DEBUG; with it the traceback; 70."""
    try:
        raise KeyError("boom\nsecond line")
    except KeyError as caught:
        err = caught
    quiet = io.StringIO()
    with contextlib.redirect_stderr(quiet):
        assert last_resort("tool", err) == EXIT_BUG == 70
    text = quiet.getvalue()
    assert text.count("\n") == 1 and "bug" in text and "--debug" in text
    assert "RELGRAPH_DEBUG=1" in text and "KeyError" in text
    loud = io.StringIO()
    with contextlib.redirect_stderr(loud):
        assert last_resort("tool", err, debug=True) == 70
    assert "Traceback (most recent call last)" in loud.getvalue()


def _toy_parser(run=None, build=None):
    """A parser factory for run_command: subcommand ``go`` with ``--n N`` and ``--debug``."""

    def factory() -> OneLineParser:
        if build is not None:
            build()
        top = OneLineParser(prog="toy")
        add_debug_option(top)
        sub = top.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
        child = sub.add_parser("go")
        child.add_argument("--n", type=int, default=0)
        add_debug_option(child, top=False)
        if run is not None:
            child.set_defaults(run=run)
        return top

    return factory


def _toy(argv, *, run=None, build=None, **kwargs) -> tuple[int, str]:
    """Run the toy command line in-process; return its status and stderr."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = run_command("toy", _toy_parser(run, build), argv, **kwargs)
    return status, err.getvalue()


def _raise(error: BaseException):
    def run(*args: object) -> None:
        raise error

    return run


def test_run_command_exit_statuses(monkeypatch: pytest.MonkeyPatch) -> None:
    """0 / None, 1 target, 2 usage and bad input, 70 bug, each failure one line with WHERE."""
    monkeypatch.delenv("RELGRAPH_DEBUG", raising=False)
    where = {"where": lambda args: f"toy {args.command}"}
    assert _toy(["go"], run=lambda args: None) == (0, "")
    assert _toy(["go", "--n", "3"], run=lambda args: args.n) == (3, "")
    assert _toy(["go"], run=_raise(TargetNotFoundError("no 'cup'")), **where) == (
        1,
        "toy go: error: no 'cup'\n",
    )
    assert _toy(["go"], run=_raise(InputError("x.json:\n bad")), **where) == (
        2,
        "toy go: error: x.json: bad\n",
    )
    status, err = _toy(["go", "--n", "x"], run=lambda args: 0)
    assert status == 2 and err.count("\n") == 1 and "toy go --help" in err
    assert _toy(["go"], run=_raise(OSError("disk")), usage_errors=(OSError,)) == (
        2,
        "toy: error: disk\n",
    )
    status, err = _toy(["go"], run=_raise(ZeroDivisionError("oops")), **where)
    assert status == EXIT_BUG and err.count("\n") == 1 and err.startswith("toy go: internal error")
    status, err = _toy(["go"], run=lambda args: "done")
    assert status == EXIT_BUG and "'done'" in err and err.count("\n") == 1
    status, err = _toy(["go"])  # the parser sets no run= and none was given
    assert status == EXIT_BUG and err.count("\n") == 1


def test_run_command_ctrl_c_anywhere_is_130_and_one_line() -> None:
    """Ctrl-C while the parser is built (a module loading), while parsing or running: 130, one line."""

    def parse_interrupted(text: str) -> int:
        raise KeyboardInterrupt

    def factory() -> OneLineParser:
        parser = OneLineParser(prog="toy")
        parser.add_argument("n", type=parse_interrupted)
        return parser

    assert _toy(["go"], build=_raise(KeyboardInterrupt())) == (130, "toy: interrupted\n")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert run_command("toy", factory, ["1"]) == 130
    assert err.getvalue() == "toy: interrupted\n"
    where = {"where": lambda args: f"toy {args.command}"}
    assert _toy(["go"], run=_raise(KeyboardInterrupt()), **where) == (130, "toy go: interrupted\n")


def test_run_command_parser_that_breaks_is_a_bug() -> None:
    """An exception while building the parser exits 70 with one line, not a traceback."""
    status, err = _toy(["go"], build=_raise(ImportError("no module named 'torch'")))
    assert status == EXIT_BUG and err.count("\n") == 1 and "ImportError" in err
    status, err = _toy(["go"], build=_raise(InputError("bad option")))
    assert (status, err) == (2, "toy: error: bad option\n")


def test_run_command_debug_shows_tracebacks_and_sets_the_variable(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """--debug (before or after the command) prints the traceback of bad input and sets
    RELGRAPH_DEBUG=1 while the command runs only, restoring the old value."""
    monkeypatch.setenv("RELGRAPH_DEBUG", "0")
    seen = []

    def run(args) -> int:
        seen.append(os.environ.get("RELGRAPH_DEBUG"))
        raise InputError("refused")

    for argv in (["--debug", "go"], ["go", "--debug"]):
        status, err = _toy(argv, run=run)
        assert status == 2 and "Traceback (most recent call last)" in err
        assert err.endswith("toy: error: refused\n")
    assert seen == ["1", "1"] and os.environ["RELGRAPH_DEBUG"] == "0"
    assert _toy(["go"], run=run) == (2, "toy: error: refused\n") and seen[-1] == "0"


def test_run_command_closed_pipe_exits_0_quietly() -> None:
    """The reader of stdout going away (``| head -1``) exits 0 with nothing on stderr."""
    assert _toy(["go"], run=_raise(BrokenPipeError())) == (0, "")
    code = (
        "import sys\n"
        "from relgraph.cli import OneLineParser, run_command\n"
        "def run(args):\n"
        "    for i in range(10**6):\n"
        "        print('line', i)\n"
        "def parser():\n"
        "    p = OneLineParser(prog='toy')\n"
        "    p.set_defaults(run=run)\n"
        "    return p\n"
        "sys.exit(run_command('toy', parser, []))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
    )
    assert proc.stdout is not None and proc.stderr is not None
    assert proc.stdout.readline() == b"line 0\n"
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0 and err == b""


def test_argparse_lives_in_command_line_modules_only() -> None:
    """No relgraph module but relgraph.cli imports argparse."""
    users = []
    for path in sorted((ROOT / "relgraph").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            if any(name.split(".")[0] == "argparse" for name in names):
                users.append(path.name)
    assert sorted(set(users)) == ["cli.py"], users
