"""Tests of relgraph_vision.external (``relate``: boxes from another detector) and its command."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import relgraph
from relgraph_vision import BoxError, ModelConfig, build_model, detect, load_model, relate
from relgraph_vision.cli import main
from relgraph_vision.commands.relate import boxes_from_json
from relgraph_vision.external import check_boxes, check_depth
from relgraph_vision.sim.flat import FlatWorld

IMAGE = np.zeros((64, 80, 3), np.uint8)


@pytest.fixture(scope="module")
def tiny():
    """An untrained small network: enough for shapes, ids and errors."""
    return build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=80)).eval()


@pytest.fixture(scope="module")
def shipped():
    return load_model()


def _given(scene: relgraph.Scene) -> dict:
    """``relate``'s keyword arguments for the objects of a detected scene."""
    objects = scene.objects
    return {
        "boxes": [o.bbox for o in objects],
        "labels": [o.label for o in objects],
        "scores": [o.score for o in objects],
        "ids": [o.id for o in objects],
    }


@pytest.mark.parametrize("index", [0, 1, 2])
def test_relate_on_detect_boxes_gives_detects_relations(shipped, one_thread, index):
    """On detect's own boxes, labels and scores, relate gives its probabilities (1e-3) and grasps."""
    image = FlatWorld(7, index).observe()
    detected = detect(image, shipped)
    assert len(detected.objects) >= 2  # a pile with pairs to relate
    related = relate(image, model=shipped, **_given(detected))
    assert related.ids == detected.ids
    assert np.abs(related.to_matrix() - detected.to_matrix()).max() <= 1e-3
    for a, b in zip(detected.objects, related.objects, strict=True):
        assert a.bbox == b.bbox and a.label == b.label and a.score == pytest.approx(b.score)
        assert len(a.grasps) == len(b.grasps)


def test_relate_keeps_labels_ids_and_order(tiny):
    """Labels (even ones the model lacks) and ids come back as given, in box order."""
    scene = relate(
        IMAGE, [[40, 0, 79, 63], [0, 0, 50, 40]], ["mug", "tape"], ids=["m", "t"], model=tiny
    )
    assert scene.ids == ("m", "t")
    assert [o.label for o in scene.objects] == ["mug", "tape"]
    assert scene.get("m").bbox == (40.0, 0.0, 79.0, 63.0)
    matrix = scene.to_matrix()
    assert np.allclose(matrix.sum(axis=-1), 1.0)


def test_relate_defaults_and_no_boxes(tiny):
    """Without labels objects are "object-<n>"; no boxes give an empty scene."""
    scene = relate(IMAGE, np.array([[0, 0, 10, 10], [5, 5, 20, 20]]), model=tiny)
    assert scene.ids == ("object-0", "object-1")
    assert relate(IMAGE, np.zeros((0, 4)), model=tiny).objects == ()


def test_disjoint_boxes_are_unrelated(tiny):
    """Boxes that share no pixel get no_rel 1, as the head skips them."""
    scene = relate(IMAGE, [[0, 0, 10, 10], [30, 30, 40, 40]], model=tiny)
    assert scene.to_matrix()[0, 1].tolist() == [0.0, 0.0, 1.0]


@pytest.mark.parametrize(
    ("boxes", "kwargs", "words"),
    [
        ([[10, 0, 5, 20]], {}, "x2 < x1"),
        ([[0, 10, 5, 2]], {}, "y2 < y1"),
        ([[0, 0, 81, 20]], {}, "outside the 80x64 image"),
        ([[-1, 0, 5, 20]], {}, "outside"),
        ([[0, 0, float("nan"), 20]], {}, "not finite"),
        ([[0, 0, 5]], {}, "shape [N, 4]"),
        ([[0, 0, 5, 5]], {"labels": ["a", "b"]}, "2 labels for 1 boxes"),
        ([[0, 0, 5, 5]], {"labels": "tape"}, "sequence of str"),
        ([[0, 0, 5, 5]] * 2, {"ids": ["a", "a"]}, "'a' repeats"),
        ([[0, 0, 5, 5]], {"scores": [1.5]}, "scores[0] = 1.5"),
        ([["a", 0, 5, 5]], {}, "numbers"),
    ],
)
def test_bad_boxes_raise_box_error(tiny, boxes, kwargs, words):
    """Malformed boxes, labels, ids or scores raise BoxError (a ValueError) naming the problem."""
    with pytest.raises(BoxError, match=None) as info:
        relate(IMAGE, boxes, model=tiny, **kwargs)
    assert isinstance(info.value, ValueError)
    assert words in str(info.value)


