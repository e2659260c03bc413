"""One VMRD image's annotations in memory, and their exact on-disk form (VOC XML + grasp text).

The reader and the synthetic writer share this module, so what one writes the other reads.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from relgraph import RelGraphError
from relgraph_vision.geometry import corners_to_grasps, grasps_to_corners

__all__ = [
    "DEPTH_MAX_METRES",
    "NOISE_KINDS",
    "DatasetError",
    "ImageRecord",
    "read_depth",
    "read_masks",
    "read_record",
    "write_depth",
    "write_image_sets",
    "write_masks",
    "write_record",
]

#: Depth PNGs hold millimetres in 16 bits: readings beyond this (metres) are written as missing.
DEPTH_MAX_METRES = 65.535

#: Label-noise counters of :attr:`VMRD.noise`, each with the phrase its summary uses.
NOISE_KINDS: dict[str, str] = {
    "orphan_grasps": "grasps whose object index is not in the image",
    "degenerate_grasps": "grasps with a zero or non-finite size",
    "dangling_fathers": "father indices not in the image",
    "dangling_children": "children indices not in the image",
    "unmirrored": "father/children links not mirrored",
    "conflicting": "pairs labelled both 'on' and 'under'",
    "self_relations": "objects naming themselves as father or child",
    "missing_grasp_files": "images without a grasp file",
    "degenerate_boxes": "boxes of zero width or height (widened to 1 pixel)",
}


class DatasetError(RelGraphError, ValueError):
    """A dataset file is missing or malformed; the message names the file."""


@dataclass(frozen=True)
class ImageRecord:
    """The ground truth of one image, as arrays in file order.

    ``boxes`` are 0-based ``x1, y1, x2, y2`` (float32 [N, 4]); ``on_pairs`` holds positions
    ``(i, j)`` meaning object i rests on object j; ``grasps`` are float32 [G, 5]
    ``x, y, w, h, theta`` and ``grasp_object`` int64 [G] the position of each grasp's object;
    ``grasp_corners`` (float64 [G, 8]), when set, are the corners the grasps were decoded from,
    written back unchanged so that a file round trip is lossless.
    """

    image_id: str
    width: int
    height: int
    indices: tuple[int, ...]
    names: tuple[str, ...]
    boxes: np.ndarray
    on_pairs: tuple[tuple[int, int], ...] = ()
    grasps: np.ndarray = field(default_factory=lambda: np.zeros((0, 5), np.float32))
    grasp_object: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))
    difficult: tuple[bool, ...] = ()
    grasp_corners: np.ndarray | None = None

    def relation_matrix(self) -> np.ndarray:
        """int64 [N, N]: 0 = i on j, 1 = i under j, 2 = none (diagonal 2)."""
        n = len(self.indices)
        rel = np.full((n, n), 2, dtype=np.int64)
        for i, j in self.on_pairs:
            rel[i, j] = 0
            rel[j, i] = 1
        return rel

    def to_scene(self):
        """The record as a ``relgraph.Scene`` with ids ``str(index)`` and ``on`` records."""
        from relgraph import Grasp, Relation, Scene, SceneObject

        ids = [str(k) for k in self.indices]
        per_object: list[list] = [[] for _ in ids]
        for g, owner in zip(self.grasps.tolist(), self.grasp_object.tolist(), strict=True):
            per_object[owner].append(Grasp(x=g[0], y=g[1], w=g[2], h=g[3], theta=g[4]))
        objects = [
            SceneObject(
                id=ids[i],
                label=self.names[i],
                bbox=tuple(self.boxes[i].tolist()),
                grasps=tuple(per_object[i]),
            )
            for i in range(len(ids))
        ]
        relations = [
            Relation(subject=ids[i], object=ids[j], kind="on", confidence=1.0)
            for i, j in self.on_pairs
        ]
        return Scene(objects=tuple(objects), relations=tuple(relations))


def _text(element: ET.Element, tag: str, path: Path, what: str) -> str:
    child = element.find(tag)
    if child is None or child.text is None or not child.text.strip():
        raise DatasetError(f"{path}: {what} has no <{tag}>")
    return child.text.strip()


def _number(text: str, path: Path, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DatasetError(f"{path}: {what} is not a number: {text!r}") from None
    if not np.isfinite(value):
        raise DatasetError(f"{path}: {what} is not finite: {text!r}")
    return value


def _integer(text: str, path: Path, what: str) -> int:
    value = _number(text, path, what)
    if value != int(value):
        raise DatasetError(f"{path}: {what} is not an integer: {text!r}")
    return int(value)


def _nums(obj: ET.Element, tag: str, path: Path, what: str) -> list[int]:
    holder = obj.find(tag)
    if holder is None:
        return []
    return [_integer(n.text or "", path, f"{what} <{tag}>") for n in holder.findall("num")]


def _parse_xml(path: Path, classes: frozenset[str]) -> tuple[dict, list[tuple[str, str]]]:
    """Objects, size and relation links of one annotation file, plus its noise events."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise DatasetError(f"{path}: malformed XML: {err}") from err
    except OSError as err:
        raise DatasetError(f"{path}: cannot read annotation: {err}") from err
    if root.tag != "annotation":
        raise DatasetError(f"{path}: root element is <{root.tag}>, expected <annotation>")
    size = root.find("size")
    if size is None:
        raise DatasetError(f"{path}: no <size>")
    width = _integer(_text(size, "width", path, "<size>"), path, "<width>")
    height = _integer(_text(size, "height", path, "<size>"), path, "<height>")
    indices: list[int] = []
    names: list[str] = []
    boxes: list[list[float]] = []
    difficult: list[bool] = []
    fathers: list[list[int]] = []
    children: list[list[int]] = []
    noise: list[tuple[str, str]] = []
    for k, obj in enumerate(root.findall("object")):
        what = f"object #{k}"
        name = _text(obj, "name", path, what)
        if name not in classes:
            raise DatasetError(
                f"{path}: {what} has unknown class {name!r}; known classes: "
                + ", ".join(sorted(classes))
            )
        index = _integer(_text(obj, "index", path, what), path, f"{what} <index>")
        if index in indices:
            raise DatasetError(f"{path}: {what} repeats <index> {index}")
        bnd = obj.find("bndbox")
        if bnd is None:
            raise DatasetError(f"{path}: {what} ({name!r}) has no <bndbox>")
        box = [
            _number(_text(bnd, t, path, f"{what} <bndbox>"), path, f"{what} <{t}>") - 1.0
            for t in ("xmin", "ymin", "xmax", "ymax")
        ]
        if box[2] < box[0] or box[3] < box[1]:
            raise DatasetError(f"{path}: {what} ({name!r}) has an inverted <bndbox> {box}")
        if box[2] == box[0] or box[3] == box[1]:
            # relgraph boxes need x1 < x2: keep the object, one pixel wide.
            noise.append(("degenerate_boxes", f"{path}: {what} ({name!r}) box {box}"))
            box[2], box[3] = max(box[2], box[0] + 1.0), max(box[3], box[1] + 1.0)
        diff = obj.find("difficult")
        indices.append(index)
        names.append(name)
        boxes.append(box)
        difficult.append(diff is not None and (diff.text or "0").strip() not in ("", "0"))
        fathers.append(_nums(obj, "father", path, what))
        children.append(_nums(obj, "children", path, what))

    position = {index: i for i, index in enumerate(indices)}
    from_fathers: set[tuple[int, int]] = set()
    from_children: set[tuple[int, int]] = set()
    for i, index in enumerate(indices):
        for f in fathers[i]:
            if f == index:
                noise.append(("self_relations", f"{path}: object {index} is its own father"))
            elif f not in position:
                noise.append(("dangling_fathers", f"{path}: object {index} has father {f}"))
            else:
                from_fathers.add((i, position[f]))
        for c in children[i]:
            if c == index:
                noise.append(("self_relations", f"{path}: object {index} is its own child"))
            elif c not in position:
                noise.append(("dangling_children", f"{path}: object {index} has child {c}"))
            else:
                from_children.add((position[c], i))
    for i, j in sorted(from_fathers ^ from_children):
        noise.append(("unmirrored", f"{path}: '{indices[i]} on {indices[j]}' is not in both lists"))
    links = from_fathers | from_children
    on_pairs = []
    for i, j in sorted(links):
        if (j, i) not in links:
            on_pairs.append((i, j))
            continue
        if i > j:
            continue  # the pair was settled when (j, i) came up
        noise.append(("conflicting", f"{path}: objects {indices[i]} and {indices[j]}"))
        # Keep the direction both lists agree on, else the father list's; else neither.
        mirrored = [p for p in ((i, j), (j, i)) if p in from_fathers and p in from_children]
        fathered = [p for p in ((i, j), (j, i)) if p in from_fathers]
        keep = mirrored if len(mirrored) == 1 else fathered if len(fathered) == 1 else []
        on_pairs.extend(keep)
    fields = dict(
        width=width,
        height=height,
        indices=tuple(indices),
        names=tuple(names),
        boxes=np.asarray(boxes, dtype=np.float32).reshape(-1, 4),
        on_pairs=tuple(sorted(on_pairs)),
        difficult=tuple(difficult),
    )
    return fields, noise


