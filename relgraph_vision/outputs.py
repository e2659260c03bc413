"""Output folders of the commands (datasets, training runs, demo pictures): the data-safety rules.

Nothing a user made is replaced unless asked, and a folder written whole (a dataset) is built
beside its place, marked incomplete, and renamed into place only once it is complete.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path

__all__ = [
    "INCOMPLETE_MARKER",
    "IncompleteFolderError",
    "check_complete",
    "existing_outputs",
    "refuse_existing",
    "staged_folder",
]

#: The file that marks a folder still being written (or whose writing was killed).
INCOMPLETE_MARKER = ".incomplete"


class IncompleteFolderError(ValueError):
    """A folder whose writing did not finish (it holds :data:`INCOMPLETE_MARKER`)."""


def existing_outputs(folder: str | os.PathLike[str], names: Iterable[str]) -> list[str]:
    """Which of ``names`` already exist in ``folder`` (sorted; none when it does not exist).

    Examples
    --------
    >>> existing_outputs("no-such-folder", ["model.pt"])
    []
    """
    root = Path(folder)
    return sorted(name for name in names if (root / name).exists() or (root / name).is_symlink())


def refuse_existing(
    folder: str | os.PathLike[str], names: Iterable[str], *, what: str, hint: str
) -> None:
    """Raise ``FileExistsError`` if ``folder`` already holds any of ``names``.

    The message names the folder, the files found, and ``hint`` (how to go on: ``--resume``,
    ``--force`` or another folder).

    Examples
    --------
    >>> refuse_existing("no-such-folder", ["model.pt"], what="a run", hint="choose another --out")
    """
    found = existing_outputs(folder, names)
    if found:
        shown = ", ".join(found[:4]) + (f" and {len(found) - 4} more" if len(found) > 4 else "")
        raise FileExistsError(f"'{folder}' already holds {what} ({shown}); {hint}")


def check_complete(folder: str | os.PathLike[str], what: str = "dataset") -> None:
    """Refuse a folder whose writing was interrupted (it still holds :data:`INCOMPLETE_MARKER`).

    Raises
    ------
    IncompleteFolderError
        A ``ValueError`` naming the folder.

    Examples
    --------
    >>> check_complete("no-such-folder")
    """
    if (Path(folder) / INCOMPLETE_MARKER).exists():
        raise IncompleteFolderError(
            f"'{folder}' is an incomplete {what}: its writing was interrupted before the end "
            f"(it still holds {INCOMPLETE_MARKER}); write it again"
        )


@contextlib.contextmanager
def staged_folder(out: str | os.PathLike[str], *, replace: bool = False) -> Iterator[Path]:
    """Yield an empty folder beside ``out`` to write into; it becomes ``out`` once complete.

    The folder (``.<name>.partial-<pid>`` in ``out``'s parent, so on the same file system)
    holds :data:`INCOMPLETE_MARKER` while it is written. When the block ends normally the
    marker goes and the folder is renamed to ``out``; a previous ``out`` (only with
    ``replace``; an empty folder needs nothing) is moved aside first and then removed. When
    the block fails or is interrupted the staged folder is removed and ``out`` is as it was.
    Killed outright, the process leaves the hidden, marked staging folder, which loaders
    refuse (:func:`check_complete`).

    Parameters
    ----------
    out : str or os.PathLike
        The folder to create or replace (a symbolic link: the folder it points to).
    replace : bool, default False
        Replace an existing non-empty ``out``; otherwise that is a ``FileExistsError``.

    Examples
    --------
    >>> import tempfile
    >>> target = Path(tempfile.mkdtemp()) / "data"
    >>> with staged_folder(target) as work:
    ...     _ = (work / "a.txt").write_text("a")
    >>> sorted(p.name for p in target.iterdir())
    ['a.txt']
    """
    target = Path(out)
    if target.is_symlink():
        target = target.resolve()
    if target.exists() and not target.is_dir():
        raise NotADirectoryError(f"'{out}' exists and is not a folder")
    occupied = target.is_dir() and any(target.iterdir())
    if occupied and not replace:
        raise FileExistsError(f"'{out}' is not empty")
    target.parent.mkdir(parents=True, exist_ok=True)
    work = target.parent / f".{target.name}.partial-{os.getpid()}"
    if work.exists():  # left by a killed process of the same id
        shutil.rmtree(work)
    work.mkdir()
    (work / INCOMPLETE_MARKER).write_text("being written\n", encoding="utf-8")
    old = None
    try:
        yield work
        (work / INCOMPLETE_MARKER).unlink()
        if target.is_dir():
            if occupied:
                old = target.parent / f".{target.name}.old-{os.getpid()}"
                os.replace(target, old)
            else:
                target.rmdir()
        os.replace(work, target)
    except BaseException:
        if old is not None and not target.exists():
            os.replace(old, target)  # the previous folder goes back where it was
            old = None
        shutil.rmtree(work, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
