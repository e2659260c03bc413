"""Shared fixtures of the vision tests."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op thread: on a small shared CPU, two threads per test process thrash."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def without_torch():
    """Run Python ``code`` in a fresh process where any ``import torch`` raises ImportError
    (one thread, the repository on the path) and return its standard output and error; the
    process must exit 0 and must not have imported torch."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    prelude = 'import sys\nsys.modules["torch"] = None  # any `import torch` now raises\n'
    check = '\nassert sys.modules.get("torch") is None, "torch was imported"\n'

    def run(code: str) -> tuple[str, str]:
        proc = subprocess.run(
            [sys.executable, "-c", prelude + code + check],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=root,
            env={"OMP_NUM_THREADS": "1", "PATH": "", "PYTHONPATH": str(root)},
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc.stdout, proc.stderr

    return run


def _same_scene(expected, got) -> None:
    """Same objects (ids, labels), boxes and grasps within 2 px, relations within 0.02, and each
    object's mask the same up to one row and one column of its box.

    The graph's mask probabilities agree with torch's to float rounding (1e-6), so a pixel
    whose probability is that close to 0.5 may flip; and the paste cuts each box to integer
    corners, so a corner within rounding of an integer may move by one pixel, shifting one row
    or column of the box. Nothing else may differ.
    """
    assert got.ids == expected.ids
    for a, b in zip(expected.objects, got.objects, strict=True):
        assert a.label == b.label
        assert np.abs(np.subtract(a.bbox, b.bbox)).max() <= 2.0
        assert abs(a.score - b.score) <= 0.02
        assert len(a.grasps) == len(b.grasps)
        for g, h in zip(a.grasps, b.grasps, strict=True):
            assert max(abs(g.x - h.x), abs(g.y - h.y), abs(g.w - h.w), abs(g.h - h.h)) <= 2.0
            assert abs(g.theta - h.theta) <= 1e-3
        assert (a.mask is None) == (b.mask is None)
        if a.mask is not None:
            x1, y1, x2, y2 = a.bbox
            differ = int((a.mask.to_array() != b.mask.to_array()).sum())
            assert differ <= (x2 - x1 + 1) + (y2 - y1 + 1), (a.id, differ)
    assert np.abs(got.to_matrix() - expected.to_matrix()).max(initial=0.0) <= 0.02


@pytest.fixture
def assert_same_scene():
    """The check that two runtimes gave one Scene (``_same_scene``): the ONNX tests'."""
    return _same_scene
