"""Every ```python block of README.md and docs/*.md runs, one namespace per file, in order."""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Modules of the optional extras (vision, sim): a page whose code needs a missing one is skipped.
EXTRAS = {"torch", "torchvision", "cv2", "matplotlib", "tqdm", "pybullet"}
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
def test_python_blocks_run(path: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Each ```python block of the file runs without error, sharing one namespace per file.

    The blocks' ``tempfile.mkdtemp()`` folders land in ``tmp_path`` (removed once it passes).
    """
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    namespace: dict[str, object] = {"__name__": f"docs_{path.stem}"}
    for line, code in python_blocks(path.read_text(encoding="utf-8")):
        # Leading newlines make a traceback point at the block's real line in the file.
        compiled = compile("\n" * (line - 1) + code, str(path), "exec")
        try:
            exec(compiled, namespace)
        except ModuleNotFoundError as err:
            if err.name not in EXTRAS:
                raise
            pytest.skip(f"{path.name} line {line} needs {err.name} (an optional extra)")


LINK = re.compile(r"\]\(([^)\s]+)\)")
LINKED_FILES = DOC_FILES + sorted((ROOT / "configs").rglob("*.md"))


def heading_anchors(text: str) -> set[str]:
    """The #anchors GitHub gives the Markdown headings of a text (code fences skipped)."""
    anchors: set[str] = set()
    seen: dict[str, int] = {}
    for heading in re.findall(
        r"^#{1,6} (.+)$", re.sub(r"^```.*?^```", "", text, flags=re.S | re.M), re.M
    ):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        anchors.add(f"{slug}-{seen[slug]}" if slug in seen else slug)
        seen[slug] = seen.get(slug, 0) + 1
    return anchors


def links(path: Path) -> list[str]:
    """The link targets of a Markdown file, outside code fences."""
    return LINK.findall(
        re.sub(r"^```.*?^```", "", path.read_text(encoding="utf-8"), flags=re.S | re.M)
    )


def test_heading_anchors() -> None:
    """Anchors are lower-case, punctuation dropped, spaces as dashes, repeats numbered."""
    text = "# A `b` — c\n## Data\n```bash\n# not a heading\n```\n### Data\n"
    assert heading_anchors(text) == {"a-b--c", "data", "data-1"}


@pytest.mark.parametrize("path", LINKED_FILES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(path: Path) -> None:
    """Every relative link names a file that exists and, with a #anchor, a heading in it."""
    for target in links(path):
        if re.match(r"^[a-z]+:", target):
            continue
        name, _, anchor = target.partition("#")
        dest = (path.parent / name).resolve() if name else path
        assert dest.exists(), f"{path.name}: {target}: no such file"
        if anchor and dest.suffix == ".md":
            anchors = heading_anchors(dest.read_text(encoding="utf-8"))
            assert anchor in anchors, f"{path.name}: {target}: no such heading"


def test_index_links_every_page_and_command() -> None:
    """docs/index.md links every page of docs/ and names every command of both CLIs."""
    from relgraph.cli import build_parser
    from relgraph_vision.cli import COMMANDS

    index = ROOT / "docs" / "index.md"
    linked = {target.partition("#")[0] for target in links(index)}
    pages = {p.name for p in (ROOT / "docs").iterdir() if p.is_file() and p != index}
    assert pages - linked == set()
    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    text = index.read_text(encoding="utf-8")
    named = [f"`relgraph {c}`" for c in sub.choices]
    named += [f"`relgraph-vision {c}`" for c in COMMANDS]
    assert [n for n in named if n not in text] == []
