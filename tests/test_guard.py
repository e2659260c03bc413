"""Tests of relgraph.guard: bounded JSON, output-path checks, one-line messages, quiet stderr."""

from __future__ import annotations

import doctest
import io
import os
import sys

import pytest

import relgraph
from relgraph import guard
from relgraph.guard import (
    InputError,
    check_output_path,
    debug_enabled,
    one_line,
    parse_json,
    quiet_stderr,
    read_json,
)

ROOT_USER = hasattr(os, "geteuid") and os.geteuid() == 0


def test_docstring_examples_run() -> None:
    """The doctests in relgraph.guard pass."""
    result = doctest.testmod(guard)
    assert result.attempted > 0 and result.failed == 0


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


def test_debug_switch_reads_the_environment(monkeypatch) -> None:
    """RELGRAPH_DEBUG turns debugging on unless empty or 0; the flag always does."""
    monkeypatch.setenv("RELGRAPH_DEBUG", "1")
    assert debug_enabled()
    for off in ("0", ""):
        monkeypatch.setenv("RELGRAPH_DEBUG", off)
        assert not debug_enabled() and debug_enabled(True)


def test_old_private_names_still_import() -> None:
    """relgraph._guard still offers every name it had, the same objects as the public homes."""
    from relgraph import _guard, cli

    for name in _guard.__all__:
        home = guard if name in guard.__all__ else cli
        assert getattr(_guard, name) is getattr(home, name), name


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
