"""Writing a whole dataset in the VMRD layout from a function that makes one scene's files.

The flat generator and the physics world both write through it, in one process or several.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from relgraph_vision.datasets.records import (
    ImageRecord,
    write_depth,
    write_image_sets,
    write_masks,
    write_record,
)
from relgraph_vision.datasets.tabletop import SYNTHETIC_CLASSES, check_size
from relgraph_vision.outputs import staged_folder

__all__ = [
    "MAX_JOBS_PER_CORE",
    "SceneFiles",
    "check_dataset_folder",
    "image_id",
    "max_jobs",
    "write_dataset",
]


@dataclass(frozen=True)
class SceneFiles:
    """What one image of a dataset writes.

    Attributes
    ----------
    image : numpy.ndarray
        uint8 [H, W, 3], RGB (``JPEGImages/``).
    record : ImageRecord
        Its annotations (``Annotations/``, ``Grasps/``).
    depth : numpy.ndarray, optional
        float [H, W], metres along the optical axis, 0 = no reading (``depth/``).
    masks : numpy.ndarray, optional
        uint16 [H, W], ``k + 1`` where ``record``'s object ``k`` is visible (``masks/``).
    info : dict
        Per-image facts for ``synthetic.json``'s ``images`` (e.g. the table plane).
    """

    image: np.ndarray
    record: ImageRecord
    depth: np.ndarray | None = None
    masks: np.ndarray | None = None
    info: Mapping = field(default_factory=dict)


#: Worker processes allowed per CPU core (``jobs``); more only thrash.
MAX_JOBS_PER_CORE = 4


def max_jobs() -> int:
    """The most worker processes ``write_dataset`` starts: :data:`MAX_JOBS_PER_CORE` per core.

    Examples
    --------
    >>> max_jobs() >= MAX_JOBS_PER_CORE
    True
    """
    return MAX_JOBS_PER_CORE * (os.cpu_count() or 1)


def image_id(index: int, n: int) -> str:
    """The id of image ``index`` of ``n``: zero-padded to 6 digits (more when ``n`` needs).

    Examples
    --------
    >>> image_id(7, 10), image_id(7, 10_000_000)
    ('000007', '0000007')
    """
    return f"{index:0{max(6, len(str(n - 1)))}d}"


def _write_one(job: tuple[Callable, str, int, int, int, tuple[int, int]]) -> dict:
    scene, out, seed, index, n, size = job
    files = scene(seed, index, size, image_id(index, n))
    root = Path(out)
    write_record(root, files.record, files.image)
    if files.depth is not None:
        write_depth(root, files.record.image_id, files.depth)
    if files.masks is not None:
        write_masks(root, files.record.image_id, files.masks)
    return {
        "objects": len(files.record.indices),
        "relations": len(files.record.on_pairs),
        "info": dict(files.info),
    }


def write_dataset(
    out: str | Path,
    n: int,
    scene: Callable[[int, int, tuple[int, int], str], SceneFiles],
    *,
    seed: int = 0,
    size: int | Sequence[int] = 320,
    test_fraction: float = 0.1,
    jobs: int = 1,
    progress: bool = True,
    meta: Mapping | None = None,
    replace: bool = False,
) -> Path:
    """Write ``n`` scenes made by ``scene(seed, index, (height, width), image_id)`` under ``out``.

    The last ``round(n * test_fraction)`` images form the ``test`` split (at least one when
    ``test_fraction > 0`` and ``n > 1``), the others ``trainval``. ``synthetic.json`` holds
    ``meta`` (the generator's name and version first), the arguments and counts, and, when
    any scene gave ``info``, ``images``: image id -> info.

    Parameters
    ----------
    out : str or pathlib.Path
        Dataset folder, written whole or not at all (:func:`relgraph_vision.outputs.staged_folder`):
        it must be missing or empty, unless ``replace``.
    n : int
        Number of scenes, at least 1.
    scene : callable
        Makes one image's :class:`SceneFiles`; picklable (a module-level function or a
        ``functools.partial`` of one) when ``jobs > 1``.
    seed : int
        Non-negative seed of the dataset, passed to ``scene``.
    size : int or (int, int)
        Image size, square or ``(height, width)``, each in ``SIZE_RANGE``.
    test_fraction : float
        Share of scenes in the test split, in [0, 1).
    jobs : int
        Worker processes (1 = this process).
    progress : bool
        Show a tqdm progress bar.
    meta : mapping, optional
        Written first in ``synthetic.json``.
    replace : bool, default False
        Replace an existing dataset that this writer made (it holds ``synthetic.json``); any
        other non-empty folder (a real VMRD copy) is never replaced.

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    FileExistsError
        If ``out`` is not empty and ``replace`` is False, or it is not a synthetic dataset.
    """

    if int(n) < 1:
        raise ValueError(f"n must be at least 1; got {n!r}")
    if int(seed) < 0:
        raise ValueError(f"seed must be non-negative; got {seed!r}")
    if not 0.0 <= float(test_fraction) < 1.0:
        raise ValueError(f"test_fraction must be in [0, 1); got {test_fraction!r}")
    if not 1 <= int(jobs) <= max_jobs():
        raise ValueError(
            f"jobs must be 1 to {max_jobs()} ({MAX_JOBS_PER_CORE} per CPU core); got {jobs!r}"
        )
    jobs = min(int(jobs), int(n))  # a worker per scene at most
    n, seed, hw = int(n), int(seed), check_size(size)
    check_dataset_folder(out, replace=replace)
    with staged_folder(out, replace=replace) as staging:
        _write_all(staging, n, scene, seed, hw, float(test_fraction), int(jobs), progress, meta)
    return Path(out)


def check_dataset_folder(out: str | Path, *, replace: bool = False) -> None:
    """Refuse ``out`` before any work unless it is missing, empty, or a synthetic dataset to replace.

    Raises
    ------
    FileExistsError, NotADirectoryError
        The message names the folder and how to go on.

    Examples
    --------
    >>> check_dataset_folder("no-such-folder")
    """
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise NotADirectoryError(f"'{out}' exists and is not a folder")
    if not root.is_dir() or not any(root.iterdir()):
        return
    if not replace:
        raise FileExistsError(
            f"'{out}' is not empty: a dataset is written into a new or empty folder; choose "
            "another --out, or pass --force to replace a synthetic dataset written there"
        )
    if not (root / "synthetic.json").is_file():
        raise FileExistsError(
            f"'{out}' is not empty and holds no synthetic.json: it is not a dataset this "
            "generator wrote, and --force replaces only those; choose another --out"
        )


def _write_all(
    root: Path,
    n: int,
    scene: Callable,
    seed: int,
    hw: tuple[int, int],
    test_fraction: float,
    jobs: int,
    progress: bool,
    meta: Mapping | None,
) -> None:
    """Write every scene, the image sets and ``synthetic.json`` into the folder ``root``."""
    from tqdm import tqdm

    work = ((scene, str(root), seed, i, n, hw) for i in range(n))  # lazy: n may be large
    bar = tqdm(total=n, desc="synth", unit="scene", disable=not progress)
    stats: list[dict] = []
    if jobs == 1:
        for job in work:
            stats.append(_write_one(job))
            bar.update()
    else:
        import multiprocessing

        import cv2

        with multiprocessing.get_context("spawn").Pool(
            int(jobs), initializer=cv2.setNumThreads, initargs=(1,)
        ) as pool:
            for item in pool.imap(_write_one, work):
                stats.append(item)
                bar.update()
    bar.close()
    ids = [image_id(i, n) for i in range(n)]
    n_test = int(round(n * float(test_fraction)))
    if n_test == 0 and test_fraction > 0 and n > 1:
        n_test = 1  # a requested test split is never silently empty
    write_image_sets(root, {"trainval": ids[: n - n_test], "test": ids[n - n_test :]})
    objects = [s["objects"] for s in stats]
    info = {i: s["info"] for i, s in zip(ids, stats, strict=True) if s["info"]}
    written = {
        **(meta or {}),
        "seed": seed,
        "n": n,
        "size": list(hw),
        "test_fraction": float(test_fraction),
        "trainval": n - n_test,
        "test": n_test,
        "objects_per_image": {str(k): objects.count(k) for k in range(2, 6)},
        "images_with_relations": sum(s["relations"] > 0 for s in stats),
        "classes": list(SYNTHETIC_CLASSES),
        **({"images": info} if info else {}),
    }
    (root / "synthetic.json").write_text(json.dumps(written, indent=2) + "\n")
