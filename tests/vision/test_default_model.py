"""Tests of the shipped default model: it loads with no path and still scores above a floor.

A broken, truncated or swapped checkpoint fails here. The floors sit below the figures measured
on the same scenes when the model was trained (docs/model-card.md), so they catch a wrong file,
not noise.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from relgraph_vision.datasets import render_scene
from relgraph_vision.evaluate import evaluate
from relgraph_vision.io import DEFAULT_MODEL_PATH, load_model
from relgraph_vision.train import TrainConfig

#: The configs of the runs that made the shipped model, in training order (docs/model-card.md).
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
LINEAGE = ["default-model-train.json"] + [f"default-model-finetune-{k}.json" for k in range(1, 7)]

#: Scenes the floors were measured on: seed 7 was used neither for training (seed 1) nor for the
#: model card's held-out set (seed 2).
SEED, COUNT = 7, 24

#: Measured on these 24 scenes when the model shipped (v2): mAP 0.842, OR 0.477, OP 0.418,
#: mAP_G 0.540 (docs/model-card.md); each floor sits 0.04 to 0.09 below that. An untrained
#: network scores near 0 on every one, and the previous v1 file (mAP 0.786, OP 0.308 here) fails
#: the mAP and OP floors, v0 (mAP 0.632, OR 0.181, OP 0.304, mAP_G 0.230) all four.
FLOORS = {"mAP": 0.80, "OR": 0.40, "OP": 0.33, "mAP_G": 0.45}


class _Rendered:
    """The first ``n`` synthetic scenes of ``seed``, rendered in memory."""

    def __init__(self, seed: int, n: int, size: int) -> None:
        self.items = [render_scene(seed, index=i, size=size) for i in range(n)]

    def __len__(self) -> int:
        return len(self.items)

    def load_image(self, i: int):
        return self.items[i][0]

    def scene(self, i: int):
        return self.items[i][1]


@pytest.fixture(scope="module")
def model():
    return load_model()


def test_default_model_file_ships_within_the_size_limit():
    """The package carries its default model, at most 20 MB."""
    assert DEFAULT_MODEL_PATH.is_file()
    assert DEFAULT_MODEL_PATH.stat().st_size <= 20 * 1024 * 1024


def test_default_model_loads_without_a_path(model):
    """load_model() with no path gives the shipped network in eval mode, on the CPU."""
    assert not model.training
    assert next(model.parameters()).device.type == "cpu"


@pytest.mark.slow
def test_default_model_scores_above_its_floor(model):
    """On fixed synthetic scenes the shipped model keeps mAP, OR, OP and mAP-G above floors."""
    scenes = _Rendered(SEED, COUNT, model.config.min_size)
    results = evaluate(model, scenes, progress=False)
    low = {k: results[k] for k, floor in FLOORS.items() if results[k] < floor}
    assert not low, f"below the floor {FLOORS}: {low}"


def test_model_card_configs_are_valid_and_end_at_the_shipped_network(model):
    """Every run config of the model card validates; each run starts from the one before it,
    and the last one's network is the shipped model's."""
    configs = [TrainConfig.model_validate_json((EXAMPLES / f).read_text()) for f in LINEAGE]
    assert configs[0].init is None
    for config in configs[1:]:
        assert config.init is not None and config.init.startswith("runs/default")
    assert configs[-1].resolved_model() == model.config
    assert all(config.data.startswith("data/") for config in configs)
