"""Tests of the public surface: the exact __all__, typing marker, and no vision imports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import relgraph

EXPECTED = [
    "Grasp",
    "Mask",
    "Plan",
    "RelGraphError",
    "Relation",
    "RelationProbs",
    "Repair",
    "Resolution",
    "Scene",
    "SceneError",
    "SceneObject",
    "Step",
    "TargetNotFoundError",
    "UncertainPair",
    "Violation",
    "format_plan",
    "from_networkx",
    "layers",
    "plan",
    "resolve",
    "to_dot",
    "to_networkx",
    "to_pddl",
    "uncertain_pairs",
    "validate_plan",
]


def test_all_is_exact_and_sorted():
    """The public API changes only on purpose: __all__ is this exact sorted list."""
    assert relgraph.__all__ == EXPECTED == sorted(EXPECTED)
    assert all(hasattr(relgraph, name) for name in EXPECTED)


def test_exception_tree():
    """Errors also speak builtin exceptions."""
    assert issubclass(relgraph.SceneError, ValueError)
    assert issubclass(relgraph.TargetNotFoundError, LookupError)
    assert issubclass(relgraph.SceneError, relgraph.RelGraphError)
    assert issubclass(relgraph.TargetNotFoundError, relgraph.RelGraphError)


def test_py_typed_is_shipped():
    """The package carries the PEP 561 marker."""
    assert (Path(relgraph.__file__).parent / "py.typed").is_file()


def test_relgraph_never_imports_torch_or_vision():
    """Importing relgraph and planning loads neither torch nor relgraph_vision."""
    code = (
        "import sys, relgraph, relgraph.testing\n"
        "relgraph.plan({'objects': [{'id': 'a', 'label': 'x'}]})\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'torchvision', 'relgraph_vision', 'cv2')]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
