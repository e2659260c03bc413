"""Constrained type aliases shared by the relgraph models.

Pydantic validates these at the edges; the numeric core never sees an unchecked value.
"""

from __future__ import annotations

import unicodedata
from typing import Annotated, Literal

from pydantic import AfterValidator, Field

__all__ = [
    "Angle",
    "Confidence",
    "FiniteFloat",
    "Label",
    "NonNegativeFloat",
    "ObjectId",
    "Probability",
    "RelationKind",
    "forbidden_character",
]

# Unicode categories an id or label may not contain: control characters (C0, DEL and C1: newline,
# tab, NUL, escape...), the line and paragraph separators, and lone surrogates (not encodable).
_FORBIDDEN_CATEGORIES = frozenset({"Cc", "Zl", "Zp", "Cs"})


def forbidden_character(text: str) -> str | None:
    """The first character of ``text`` that ids and labels may not contain, else None.

    Forbidden are control characters (newline, tab, NUL, escape, DEL, the C1 range), the
    Unicode line and paragraph separators and lone surrogates: they would forge lines in the
    text output, break DOT and PDDL files, or could not be written as UTF-8. Everything else
    (spaces, punctuation, any script, emoji) is allowed.

    Examples
    --------
    >>> forbidden_character("tape-0"), forbidden_character("ta\\npe")
    (None, '\\n')
    """
    for char in text:
        if unicodedata.category(char) in _FORBIDDEN_CATEGORIES:
            return char
    return None


def _printable(text: str) -> str:
    char = forbidden_character(text)
    if char is not None:
        raise ValueError(
            f"{text!r} contains the control character {char!r} (U+{ord(char):04X}); ids and "
            "labels may not contain control characters or line breaks"
        )
    return text


#: A finite float (NaN and infinities are rejected).
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
#: A finite float >= 0 (sizes in pixels).
NonNegativeFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
#: A probability in [0, 1].
Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
#: The confidence of a ``kind`` record, in (0, 1].
Confidence = Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]
#: A grasp angle in degrees, in (-90, 90].
Angle = Annotated[float, Field(gt=-90.0, le=90.0, allow_inf_nan=False)]
#: An object id: a non-empty string without control characters or line breaks.
ObjectId = Annotated[str, Field(min_length=1), AfterValidator(_printable)]
#: A class label: a string without control characters or line breaks (it may be empty).
Label = Annotated[str, AfterValidator(_printable)]
#: The state a relation record names for its ordered pair (subject, object).
RelationKind = Literal["on", "under", "no_rel"]
