"""Datasets for relgraph_vision: VMRD-format reading and writing, synthetic scenes, augmentation.

``VMRD`` reads any dataset in the VMRD layout, including the ones ``generate_synthetic`` writes.

Examples
--------
>>> import relgraph_vision.datasets as datasets
>>> datasets.__all__ == sorted(datasets.__all__)
True
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Public name -> the module that defines it. Loaded on first use (PEP 562), so that writing a
# dataset (``datasets.writer``, ``datasets.records``) does not import torch, which only the
# transforms and the loader need: each worker process of ``synth --jobs N`` starts seconds sooner.
_EXPORTS: dict[str, str] = {
    "ColorJitterHSV": "relgraph_vision.datasets.transforms",
    "Compose": "relgraph_vision.datasets.transforms",
    "DatasetError": "relgraph_vision.datasets.records",
    "GENERATOR_VERSION": "relgraph_vision.datasets.synthetic",
    "LabelNoiseWarning": "relgraph_vision.datasets.vmrd",
    "RandomHorizontalFlip": "relgraph_vision.datasets.transforms",
    "RandomScale": "relgraph_vision.datasets.transforms",
    "SYNTHETIC_CLASSES": "relgraph_vision.datasets.synthetic",
    "VMRD": "relgraph_vision.datasets.vmrd",
    "VMRD_CLASSES": "relgraph_vision.datasets.vmrd",
    "collate_fn": "relgraph_vision.datasets.vmrd",
    "generate_scene": "relgraph_vision.datasets.synthetic",
    "generate_synthetic": "relgraph_vision.datasets.synthetic",
    "render_scene": "relgraph_vision.datasets.synthetic",
    "train_transforms": "relgraph_vision.datasets.transforms",
}

if TYPE_CHECKING:  # static checkers see the real names; at run time they load lazily
    from relgraph_vision.datasets.records import DatasetError
    from relgraph_vision.datasets.synthetic import (
        GENERATOR_VERSION,
        SYNTHETIC_CLASSES,
        generate_scene,
        generate_synthetic,
        render_scene,
    )
    from relgraph_vision.datasets.transforms import (
        ColorJitterHSV,
        Compose,
        RandomHorizontalFlip,
        RandomScale,
        train_transforms,
    )
    from relgraph_vision.datasets.vmrd import VMRD, VMRD_CLASSES, LabelNoiseWarning, collate_fn

__all__ = [
    "ColorJitterHSV",
    "Compose",
    "DatasetError",
    "GENERATOR_VERSION",
    "LabelNoiseWarning",
    "RandomHorizontalFlip",
    "RandomScale",
    "SYNTHETIC_CLASSES",
    "VMRD",
    "VMRD_CLASSES",
    "collate_fn",
    "generate_scene",
    "generate_synthetic",
    "render_scene",
    "train_transforms",
]


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first access (PEP 562)."""
    try:
        module_name = _EXPORTS[name]
    except KeyError:
        raise AttributeError(
            f"module 'relgraph_vision.datasets' has no attribute {name!r}"
        ) from None
    value = getattr(importlib.import_module(module_name), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
