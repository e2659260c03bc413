"""The evaluation protocols of the metrics: the project's default and the VMRN authors' code.

Each field of :class:`Protocol` is one point where the two differ; the metrics consult it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from relgraph import RelGraphError

__all__ = ["PROTOCOLS", "Protocol", "ProtocolError", "resolve_protocol"]


class ProtocolError(RelGraphError, ValueError):
    """An unknown evaluation protocol was named; the message lists the known ones."""


@dataclass(frozen=True)
class Protocol:
    """How the metrics of :mod:`relgraph_vision.metrics` settle each boundary convention.

    Parameters
    ----------
    name : str
        ``"default"`` or ``"vmrn"``.
    box_extent : float
        Added to ``x2`` and ``y2`` before an IoU: 0 for continuous coordinates, 1 for the VOC
        convention that an integer box covers the pixels ``x1..x2`` inclusive (the "+1").
    strict_score : bool
        A score threshold keeps ``score > threshold`` (True) or ``score >= threshold``.
    skip_difficult : bool
        mAP ignores ground-truth objects flagged difficult: not positives, and a detection
        whose best overlap is one is neither a hit nor a miss.
    exact_ap_levels : bool
        The 11 recall levels of VOC07 AP are ``numpy.arange(0, 1.1, 0.1)`` compared exactly
        (so 0.3 falls short of the level 0.30000000000000004); False tolerates 1e-12.
    last_of_iou_ties : bool
        Relation matching: of equally overlapping free ground-truth boxes, take the last
        (True) or the first.
    vacuous_precision : bool
        OP with no predicted pair and nothing to find is 1.0 (True) or always 0.0.
    grasp_map : {"claimed", "per_object"}
        mAP-G's routine: ``"claimed"`` scores the detections claimed as in mAP by their top-1
        grasp (11-point AP); ``"per_object"`` is VMRN's ``evaluate_multigrasp_MRFPPI``.

    Examples
    --------
    >>> PROTOCOLS["vmrn"].keep([0.4, 0.5, 0.6], 0.5).tolist()
    [False, False, True]
    >>> PROTOCOLS["default"].keep([0.4, 0.5, 0.6], 0.5).tolist()
    [False, True, True]
    """

    name: str
    box_extent: float
    strict_score: bool
    skip_difficult: bool
    exact_ap_levels: bool
    last_of_iou_ties: bool
    vacuous_precision: bool
    grasp_map: Literal["claimed", "per_object"]

    def keep(self, scores: Any, threshold: float | None) -> np.ndarray:
        """bool [K]: which scores pass ``threshold`` (all when it is None)."""
        s = np.asarray(scores, dtype=np.float64).reshape(-1)
        if threshold is None:
            return np.ones(s.shape, dtype=bool)
        return s > threshold if self.strict_score else s >= threshold

    def extend(self, boxes: Any) -> np.ndarray:
        """float64 [N, 4] boxes with ``box_extent`` added to x2 and y2, ready for an IoU."""
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        if self.box_extent:
            b = b + np.array([0.0, 0.0, self.box_extent, self.box_extent])
        return b


#: The protocols by name. ``default`` is the project's own; ``vmrn`` reproduces the VMRN
#: reference implementation (docs/evaluation.md lists each difference).
PROTOCOLS: Mapping[str, Protocol] = MappingProxyType(
    {
        "default": Protocol(
            name="default",
            box_extent=0.0,
            strict_score=False,
            skip_difficult=False,
            exact_ap_levels=False,
            last_of_iou_ties=False,
            vacuous_precision=True,
            grasp_map="claimed",
        ),
        "vmrn": Protocol(
            name="vmrn",
            box_extent=1.0,
            strict_score=True,
            skip_difficult=True,
            exact_ap_levels=True,
            last_of_iou_ties=True,
            vacuous_precision=False,
            grasp_map="per_object",
        ),
    }
)


def resolve_protocol(protocol: str | Protocol) -> Protocol:
    """The :class:`Protocol` named ``protocol`` (a Protocol passes through).

    Raises
    ------
    ProtocolError
        (a ``ValueError``) if the name is not a key of :data:`PROTOCOLS`.

    Examples
    --------
    >>> resolve_protocol("vmrn").box_extent
    1.0
    >>> try:
    ...     resolve_protocol("voc")
    ... except ValueError as err:
    ...     print(err)
    unknown evaluation protocol 'voc'; known: default, vmrn
    """
    if isinstance(protocol, Protocol):
        return protocol
    try:
        return PROTOCOLS[protocol]
    except (KeyError, TypeError):
        raise ProtocolError(
            f"unknown evaluation protocol {protocol!r}; known: {', '.join(PROTOCOLS)}"
        ) from None
