"""The committed docs/scene.schema.json equals the live Scene JSON Schema."""

from __future__ import annotations

import json
from pathlib import Path

from relgraph import Scene

SCHEMA = Path(__file__).resolve().parents[1] / "docs" / "scene.schema.json"


def test_committed_schema_matches_models() -> None:
    """Regenerate with `python -m relgraph schema > docs/scene.schema.json` when this fails."""
    assert json.loads(SCHEMA.read_text(encoding="utf-8")) == Scene.model_json_schema()


def test_example_scene_validates_against_schema_fields() -> None:
    """The shipped example uses only the top-level fields the schema declares."""
    example = json.loads((SCHEMA.parents[1] / "examples" / "tape.json").read_text())
    assert set(example) <= set(json.loads(SCHEMA.read_text())["properties"])
