"""Tests of relgraph.guard: bounded JSON, output-path checks, one-line messages, quiet stderr."""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

import relgraph
from relgraph.guard import (
    InputError,
    atomic_file,
    check_output_path,
    debug_enabled,
    one_line,
    parse_json,
    quiet_stderr,
    read_json,
    write_atomic,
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


def test_check_output_path_extensions_ignore_case(tmp_path) -> None:
    """Extensions match whatever their case: tree.PNG and tree.Jpg pass (.png, .jpg), and
    suffixes given in capitals accept lower-case names."""
    for name in ("tree.PNG", "tree.Jpg", "tree.png"):
        assert check_output_path(tmp_path / name, "--tree", (".png", ".jpg")).name == name
    assert check_output_path(tmp_path / "tree.png", "--tree", (".PNG",)).name == "tree.png"
    with pytest.raises(InputError, match="unsupported extension '.GIF'; use .png or .jpg"):
        check_output_path(tmp_path / "tree.GIF", "--tree", (".png", ".JPG"))


_UNPRIVILEGED = 65534  # "nobody" on Linux
_CHECK_AS_NOBODY = """
import json, sys
from relgraph.guard import InputError, check_output_path
print("ready", flush=True)
out = {}
for path in sys.argv[1:]:
    try:
        check_output_path(path, "--out")
        out[path] = "accepted"
    except InputError as err:
        out[path] = str(err)
print(json.dumps(out))
"""


@pytest.mark.skipif(not hasattr(os, "setuid"), reason="needs POSIX users")
def test_check_output_path_refuses_unwritable_as_an_unprivileged_user(tmp_path_factory) -> None:
    """A read-only folder and a read-only file are refused as not writable, checked by a child
    process running as an unprivileged user, so that this runs as root too (CI)."""
    # As root, drop to "nobody" in the child (setpriv where present, else Popen's user=);
    # as any other user the child runs as that user, who may not write 0o555 folders either.
    command, drop = [sys.executable], {}
    if os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv:
            ids = [f"--reuid={_UNPRIVILEGED}", f"--regid={_UNPRIVILEGED}", "--clear-groups"]
            command = [setpriv, *ids, sys.executable]
        else:
            drop = {"user": _UNPRIVILEGED, "group": _UNPRIVILEGED, "extra_groups": []}
    base = Path(tempfile.mkdtemp(prefix="relgraph-unwritable-"))
    try:
        base.chmod(0o755)  # the child may look in, and write nowhere
        locked = base / "locked"
        locked.mkdir()
        frozen = base / "frozen.png"
        frozen.write_text("x")
        free = base / "free"
        free.mkdir()
        free.chmod(0o777)
        locked.chmod(0o555)
        frozen.chmod(0o444)
        paths = [str(locked / "out.png"), str(frozen), str(free / "out.png")]
        root = Path(__file__).resolve().parents[1]
        try:
            result = subprocess.run(
                [*command, "-c", _CHECK_AS_NOBODY, *paths],
                capture_output=True,
                text=True,
                cwd=base,
                env={**os.environ, "PYTHONPATH": str(root)},
                timeout=120,
                **drop,
            )
        except PermissionError as err:  # the unprivileged user may not execute this Python
            pytest.skip(f"an unprivileged user cannot run this Python here: {err}")
        if not result.stdout.startswith("ready"):
            pytest.skip(f"an unprivileged user cannot run this Python here: {result.stderr[-200:]}")
        assert result.returncode == 0, result.stderr
        got = json.loads(result.stdout.splitlines()[1])
        assert got[paths[0]] == f"--out {paths[0]}: folder '{locked}' is not writable"
        assert got[paths[1]] == f"--out {paths[1]}: the file is not writable"
        assert got[paths[2]] == "accepted"
    finally:
        locked.chmod(0o755)
        for path in sorted(base.rglob("*"), reverse=True):
            path.unlink() if path.is_file() else path.rmdir()
        base.rmdir()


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


def test_write_protected_file_is_refused_even_for_root(tmp_path) -> None:
    """A file with no write bit (chmod 444) is refused by the output check and by the atomic
    writer, root included (who could otherwise replace it): the file keeps its bytes."""
    frozen = tmp_path / "model.pt"
    frozen.write_text("precious")
    frozen.chmod(0o444)
    try:
        with pytest.raises(InputError, match=r"^--out .*model.pt: the file is not writable$"):
            check_output_path(frozen, "--out")
        with pytest.raises(InputError, match=r"^--out .*model.pt: the file is not writable$"):
            write_atomic(frozen, "new", option="--out")
        assert frozen.read_text() == "precious"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt"]
    finally:
        frozen.chmod(0o644)


def test_atomic_file_keeps_old_file_on_failure_and_mode_on_success(tmp_path) -> None:
    """An exception (or Ctrl-C) inside the block leaves the old file and no temporary file; a
    successful replacement keeps the old file's permission bits."""
    target = tmp_path / "config.json"
    target.write_text("old")
    target.chmod(0o640)
    for error in (RuntimeError("disk"), KeyboardInterrupt()):
        with pytest.raises(type(error)), atomic_file(target, "w") as handle:
            handle.write("half a fi")
            raise error
        assert target.read_text() == "old"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]
    write_atomic(target, b"new")
    assert target.read_bytes() == b"new" and (target.stat().st_mode & 0o777) == 0o640


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_atomic_file_writes_devices_in_place_and_names_the_option() -> None:
    """A device is written in place, never renamed over; a full disk is one line naming the
    option and the file."""
    write_atomic("/dev/null", "x")
    assert Path("/dev/null").is_char_device()
    with pytest.raises(InputError, match=r"^--json /dev/full: cannot write: No space left"):
        write_atomic("/dev/full", "x" * 100_000, option="--json")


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
