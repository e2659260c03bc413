"""Tests of relgraph_vision.sim.dataset: physics datasets with depth and instance masks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("pybullet")

from relgraph_vision.datasets import VMRD, RandomHorizontalFlip  # noqa: E402
from relgraph_vision.datasets.records import read_depth, read_masks  # noqa: E402
from relgraph_vision.sim import PhysicsWorld, generate_physics  # noqa: E402

SIZE = 96
SEED = 4


@pytest.fixture(scope="module")
def exact(tmp_path_factory):
    """Three physics scenes written with exact (noise-free) depth."""
    root = tmp_path_factory.mktemp("exact")
    return generate_physics(root, 3, SEED, size=SIZE, progress=False, depth_noise=None)


def _world(index: int) -> PhysicsWorld:
    return PhysicsWorld(SEED, index, mode="stack" if index % 2 == 0 else "pile", size=SIZE)


def test_masks_equal_the_worlds_segmentation_for_the_xml_objects(exact):
    """masks/NNNNNN.png holds k + 1 exactly where the annotation's object k is seen."""
    data = VMRD(exact, split="all")
    for i in range(len(data)):
        record = data.record(i)
        png = read_masks(exact, record.image_id)
        with _world(i) as world:
            seg = world.observe_rgbd(None).segmentation
        assert png.dtype == np.uint16 and png.shape == (SIZE, SIZE)
        for k, index in enumerate(record.indices):
            assert np.array_equal(png == k + 1, seg == index), (i, k)
        assert np.array_equal(png == 0, ~np.isin(seg, record.indices))


def test_depth_round_trips_to_metres_within_a_millimetre(exact):
    """Noise-free depth PNGs read back within 0.5 mm of the world's depth (mm rounding)."""
    for i in range(3):
        with _world(i) as world:
            depth = world.observe_rgbd(None).depth
        back = read_depth(exact, f"{i:06d}")
        assert back.dtype == np.float32 and back.shape == depth.shape
        assert np.abs(back - depth).max() <= 0.0005 + 1e-6


def test_synthetic_json_holds_the_camera(exact):
    """synthetic.json gives the intrinsics the world renders with, and each image's table plane."""
    meta = json.loads((exact / "synthetic.json").read_text())
    with _world(1) as world:
        look = world.observe_rgbd(None)
    assert meta["intrinsics"] == look.intrinsics._asdict()
    assert meta["images"]["000001"]["table_plane"] == pytest.approx(look.table_plane, abs=1e-6)
    assert meta["depth_noise"] is None and meta["world"] == "physics"


def test_default_writer_adds_noise_with_missing_readings(tmp_path):
    """The default dataset's depth holds the noise: it differs from the exact depth and has
    missing readings (0)."""
    root = generate_physics(tmp_path, 1, SEED, size=SIZE, progress=False)
    noisy = read_depth(root, "000000")
    with _world(0) as world:
        depth = world.observe_rgbd(None).depth
    assert (noisy == 0).any() and not np.allclose(noisy[noisy > 0], depth[noisy > 0], atol=5e-4)
    meta = json.loads((root / "synthetic.json").read_text())
    assert meta["depth_noise"]["sigma"] > 0


def test_vmrd_items_carry_masks_and_depth_aligned_through_a_flip(exact):
    """VMRD targets hold masks [N, H, W] uint8 in box order and depth [1, H, W] metres; a flip
    moves them with the image and the boxes."""
    data = VMRD(exact, split="all")
    image, target = data[0]
    masks, depth = target["masks"], target["depth"]
    assert masks.dtype == torch.uint8 and masks.shape == (len(target["boxes"]), SIZE, SIZE)
    assert depth.dtype == torch.float32 and depth.shape == (1, SIZE, SIZE)
    for k, box in enumerate(target["boxes"].tolist()):
        ys, xs = np.nonzero(masks[k].numpy())
        assert [xs.min(), ys.min()] == [round(box[0]), round(box[1])]
    assert np.array_equal(data.load_masks(0), masks.numpy())
    flipped, t = RandomHorizontalFlip(p=1.0)(image, target)
    assert np.array_equal(t["masks"].numpy(), masks.numpy()[..., ::-1])
    assert np.array_equal(t["depth"].numpy(), depth.numpy()[..., ::-1])
    ys, xs = np.nonzero(t["masks"][0].numpy())
    assert xs.min() == round(float(t["boxes"][0, 0]))


def test_writing_a_dataset_does_not_import_torch():
    """A synth worker's modules (the physics scene maker and the writer) load without torch,
    so each worker process starts in a fraction of the time."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import relgraph_vision.sim.dataset, relgraph_vision.datasets.writer\n"
        "assert 'torch' not in sys.modules, sorted(m for m in sys.modules if 'torch' in m)[:5]\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
