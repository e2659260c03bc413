"""Two-stage training of the multi-task network (the paper's schedule), on one CPU or many GPUs.

Stage 1 trains backbone + detector, stage 2 freezes them and trains MSFA, grasp and relation heads;
an optional joint stage 3 then trains everything on the whole loss. ``config`` holds the settings
and presets, ``trainer`` the loop, ``checkpoint`` the resume checks, ``ablations`` Table I.

Examples
--------
>>> import relgraph_vision.train as train
>>> train.__all__ == sorted(train.__all__)
True
"""

from __future__ import annotations

from relgraph_vision.train.ablations import ABLATION_VARIANTS, ablation, format_ablation
from relgraph_vision.train.config import (
    DETECTOR_LOSSES,
    HEAD_LOSSES,
    MASK_LOSSES,
    PAPER_SCHEDULE,
    PRESETS,
    TrainConfig,
)
from relgraph_vision.train.trainer import Trainer, train

__all__ = [
    "ABLATION_VARIANTS",
    "DETECTOR_LOSSES",
    "HEAD_LOSSES",
    "MASK_LOSSES",
    "PAPER_SCHEDULE",
    "PRESETS",
    "TrainConfig",
    "Trainer",
    "ablation",
    "format_ablation",
    "train",
]
