"""Datasets of the PyBullet world in the VMRD layout, with depth and instance masks.

What ``relgraph-vision synth --world physics`` writes; the flat world's writer is
``relgraph_vision.datasets.generate_synthetic``.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from pathlib import Path

from relgraph_vision.datasets.writer import SceneFiles, write_dataset
from relgraph_vision.sim._pybullet import load_pybullet
from relgraph_vision.sim.depth import D435, DepthNoise
from relgraph_vision.sim.physics import PHYSICS_VERSION, dataset_world

__all__ = ["generate_physics", "physics_files"]


def physics_files(
    seed: int,
    index: int,
    size: tuple[int, int],
    image_id: str,
    depth_noise: DepthNoise | None = D435,
    at_rest: bool = False,
) -> SceneFiles:
    """Image ``index`` of physics dataset ``seed``: RGB, annotations, depth and instance masks.

    Even indices are ``stack`` piles, odd ones ``pile`` piles, of 2-5 objects, built without
    the at-rest trial unless ``at_rest`` (:func:`~relgraph_vision.sim.physics.dataset_world`:
    True gives ``PHYSICS_VERSION`` 1.1's scenes). The depth holds
    ``depth_noise`` (``None``: exact); ``info`` holds the camera's ``table_plane``.

    Examples
    --------
    >>> files = physics_files(0, 1, (64, 64), "000001")
    >>> files.depth.shape, files.masks.dtype, int(files.masks.max()) == len(files.record.names)
    ((64, 64), dtype('uint16'), True)
    """
    with dataset_world(seed, index, size, at_rest=at_rest) as world:
        look = world.observe_rgbd(depth_noise)
        return SceneFiles(
            image=look.rgb,
            record=world.record(image_id),
            depth=look.depth,
            masks=world.instance_masks(),
            info={"table_plane": [round(v, 6) for v in look.table_plane]},
        )


def generate_physics(
    out: str | Path,
    n: int,
    seed: int = 0,
    *,
    size: int | Sequence[int] = 320,
    test_fraction: float = 0.1,
    jobs: int = 1,
    progress: bool = True,
    replace: bool = False,
    depth_noise: DepthNoise | None = D435,
    at_rest: bool = False,
) -> Path:
    """Write ``n`` PyBullet scenes under ``out``: the VMRD layout plus ``depth/`` and ``masks/``.

    Scene ``i`` is ``dataset_world(seed, i, size, at_rest=at_rest)`` (even ``i`` stacked,
    odd dropped), the same files
    whatever ``jobs`` is on one machine (PyBullet is deterministic there). Per image:
    ``JPEGImages/``, ``Annotations/``, ``Grasps/``, ``depth/NNNNNN.png`` (16-bit millimetres,
    0 = no reading, ``depth_noise`` applied) and ``masks/NNNNNN.png`` (16-bit, ``k + 1`` where
    the annotation's object ``k`` is visible). ``synthetic.json`` adds ``intrinsics``
    (fx, fy, cx, cy; the same for every image), ``depth_noise`` and, per image, the table plane
    in the camera frame. See docs/formats.md.

    Parameters
    ----------
    out, n, seed, size, test_fraction, jobs, progress, replace
        As :func:`relgraph_vision.datasets.generate_synthetic`.
    depth_noise : DepthNoise or None
        The depth camera's noise (default :data:`relgraph_vision.sim.depth.D435`); None
        writes exact depth.
    at_rest : bool, default False
        Keep the task worlds' 3-s at-rest trial (about twice the time per scene): the scenes
        of ``PHYSICS_VERSION`` 1.1, which wrote every dataset this way. Recorded in
        ``synthetic.json``.

    Returns
    -------
    pathlib.Path
        ``out``, ready for :class:`relgraph_vision.datasets.VMRD`.

    Raises
    ------
    ImportError
        PyBullet is missing (the ``sim`` extra); raised before any worker starts.
    """
    from dataclasses import asdict

    from relgraph_vision.datasets.tabletop import check_size
    from relgraph_vision.sim._camera import Camera

    load_pybullet()
    if not isinstance(at_rest, bool):
        raise ValueError(f"at_rest must be True or False; got {at_rest!r}")
    h, w = check_size(size)
    intrinsics = Camera((0.0, 0.0, 0.0), 1.0, 60.0, 0.0, h, w).intrinsics
    meta = {
        "generator": "relgraph_vision.sim.physics",
        "generator_version": PHYSICS_VERSION,
        "world": "physics",
        "at_rest": at_rest,
        "intrinsics": dict(intrinsics._asdict()),
        "depth_units": "millimetres, 0 = no reading",
        "depth_noise": None if depth_noise is None else asdict(depth_noise),
    }
    return write_dataset(
        out,
        n,
        partial(physics_files, depth_noise=depth_noise, at_rest=at_rest),
        seed=seed,
        size=size,
        test_fraction=test_fraction,
        jobs=jobs,
        progress=progress,
        meta=meta,
        replace=replace,
    )
