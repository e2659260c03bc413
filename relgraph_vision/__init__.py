"""relgraph_vision: the perception half of relgraph, from an RGB image to a ``relgraph.Scene``.

One multi-task network (detection, 6-D grasps, on/under/no_rel relations) plus its inference API.

Importing the package is cheap: public names are imported from their modules on first use, so
``import relgraph_vision`` neither loads torch nor fails when an optional module is absent.

Examples
--------
>>> import relgraph_vision
>>> "detect" in relgraph_vision.__all__
True
>>> relgraph_vision.__all__ == sorted(relgraph_vision.__all__)
True
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Public name -> the module that defines it. Only this table and ``__all__`` change when the
# public surface changes (a test pins ``__all__``).
_EXPORTS: dict[str, str] = {
    "BoxError": "relgraph_vision.scenes",
    "ModelConfig": "relgraph_vision.config",
    "ModelFileError": "relgraph_vision.io",
    "ModelNotFoundError": "relgraph_vision.io",
    "OnnxModel": "relgraph_vision.onnx_runtime",
    "RelGraphNet": "relgraph_vision.model",
    "TrainConfig": "relgraph_vision.train",
    "VMRD": "relgraph_vision.datasets",
    "build_model": "relgraph_vision.config",
    "collate_fn": "relgraph_vision.datasets",
    "detect": "relgraph_vision.api",
    "detect_batch": "relgraph_vision.api",
    "detection_map": "relgraph_vision.metrics",
    "draw": "relgraph_vision.draw",
    "draw_tree": "relgraph_vision.draw",
    "export_onnx": "relgraph_vision.export",
    "generate_synthetic": "relgraph_vision.datasets",
    "grasp_metrics": "relgraph_vision.metrics",
    "load_depth": "relgraph_vision.images",
    "load_image": "relgraph_vision.images",
    "load_model": "relgraph_vision.io",
    "load_onnx": "relgraph_vision.onnx_runtime",
    "load_weights": "relgraph_vision.io",
    "relate": "relgraph_vision.external",
    "relation_metrics": "relgraph_vision.metrics",
    "render_scene": "relgraph_vision.datasets",
    "result_to_scene": "relgraph_vision.scenes",
    "save_model": "relgraph_vision.io",
}

__all__ = [
    "BoxError",
    "ModelConfig",
    "ModelFileError",
    "ModelNotFoundError",
    "OnnxModel",
    "RelGraphNet",
    "TrainConfig",
    "VMRD",
    "build_model",
    "collate_fn",
    "detect",
    "detect_batch",
    "detection_map",
    "draw",
    "draw_tree",
    "export_onnx",
    "generate_synthetic",
    "grasp_metrics",
    "load_depth",
    "load_image",
    "load_model",
    "load_onnx",
    "load_weights",
    "relate",
    "relation_metrics",
    "render_scene",
    "result_to_scene",
    "save_model",
]

if TYPE_CHECKING:  # static checkers see the real names; at run time they load lazily
    from relgraph_vision.api import detect, detect_batch, load_depth, load_image
    from relgraph_vision.config import ModelConfig, build_model
    from relgraph_vision.datasets import VMRD, collate_fn, generate_synthetic, render_scene
    from relgraph_vision.draw import draw, draw_tree
    from relgraph_vision.export import export_onnx
    from relgraph_vision.external import relate
    from relgraph_vision.io import (
        ModelFileError,
        ModelNotFoundError,
        load_model,
        load_weights,
        save_model,
    )
    from relgraph_vision.metrics import detection_map, grasp_metrics, relation_metrics
    from relgraph_vision.model import RelGraphNet
    from relgraph_vision.onnx_runtime import OnnxModel, load_onnx
    from relgraph_vision.scenes import BoxError, result_to_scene
    from relgraph_vision.train import TrainConfig


# `draw` is both a function and the module defining it. Importing the module binds the package
# attribute `draw` to the module, so whoever imported relgraph_vision.draw first would turn
# `relgraph_vision.draw(...)` into "module is not callable". Binding the function here, after the
# module is loaded, settles it; the module is light (OpenCV and relgraph, not torch).
try:
    from relgraph_vision.draw import draw, draw_tree
except ImportError:  # a broken optional install must not break the package; access will say why
    pass


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first access (PEP 562)."""
    try:
        module_name = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'relgraph_vision' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module_name), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
