"""Tests of relgraph._guard: bounded JSON, output-path checks, one-line errors, the last resort."""

from __future__ import annotations

import contextlib
import io
import os
import sys

import pytest

import relgraph
from relgraph import _guard
from relgraph._guard import (
    EXIT_BUG,
    InputError,
    OneLineParser,
    check_output_path,
    last_resort,
    one_line,
    parse_json,
    quiet_stderr,
    read_json,
)

ROOT_USER = hasattr(os, "geteuid") and os.geteuid() == 0


def test_input_error_is_a_relgraph_value_error() -> None:
    """InputError is caught as RelGraphError and as ValueError."""
    assert issubclass(InputError, relgraph.RelGraphError) and issubclass(InputError, ValueError)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[" * 100_000 + "]" * 100_000, "recursion limit"),
        ('{"a":' * 50_000 + "1" + "}" * 50_000, "recursion limit"),
        ("9" * 5000, "number out of range"),
        ('{"objects": [{"score": ' + "1" * 10_000 + "}]}", "number out of range"),
        ("[1,", "EOF"),
    ],
)
def test_parse_json_bounds_nesting_and_numbers(text: str, words: str) -> None:
    """Nesting thousands deep and numbers of thousands of digits are InputErrors, not crashes."""
    with pytest.raises(InputError, match=words) as info:
        parse_json(text, "x.json")
    assert str(info.value).startswith("x.json: not JSON: ")
    assert "\n" not in str(info.value)


def test_read_json_every_failure_is_one_line(tmp_path, monkeypatch) -> None:
    """Missing, folder, NUL in the name, not UTF-8, empty: one line naming the file."""
    (tmp_path / "latin1.json").write_bytes(b'{"id": "\xe9"}')
    (tmp_path / "empty.json").write_text("  \n")
    cases = {
        str(tmp_path / "missing.json"): "no such file",
        str(tmp_path): "is a directory",
        "a\x00b.json": "cannot read",
        str(tmp_path / "latin1.json"): "cannot read",
        str(tmp_path / "empty.json"): "empty file",
    }
    for source, words in cases.items():
        with pytest.raises(InputError, match=words) as info:
            read_json(source)
        message = str(info.value)
        assert "\n" not in message and "\x00" not in message
        assert one_line(source) in message


def test_read_json_stdin_and_byte_order_mark(tmp_path, monkeypatch) -> None:
    """A UTF-8 BOM is allowed in files and on stdin; stdin errors say <stdin>."""
    path = tmp_path / "bom.json"
    path.write_bytes(b'\xef\xbb\xbf{"objects": []}')
    assert read_json(path) == {"objects": []}
    monkeypatch.setattr(sys, "stdin", io.StringIO("\ufeff[1]"))
    assert read_json("-") == [1]
    monkeypatch.setattr(sys, "stdin", io.StringIO("[" * 10_000))
    with pytest.raises(InputError, match="^<stdin>: not JSON"):
        read_json("-")


def test_check_output_path_refuses_before_writing(tmp_path) -> None:
    """Unsupported extension, a folder, a missing folder, a file as folder: InputError, no file."""
    (tmp_path / "file.txt").write_text("x")
    cases = {
        str(tmp_path / "out.gif"): "unsupported extension '.gif'",
        str(tmp_path / "noext"): "no extension; use .png or .jpg",
        str(tmp_path): "is a folder",
        str(tmp_path / "missing" / "out.png"): "does not exist",
        str(tmp_path / "file.txt" / "out.png"): "is not a folder",
        "": "empty path",
        "out\x00.png": "NUL",
    }
    for path, words in cases.items():
        with pytest.raises(InputError, match=words) as info:
            check_output_path(path, "--out", (".png", ".jpg"))
        assert str(info.value).startswith("--out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]
    assert check_output_path(tmp_path / "a" / "b.json", "--json", create_parents=True).name == (
        "b.json"
    )


@pytest.mark.skipif(ROOT_USER, reason="root may write anywhere")
def test_check_output_path_refuses_unwritable(tmp_path) -> None:
    """A folder this process may not write is refused."""
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(InputError, match="not writable"):
            check_output_path(locked / "out.png", "--out")
    finally:
        locked.chmod(0o700)


def test_one_line_escapes_controls() -> None:
    """Newlines collapse, NUL and escape become visible escapes: the message stays one line."""
    assert one_line("a\n\tb\x00\x1b[31m") == "a b\\x00\\x1b[31m"
    assert one_line("") == "str"


def test_one_line_parser_errors() -> None:
    """A usage error is one line ending in a --help hint, exit status 2."""
    parser = OneLineParser(prog="tool")
    parser.add_argument("--n", type=int)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as stop:
        parser.parse_args(["--n", "x\ny"])
    assert stop.value.code == 2
    assert err.getvalue().count("\n") == 1 and "tool --help" in err.getvalue()


def test_last_resort_one_line_or_traceback(monkeypatch) -> None:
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
    monkeypatch.setenv("RELGRAPH_DEBUG", "1")
    assert _guard.debug_enabled()
    monkeypatch.setenv("RELGRAPH_DEBUG", "0")
    assert not _guard.debug_enabled()


def test_quiet_stderr_hides_fd2_unless_shown(capfd) -> None:
    """What C code writes to fd 2 inside the block is dropped, or replayed with show=True."""
    with quiet_stderr():
        os.write(2, b"libpng warning: iCCP: known incorrect sRGB profile\n")
    assert capfd.readouterr().err == ""
    with quiet_stderr(show=True):
        os.write(2, b"libpng warning: shown\n")
    assert capfd.readouterr().err == "libpng warning: shown\n"
    os.write(2, b"after\n")  # fd 2 is restored
    assert capfd.readouterr().err == "after\n"
