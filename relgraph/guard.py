"""Bad-input guards for files read and written: bounded JSON, output paths checked before work.

Files are written whole or not at all (:func:`atomic_file`, :func:`write_atomic`): a temporary
file in the same folder, flushed to disk, then renamed over the target.

Every helper raises :class:`InputError` (a :class:`~relgraph.RelGraphError` and a ``ValueError``)
with one line that names the file or option, which both command lines print and turn into exit
status 2 (:mod:`relgraph.cli` holds the argparse side). Also here, for library code as much as
for the command lines: :func:`one_line` messages, the ``RELGRAPH_DEBUG`` switch and
:func:`quiet_stderr` for what C libraries print.
"""

from __future__ import annotations

import contextlib
import os
import stat
import sys
import tempfile
import unicodedata
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import pydantic_core

from relgraph._errors import RelGraphError

__all__ = [
    "DEBUG_ENV",
    "InputError",
    "atomic_file",
    "check_output_path",
    "debug_enabled",
    "one_line",
    "parse_json",
    "quiet_stderr",
    "read_json",
    "write_atomic",
]

#: Set to ``1`` to get the traceback of an unexpected error (as ``--debug`` does).
DEBUG_ENV = "RELGRAPH_DEBUG"


class InputError(RelGraphError, ValueError):
    """Bad command-line input; the message is one line naming the file or option.

    Examples
    --------
    >>> isinstance(InputError("scene.json: no such file"), ValueError)
    True
    """


def one_line(text: object) -> str:
    """A message as one printable line: whitespace runs become one space, other controls escapes.

    Examples
    --------
    >>> one_line("bad\\n  value")
    'bad value'
    >>> one_line("nul\\x00 here")
    'nul\\\\x00 here'
    """
    words = " ".join(str(text).split())
    # NUL, escape, DEL... are not whitespace; shown as escapes they cannot corrupt a terminal
    words = "".join(
        char.encode("unicode_escape").decode("ascii")
        if unicodedata.category(char) in ("Cc", "Cs")
        else char
        for char in words
    )
    return words or type(text).__name__


def parse_json(text: str | bytes, name: str) -> Any:
    """Parse JSON text with bounded nesting and number size; errors name ``name``.

    Python's ``json`` module recurses once per nesting level (``RecursionError`` past about
    1,000 levels) and refuses integers of more than 4,300 digits with a bare ``ValueError``;
    pydantic's parser stops both with a message and a position, as it does inside
    ``Scene.model_validate_json``.

    Raises
    ------
    InputError
        ``<name>: not JSON: <reason> at line L column C``.

    Examples
    --------
    >>> parse_json('{"objects": []}', "scene.json")
    {'objects': []}
    >>> parse_json("[" * 5000, "deep.json")
    Traceback (most recent call last):
    ...
    relgraph.guard.InputError: deep.json: not JSON: recursion limit exceeded at line 1 column 202
    """
    try:
        return pydantic_core.from_json(text)
    except ValueError as err:
        raise InputError(f"{name}: not JSON: {one_line(err)}") from err


def read_json(source: str | os.PathLike[str], *, what: str = "file") -> Any:
    """Read and parse a JSON file, or stdin for ``"-"``; every failure is one line.

    Parameters
    ----------
    source : str or os.PathLike
        The file, or ``"-"`` for stdin. A UTF-8 byte-order mark is allowed.
    what : str
        What the file should be, for the messages (``"Scene JSON object"``).

    Raises
    ------
    InputError
        Missing file, a folder, unreadable or not UTF-8, empty, or not JSON.

    Examples
    --------
    >>> read_json("no-such-file.json")
    Traceback (most recent call last):
    ...
    relgraph.guard.InputError: no-such-file.json: no such file
    """
    name = "<stdin>" if str(source) == "-" else one_line(os.fspath(source))
    try:
        if str(source) == "-":
            raw = sys.stdin.buffer.read() if hasattr(sys.stdin, "buffer") else sys.stdin.read()
            text = raw.decode("utf-8-sig") if isinstance(raw, bytes) else raw.removeprefix("\ufeff")
        else:
            path = Path(source)
            if path.is_dir():
                raise InputError(f"{name}: is a directory, not a {what}")
            text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError as err:
        raise InputError(f"{name}: no such file") from err
    except (OSError, UnicodeDecodeError, ValueError) as err:
        if isinstance(err, InputError):
            raise
        # ValueError: a path with a NUL byte; OSError: permissions, a name too long, EIO
        reason = getattr(err, "strerror", None) or err
        raise InputError(f"{name}: cannot read: {one_line(reason)}") from err
    if not text.strip():
        raise InputError(f"{name}: empty file, expected a {what}")
    return parse_json(text, name)


