"""Tests of the synthetic VMRD-format generator: determinism, layout, ground truth, CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from relgraph_vision.commands.synth import configure_synth, run_synth
from relgraph_vision.datasets import (
    GENERATOR_VERSION,
    SYNTHETIC_CLASSES,
    VMRD,
    VMRD_CLASSES,
    _shapes,
    generate_synthetic,
    render_scene,
    synthetic,
    tabletop,
)

SIZE = 128


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return generate_synthetic(
        tmp_path_factory.mktemp("a"), 6, seed=11, size=SIZE, test_fraction=0.34, progress=False
    )


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_same_seed_gives_identical_files(dataset: Path, tmp_path: Path) -> None:
    """Two runs with the same arguments write byte-identical files."""
    again = generate_synthetic(tmp_path, 6, seed=11, size=SIZE, test_fraction=0.34, progress=False)
    assert _files(again) == _files(dataset)


@pytest.mark.slow
def test_worker_processes_write_the_same_files(dataset: Path, tmp_path: Path) -> None:
    """jobs=2 writes the same bytes as one process: each scene has its own seed."""
    again = generate_synthetic(
        tmp_path, 6, seed=11, size=SIZE, test_fraction=0.34, jobs=2, progress=False
    )
    assert _files(again) == _files(dataset)


def test_other_seed_gives_other_images(dataset: Path, tmp_path: Path) -> None:
    """A different seed draws different scenes."""
    other = generate_synthetic(tmp_path, 1, seed=12, size=SIZE, progress=False)
    assert (other / "JPEGImages/000000.jpg").read_bytes() != (
        dataset / "JPEGImages/000000.jpg"
    ).read_bytes()


def test_layout_and_splits(dataset: Path) -> None:
    """The VMRD folders are written, with trainval and test splits and a metadata file."""
    assert (dataset / "ImageSets/Main/trainval.txt").read_text().split() == [
        "000000",
        "000001",
        "000002",
        "000003",
    ]
    assert (dataset / "ImageSets/Main/test.txt").read_text().split() == ["000004", "000005"]
    meta = json.loads((dataset / "synthetic.json").read_text())
    assert meta["generator_version"] == GENERATOR_VERSION and meta["n"] == 6
    assert len(list((dataset / "JPEGImages").glob("*.jpg"))) == 6


def test_vmrd_reads_it_cleanly(dataset: Path) -> None:
    """The VMRD reader loads every scene, without label noise, with 2 to 5 objects."""
    data = VMRD(dataset, split="all")
    assert len(data) == 6 and data.noise["images"] == 0
    for i in range(len(data)):
        image, target = data[i]
        assert image.shape == (3, SIZE, SIZE)
        assert 2 <= len(target["labels"]) <= 5
        assert set(data.scene(i).ids) == {str(k) for k in range(1, len(target["labels"]) + 1)}


def test_boxes_in_bounds_and_grasps_inside_objects(dataset: Path) -> None:
    """Boxes lie inside the image and each grasp centre inside its object's box."""
    data = VMRD(dataset, split="all")
    for i in range(len(data)):
        t = data.target(i)
        boxes = t["boxes"].numpy()
        assert (boxes >= 0).all() and (boxes[:, [0, 2]] < SIZE).all()
        assert (boxes[:, [1, 3]] < SIZE).all()
        assert (boxes[:, 2] > boxes[:, 0]).all() and (boxes[:, 3] > boxes[:, 1]).all()
        for (x, y, w, h, theta), k in zip(
            t["grasps"].tolist(), t["grasp_object"].tolist(), strict=True
        ):
            x1, y1, x2, y2 = boxes[k]
            assert x1 - 1 <= x <= x2 + 1 and y1 - 1 <= y <= y2 + 1
            assert w > 0 and h > 0 and -90 < theta <= 90
        assert set(t["grasp_object"].tolist()) == set(range(len(boxes)))


def test_render_scene_matches_the_written_scene(dataset: Path) -> None:
    """render_scene(seed, index=i) draws the ground truth the dataset holds as image i."""
    data = VMRD(dataset, split="all")
    for i in (0, 5):
        image, scene = render_scene(11, index=i, size=SIZE)
        assert image.shape == (SIZE, SIZE, 3) and image.dtype == np.uint8
        assert scene == data.scene(i)