def _parse_grasps(
    path: Path, position: Mapping[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[str, str]]]:
    """Decoded grasps and owners of one grasp file, skipping (and reporting) noisy lines."""
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise DatasetError(f"{path}: cannot read grasps: {err}") from err
    corners: list[list[float]] = []
    owners: list[int] = []
    noise: list[tuple[str, str]] = []
    for number, line in enumerate(lines, start=1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) != 9:
            raise DatasetError(
                f"{path}:{number}: expected 9 fields 'x1 y1 x2 y2 x3 y3 x4 y4 index', "
                f"got {len(tokens)}: {line.strip()!r}"
            )
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise DatasetError(f"{path}:{number}: not a number in {line.strip()!r}") from None
        index = values[8]
        if index != int(index):
            raise DatasetError(f"{path}:{number}: object index {tokens[8]!r} is not an integer")
        if int(index) not in position:
            noise.append(("orphan_grasps", f"{path}:{number}: object index {int(index)}"))
            continue
        corners.append(values[:8])
        owners.append(position[int(index)])
    raw = np.asarray(corners, dtype=np.float64).reshape(-1, 8)
    grasps = corners_to_grasps(raw)
    owner = np.asarray(owners, dtype=np.int64)
    good = np.isfinite(grasps).all(axis=1) & (grasps[:, 2] > 0) & (grasps[:, 3] > 0)
    for number in np.flatnonzero(~good).tolist():
        noise.append(("degenerate_grasps", f"{path}: grasp {number} of object {owners[number]}"))
    return grasps[good], owner[good], raw[good], noise


