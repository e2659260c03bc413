"""Datasets for relgraph_vision: VMRD-format reading and writing, synthetic scenes, augmentation.

``VMRD`` reads any dataset in the VMRD layout, including the ones ``generate_synthetic`` writes.

Examples
--------
>>> import relgraph_vision.datasets as datasets
>>> datasets.__all__ == sorted(datasets.__all__)
True
"""

from __future__ import annotations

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
