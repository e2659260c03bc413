"""Tests of the ONNX export (relgraph_vision.export, `relgraph-vision export`) and its torch-free runtime.

One export of the shipped model's paper-head network per module, through the command line; its
outputs are compared with the torch network's on held-out physics scenes. The graph of a network with
a mask branch and a pair network (the shipped v4.1 itself) is tested in test_onnx_v4.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnxruntime", reason="the onnx extra is not installed")
pytest.importorskip("onnx", reason="the onnx extra is not installed")

import relgraph  # noqa: E402
from relgraph_vision import BoxError, detect, load_model, load_onnx, relate  # noqa: E402
from relgraph_vision.cli import main  # noqa: E402

pytestmark = pytest.mark.slow  # one export of the shipped model, a few seconds

#: Physics-world scenes used for no training and no other test (training used seed 100, the
#: model card 101, the default-model floors 103).
SEED, COUNT = 104, 3


@pytest.fixture(scope="module")
def shipped():
    """The shipped model's paper-head network (``paper_head_network``), the graph these tests
    cover (the shipped v4.1 reads masks and depth: test_onnx_v4.py)."""
    from relgraph_vision.export import paper_head_network

    return paper_head_network(load_model())


@pytest.fixture(scope="module")
def onnx_path(tmp_path_factory, shipped) -> Path:
    """That network exported by `relgraph-vision export` for 320 x 320 images."""
    from relgraph_vision.io import save_model

    folder = tmp_path_factory.mktemp("onnx")
    path = folder / "model.onnx"
    argv = ["export", "--format", "onnx", "--out", str(path)]
    if (
        shipped.config != load_model().config
    ):  # the shipped model reads masks: export its paper head
        argv += ["--model", str(save_model(shipped, folder / "paper-head.pt"))]
    assert main(argv) == 0
    return path


@pytest.fixture(scope="module")
def images() -> list[np.ndarray]:
    pytest.importorskip("pybullet", reason="the held-out scenes come from the physics world")
    from relgraph_vision.sim.physics import physics_scene

    return [physics_scene(SEED, i, 320)[0] for i in range(COUNT)]


def test_export_writes_a_relgraph_graph(onnx_path):
    """The file holds opset >= 17, the fixed size and the model's classes in its metadata."""
    import onnx

    proto = onnx.load(str(onnx_path))
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
    model = load_onnx(onnx_path, threads=1)
    assert (model.height, model.width, model.max_boxes) == (320, 320, 20)
    assert model.classes == load_model().config.classes


def test_onnx_detect_and_relate_run_without_torch(
    onnx_path, images, shipped, tmp_path, one_thread, without_torch, assert_same_scene
):
    """In a process where importing torch fails, detect and relate on the export give the torch
    network's objects (boxes within 2 px) and relation probabilities (within 0.02)."""
    arrays = []
    for k, image in enumerate(images):
        arrays.append(tmp_path / f"image{k}.npy")
        np.save(arrays[-1], image)
    code = f"""
import json
import numpy as np
import relgraph_vision
out = []
for path in {[str(p) for p in arrays]!r}:
    image = np.load(path)
    scene = relgraph_vision.detect(image, model={str(onnx_path)!r})
    objects = scene.objects
    related = relgraph_vision.relate(
        image, [o.bbox for o in objects], [o.label for o in objects],
        scores=[o.score for o in objects], ids=list(scene.ids), model={str(onnx_path)!r})
    out.append([scene.model_dump_json(), related.model_dump_json()])
print(json.dumps(out))
"""
    stdout, stderr = without_torch(code)
    results = json.loads(stdout)
    for image, (detected, related) in zip(images, results, strict=True):
        expected = detect(image, shipped)
        assert len(expected.objects) >= 2
        assert_same_scene(expected, relgraph.Scene.model_validate_json(detected))
        expected_related = relate(image, model=shipped, **_given(expected))
        assert_same_scene(expected_related, relgraph.Scene.model_validate_json(related))


def _given(scene: relgraph.Scene) -> dict:
    objects = scene.objects
    return {
        "boxes": [o.bbox for o in objects],
        "labels": [o.label for o in objects],
        "scores": [o.score for o in objects],
        "ids": list(scene.ids),
    }


def test_onnx_relate_with_unknown_labels_and_no_boxes(
    onnx_path, images, shipped, one_thread, assert_same_scene
):
    """Labels the model lacks attach grasps to any box, as with torch; no boxes, no objects."""
    boxes = [[20, 20, 200, 200], [100, 100, 300, 310]]
    onnx_scene = relate(images[0], boxes, ["mug", "plate"], model=onnx_path)
    assert_same_scene(relate(images[0], boxes, ["mug", "plate"], model=shipped), onnx_scene)
    assert relate(images[0], np.zeros((0, 4)), model=onnx_path).objects == ()


