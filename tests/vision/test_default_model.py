"""Tests of the shipped default model: it loads with no path and still scores above a floor.

A broken, truncated or swapped checkpoint fails here. The floors sit below the figures measured
on the same scenes when the model was trained (docs/model-card.md), so they catch a wrong file,
not noise.
"""

from __future__ import annotations

import pytest

from relgraph_vision.datasets import render_scene
from relgraph_vision.evaluate import evaluate
from relgraph_vision.io import DEFAULT_MODEL_PATH, load_model

#: Scenes the floors were measured on: seed 7 was used neither for training (seed 1) nor for the
#: model card's held-out set (seed 2).
SEED, COUNT = 7, 24

#: Measured on these 24 scenes when the model shipped (v1): mAP 0.786, OR 0.471, OP 0.308,
#: mAP_G 0.528 (docs/model-card.md); each floor leaves a wide margin below that. An untrained
#: network scores near 0 on every one, and the previous v0 file (OR 0.181, mAP_G 0.230 here)
#: fails the OR and mAP_G floors.
FLOORS = {"mAP": 0.65, "OR": 0.30, "OP": 0.20, "mAP_G": 0.40}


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
