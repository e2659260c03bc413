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
from relgraph_vision.sim.physics import dataset_world  # noqa: E402

SIZE = 96
SEED = 4


@pytest.fixture(scope="module")
def exact(tmp_path_factory):
    """Three physics scenes written with exact (noise-free) depth."""
    root = tmp_path_factory.mktemp("exact")
    return generate_physics(root, 3, SEED, size=SIZE, progress=False, depth_noise=None)


def _world(index: int) -> PhysicsWorld:
    return dataset_world(SEED, index, SIZE)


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


# Every file of generate_physics(root, 2, 3, size=64) under PHYSICS_VERSION 1.2 (the first 16
# hex digits of its SHA-256), written where these packages were: PyBullet's results, OpenCV's
# JPEG and PNG encoders and NumPy's random streams may differ in other versions.
GOLDEN_VERSIONS = {"pybullet": "3.2.7", "numpy": "2.4.6", "opencv-python-headless": "5.1.0.95"}
GOLDEN_FILES = {
    "Annotations/000000.xml": "fd4599a8660af604",
    "Annotations/000001.xml": "41e10f7ff000b852",
    "Grasps/000000.txt": "9b0c993485a7d77c",
    "Grasps/000001.txt": "7e9d5a820954f980",
    "ImageSets/Main/test.txt": "2f901bcafc034167",
    "ImageSets/Main/trainval.txt": "2f1ab4cf0adb400e",
    "JPEGImages/000000.jpg": "c20acf56372d3e80",
    "JPEGImages/000001.jpg": "0eb597dea3b68bca",
    "depth/000000.png": "4e640517a0360dd4",
    "depth/000001.png": "56d423dd3e7e7741",
    "masks/000000.png": "b39f7b499e213fb2",
    "masks/000001.png": "b27d2e528d2df1b5",
    "synthetic.json": "c1201c97a709da35",
}


def test_generator_output_is_pinned_for_its_version(tmp_path):
    """Under PHYSICS_VERSION 1.2 a seed's dataset is the same, file for file, byte for byte:
    a change of output needs a new version (models train on data written by this one)."""
    import hashlib
    import importlib.metadata
    import platform

    from relgraph_vision.sim.physics import PHYSICS_VERSION

    found = {}
    for name in GOLDEN_VERSIONS:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            found[name] = None
    if found != GOLDEN_VERSIONS or platform.machine() != "x86_64":
        pytest.skip(f"the digests were written with {GOLDEN_VERSIONS} on x86_64; here {found}")
    if PHYSICS_VERSION != "1.2":
        pytest.fail(f"PHYSICS_VERSION is {PHYSICS_VERSION}: write this test's digests anew")
    root = generate_physics(tmp_path / "d", 2, 3, size=64, progress=False)
    digests = {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()[:16]
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }
    assert digests == GOLDEN_FILES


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
