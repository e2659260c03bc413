"""Tests of the training augmentation: flips, scaling and colour jitter keep targets consistent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from relgraph_vision.datasets import (
    VMRD,
    ColorJitterHSV,
    RandomHorizontalFlip,
    RandomScale,
    generate_synthetic,
    train_transforms,
)
from relgraph_vision.geometry import grasps_to_corners


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    root = generate_synthetic(tmp_path_factory.mktemp("t"), 2, seed=5, size=96, progress=False)
    return VMRD(root, split="all")[0]


def _corner_set(grasps: torch.Tensor) -> list[np.ndarray]:
    """Each grasp's corners, as a sorted point set (independent of corner order)."""
    out = []
    for row in grasps_to_corners(grasps.double().numpy()):
        pts = row.reshape(4, 2).round(3)
        out.append(pts[np.lexsort((pts[:, 1], pts[:, 0]))])
    return out


def test_flip_mirrors_image_boxes_grasps_and_keeps_relations(sample) -> None:
    """A flipped sample is the mirror of the original: pixels, boxes, grasp rectangles."""
    image, target = sample
    flipped, ft = RandomHorizontalFlip(p=1.0)(image, target)
    right = image.shape[-1] - 1
    assert torch.equal(flipped, image.flip(-1))
    b, fb = target["boxes"], ft["boxes"]
    assert torch.allclose(fb[:, 0], right - b[:, 2]) and torch.allclose(fb[:, 2], right - b[:, 0])
    assert torch.equal(fb[:, [1, 3]], b[:, [1, 3]])
    g, fg = target["grasps"], ft["grasps"]
    assert torch.allclose(fg[:, 0], right - g[:, 0]) and torch.equal(fg[:, 1:4], g[:, 1:4])
    assert ((fg[:, 4] > -90) & (fg[:, 4] <= 90)).all()
    # The flipped rectangle is the mirror image of the original one, corner for corner.
    mirrored = g.double().clone()
    mirrored_corners = grasps_to_corners(mirrored.numpy()).reshape(-1, 4, 2)
    mirrored_corners[:, :, 0] = right - mirrored_corners[:, :, 0]
    expect = [p[np.lexsort((p[:, 1], p[:, 0]))] for p in mirrored_corners.round(3)]
    for got, want in zip(_corner_set(fg), expect, strict=True):
        np.testing.assert_allclose(got, want, atol=2e-3)
    assert torch.equal(ft["relations"], target["relations"])
    assert torch.equal(ft["labels"], target["labels"]) and target["boxes"] is b  # input untouched


def test_flip_twice_is_identity(sample) -> None:
    """Flipping twice returns the original sample."""
    image, target = sample
    flip = RandomHorizontalFlip(p=1.0)
    back, bt = flip(*flip(image, target))
    assert torch.equal(back, image)
    for key in target:
        assert torch.allclose(bt[key].double(), target[key].double(), atol=1e-4), key


def test_flip_keeps_vertical_grasps_in_range() -> None:
    """A 90 degree grasp stays 90 (not -90) and 0 stays 0 after the flip."""
    target = {"grasps": torch.tensor([[1.0, 1.0, 2.0, 1.0, 90.0], [1.0, 1.0, 2.0, 1.0, 0.0]])}
    _, t = RandomHorizontalFlip(p=1.0)(torch.zeros(3, 4, 4), target)
    assert t["grasps"][:, 4].tolist() == [90.0, 0.0]


def test_flip_probability_zero_keeps_sample(sample) -> None:
    """With p=0 the sample passes unchanged."""
    image, target = sample
    out, t = RandomHorizontalFlip(p=0.0)(image, target)
    assert out is image and t is target


def test_scale_moves_boxes_and_grasps_with_the_image(sample) -> None:
    """Scaling by s multiplies sizes by s and keeps relations and angles."""
    image, target = sample
    out, t = RandomScale((1.5, 1.5))(image, target)
    assert tuple(out.shape) == (3, 144, 144)
    assert torch.allclose(t["boxes"], (target["boxes"] + 0.5) * 1.5 - 0.5)
    assert torch.allclose(t["grasps"][:, 2:4], target["grasps"][:, 2:4] * 1.5)
    assert torch.equal(t["grasps"][:, 4], target["grasps"][:, 4])
    assert torch.equal(t["relations"], target["relations"])
    small, st = RandomScale((0.5, 0.5))(image, target)
    assert tuple(small.shape) == (3, 48, 48) and 0 <= float(small.min()) <= float(small.max()) <= 1


def test_colour_jitter_changes_colours_only(sample) -> None:
    """HSV jitter changes the pixels, stays in [0, 1] and leaves the target alone."""
    image, target = sample
    torch.manual_seed(0)
    out, t = ColorJitterHSV(hue=0.1, saturation=0.5, value=0.5)(image, target)
    assert out.shape == image.shape and not torch.equal(out, image)
    assert 0 <= float(out.min()) and float(out.max()) <= 1 and t is target
    same, _ = ColorJitterHSV(hue=0.0, saturation=0.0, value=0.0)(image, target)
    assert torch.allclose(same, image, atol=1e-6)


def test_train_transforms_repeat_with_a_seeded_generator(sample) -> None:
    """train_transforms with the same generator seed gives the same augmented sample."""
    image, target = sample
    a = train_transforms(generator=torch.Generator().manual_seed(3))(image, target)
    b = train_transforms(generator=torch.Generator().manual_seed(3))(image, target)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1]["grasps"], b[1]["grasps"])
    assert ((a[1]["grasps"][:, 4] > -90) & (a[1]["grasps"][:, 4] <= 90)).all()


def test_bad_parameters_are_refused() -> None:
    """Out-of-range parameters raise ValueError naming the value."""
    with pytest.raises(ValueError, match="1.5"):
        RandomHorizontalFlip(p=1.5)
    with pytest.raises(ValueError, match="scale_range"):
        RandomScale((1.2, 0.8))
    with pytest.raises(ValueError, match="hue"):
        ColorJitterHSV(hue=0.7)


def test_masks_and_depth_move_with_the_image() -> None:
    """Flip mirrors masks and depth; scale resizes them by nearest neighbour, so masks stay 0/1
    and depth takes only values it had (a missing 0 never blends into a reading)."""
    image = torch.rand(3, 8, 10)
    masks = torch.zeros(2, 8, 10, dtype=torch.uint8)
    masks[0, 2:5, 1:4] = 1
    masks[1, 5:8, 6:10] = 1
    depth = torch.full((1, 8, 10), 0.8)
    depth[0, :, :3] = 0.0
    target = {"boxes": torch.tensor([[1.0, 2.0, 3.0, 4.0]]), "masks": masks, "depth": depth}
    _, t = RandomHorizontalFlip(p=1.0)(image, target)
    assert torch.equal(t["masks"], masks.flip(-1)) and torch.equal(t["depth"], depth.flip(-1))
    out, t = RandomScale((2.0, 2.0))(image, target)
    assert t["masks"].shape == (2, 16, 20) and t["masks"].dtype == torch.uint8
    assert set(t["masks"].unique().tolist()) == {0, 1}
    assert int(t["masks"].sum()) == 4 * int(masks.sum())
    assert set(t["depth"].unique().tolist()) == set(depth.unique().tolist())
    assert t["depth"].shape == (1, 16, 20) and out.shape[-2:] == (16, 20)
    _, t = RandomScale((2.0, 2.0))(image, {"masks": torch.zeros(0, 8, 10, dtype=torch.uint8)})
    assert t["masks"].shape == (0, 16, 20)