def check_output_path(
    path: str | os.PathLike[str],
    option: str,
    suffixes: Iterable[str] | None = None,
    *,
    create_parents: bool = False,
) -> Path:
    """Check that an output file can be written, before any work is done.

    Parameters
    ----------
    path : str or os.PathLike
        The file to be written (it may exist; it is not created here).
    option : str
        The option that named it, for the message (``"--out"``).
    suffixes : iterable of str, optional
        Extensions a writer supports (``(".png", ".jpg")``), compared case-insensitively.
    create_parents : bool, default False
        The writer creates missing parent folders: then the nearest existing ancestor must be
        a writable folder instead.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    InputError
        Empty name, a NUL byte, an unsupported extension, a folder, a missing parent folder,
        a place this process may not write, or a write-protected file (no write permission
        bit at all: refused for root too, who could otherwise replace it).

    Examples
    --------
    >>> check_output_path("tree.png", "--tree", (".png", ".jpg")).name
    'tree.png'
    >>> check_output_path("tree.gif", "--tree", (".png", ".jpg"))
    Traceback (most recent call last):
    ...
    relgraph.guard.InputError: --tree tree.gif: unsupported extension '.gif'; use .png or .jpg
    """
    text = os.fspath(path)
    if not text:
        raise InputError(f"{option}: empty path")
    if "\x00" in text:
        raise InputError(f"{option} {text!r}: a path cannot contain a NUL byte")
    out = Path(text)
    where = f"{option} {text}"
    if out.is_dir():
        raise InputError(f"{where}: is a folder, expected a file name")
    if suffixes is not None:
        allowed = tuple(s.lower() for s in suffixes)
        if out.suffix.lower() not in allowed:
            got = f"unsupported extension {out.suffix!r}" if out.suffix else "no extension"
            raise InputError(f"{where}: {got}; use {' or '.join(allowed)}")
    parent = out.parent
    if create_parents:
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if not parent.exists():
        raise InputError(f"{where}: folder '{parent}' does not exist")
    if not parent.is_dir():
        raise InputError(f"{where}: '{parent}' is not a folder")
    if out.exists() and (not os.access(out, os.W_OK) or _write_protected(out)):
        raise InputError(f"{where}: the file is not writable")
    if not out.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{where}: folder '{parent}' is not writable")
    return out


def _write_protected(path: Path) -> bool:
    """A regular file without any write permission bit (``chmod a-w``): the owner protected it."""
    try:
        info = path.stat()
    except OSError:
        return False
    return stat.S_ISREG(info.st_mode) and not info.st_mode & 0o222