def test_most_scenes_hold_a_relation() -> None:
    """At least 60 % of scenes on a sample stack one object on another."""
    stacked = [bool(render_scene(7, index=i, size=SIZE)[1].relations) for i in range(40)]
    assert sum(stacked) >= 0.6 * len(stacked)


def test_occlusion_stays_within_the_limit() -> None:
    """No object is hidden beyond MAX_OCCLUSION, and relations follow mask overlap."""
    worst = 0.0
    for i in range(15):
        rng = tabletop.scene_rng(3, i)
        placed, visible, on_pairs = synthetic.layout(rng, (SIZE, SIZE), None)
        for k, (obj, vis) in enumerate(zip(placed, visible, strict=True)):
            hidden = 1.0 - vis.sum() / obj.area
            worst = max(worst, hidden)
            assert hidden <= synthetic.MAX_OCCLUSION + 1e-9
            for j in range(k):
                full = np.zeros((SIZE, SIZE), bool)
                h, w = placed[j].mask.shape
                full[placed[j].y0 : placed[j].y0 + h, placed[j].x0 : placed[j].x0 + w] = placed[
                    j
                ].mask
                mine = np.zeros((SIZE, SIZE), bool)
                h, w = obj.mask.shape
                mine[obj.y0 : obj.y0 + h, obj.x0 : obj.x0 + w] = obj.mask
                if (k, j) in on_pairs:
                    assert (full & mine).any()
                else:
                    assert not (visible[j] & mine).any()
    assert worst > 0.2  # stacking really hides parts of objects


def test_require_under_puts_the_class_under_another() -> None:
    """require_under='tape' gives a scene where a tape supports another object."""
    for seed in range(4):
        _, scene = render_scene(seed, size=SIZE, require_under="tape")
        tapes = {o.id for o in scene.objects if o.label == "tape"}
        assert any(r.object in tapes and r.kind == "on" for r in scene.relations)


def test_require_under_unknown_class_is_refused() -> None:
    """A class the generator cannot draw is refused by name."""
    with pytest.raises(ValueError, match="'umbrella'"):
        render_scene(0, size=SIZE, require_under="umbrella")


def test_classes_are_vmrd_classes_with_their_shapes() -> None:
    """At least 10 VMRD classes are drawn, each with its own shape maker and size."""
    assert len(SYNTHETIC_CLASSES) >= 10 and set(SYNTHETIC_CLASSES) <= set(VMRD_CLASSES)
    assert set(_shapes.SHAPES) == set(_shapes.NOMINAL_SIZE) == set(SYNTHETIC_CLASSES)
    tape = _shapes.SHAPES["tape"](np.random.default_rng(0), 60.0)
    _, _, mask = _shapes.rasterise(tape, 40, 40, 0.0, 80, 80)
    assert not mask[mask.shape[0] // 2, mask.shape[1] // 2]  # a ring: the centre is a hole


def test_bad_arguments_are_refused(tmp_path: Path) -> None:
    """n, seed, size and test_fraction out of range raise ValueError naming the value."""
    with pytest.raises(ValueError, match="n must"):
        generate_synthetic(tmp_path, 0, progress=False)
    with pytest.raises(ValueError, match="size"):
        generate_synthetic(tmp_path, 1, size=16, progress=False)
    with pytest.raises(ValueError, match="test_fraction"):
        generate_synthetic(tmp_path, 1, test_fraction=1.0, progress=False)


def test_cli_functions_write_a_dataset(tmp_path: Path, capsys) -> None:
    """configure_synth/run_synth generate the dataset the options describe."""
    parser = argparse.ArgumentParser()
    configure_synth(parser)
    args = parser.parse_args(
        ["--out", str(tmp_path / "d"), "--n", "2", "--seed", "4", "--size", "96", "--no-progress"]
    )
    assert run_synth(args) == 0
    assert "wrote 2 scenes" in capsys.readouterr().out
    assert len(VMRD(tmp_path / "d", split="all")) == 2
