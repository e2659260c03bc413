"""How figures are shown: percentages, Markdown tables and JSON-safe values, one way everywhere.

``evaluate``, ``calibration``, ``train`` and the commands print and write their figures with these.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["MISSING", "jsonable", "markdown_table", "percent"]

#: What a table shows where there is no figure (None, NaN).
MISSING = "–"


def percent(value: Any) -> str:
    """A fraction as a percentage with one decimal; "–" for None or NaN.

    Examples
    --------
    >>> percent(0.9745), percent(None), percent(float("nan"))
    ('97.5', '–', '–')
    """
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return MISSING
    return f"{100.0 * float(value):.1f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """The lines of a Markdown table, each column as wide as its widest cell.

    Examples
    --------
    >>> print("\\n".join(markdown_table(["mAP", "IA"], [["97.4", "73.8"]])))
    | mAP  | IA   |
    | ---- | ---- |
    | 97.4 | 73.8 |
    """
    header = list(header)
    table = [header, *map(list, rows)]
    widths = [max(len(r[c]) for r in table) for c in range(len(header))]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    return [line(header), line(["-" * w for w in widths]), *map(line, table[1:])]


def jsonable(value: Any) -> Any:
    """``value`` as standard JSON takes it: NaN and infinity as None, mapping keys as str.

    An AP-G with no positive (protocol vmrn) is NaN; ``{2: 0.9}`` (by object count) is written
    ``{"2": 0.9}``. Tuples become lists; nested values are converted too.

    Examples
    --------
    >>> jsonable({"AP_G": {"pen": float("nan"), "cup": 1.0}, "IA_by_count": {2: 0.5}})
    {'AP_G': {'pen': None, 'cup': 1.0}, 'IA_by_count': {'2': 0.5}}
    """
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value
