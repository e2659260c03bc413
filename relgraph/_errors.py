"""Exception tree of relgraph.

Every error is a :class:`RelGraphError` and also a builtin exception, so callers may catch either.
"""

from __future__ import annotations

__all__ = ["RelGraphError", "SceneError", "TargetNotFoundError"]


class RelGraphError(Exception):
    """Base class of every error raised by relgraph."""


class SceneError(RelGraphError, ValueError):
    """A scene, matrix or plan input is malformed; the message names the offending entry."""


class TargetNotFoundError(RelGraphError, LookupError):
    """A target or object id is not in the scene; the message lists the labels present."""

    def __str__(self) -> str:
        # LookupError (via KeyError-like repr) would quote the message; keep it plain.
        return str(self.args[0]) if self.args else ""
