"""Constrained type aliases shared by the relgraph models.

Pydantic validates these at the edges; the numeric core never sees an unchecked value.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

__all__ = [
    "Angle",
    "Confidence",
    "FiniteFloat",
    "NonNegativeFloat",
    "ObjectId",
    "Probability",
    "RelationKind",
]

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
#: An object id: a non-empty string.
ObjectId = Annotated[str, Field(min_length=1)]
#: The state a relation record names for its ordered pair (subject, object).
RelationKind = Literal["on", "under", "no_rel"]
