"""The VMRD dataset (or any dataset in its layout) as a torch ``Dataset`` of training targets.

Reads JPEGImages/, Annotations/ (VOC XML with index/father/children) and Grasps/ (4 corners).
"""

from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from relgraph.guard import debug_enabled, quiet_stderr
from relgraph_vision.classes import VMRD_CLASSES
from relgraph_vision.datasets.records import (
    NOISE_KINDS,
    DatasetError,
    ImageRecord,
    read_depth,
    read_masks,
    read_record,
)
from relgraph_vision.outputs import IncompleteFolderError, check_complete

__all__ = ["SPLITS", "VMRD", "VMRD_CLASSES", "LabelNoiseWarning", "collate_fn"]

#: Accepted values of ``VMRD(split=...)``.
SPLITS: tuple[str, ...] = ("trainval", "test", "all")


class LabelNoiseWarning(UserWarning):
    """A dataset holds label noise; it was counted, skipped where needed, and not fatal."""


def _read_ids(path: Path) -> list[str]:
    if not path.is_file():
        raise DatasetError(f"{path}: image set not found")
    return [line.split()[0] for line in path.read_text().splitlines() if line.strip()]


def _folders(root: str | Path | Sequence[str | Path]) -> tuple[Path, ...]:
    """The dataset folders of ``VMRD(root)``, each checked: present, complete, given once."""
    many = not isinstance(root, (str, Path)) and isinstance(root, Sequence)
    try:
        folders = tuple(Path(r) for r in root) if many else (Path(root),)  # type: ignore[arg-type]
    except TypeError:
        raise DatasetError(f"a dataset folder must be a path; got {root!r}") from None
    if not folders:
        raise DatasetError("no dataset folder given")
    seen: dict[Path, Path] = {}
    for folder in folders:
        if not folder.is_dir():
            raise DatasetError(f"{folder}: dataset folder not found")
        if folder.resolve() in seen:
            raise DatasetError(
                f"{folder}: the same dataset folder as {seen[folder.resolve()]}, given twice"
            )
        seen[folder.resolve()] = folder
        try:  # a generator killed mid-write leaves its marker: never load half a dataset
            check_complete(folder)
        except IncompleteFolderError as err:
            raise DatasetError(str(err)) from err
    return folders