@contextlib.contextmanager
def atomic_file(
    path: str | os.PathLike[str],
    mode: str = "wb",
    *,
    option: str | None = None,
    encoding: str | None = None,
) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success flush, fsync and rename it over ``path``.

    A crash, Ctrl-C or full disk therefore leaves either the old file or the new one, never
    half of one, and the temporary file is removed on any failure. A file that exists keeps
    its permission bits; a new one gets the umask's (as ``open`` gives). A target that is not
    a regular file (``/dev/null``, a pipe) is written in place: renaming over a device would
    replace it.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write; its folder must exist.
    mode : {"wb", "w"}
        Binary or text.
    option : str, optional
        The option that named the file (``"--json"``), for the messages.
    encoding : str, optional
        For text mode (default UTF-8).

    Raises
    ------
    InputError
        If the target is write-protected or not writable (as :func:`check_output_path`), or
        the write fails (``OPTION PATH: cannot write: No space left on device``).

    Examples
    --------
    >>> import tempfile
    >>> target = Path(tempfile.mkdtemp()) / "out.json"
    >>> with atomic_file(target, "w") as handle:
    ...     _ = handle.write("{}")
    >>> target.read_text(), sorted(p.name for p in target.parent.iterdir())
    ('{}', ['out.json'])
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_file mode must be 'wb' or 'w'; got {mode!r}")
    target = Path(path)
    where = f"{option} {os.fspath(path)}" if option else os.fspath(path)
    kwargs: dict[str, Any] = {"encoding": encoding or "utf-8"} if mode == "w" else {}
    try:
        info = target.stat()
    except FileNotFoundError:
        info = None
    except OSError as err:
        raise InputError(f"{where}: cannot write: {one_line(err.strerror or err)}") from err
    if info is not None and not stat.S_ISREG(info.st_mode):
        if stat.S_ISDIR(info.st_mode):
            raise InputError(f"{where}: is a folder, expected a file name")
        try:
            with open(target, mode, **kwargs) as handle:
                yield handle
        except OSError as err:
            raise InputError(f"{where}: cannot write: {one_line(err.strerror or err)}") from err
        return
    if info is not None and (_write_protected(target) or not os.access(target, os.W_OK)):
        raise InputError(f"{where}: the file is not writable")
    # open() rather than mkstemp so a new file gets the umask's permissions, not 0600
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        try:
            with open(tmp, mode, **kwargs) as handle:
                yield handle
                handle.flush()
                os.fsync(handle.fileno())
            if info is not None:
                os.chmod(tmp, stat.S_IMODE(info.st_mode))
            os.replace(tmp, target)
        except OSError as err:
            raise InputError(f"{where}: cannot write: {one_line(err.strerror or err)}") from err
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    with contextlib.suppress(OSError):  # the rename itself survives a power cut once synced
        folder = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)


def write_atomic(
    path: str | os.PathLike[str], data: str | bytes, *, option: str | None = None
) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` whole or not at all (:func:`atomic_file`).

    Examples
    --------
    >>> import tempfile
    >>> write_atomic(Path(tempfile.mkdtemp()) / "a.txt", "hello\\n").read_text()
    'hello\\n'
    """
    with atomic_file(path, "w" if isinstance(data, str) else "wb", option=option) as handle:
        handle.write(data)
    return Path(path)


def debug_enabled(flag: bool = False) -> bool:
    """True if ``--debug`` was given or ``RELGRAPH_DEBUG`` is set to anything but ``""``/``0``.

    Examples
    --------
    >>> debug_enabled(True)
    True
    """
    return bool(flag) or os.environ.get(DEBUG_ENV, "") not in ("", "0")


@contextlib.contextmanager
def quiet_stderr(*, show: bool = False) -> Iterator[None]:
    """Keep what C libraries write to file descriptor 2 off the user's terminal.

    libpng and OpenCV print warnings straight to fd 2, bypassing ``sys.stderr``; inside this
    block fd 2 points at a temporary file, which is copied to the real stderr afterwards only
    when ``show`` is true (``--debug``). Python's own ``sys.stderr`` writes are unaffected when
    ``sys.stderr`` is not fd 2 (pytest capture, ``redirect_stderr``). Where fd 2 cannot be
    duplicated (no such descriptor), the block runs unchanged.

    Examples
    --------
    >>> with quiet_stderr():
    ...     _ = os.write(2, b"libpng warning: iCCP: known incorrect sRGB profile\\n")
    """
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    sink = tempfile.TemporaryFile()
    try:
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
        if show:
            sink.seek(0)
            chatter = sink.read()
            if chatter:
                os.write(2, chatter)
    finally:
        os.close(saved)
        sink.close()
