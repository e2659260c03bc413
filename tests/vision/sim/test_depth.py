"""Tests of relgraph_vision.sim.depth: the RGB-D observation and the D435-like noise model."""

from __future__ import annotations

import numpy as np
import pytest

from relgraph_vision.sim import D435, DepthNoise

SIZE = 96


def _quiet() -> DepthNoise:
    """Noise with no drops: only the distance-dependent error."""
    return DepthNoise(edge_drop=0.0, dark_drop=0.0, grazing_degrees=90.0)


def test_noise_follows_its_formula():
    """With drops off, the reading is z + sigma z^2 n, n the generator's first H x W normals."""
    z = np.linspace(0.3, 2.0, 48, dtype=np.float32).reshape(6, 8)
    rgb = np.full((6, 8, 3), 200, np.uint8)
    noisy = _quiet().apply(z, rgb, np.random.default_rng(5))
    n = np.random.default_rng(5).standard_normal((6, 8))
    expected = (z.astype(np.float64) + D435.sigma * z.astype(np.float64) ** 2 * n).astype(
        np.float32
    )
    np.testing.assert_array_equal(noisy, expected)


def test_noise_grows_with_the_square_of_distance():
    """The spread of readings of a flat wall is sigma z^2 at 0.5 m and at 2 m (within 5 %)."""
    rgb = np.full((200, 200, 3), 200, np.uint8)
    for z in (0.5, 2.0):
        wall = np.full((200, 200), z, np.float32)
        spread = float(np.std(_quiet().apply(wall, rgb, np.random.default_rng(1)) - z))
        assert spread == pytest.approx(D435.sigma * z**2, rel=0.05)


def test_readings_go_missing_on_edges_dark_surfaces_grazing_views_and_out_of_range():
    """0 = no reading: beyond the range, at depth edges (edge_drop 1), on black (dark_drop 1),
    on surfaces seen edge-on; elsewhere a reading is kept."""
    rgb = np.full((20, 20, 3), 200, np.uint8)
    z = np.full((20, 20), 0.6, np.float32)
    z[:, 10:] = 0.9  # a step of 30 cm between columns 9 and 10
    z[0, 0] = 0.05  # nearer than the camera's range
    rgb[15:, :3] = 0  # a black patch
    noise = DepthNoise(edge_drop=1.0, dark_drop=1.0, grazing_degrees=90.0)
    out = noise.apply(z, rgb, np.random.default_rng(0))
    assert out[0, 0] == 0 and (out[:, 9:11] == 0).all() and (out[15:, :3] == 0).all()
    assert (out[1:15, 3:8] > 0).all() and (out[:, 12:] > 0).all()
    # A floor seen almost edge-on (depth growing fast along the rows) reads nothing.
    rows = np.arange(20, dtype=np.float32)[:, None]
    floor = np.repeat(0.5 + 0.2 * rows, 20, axis=1)
    grazing = DepthNoise(edge_drop=0.0, dark_drop=0.0, edge_metres=10.0, grazing_degrees=60.0)
    assert (grazing.apply(floor, rgb * 0 + 200, np.random.default_rng(0), (50, 50, 10, 10)) == 0)[
        2:-2, 2:-2
    ].all()


def test_noise_is_seeded():
    """The same generator state gives the same noisy depth; another gives another."""
    z = np.full((16, 16), 0.7, np.float32)
    rgb = np.full((16, 16, 3), 120, np.uint8)
    a = D435.apply(z, rgb, np.random.default_rng(3))
    assert np.array_equal(a, D435.apply(z, rgb, np.random.default_rng(3)))
    assert not np.array_equal(a, D435.apply(z, rgb, np.random.default_rng(4)))


def test_one_observation_is_pixel_for_pixel_with_the_image():
    """observe_rgbd's rgb is observe()'s image; its table pixels back-project onto the table
    plane (within 0.1 mm) and its object pixels lie above it; ids match the truth's."""
    pytest.importorskip("pybullet")
    from relgraph_vision.sim import PhysicsWorld

    with PhysicsWorld(3, 0, size=(SIZE, SIZE + 32)) as world:
        look = world.observe_rgbd(None)
        assert np.array_equal(look.rgb, world.observe())
        truth_ids = {int(o.id) for o in world.truth().objects if o.bbox is not None}
    assert look.depth.dtype == np.float32 and look.depth.shape == (SIZE, SIZE + 32)
    assert set(np.unique(look.segmentation)) == {0} | truth_ids
    fx, fy, cx, cy = look.intrinsics
    v, u = np.mgrid[0:SIZE, 0 : SIZE + 32]
    z = look.depth.astype(np.float64)
    points = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=-1)
    a, b, c, d = look.table_plane
    height = points @ np.array([a, b, c]) + d  # metres above the table
    np.testing.assert_allclose(look.heights(), height, atol=1e-9)
    table, objects = look.segmentation == 0, look.segmentation > 0
    assert np.abs(height[table]).max() < 1e-4
    assert np.median(height[objects]) > 0.003


def test_noisy_observation_is_seeded_by_the_world():
    """Two worlds of one seed give the same noisy depth; it differs from the exact one by at
    most a few sigma z^2 where it reads, and holds missing readings."""
    pytest.importorskip("pybullet")
    from relgraph_vision.sim import PhysicsWorld

    with PhysicsWorld(2, 1, size=SIZE) as one, PhysicsWorld(2, 1, size=SIZE) as two:
        a, b, exact = one.observe_rgbd(), two.observe_rgbd(), one.observe_rgbd(None)
    assert np.array_equal(a.depth, b.depth)
    read = a.depth > 0
    assert 0 < (~read).sum() < read.sum()
    err = np.abs(a.depth - exact.depth)[read]
    assert err.max() < 6 * D435.sigma * exact.depth.max() ** 2