class VMRD(Dataset):
    """Images and ground truth of a dataset in the VMRD layout.

    All annotations are read (and checked) when the dataset is built; images are read per item.

    Parameters
    ----------
    root : str or pathlib.Path, or a sequence of them
        Folder holding ``JPEGImages/``, ``Annotations/``, ``Grasps/`` and ``ImageSets/Main/``;
        several folders read as one dataset, their images in the order given (each folder's
        own files: the same image id may appear in two of them).
    split : {"trainval", "test", "all"}
        Which image set to read (of every folder); ``"all"`` is trainval followed by test.
    transforms : callable, optional
        ``transforms(image, target) -> (image, target)`` applied to each item (augmentation,
        e.g. :func:`relgraph_vision.datasets.train_transforms`); never applied by :meth:`scene`.
    classes : sequence of str
        Class names; label ``k`` (1-based) is ``classes[k - 1]``. Defaults to
        :data:`VMRD_CLASSES`.
    warn : bool
        Issue one :class:`LabelNoiseWarning` summarising label noise, if there is any.

    Attributes
    ----------
    root : pathlib.Path or tuple of pathlib.Path
        The folder, or the folders when several were given.
    ids : list of str
        Image ids in item order.
    noise : dict of str to int
        Label-noise counters (keys of ``NOISE_KINDS``, every one present) plus ``images``, the
        number of images with any noise.
    noise_details : list of str
        One line per noise event, naming its file.

    Raises
    ------
    DatasetError
        (a ``ValueError``) when an image set, annotation or grasp file is missing or malformed,
        or names a class not in ``classes``; the message names the file. Also when no folder
        or the same folder twice is given.

    Notes
    -----
    An item is ``(image, target)``: ``image`` float32 [3, H, W] RGB in [0, 1]; ``target`` a
    dict with ``boxes`` float32 [N, 4] (0-based ``x1, y1, x2, y2`` pixels), ``labels`` int64
    [N] (1-based), ``relations`` int64 [N, N] (0 = i on j, 1 = i under j, 2 = none),
    ``grasps`` float32 [G, 5] (``x, y, w, h, theta``, degrees in (-90, 90]) and
    ``grasp_object`` int64 [G] (position of each grasp's box). Where the dataset has them
    (``synth --world physics`` writes both; VMRD itself neither), ``masks`` uint8 [N, H, W]
    (1 where each object is visible, in the order of ``boxes``) and ``depth`` float32
    [1, H, W] (metres along the optical axis, 0 = no reading) are in the target too; the
    transforms keep them aligned with the image.

    Examples
    --------
    >>> import tempfile
    >>> from relgraph_vision.datasets import generate_synthetic
    >>> root = generate_synthetic(tempfile.mkdtemp(), 2, seed=0, size=96, progress=False)
    >>> data = VMRD(root, split="all")
    >>> image, target = data[0]
    >>> image.shape, sorted(target)
    (torch.Size([3, 96, 96]), ['boxes', 'grasp_object', 'grasps', 'labels', 'relations'])
    >>> data.scene(0).objects[0].label in data.classes
    True
    """

    def __init__(
        self,
        root: str | Path | Sequence[str | Path],
        split: str = "trainval",
        transforms: Callable | None = None,
        *,
        classes: Sequence[str] = VMRD_CLASSES,
        warn: bool = True,
    ) -> None:
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        roots = _folders(root)
        self.root: Path | tuple[Path, ...] = roots[0] if len(roots) == 1 else roots
        self.split = split
        self.transforms = transforms
        self.classes = tuple(classes)
        repeated = sorted({c for c in self.classes if self.classes.count(c) > 1})
        if repeated or not self.classes:
            raise ValueError(f"classes must be unique and non-empty; repeated: {repeated}")
        self._label = {name: k + 1 for k, name in enumerate(self.classes)}
        parts = ("trainval", "test") if split == "all" else (split,)
        self.ids: list[str] = []
        self._roots: list[Path] = []  # the folder of each image
        for folder in roots:
            main = folder / "ImageSets" / "Main"
            ids: list[str] = []
            for part in parts:
                ids.extend(_read_ids(main / f"{part}.txt"))
            ids = list(dict.fromkeys(ids))  # a repeated id is read once
            self.ids.extend(ids)
            self._roots.extend([folder] * len(ids))
        known = frozenset(self.classes)
        self._records: list[ImageRecord] = []
        counts: Counter[str] = Counter()
        self.noise_details: list[str] = []
        noisy_images = 0
        for folder, image_id in zip(self._roots, self.ids, strict=True):
            record, events = read_record(folder, image_id, known)
            self._records.append(record)
            noisy_images += bool(events)
            for kind, message in events:
                counts[kind] += 1
                self.noise_details.append(message)
        self.noise: dict[str, int] = {kind: counts[kind] for kind in NOISE_KINDS}
        self.noise["images"] = noisy_images
        if warn and noisy_images:
            warnings.warn(self.noise_summary(), LabelNoiseWarning, stacklevel=2)

    def noise_summary(self) -> str:
        """One line: how many images carry label noise, and of which kinds."""
        parts = [f"{self.noise[k]} {phrase}" for k, phrase in NOISE_KINDS.items() if self.noise[k]]
        return (
            f"{self._name()} ({self.split}): label noise in {self.noise['images']} of "
            f"{len(self.ids)} images: "
            + ("; ".join(parts) or "none")
            + " (counted and skipped; see VMRD.noise_details)"
        )

    def __len__(self) -> int:
        return len(self._records)

    def _check(self, i: int) -> int:
        if not -len(self) <= i < len(self):
            raise IndexError(f"image {i} out of range for {len(self)} images")
        return i % len(self)

    def _name(self) -> str:
        return str(self.root) if isinstance(self.root, Path) else " + ".join(map(str, self.root))

    def record(self, i: int) -> ImageRecord:
        """The parsed annotations of image ``i`` (arrays in file order)."""
        return self._records[self._check(i)]

    def folder(self, i: int) -> Path:
        """The dataset folder image ``i`` comes from."""
        return self._roots[self._check(i)]

    def image_path(self, i: int) -> Path:
        """Path of the JPEG of image ``i``."""
        return self.folder(i) / "JPEGImages" / f"{self.record(i).image_id}.jpg"

    def load_image(self, i: int) -> np.ndarray:
        """Image ``i`` as uint8 RGB [H, W, 3]."""
        import cv2

        path = self.image_path(i)
        with quiet_stderr(show=debug_enabled()):  # libpng warnings go to fd 2
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"{path}: image missing or unreadable")
        return np.ascontiguousarray(image[..., ::-1])

    def load_depth(self, i: int) -> np.ndarray | None:
        """Depth of image ``i`` as float32 [H, W] metres (0 = no reading), or None when the
        dataset has no ``depth/`` file for it."""
        rec, folder = self.record(i), self.folder(i)
        depth = read_depth(folder, rec.image_id)
        if depth is not None and depth.shape != (rec.height, rec.width):
            raise DatasetError(
                f"{folder / 'depth' / rec.image_id}.png: size {depth.shape[::-1]} is not the "
                f"image's {(rec.width, rec.height)}"
            )
        return depth

    def load_masks(self, i: int) -> np.ndarray | None:
        """Visible masks of image ``i``'s objects as uint8 [N, H, W] (0/1, in the order of
        :meth:`record`'s objects), or None when the dataset has no ``masks/`` file for it."""
        rec, folder = self.record(i), self.folder(i)
        path = folder / "masks" / f"{rec.image_id}.png"
        instance = read_masks(folder, rec.image_id)
        if instance is None:
            return None
        if instance.shape != (rec.height, rec.width):
            raise DatasetError(
                f"{path}: size {instance.shape[::-1]} is not the image's {(rec.width, rec.height)}"
            )
        n = len(rec.names)
        if int(instance.max(initial=0)) > n:
            raise DatasetError(f"{path}: object {int(instance.max())} in a mask of {n} objects")
        values = np.arange(1, n + 1, dtype=np.uint16)[:, None, None]
        return (instance[None] == values).astype(np.uint8)

    def target(self, i: int) -> dict[str, torch.Tensor]:
        """The training target of image ``i``, before any transform."""
        rec = self.record(i)
        extra: dict[str, torch.Tensor] = {}
        masks = self.load_masks(i)
        if masks is not None:
            extra["masks"] = torch.from_numpy(masks)
        depth = self.load_depth(i)
        if depth is not None:
            extra["depth"] = torch.from_numpy(depth)[None]
        return {
            "boxes": torch.from_numpy(rec.boxes.copy()),
            "labels": torch.tensor([self._label[n] for n in rec.names], dtype=torch.int64),
            "relations": torch.from_numpy(rec.relation_matrix()),
            "grasps": torch.from_numpy(rec.grasps.copy()),
            "grasp_object": torch.from_numpy(rec.grasp_object.copy()),
            **extra,
        }

    def __getitem__(self, i: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        image = torch.from_numpy(self.load_image(i)).permute(2, 0, 1).float().div_(255.0)
        target = self.target(i)
        if self.transforms is not None:
            image, target = self.transforms(image, target)
        return image, target

    def scene(self, i: int):
        """Ground truth of image ``i`` as a ``relgraph.Scene``.

        Object ids are the ``<index>`` values as strings, boxes are 0-based, grasps sit on
        their objects and every support is a ``kind="on"`` record with confidence 1.
        """
        return self.record(i).to_scene()

    def __repr__(self) -> str:
        root = str(self.root) if isinstance(self.root, Path) else [str(r) for r in self.root]
        return f"VMRD(root={root!r}, split={self.split!r}, images={len(self)})"


def collate_fn(batch: Sequence[tuple[torch.Tensor, dict]]) -> tuple[list, list]:
    """Batch items as two lists (images, targets), the form the model takes.

    Examples
    --------
    >>> images, targets = collate_fn([(torch.zeros(3, 2, 2), {}), (torch.ones(3, 4, 4), {})])
    >>> len(images), len(targets)
    (2, 2)
    """
    images = [item[0] for item in batch]
    targets = [item[1] for item in batch]
    return images, targets