def read_record(
    root: Path, image_id: str, classes: frozenset[str]
) -> tuple[ImageRecord, list[tuple[str, str]]]:
    """Read the annotation and grasp files of ``image_id`` under ``root``.

    Returns the record and its label-noise events ``(kind, message)``; raises
    :class:`DatasetError` naming the file when a file is missing or malformed.
    """
    xml_path = root / "Annotations" / f"{image_id}.xml"
    if not xml_path.is_file():
        raise DatasetError(f"{xml_path}: annotation file not found")
    fields, noise = _parse_xml(xml_path, classes)
    grasp_path = root / "Grasps" / f"{image_id}.txt"
    if grasp_path.is_file():
        position = {index: i for i, index in enumerate(fields["indices"])}
        grasps, owner, corners, grasp_noise = _parse_grasps(grasp_path, position)
        noise.extend(grasp_noise)
    else:
        grasps, owner = np.zeros((0, 5), np.float32), np.zeros((0,), np.int64)
        corners = np.zeros((0, 8))
        noise.append(("missing_grasp_files", f"{grasp_path}: not found"))
    record = ImageRecord(
        image_id=image_id, grasps=grasps, grasp_object=owner, grasp_corners=corners, **fields
    )
    return record, noise


def _fmt(value: float) -> str:
    """Integers as integers, other values with two decimals: stable text for stable files."""
    return str(int(value)) if float(value).is_integer() else f"{value:.2f}"


