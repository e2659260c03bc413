"""Tests of the VMRD reader on a small handmade dataset in the exact VMRD layout."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from relgraph_vision.datasets import (
    VMRD,
    VMRD_CLASSES,
    DatasetError,
    LabelNoiseWarning,
    collate_fn,
    records,
)


def _obj(name, box, index, fathers=(), children=()):
    f = "".join(f"<num>{k}</num>" for k in fathers)
    c = "".join(f"<num>{k}</num>" for k in children)
    x1, y1, x2, y2 = box
    return (
        f"<object><name>{name}</name><bndbox><xmin>{x1}</xmin><ymin>{y1}</ymin>"
        f"<xmax>{x2}</xmax><ymax>{y2}</ymax></bndbox><difficult>0</difficult>"
        f"<index>{index}</index><father>{f}</father><children>{c}</children></object>"
    )


def _write(
    root: Path, image_id: str, objects: list[str], grasps: list[str] | None, size=(48, 40)
) -> None:
    w, h = size
    for sub in ("JPEGImages", "Annotations", "Grasps", "ImageSets/Main"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    image = np.zeros((h, w, 3), np.uint8)
    image[:, : w // 2] = (0, 0, 255)  # BGR red on the left half
    cv2.imwrite(str(root / "JPEGImages" / f"{image_id}.jpg"), image)
    (root / "Annotations" / f"{image_id}.xml").write_text(
        f"<annotation><filename>{image_id}.jpg</filename><size><width>{w}</width>"
        f"<height>{h}</height><depth>3</depth></size>{''.join(objects)}</annotation>"
    )
    if grasps is not None:
        (root / "Grasps" / f"{image_id}.txt").write_text("\n".join(grasps) + "\n")


@pytest.fixture
def root(tmp_path: Path) -> Path:
    # Image "a": tape (7) on box (3), mirrored; pen (9) on tape, listed only under pen's father;
    # one grasp names object 42, which does not exist.
    _write(
        tmp_path,
        "a",
        [
            _obj("box", (1, 1, 30, 20), 3, children=[7]),
            _obj("tape", (10, 5, 25, 18), 7, fathers=[3]),
            _obj("pen", (12, 8, 40, 12), 9, fathers=[7]),
        ],
        [
            "11 11 21 11 21 15 11 15 3",  # axis-aligned: w 10, h 4, theta 0
            "20 10 18 8 14 12 16 14 7",  # edge p1->p2 points up-left: 225 deg -> 45
            "1 1 2 1 2 2 1 2 42",
        ],
    )
    # Image "b": a father index that no object has.
    _write(
        tmp_path,
        "b",
        [_obj("apple", (5, 5, 15, 15), 1, fathers=[99]), _obj("cup", (20, 5, 35, 20), 2)],
        ["5 5 10 5 10 8 5 8 1"],
    )
    # Image "c" (test split): clean.
    _write(
        tmp_path,
        "c",
        [
            _obj("banana", (2, 3, 20, 9), 1, children=[2]),
            _obj("notebook", (1, 1, 40, 30), 2, fathers=[1]),
        ],
        [],
    )
    (tmp_path / "ImageSets/Main/trainval.txt").write_text("a\nb\n")
    (tmp_path / "ImageSets/Main/test.txt").write_text("c\n")
    return tmp_path


def _quiet(*args, **kwargs) -> VMRD:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LabelNoiseWarning)
        return VMRD(*args, **kwargs)


def test_items_follow_training_target_format(root: Path) -> None:
    """Items are a [3, H, W] RGB float image in [0, 1] and the contract's target tensors."""
    image, target = _quiet(root)[0]
    assert image.shape == (3, 40, 48) and image.dtype == torch.float32
    assert 0.0 <= float(image.min()) and float(image.max()) <= 1.0
    assert float(image[0, 20, 5]) > 0.8 and float(image[2, 20, 5]) < 0.2  # red stays red
    assert target["boxes"].dtype == torch.float32
    assert target["boxes"][0].tolist() == [0.0, 0.0, 29.0, 19.0]  # 1-based -> 0-based
    assert target["labels"].tolist() == [VMRD_CLASSES.index(n) + 1 for n in ("box", "tape", "pen")]
    assert target["relations"].dtype == torch.int64
    assert target["relations"].tolist() == [[2, 1, 2], [0, 2, 1], [2, 0, 2]]
    assert target["grasps"].shape == (2, 5) and target["grasp_object"].tolist() == [0, 1]


def test_grasps_decoded_from_corners(root: Path) -> None:
    """Corners decode to centre, |p1p2|, |p2p3| and the p1->p2 angle folded into (-90, 90]."""
    g = _quiet(root).target(0)["grasps"]
    assert g[0].tolist() == pytest.approx([16.0, 13.0, 10.0, 4.0, 0.0])
    assert g[1].tolist() == pytest.approx([17.0, 11.0, 8**0.5, 32**0.5, 45.0], abs=1e-4)


