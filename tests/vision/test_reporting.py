"""Tests of relgraph_vision.reporting: percentages, Markdown tables and JSON-safe values."""

from __future__ import annotations

import json
import math

from relgraph_vision import reporting
from relgraph_vision.reporting import jsonable, markdown_table, percent


def test_percent_one_decimal_and_a_dash_for_no_figure():
    """A fraction prints as a percentage with one decimal; None and NaN print as the dash."""
    assert percent(0.5) == "50.0" and percent(1) == "100.0" and percent(0.0004) == "0.0"
    assert percent(None) == percent(math.nan) == reporting.MISSING == "–"


def test_markdown_table_pads_every_column_to_its_widest_cell():
    """All lines have the same width and the separator is as wide as each column."""
    lines = markdown_table(["a", "long header"], [["wide cell", "x"], ["y", "z"]])
    assert len({len(line) for line in lines}) == 1
    assert lines[1] == "| --------- | ----------- |"


def test_jsonable_is_standard_json_without_touching_the_input():
    """NaN and infinity become null, int keys strings, tuples lists; the input is unchanged."""
    value = {"AP": {"pen": math.nan}, 2: (1.0, math.inf), "rows": [{"n": 3}]}
    out = jsonable(value)
    text = json.dumps(out, allow_nan=False)
    assert json.loads(text) == {"AP": {"pen": None}, "2": [1.0, None], "rows": [{"n": 3}]}
    assert math.isnan(value["AP"]["pen"]) and value[2] == (1.0, math.inf)
