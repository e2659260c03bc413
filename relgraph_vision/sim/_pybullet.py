"""PyBullet, imported lazily: ``relgraph_vision.sim`` imports without it, and only building a
physics world (or its dataset) needs the ``sim`` extra.
"""

from __future__ import annotations

import importlib.util
import os
import sys

__all__ = ["load_pybullet"]

_MISSING = (
    "the physics world needs pybullet, which is not installed: "
    "pip install 'relgraph[sim]' (the sim extra)"
)


def load_pybullet():
    """Import PyBullet (lazily: ``relgraph_vision.sim`` imports without it), keeping its C-level
    build banner off stderr, where a CLI's one-line errors go.

    Raises
    ------
    ImportError
        PyBullet is not installed; the message names the ``sim`` extra.
    """
    if importlib.util.find_spec("pybullet") is None:
        raise ImportError(_MISSING)
    if sys.modules.get("pybullet") is not None:
        return sys.modules["pybullet"]
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no real stderr (e.g. captured): import plainly
        saved = None
    try:
        if saved is not None:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)
            os.close(devnull)
        import pybullet
    except ImportError as err:
        raise ImportError(_MISSING) from err
    finally:
        if saved is not None:
            try:  # the banner sits in C's stdio buffer: flush it into /dev/null first
                import ctypes

                ctypes.CDLL(None).fflush(None)
            except (OSError, AttributeError):  # pragma: no cover - no C library to flush
                pass
            os.dup2(saved, 2)
            os.close(saved)
    return pybullet
