"""Every ```python block of README.md and docs/*.md runs, one namespace per file, in order."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.DOTALL | re.MULTILINE)
DOC_FILES = sorted(
    [p for p in [ROOT / "README.md"] if p.exists()] + list((ROOT / "docs").glob("*.md")),
    key=lambda p: p.relative_to(ROOT).as_posix(),
)


def python_blocks(text: str) -> list[tuple[int, str]]:
    """The ```python blocks of a Markdown text with the line number each starts on."""
    return [(text.count("\n", 0, m.start()) + 2, m.group(1)) for m in FENCE.finditer(text)]


def test_block_extraction() -> None:
    """Only ```python fences are taken, with their line numbers; other fences are skipped."""
    text = "intro\n```python\nx = 1\n```\n```bash\nls\n```\n```python\ny = x\n```\n"
    assert python_blocks(text) == [(3, "x = 1\n"), (9, "y = x\n")]


def test_docs_are_found() -> None:
    """The README and the docs pages are collected (so the parametrized test is not empty)."""
    names = {p.relative_to(ROOT).as_posix() for p in DOC_FILES}
    assert {"docs/index.md", "docs/planning.md", "docs/cli.md", "docs/formats.md"} <= names


@pytest.mark.parametrize("path", DOC_FILES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_python_blocks_run(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each ```python block of the file runs without error, sharing one namespace per file."""
    monkeypatch.chdir(ROOT)
    namespace: dict[str, object] = {"__name__": f"docs_{path.stem}"}
    for line, code in python_blocks(path.read_text(encoding="utf-8")):
        # Leading newlines make a traceback point at the block's real line in the file.
        compiled = compile("\n" * (line - 1) + code, str(path), "exec")
        exec(compiled, namespace)