def test_callers_boxes_are_not_changed(tiny):
    """relate copies the given array."""
    boxes = np.array([[0.0, 0, 10, 10]])
    relate(IMAGE, boxes, model=tiny)
    assert boxes.tolist() == [[0.0, 0, 10, 10]]


def test_depth_is_checked_then_ignored_with_a_warning(tiny):
    """A model without a depth input warns that it ignores a good depth; a bad one raises."""
    with pytest.warns(UserWarning, match="no depth input"):
        relate(IMAGE, [[0, 0, 10, 10]], model=tiny, depth=np.full((64, 80), 0.6, np.float32))
    with pytest.raises(BoxError, match="aligned with the image"):
        relate(IMAGE, [[0, 0, 10, 10]], model=tiny, depth=np.ones((64, 64)))
    with pytest.raises(BoxError, match="negative"):
        check_depth(np.full((64, 80), -1.0), IMAGE.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        relate(IMAGE, [[0, 0, 10, 10]], model=tiny)  # no depth: no warning


def test_check_boxes_allows_the_clipped_far_edge():
    """A box may end on x = W, y = H (torchvision clips detections there)."""
    assert check_boxes([[0, 0, 80, 64]], IMAGE.shape).boxes.tolist() == [[0, 0, 80, 64]]


def test_boxes_json_layout_errors():
    """The boxes file names each object's fields; partial optional fields are refused."""
    assert boxes_from_json({"objects": []}, "b")["boxes"] == []
    for data, words in [
        ([], "expected"),
        ({"objects": [{"box": [0, 0, 1, 1], "colour": "red"}]}, "'colour'"),
        ({"objects": [{"box": [0, 0, 1, 1], "id": "a"}, {"box": [0, 0, 1, 1]}]}, "objects[1]"),
    ]:
        with pytest.raises(ValueError, match=None) as info:
            boxes_from_json(data, "b.json")
        assert words in str(info.value)


def test_relate_command_prints_a_scene(tmp_path, tiny, capsys, monkeypatch):
    """`relgraph-vision relate IMAGE --boxes FILE` prints the Scene JSON; --out writes it."""
    import cv2

    monkeypatch.setattr("relgraph_vision.io.load_model", lambda path=None, device="cpu": tiny)
    image = tmp_path / "pile.png"
    cv2.imwrite(str(image), IMAGE)
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps({"objects": [{"box": [0, 0, 30, 30], "label": "tape"}]}))
    assert main(["relate", str(image), "--boxes", str(boxes), "--model", "m.pt"]) == 0
    assert json.loads(capsys.readouterr().out)["objects"][0]["id"] == "tape-0"
    out = tmp_path / "scene.json"
    assert (
        main(["relate", str(image), "--boxes", str(boxes), "--model", "m.pt", "--out", str(out)])
        == 0
    )
    assert relgraph.Scene.model_validate_json(out.read_text()).ids == ("tape-0",)


def test_relate_command_bad_boxes_exit_2(tmp_path, capsys):
    """A bad box in the file is one line on stderr and exit 2, before any model loads."""
    import cv2

    image = tmp_path / "pile.png"
    cv2.imwrite(str(image), IMAGE)
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps({"objects": [{"box": [50, 0, 10, 10]}]}))
    assert main(["relate", str(image), "--boxes", str(boxes), "--model", "missing.pt"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "x2 < x1" in err