def write_record(root: Path, record: ImageRecord, image_rgb: np.ndarray, *, quality: int = 95):
    """Write ``record`` and its image under ``root`` in the VMRD layout (JPEG, XML, grasps).

    Boxes are written 1-based as VOC does; grasp corners are written as they are held.
    """
    import cv2

    root = Path(root)
    for sub in ("JPEGImages", "Annotations", "Grasps"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    ok, jpeg = cv2.imencode(
        ".jpg", np.ascontiguousarray(image_rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise DatasetError(f"{root / 'JPEGImages'}: cannot encode image {record.image_id!r}")
    (root / "JPEGImages" / f"{record.image_id}.jpg").write_bytes(jpeg.tobytes())

    ann = ET.Element("annotation")
    ET.SubElement(ann, "filename").text = f"{record.image_id}.jpg"
    size = ET.SubElement(ann, "size")
    for tag, value in (("width", record.width), ("height", record.height), ("depth", 3)):
        ET.SubElement(size, tag).text = str(value)
    fathers: dict[int, list[int]] = {i: [] for i in range(len(record.indices))}
    children: dict[int, list[int]] = {i: [] for i in range(len(record.indices))}
    for i, j in record.on_pairs:
        fathers[i].append(record.indices[j])
        children[j].append(record.indices[i])
    difficult = record.difficult or (False,) * len(record.indices)
    for i, (index, name) in enumerate(zip(record.indices, record.names, strict=True)):
        obj = ET.SubElement(ann, "object")
        ET.SubElement(obj, "name").text = name
        bnd = ET.SubElement(obj, "bndbox")
        for tag, value in zip(
            ("xmin", "ymin", "xmax", "ymax"), record.boxes[i].tolist(), strict=True
        ):
            ET.SubElement(bnd, tag).text = _fmt(value + 1.0)
        ET.SubElement(obj, "difficult").text = "1" if difficult[i] else "0"
        ET.SubElement(obj, "index").text = str(index)
        for tag, nums in (("father", fathers[i]), ("children", children[i])):
            holder = ET.SubElement(obj, tag)
            for num in sorted(nums):
                ET.SubElement(holder, "num").text = str(num)
    ET.indent(ann)
    (root / "Annotations" / f"{record.image_id}.xml").write_text(
        ET.tostring(ann, encoding="unicode") + "\n"
    )
    corners = record.grasp_corners
    if corners is None:
        corners = grasps_to_corners(record.grasps)
    lines = [
        " ".join(f"{v:.2f}" for v in row) + f" {record.indices[owner]}"
        for row, owner in zip(corners.tolist(), record.grasp_object.tolist(), strict=True)
    ]
    (root / "Grasps" / f"{record.image_id}.txt").write_text("".join(f"{ln}\n" for ln in lines))


def write_image_sets(root: Path, splits: Mapping[str, Sequence[str]]) -> None:
    """Write ``ImageSets/Main/<split>.txt``, one image id per line, for each split given."""
    main = Path(root) / "ImageSets" / "Main"
    main.mkdir(parents=True, exist_ok=True)
    for split, ids in splits.items():
        (main / f"{split}.txt").write_text("".join(f"{i}\n" for i in ids))


def _png_path(root: Path, folder: str, image_id: str) -> Path:
    return Path(root) / folder / f"{image_id}.png"


def _write_png16(path: Path, array: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", np.ascontiguousarray(array, np.uint16))
    if not ok:
        raise DatasetError(f"{path}: cannot encode a 16-bit PNG")
    path.write_bytes(png.tobytes())


def _read_png16(path: Path, what: str) -> np.ndarray | None:
    import cv2

    if not path.is_file():
        return None
    array = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if array is None or array.ndim != 2 or array.dtype != np.uint16:
        raise DatasetError(f"{path}: not a one-channel 16-bit PNG {what}")
    return array


def write_depth(root: Path, image_id: str, depth: np.ndarray) -> None:
    """Write ``depth/<image_id>.png``: float metres [H, W] as 16-bit millimetres, 0 = no reading.

    Values are rounded to the nearest millimetre; non-finite, non-positive and readings beyond
    ``DEPTH_MAX_METRES`` are written as 0 (the RealSense convention).
    """
    depth = np.asarray(depth, np.float64)
    good = np.isfinite(depth) & (depth > 0) & (depth <= DEPTH_MAX_METRES)
    mm = np.where(good, np.round(np.where(good, depth, 0.0) * 1000.0), 0.0)
    _write_png16(_png_path(root, "depth", image_id), mm.astype(np.uint16))


def read_depth(root: Path, image_id: str) -> np.ndarray | None:
    """``depth/<image_id>.png`` as float32 metres [H, W] (0 = no reading), or None if absent.

    Examples
    --------
    >>> import tempfile
    >>> root = Path(tempfile.mkdtemp())
    >>> write_depth(root, "0", np.array([[0.5004, 0.0], [1.25, np.nan]]))
    >>> read_depth(root, "0").tolist()
    [[0.5, 0.0], [1.25, 0.0]]
    >>> read_depth(root, "1") is None
    True
    """
    mm = _read_png16(_png_path(root, "depth", image_id), "of depth")
    return None if mm is None else (mm.astype(np.float32) / np.float32(1000.0))


def write_masks(root: Path, image_id: str, masks: np.ndarray) -> None:
    """Write ``masks/<image_id>.png``: uint16 [H, W], pixel ``k + 1`` where object ``k`` (in the
    annotation's order) is visible, 0 where none is."""
    _write_png16(_png_path(root, "masks", image_id), np.asarray(masks))


def read_masks(root: Path, image_id: str) -> np.ndarray | None:
    """``masks/<image_id>.png`` as uint16 [H, W] (``k + 1`` = object ``k``), or None if absent.

    Examples
    --------
    >>> import tempfile
    >>> root = Path(tempfile.mkdtemp())
    >>> write_masks(root, "0", np.array([[0, 1], [2, 2]]))
    >>> read_masks(root, "0").tolist()
    [[0, 1], [2, 2]]
    """
    return _read_png16(_png_path(root, "masks", image_id), "instance mask")
