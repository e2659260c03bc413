"""The registry of tabletop worlds: their names, their classes, their dataset writers.

Every command and function that takes a world by name (``task``, ``demo``, ``synth``) asks here,
so the names, their order and the check for PyBullet live in one place.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path

from relgraph_vision.sim._pybullet import load_pybullet
from relgraph_vision.sim._world import World

__all__ = ["WORLDS", "dataset_writer", "generate_dataset", "load_pybullet", "world_class"]

#: The worlds, by name: ``physics`` (PyBullet piles, the ``sim`` extra) and ``flat`` (the
#: synthetic generator's drawings). The first is the default of ``task`` and ``demo``.
WORLDS: tuple[str, ...] = ("physics", "flat")


def _check(name: str) -> None:
    if name not in WORLDS:
        raise ValueError(f"unknown world {name!r}; worlds are {', '.join(WORLDS)}")
    if name == "physics":
        load_pybullet()  # a missing extra fails here, with its name


def world_class(name: str) -> type[World]:
    """The class of world ``name`` (called with ``seed, index, n_objects=, mode=, under=, size=``).

    Raises
    ------
    ValueError
        ``name`` is not one of ``WORLDS``.
    ImportError
        ``physics`` without PyBullet (the message names the ``sim`` extra).

    Examples
    --------
    >>> world_class("flat").__name__
    'FlatWorld'
    >>> world_class("round")
    Traceback (most recent call last):
    ...
    ValueError: unknown world 'round'; worlds are physics, flat
    """
    _check(name)
    module, cls = {
        "physics": ("relgraph_vision.sim.physics", "PhysicsWorld"),
        "flat": ("relgraph_vision.sim.flat", "FlatWorld"),
    }[name]
    return getattr(importlib.import_module(module), cls)


def dataset_writer(name: str) -> Callable[..., Path]:
    """The function that writes a dataset of world ``name``: ``generate_synthetic`` (flat) or
    ``generate_physics``; both take ``(out, n, seed, *, size, test_fraction, jobs, progress)``.

    Examples
    --------
    >>> dataset_writer("flat").__name__
    'generate_synthetic'
    """
    _check(name)
    if name == "physics":
        from relgraph_vision.sim.dataset import generate_physics

        return generate_physics
    from relgraph_vision.datasets.synthetic import generate_synthetic

    return generate_synthetic


def generate_dataset(world: str, out: str | Path, n: int, seed: int = 0, **options) -> Path:
    """Write ``n`` scenes of ``world`` under ``out`` in the VMRD layout (``synth --world``).

    ``options`` go to the world's writer (:func:`dataset_writer`): ``size``, ``test_fraction``,
    ``jobs``, ``progress``, ``replace``, and for ``physics`` also ``depth_noise`` and
    ``at_rest``.

    Examples
    --------
    >>> import tempfile
    >>> root = generate_dataset("flat", tempfile.mkdtemp(), 2, size=64, progress=False)
    >>> (root / "synthetic.json").is_file()
    True
    """
    return dataset_writer(world)(out, n, seed, **options)