def test_noise_is_counted_and_warned_once(root: Path) -> None:
    """Label noise is counted per kind, summarised in one warning, and never fatal."""
    with pytest.warns(LabelNoiseWarning) as caught:
        data = VMRD(root, split="trainval")
    assert len([w for w in caught if w.category is LabelNoiseWarning]) == 1
    assert "2 of 2 images" in str(caught[0].message)
    assert data.noise["orphan_grasps"] == 1
    assert data.noise["unmirrored"] == 1
    assert data.noise["dangling_fathers"] == 1
    assert data.noise["images"] == 2
    assert any("a.txt" in line and "42" in line for line in data.noise_details)
    assert len(data) == 2 and data.target(1)["relations"].tolist() == [[2, 2], [2, 2]]


def test_clean_split_has_no_warning(root: Path) -> None:
    """A split without label noise builds silently with every counter at zero."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", LabelNoiseWarning)
        data = VMRD(root, split="test")
    assert set(data.noise.values()) == {0}


def test_scene_holds_ground_truth(root: Path) -> None:
    """scene() gives index ids, 0-based boxes, owned grasps and 'on' records of confidence 1."""
    scene = _quiet(root).scene(0)
    assert scene.ids == ("3", "7", "9")
    assert scene.get("3").bbox == (0.0, 0.0, 29.0, 19.0)
    assert [o.label for o in scene.objects] == ["box", "tape", "pen"]
    assert len(scene.get("3").grasps) == 1 and scene.get("7").grasps[0].theta == pytest.approx(45)
    assert scene.get("9").grasps == ()
    pairs = {(r.subject, r.object, r.kind, r.confidence) for r in scene.relations}
    assert pairs == {("7", "3", "on", 1.0), ("9", "7", "on", 1.0)}


def test_split_all_reads_trainval_then_test(root: Path) -> None:
    """split='all' is trainval followed by test; an unknown split is refused by name."""
    assert _quiet(root, split="all").ids == ["a", "b", "c"]
    with pytest.raises(ValueError, match="'val'"):
        VMRD(root, split="val")


def test_malformed_xml_names_the_file(root: Path) -> None:
    """A broken annotation file raises DatasetError naming that file."""
    (root / "Annotations" / "b.xml").write_text("<annotation><object>")
    with pytest.raises(DatasetError, match=r"b\.xml: malformed XML"):
        _quiet(root)


def test_malformed_grasp_line_names_the_file(root: Path) -> None:
    """A grasp line without 9 numbers raises DatasetError naming the file and line."""
    (root / "Grasps" / "b.txt").write_text("1 2 3 4 5 6 7 8 1\n1 2 3 x 5 6 7 8 1\n")
    with pytest.raises(DatasetError, match=r"b\.txt:2: not a number"):
        _quiet(root)


def test_unknown_class_names_file_and_class(root: Path) -> None:
    """An object of a class not in `classes` is an error naming the file and the class."""
    with pytest.raises(DatasetError, match=r"a\.xml: object #1 has unknown class 'tape'"):
        VMRD(root, classes=("box", "pen", "apple", "cup"))


def test_repeated_classes_are_refused(root: Path) -> None:
    """A class list naming a class twice is refused, naming it."""
    with pytest.raises(ValueError, match="'box'"):
        VMRD(root, classes=("box", "tape", "box"))


def test_missing_annotation_names_the_file(root: Path) -> None:
    """An image id without an annotation file is an error naming the expected path."""
    (root / "ImageSets/Main/test.txt").write_text("c\nzz\n")
    with pytest.raises(DatasetError, match=r"zz\.xml: annotation file not found"):
        VMRD(root, split="test")


def test_conflicting_pair_keeps_the_mirrored_direction(tmp_path: Path) -> None:
    """'a on b' (both lists) vs 'b on a' (one list) keeps the mirrored one and counts both."""
    _write(
        tmp_path,
        "x",
        [
            _obj("box", (1, 1, 9, 9), 1, fathers=[2], children=[2]),
            _obj("cup", (2, 2, 8, 8), 2, children=[1]),
        ],
        None,
    )
    (tmp_path / "ImageSets/Main/trainval.txt").write_text("x\n")
    with pytest.warns(LabelNoiseWarning):
        data = VMRD(tmp_path)
    assert data.noise["conflicting"] == 1 and data.noise["missing_grasp_files"] == 1
    assert data.record(0).on_pairs == ((0, 1),)


def test_difficult_flags_are_kept(tmp_path: Path) -> None:
    """<difficult>1</difficult> reads True; 0 or no element reads False (evaluate's vmrn mAP)."""
    plain = _obj("cup", (2, 2, 8, 8), 2)
    _write(
        tmp_path,
        "x",
        [
            _obj("box", (1, 1, 9, 9), 1).replace("<difficult>0<", "<difficult>1<"),
            plain,
            _obj("pen", (20, 2, 30, 8), 3).replace("<difficult>0</difficult>", ""),
        ],
        [],
    )
    (tmp_path / "ImageSets/Main/trainval.txt").write_text("x\n")
    assert VMRD(tmp_path).record(0).difficult == (True, False, False)


def test_collate_fn_makes_lists(root: Path) -> None:
    """collate_fn turns a batch into a list of images and a list of targets."""
    data = _quiet(root, split="all")
    images, targets = collate_fn([data[0], data[2]])
    assert [tuple(i.shape) for i in images] == [(3, 40, 48)] * 2
    assert targets[1]["relations"].tolist() == [[2, 1], [0, 2]]


def test_classes_are_the_31_vmrd_classes_in_order() -> None:
    """The loader's classes are VMRD's 31, unique, in the dataset's order."""
    assert len(VMRD_CLASSES) == 31 and len(set(VMRD_CLASSES)) == 31
    assert VMRD_CLASSES[:3] == ("box", "banana", "notebook") and VMRD_CLASSES[-1] == "watch"
    assert VMRD_CLASSES.index("tape") == 14


def test_plain_vmrd_has_no_masks_or_depth(root: Path) -> None:
    """A dataset without depth/ and masks/ loads as before: no such keys, loaders give None."""
    data = _quiet(root)
    _, target = data[0]
    assert sorted(target) == ["boxes", "grasp_object", "grasps", "labels", "relations"]
    assert data.load_depth(0) is None and data.load_masks(0) is None


def test_masks_and_depth_are_read_when_present(root: Path) -> None:
    """masks/ (k + 1 = object k) and depth/ (mm) become target["masks"] uint8 [N, H, W] in box
    order and target["depth"] float32 [1, H, W] metres."""
    instance = np.zeros((40, 48), np.uint16)
    instance[1:20, 1:30] = 1
    instance[8:12, 12:40] = 3  # the pen over the box; the tape is hidden
    records.write_masks(root, "a", instance)
    depth = np.full((40, 48), 0.75)
    depth[0, :] = 0.0  # no reading
    records.write_depth(root, "a", depth)
    data = _quiet(root)
    _, target = data[0]
    masks = target["masks"]
    assert masks.dtype == torch.uint8 and masks.shape == (3, 40, 48)
    assert [int(m.sum()) for m in masks] == [int((instance == k).sum()) for k in (1, 2, 3)]
    assert target["depth"].dtype == torch.float32 and target["depth"].shape == (1, 40, 48)
    assert (
        float(target["depth"][0, 5, 5]) == pytest.approx(0.75) and target["depth"][0, 0].max() == 0
    )


def test_bad_masks_name_the_file(root: Path) -> None:
    """A mask naming an object the image lacks, or of the wrong size, raises naming the file."""
    records.write_masks(root, "a", np.full((40, 48), 4, np.uint16))
    with pytest.raises(DatasetError, match=r"masks/a\.png.*object 4"):
        _quiet(root).load_masks(0)
    records.write_masks(root, "a", np.zeros((10, 48), np.uint16))
    with pytest.raises(DatasetError, match=r"masks/a\.png: size"):
        _quiet(root).load_masks(0)


def test_several_folders_read_as_one(root: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    """VMRD([a, b]) holds a's images then b's, each read from its own folder, even when both
    folders use the same image id; depth comes from the image's own folder."""
    other = tmp_path_factory.mktemp("other")
    _write(other, "a", [_obj("mouse", (3, 3, 13, 13), 1)], [], size=(32, 24))
    records.write_depth(other, "a", np.full((24, 32), 0.5))
    (other / "ImageSets/Main/trainval.txt").write_text("a\n")
    (other / "ImageSets/Main/test.txt").write_text("")
    both = _quiet([root, other])
    first = _quiet(root)
    assert len(both) == len(first) + 1 and both.ids == [*first.ids, "a"]
    assert both.root == (root, other) and both.folder(2) == other
    assert both.scene(2).objects[0].label == "mouse"
    assert both.load_image(2).shape == (24, 32, 3) and both.load_depth(0) is None
    assert float(both.load_depth(2)[0, 0]) == pytest.approx(0.5)
    assert torch.equal(both[0][0], first[0][0])
    assert both.image_path(2) == other / "JPEGImages" / "a.jpg"
    assert _quiet([root, other], split="test").ids == ["c"]
    assert "+" in both.noise_summary() and str(other) in repr(both)


def test_folder_lists_are_checked(root: Path, tmp_path: Path) -> None:
    """No folder, the same folder twice, a missing folder or a non-path: one clear error."""
    with pytest.raises(DatasetError, match="no dataset folder"):
        VMRD([])
    for twice in ([root, root], [root, root.parent / root.name / "."]):
        with pytest.raises(DatasetError, match="given twice"):
            VMRD(twice)
    with pytest.raises(DatasetError, match="missing: dataset folder not found"):
        VMRD([root, tmp_path / "missing"])
    with pytest.raises(DatasetError, match="must be a path"):
        VMRD([root, 3])