def test_onnx_relate_answers_the_pairs_torch_answers(
    onnx_path, images, shipped, one_thread, assert_same_scene
):
    """On every slot filled, few pairs overlapping (one of them one object), the graph answers
    exactly the pairs the torch head answers, with its probabilities; on disjoint boxes alone,
    none, and it still runs."""
    small = [[x, y, x + 30, y + 25] for x in (220, 270) for y in range(0, 320, 40)]
    overlapping = {3: [0, 0, 100, 100], 9: [60, 60, 180, 180], 14: [80, 0, 190, 120]}
    overlapping[19] = [65, 65, 180, 185]  # IoU 0.88 with slot 9: one object
    slots = iter(small)
    boxes = [overlapping.get(k) or next(slots) for k in range(20)]
    disjoint = small + [[x, 200, x + 30, 225] for x in (0, 40, 80, 120)]
    for given, pairs in ((boxes, (2, 5)), (disjoint, (0, 0))):
        expected = relate(images[0], given, model=shipped)
        got = relate(images[0], given, model=onnx_path)
        answered = (expected.to_matrix() != np.array([0.0, 0.0, 1.0])).any(axis=-1)
        assert pairs[0] <= answered.sum() // 2 <= pairs[1] and not answered[9, 19]
        assert ((got.to_matrix() != np.array([0.0, 0.0, 1.0])).any(axis=-1) == answered).all()
        assert_same_scene(expected, got)


@pytest.mark.parametrize("box_score", ["class", "object"])
def test_untrained_network_exports_and_matches(tmp_path, one_thread, box_score, assert_same_scene):
    """A network with no grasp above its threshold (untrained) still exports a graph whose
    relate and detect match the torch network's: no branch of the trace is baked in empty.
    Either box score (one detection per class, or per proposal) is traced."""
    import torch

    from relgraph_vision import ModelConfig, build_model, export_onnx

    torch.manual_seed(0)  # its weights, not whatever the tests before it drew
    config = ModelConfig(backbone="resnet18", min_size=64, max_size=64, box_score=box_score)
    net = build_model(config).eval()
    path = export_onnx(net, tmp_path / "tiny.onnx", size=(64, 64))
    image = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    boxes = [[0, 0, 30, 30], [20, 20, 60, 60], [25, 0, 63, 40]]
    assert_same_scene(relate(image, boxes, model=net), relate(image, boxes, model=path))
    assert_same_scene(detect(image, net), detect(image, path))


def test_a_model_reading_masks_and_depth_exports_its_inputs_and_masks(tmp_path):
    """A v4-style network (pair network on masks and depth) exports: the graph adds the depth
    inputs after the paper head's and the detections' masks after its outputs."""
    import onnx

    from relgraph_vision import ModelConfig, build_model, export_onnx
    from relgraph_vision.export import ONNX_INPUTS, ONNX_OUTPUTS

    net = build_model(ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64)).eval()
    proto = onnx.load(str(export_onnx(net, tmp_path / "v4.onnx", size=(64, 64))))
    inputs = [i.name for i in proto.graph.input]
    assert inputs == [*ONNX_INPUTS, "depth", "has_depth"]
    assert [o.name for o in proto.graph.output] == [*ONNX_OUTPUTS, "det_masks"]
    assert "mask branch" in proto.doc_string


def test_onnx_paper_head_ignores_depth_with_a_warning(onnx_path, images):
    """A graph without a depth input checks a given depth, warns that it ignores it, and gives
    the Scene it gives without it."""
    depth = np.full((320, 320), 0.6, np.float32)
    with pytest.warns(UserWarning, match="takes no depth input"):
        with_depth = detect(images[0], model=onnx_path, depth=depth)
    assert with_depth == detect(images[0], model=onnx_path)
    with pytest.raises(ValueError, match="depth must be"):
        detect(images[0], model=onnx_path, depth=np.ones((320, 320), np.int32))


def test_onnx_blank_image_has_no_objects(onnx_path):
    """A blank image gives an empty scene (the graph copes with no detections)."""
    assert detect(np.zeros((320, 320, 3), np.uint8), model=onnx_path).objects == ()


def test_onnx_errors_are_clear(onnx_path, tmp_path):
    """Wrong image size, too many boxes, a device, a foreign or missing file: clear errors."""
    with pytest.raises(ValueError, match="takes 320x320 images; got 200x100"):
        detect(np.zeros((100, 200, 3), np.uint8), model=onnx_path)
    with pytest.raises(BoxError, match="relates at most 20"):
        relate(np.zeros((320, 320, 3), np.uint8), [[0, 0, 5, 5]] * 21, model=onnx_path)
    with pytest.raises(ValueError, match="runs on the CPU"):
        detect(np.zeros((320, 320, 3), np.uint8), model=onnx_path, device="cpu")
    with pytest.raises(FileNotFoundError, match="no such ONNX model"):
        detect(np.zeros((320, 320, 3), np.uint8), model=tmp_path / "missing.onnx")
    bogus = tmp_path / "bogus.onnx"
    bogus.write_bytes(b"not a protobuf")
    with pytest.raises(ValueError, match="not a loadable ONNX model"):
        load_onnx(bogus)


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--out", "m.txt"], "'.txt'"),
        (["--out", "m.onnx", "--max-boxes", "3"], "max_boxes"),
        (["--out", "m.onnx", "--size", "8", "8"], "size"),
        (["--out", "no/such/dir/m.onnx"], "no/such/dir"),
    ],
)
def test_export_command_bad_options_exit_2(argv, words, capsys, tmp_path, monkeypatch):
    """Bad export options are one line on stderr and exit 2."""
    monkeypatch.chdir(tmp_path)
    assert main(["export", "--format", "onnx", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err
