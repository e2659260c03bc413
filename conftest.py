"""Root pytest configuration: the optional extras, for the tests and the packages' doctests.

pyproject's ``--doctest-modules`` collects the Examples of every module of ``relgraph`` and
``relgraph_vision``. The core needs no extra and always runs. Without the ``vision`` extra
(torch, torchvision, OpenCV) neither ``relgraph_vision`` nor ``tests/vision`` is collected;
without the ``sim`` extra (PyBullet) the doctests that build a physics world are skipped.
"""

from __future__ import annotations

import importlib.util
import re
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent
VISION_MISSING = [m for m in ("torch", "torchvision", "cv2") if importlib.util.find_spec(m) is None]
SIM_MISSING = importlib.util.find_spec("pybullet") is None
#: A doctest that builds a physics world names it (``PhysicsWorld``, ``physics_scene``).
NEEDS_SIM = re.compile(r"[Pp]hysics|pybullet")

# The benchmarks are scripts with no doctests; `pytest .` must not import them.
collect_ignore = ["benchmarks"] + (["relgraph_vision", "tests/vision"] if VISION_MISSING else [])


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Without PyBullet, skip the doctests whose examples build a physics world."""
    if not SIM_MISSING:
        return
    skip = pytest.mark.skip(reason="needs the sim extra (pybullet)")
    for item in items:
        test = getattr(item, "dtest", None)  # a doctest item's doctest.DocTest
        if test is not None and any(NEEDS_SIM.search(e.source) for e in test.examples):
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _doctests_run_from_the_root(request: pytest.FixtureRequest) -> None:
    """Doctests read repository files by relative path (``examples/tape.json``).

    Their ``tempfile.mkdtemp()`` lands in the doctest's own ``tmp_path``, which pytest removes
    once the test passes (``tmp_path_retention_policy`` in pyproject): a trained model's
    folder is 140 MB, and a run used to leave a dozen in the system's temporary directory.
    """
    if getattr(request.node, "dtest", None) is not None:
        monkeypatch = request.getfixturevalue("monkeypatch")
        monkeypatch.chdir(ROOT)
        monkeypatch.setattr(tempfile, "tempdir", str(request.getfixturevalue("tmp_path")))
