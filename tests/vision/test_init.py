"""Tests of the relgraph_vision package surface: a pinned, sorted, lazily imported __all__."""

from __future__ import annotations

import subprocess
import sys

import relgraph_vision

EXPECTED = {
    "BoxError",
    "OnnxModel",
    "export_onnx",
    "load_onnx",
    "relate",
    "ModelConfig",
    "ModelFileError",
    "ModelNotFoundError",
    "TrainConfig",
    "render_scene",
    "RelGraphNet",
    "VMRD",
    "collate_fn",
    "detection_map",
    "generate_synthetic",
    "grasp_metrics",
    "relation_metrics",
    "build_model",
    "detect",
    "detect_batch",
    "draw",
    "draw_tree",
    "load_depth",
    "load_image",
    "load_model",
    "load_weights",
    "result_to_scene",
    "save_model",
}


def test_all_is_pinned_and_sorted():
    """__all__ is exactly the agreed public names, sorted, and matches the lazy table."""
    assert relgraph_vision.__all__ == sorted(EXPECTED)
    assert set(relgraph_vision._EXPORTS) == EXPECTED


def test_draw_stays_the_function_after_its_module_is_imported():
    """Importing relgraph_vision.draw (the module) leaves relgraph_vision.draw the function."""
    code = (
        "import relgraph_vision.draw, relgraph_vision\n"
        "from relgraph_vision.draw import draw_tree\n"
        "assert callable(relgraph_vision.draw), relgraph_vision.draw\n"
        "assert relgraph_vision.draw_tree is draw_tree\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_every_public_name_resolves_to_its_module():
    """Each name loads from the module the table names, and dir() lists it."""
    for name, module in relgraph_vision._EXPORTS.items():
        value = getattr(relgraph_vision, name)
        assert getattr(sys.modules[module], name) is value
        assert name in dir(relgraph_vision)


def test_import_is_cheap_and_unknown_names_fail():
    """Importing the package does not load torch; an unknown name is an AttributeError."""
    code = (
        "import sys, relgraph_vision\n"
        "assert 'torch' not in sys.modules, 'eager torch import'\n"
        "try:\n    relgraph_vision.nope\nexcept AttributeError as e:\n    print(e)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "'nope'" in proc.stdout
