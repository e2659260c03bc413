"""The ``relgraph-vision`` subcommands, one module each; ``relgraph_vision.cli`` dispatches to them.

A module ``NAME`` defines ``configure_NAME(parser)`` and ``run_NAME(args) -> int`` (``train``
also defines ``ablation``'s); the shared options and :class:`UsageError` are in ``_options``.
The library modules they call take typed arguments and know nothing of argparse.
"""

from __future__ import annotations

from relgraph_vision.commands._options import UsageError

__all__ = ["UsageError"]
