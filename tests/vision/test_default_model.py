"""Tests of the shipped default model: it loads with no path and still scores above a floor.

A broken, truncated or swapped checkpoint fails here. The floors sit below the figures measured
on the same scenes when the model was trained (docs/model-history.md), so they catch a wrong file,
not noise.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from relgraph_vision.evaluate import evaluate
from relgraph_vision.io import DEFAULT_MODEL_PATH, load_model
from relgraph_vision.train import TrainConfig

#: The configs of the runs that made the shipped model, in training order (configs/default-model/README.md):
#: v2's lineage on flat scenes, then v3's two runs on physics scenes: a fine-tune of the v2 file
#: (both stages), then a class-weighted stage 2 from that run's calibrated file.
CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "default-model"
V2_LINEAGE = ["default-model-train.json"] + [
    f"default-model-finetune-{k}.json" for k in range(1, 7)
]
LINEAGE = V2_LINEAGE + ["default-model-v3-1.json", "default-model-v3-2.json"]
#: The v4 runs, in training order, from v3's file: run 1 (stage 2 with the mask branch and the
#: pair network); then ``train-pair`` (the pair network alone, no config file) and calibration.
V4_RUNS = ["default-model-v4-1.json"]
#: What v4 adds to v3's network; ``train-pair`` then sets the fusion.
V4_ADDS = {"mask_head": True, "relation_input": "masks+depth"}
#: The v5 runs, in training order, from v4.1's file: the detector with its whole backbone
#: (stage 1 only), then every head on its features (stage 2 only); then ``train-pair`` and
#: calibration as for v4 (v5.1: ``train-pair`` on three sets, ``--related-weight 3``; v5.2:
#: v5.1 calibrated with ``--related-odds 1.75`` with depth).
V5_RUNS = ["default-model-v5-1.json", "default-model-v5-2.json"]

#: Physics-world scenes the floors were measured on: seed 103 was used neither for training
#: (seeds 100, 200, 202 and 203) nor for the model card's held-out sets (seeds 101 and 201).
SEED, COUNT = 103, 48

#: Measured on these 48 scenes (RGB, no depth) when the floors were set (v5, calibrated,
#: float16): mAP 0.875, OR 0.616, OP 0.525, mAP_G 0.307 (docs/model-history.md); each floor
#: sits 0.055 to 0.057 below that. v5.1 (v5 with another pair network) scores 0.875, 0.607,
#: 0.517, 0.307, and so does the shipped v5.2 (v5.1 leaned with depth only: the same here).
#: v4.1 scores mAP 0.773, OR 0.469, OP 0.402, mAP_G 0.281 here and fails the mAP, OR and OP
#: floors; an untrained network scores near 0 on every one.
FLOORS = {"mAP": 0.82, "OR": 0.56, "OP": 0.47, "mAP_G": 0.25}


class _Rendered:
    """The first ``n`` physics-world scenes of ``seed``, rendered in memory."""

    def __init__(self, seed: int, n: int, size: int) -> None:
        from relgraph_vision.sim.physics import physics_scene

        # the scenes the floors were measured on (PHYSICS_VERSION 1.1's, checked at rest)
        self.items = [physics_scene(seed, i, size, at_rest=True) for i in range(n)]

    def __len__(self) -> int:
        return len(self.items)

    def load_image(self, i: int):
        return self.items[i][0]

    def scene(self, i: int):
        return self.items[i][1].to_scene()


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
def test_default_model_scores_above_its_floor(model, one_thread):
    """On fixed physics-world scenes the shipped model keeps its figures above floors."""
    pytest.importorskip(
        "pybullet", reason="the floor scenes come from the physics world (sim extra)"
    )
    scenes = _Rendered(SEED, COUNT, model.config.min_size)
    results = evaluate(model, scenes, progress=False)
    low = {k: results[k] for k, floor in FLOORS.items() if results[k] < floor}
    assert not low, f"below the floor {FLOORS}: {low}"


def test_model_card_configs_are_valid_and_end_at_the_shipped_network(model):
    """Every run config of the model card validates; each run starts from the one before it,
    and v3's last one builds the shipped network less what v4 added.

    v2's runs chain through their run folders (``runs/default...``); each v3 run starts from the
    package's default file of its time (v2, then the first v3 run's calibrated file).
    """
    assert sorted(p.name for p in CONFIGS.glob("*.json")) == sorted(LINEAGE + V4_RUNS + V5_RUNS)
    configs = [TrainConfig.model_validate_json((CONFIGS / f).read_text()) for f in LINEAGE]
    assert configs[0].init is None
    for config in configs[1 : len(V2_LINEAGE)]:
        assert config.init is not None and config.init.startswith("runs/default")
    for config in configs[len(V2_LINEAGE) :]:
        assert config.init == "relgraph_vision/weights/default.pt"
    v3 = {"mask_head": False, "relation_input": "paper", "relation_fusion": "sum"}
    assert configs[-1].resolved_model() == model.config.model_copy(update=v3)
    assert all(config.data.startswith("data/") for config in configs)


def test_v4_config_and_train_pair_give_the_shipped_network(model):
    """The v4 run config starts from the package's file of its time (v3) and builds v3's
    network plus the mask branch and the relation head that reads masks and depth; after
    ``train-pair`` (fusion "pair") that is the shipped network (v5 and v5.1 kept it), so
    every shipped weight fits."""
    (config,) = [TrainConfig.model_validate_json((CONFIGS / f).read_text()) for f in V4_RUNS]
    assert config.init == "relgraph_vision/weights/default.pt" and config.data.startswith("data/")
    assert config.resolved_model().model_copy(update={"relation_fusion": "pair"}) == model.config
    assert {k: getattr(model.config, k) for k in V4_ADDS} == V4_ADDS
    assert model.relation_head.fusion == "pair" and model.relation_temperature_rgbd is not None


def test_v5_configs_chain_from_v4_1_and_give_the_shipped_network(model):
    """v5's first run starts from the package's file of its time (v4.1) and trains the
    detector alone with its whole backbone; its second starts from that run's model and trains
    the heads alone; both read the three training sets and build the shipped network."""
    detector, heads = [TrainConfig.model_validate_json((CONFIGS / f).read_text()) for f in V5_RUNS]
    assert detector.init == "relgraph_vision/weights/default.pt"
    assert heads.init == "runs/v5-1/model.pt"
    assert (detector.stage1_iters, detector.stage2_iters) == (12000, 0)
    assert (heads.stage1_iters, heads.stage2_iters) == (0, 8000)
    assert detector.trainable_backbone_layers is None  # the whole backbone trains
    for config in (detector, heads):
        assert len(config.data) == 3 and all(d.startswith("data/") for d in config.data)
        assert config.resolved_model() == model.config
