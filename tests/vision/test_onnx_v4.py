"""Tests of the ONNX export of networks with a mask branch and a pair network (v4, the shipped model).

The graph's Scenes (boxes, classes, grasps, masks, relations) are compared with the torch network's,
with and without depth: a small random v4 network at 64 x 64, and the shipped model at 320 x 320
exported by `relgraph-vision export` and run in a process that cannot import torch.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime", reason="the onnx extra is not installed")
pytest.importorskip("onnx", reason="the onnx extra is not installed")

import relgraph  # noqa: E402
from relgraph_vision import ModelConfig, build_model, detect, load_onnx, relate  # noqa: E402
from relgraph_vision.export import (  # noqa: E402
    ONNX_DEPTH_INPUTS,
    ONNX_INPUTS,
    ONNX_MASK_OUTPUTS,
    ONNX_OUTPUTS,
    export_onnx,
    onnx_input_names,
    onnx_output_names,
    paste_box_masks_traceable,
)
from relgraph_vision.io import (  # noqa: E402
    relation_temperature,
    set_relation_related_odds,
    set_relation_temperature,
)
from relgraph_vision.mask_head import paste_box_masks  # noqa: E402

#: Physics-world scenes used for no training and no other v4 test (training used seed 100, the
#: model card 101, the default-model floors 103; tests/vision/test_onnx.py reads 104 too).
SEED, COUNT = 104, 3


def _tiny_v4(**overrides) -> torch.nn.Module:
    """A random 64-px v4 network (mask branch, pair network on masks and depth) whose answers
    depend on what the graph must carry: object scores (so detections pass 0.5), a pair
    network that has an opinion (its last layer starts at zero), two temperatures and two
    related odds."""
    torch.manual_seed(0)
    config = ModelConfig.preset(
        "cpu-rgbd",
        min_size=64,
        max_size=64,
        box_score="object",
        box_predictor_hidden=64,
        **{"relation_fusion": "pair", **overrides},
    )
    net = build_model(config).eval()
    torch.nn.init.normal_(net.relation_head.pair_head.fc[-1].weight, std=0.5)
    set_relation_temperature(net, "rgb", 1.3)
    set_relation_related_odds(net, "rgb", 1.5)
    if net.relation_head.pair_head.use_depth:
        set_relation_temperature(net, "rgbd", 0.7)
        set_relation_related_odds(net, "rgbd", 3.0)
    return net


def _image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)


def _depth() -> np.ndarray:
    """Metres: a table at 0.6 m, a nearer block, a ramp, and pixels with no reading (0, NaN)."""
    depth = np.full((64, 64), 0.6, np.float32)
    depth[16:44, 12:40] = 0.55
    depth[40:, :] -= np.linspace(0.0, 0.03, 64, dtype=np.float32)
    depth[:4] = np.nan
    depth[:, :3] = 0.0
    return depth


def _related_pairs(scene: relgraph.Scene) -> int:
    """Pairs whose no_rel is below 0.99: the relation head answered them."""
    return int((scene.to_matrix()[..., 2] < 0.99).sum())


def _answered(scene: relgraph.Scene) -> np.ndarray:
    """bool [N, N]: the pairs the relation head answered; every other one is exactly (0, 0, 1)."""
    return (scene.to_matrix() != np.array([0.0, 0.0, 1.0])).any(axis=-1)


#: 20 small boxes (every relation slot of the 64-px graph), no two of which overlap.
_DISJOINT = [[x, y, x + 6, y + 5] for x in (0, 10, 44, 54) for y in range(0, 40, 8)]


def _sparse() -> list[list[int]]:
    """20 boxes of which four overlap, spread over the slots (3, 9, 14, 19) among 16 disjoint
    ones; two of the four (slots 9 and 19, IoU 0.88) are one object, which the head skips."""
    small = iter([[x, y, x + 6, y + 5] for x in (44, 54) for y in range(0, 64, 8)])
    overlapping = {
        3: [0, 0, 20, 20],
        9: [12, 12, 36, 36],
        14: [16, 0, 38, 24],
        19: [13, 13, 36, 37],
    }
    return [overlapping.get(slot) or next(small) for slot in range(20)]


# -- no export -----------------------------------------------------------------------------------


def test_traceable_paste_matches_torchvision_paste():
    """paste_box_masks_traceable gives paste_box_masks' (torchvision's) masks to 1e-5 for boxes
    anywhere: inside, at the image's edges, up to its far side, sub-pixel, and none at all."""
    generator = torch.Generator().manual_seed(0)
    size = (48, 64)
    limit = torch.tensor([64.0, 48.0, 64.0, 48.0])
    for _ in range(20):
        corner = torch.rand(8, 2, generator=generator) * 70 - 5
        extent = torch.rand(8, 2, generator=generator) ** 2 * 60
        boxes = torch.minimum(torch.cat([corner, corner + extent], 1).clamp(min=0), limit)
        boxes[0] = torch.tensor([0.0, 0.0, 64.0, 48.0])
        boxes[1] = torch.tensor([10.0, 10.0, 10.0, 10.2])
        probs = torch.rand(8, 14, 14, generator=generator)
        expected = paste_box_masks(probs, boxes, size)
        got = paste_box_masks_traceable(probs, boxes, size)
        assert got.shape == expected.shape == (8, 1, 48, 64)
        assert (got - expected).abs().max() <= 1e-5
    empty = paste_box_masks_traceable(torch.zeros(0, 14, 14), torch.zeros(0, 4), size)
    assert empty.shape == (0, 1, 48, 64)


@pytest.mark.parametrize(
    ("overrides", "depth", "masks"),
    [
        ({}, False, False),
        ({"mask_head": True, "relation_input": "masks"}, False, True),
        ({"mask_head": True, "relation_input": "masks+depth"}, True, True),
    ],
)
def test_graph_names_follow_what_the_model_reads(overrides, depth, masks):
    """Depth inputs only for a relation head that reads depth, the mask output only with a mask
    branch; the paper head's graph keeps the names it always had."""
    net = build_model(ModelConfig.preset("cpu", min_size=64, max_size=64, **overrides))
    assert onnx_input_names(net) == ONNX_INPUTS + (ONNX_DEPTH_INPUTS if depth else ())
    assert onnx_output_names(net) == ONNX_OUTPUTS + (ONNX_MASK_OUTPUTS if masks else ())


# -- a small v4 network, exported once ---------------------------------------------------------


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[torch.nn.Module, Path]:
    """The random v4 network and its export for 64 x 64 images."""
    net = _tiny_v4()
    path = export_onnx(net, tmp_path_factory.mktemp("onnx-v4") / "tiny-v4.onnx", size=(64, 64))
    return net, path


@pytest.mark.slow
def test_v4_export_declares_depth_and_masks(tiny):
    """The file's metadata is version 2; the runtime sees the depth inputs and the mask output,
    typed as documented (depth float [H, W], has_depth a bool scalar, masks [D, 1, H, W])."""
    _, path = tiny
    model = load_onnx(path, threads=1)
    assert (model.uses_depth, model.has_masks, model.height, model.max_boxes) == (
        True,
        True,
        64,
        20,
    )
    inputs = {i.name: i for i in model.session.get_inputs()}
    assert (inputs["depth"].type, inputs["depth"].shape) == ("tensor(float)", [64, 64])
    assert (inputs["has_depth"].type, inputs["has_depth"].shape) == ("tensor(bool)", [])
    masks = next(o for o in model.session.get_outputs() if o.name == "det_masks")
    assert masks.shape[1:] == [1, 64, 64]
    meta = json.loads(model.session.get_modelmeta().custom_metadata_map["relgraph"])
    assert (meta["version"], meta["uses_depth"], meta["masks"]) == (2, True, True)


@pytest.mark.slow
@pytest.mark.parametrize("score_threshold", [0.5, 0.0])
def test_v4_detect_matches_torch_with_and_without_depth(
    tiny, one_thread, score_threshold, assert_same_scene
):
    """detect on the export gives the torch network's Scene, masks included, with depth (its
    rgbd temperature, depth crops) and without (rgb); the two sensors' Scenes differ, so the
    graph's has_depth flag is what picks one."""
    net, path = tiny
    image, depth = _image(), _depth()
    scenes = {}
    for sensor, d in (("rgb", None), ("rgbd", depth)):
        expected = detect(image, net, depth=d, score_threshold=score_threshold)
        assert len(expected.objects) >= 5 and _related_pairs(expected) >= 2
        assert all(0 < o.mask.area < 64 * 64 for o in expected.objects)
        assert_same_scene(expected, detect(image, path, depth=d, score_threshold=score_threshold))
        scenes[sensor] = expected
    assert np.abs(scenes["rgb"].to_matrix() - scenes["rgbd"].to_matrix()).max() > 0.05


@pytest.mark.slow
def test_v4_depth_without_readings_is_still_the_rgbd_sensor(tiny, one_thread, assert_same_scene):
    """A depth map with no reading anywhere gives the rgbd temperature (torch's sensor is
    "depth given"), not the rgb Scene: has_depth, not the readings, picks the sensor."""
    net, path = tiny
    image, blank = _image(), np.zeros((64, 64), np.float32)
    expected = detect(image, net, depth=blank)
    assert_same_scene(expected, detect(image, path, depth=blank))
    assert relation_temperature(net, "rgb") != relation_temperature(net, "rgbd")
    assert np.abs(expected.to_matrix() - detect(image, net).to_matrix()).max() > 0.01


@pytest.mark.slow
def test_v4_relate_matches_torch_with_and_without_depth(tiny, one_thread, assert_same_scene):
    """relate on given boxes (unknown labels too) gives the torch network's relations and
    grasps with and without depth."""
    net, path = tiny
    image, depth = _image(), _depth()
    boxes = [[0, 0, 30, 30], [20, 20, 60, 60], [25, 0, 63, 40], [10, 30, 40, 63]]
    for labels in (None, ["box", "tape", "pen", "cup"]):
        for d in (None, depth):
            expected = relate(image, boxes, labels, depth=d, model=net)
            assert _related_pairs(expected) >= 2
            assert_same_scene(expected, relate(image, boxes, labels, depth=d, model=path))


@pytest.mark.slow
@pytest.mark.parametrize("contact_skip", [False, True])
def test_v4_graph_answers_the_pairs_torch_answers(
    contact_skip, tiny, tmp_path, one_thread, assert_same_scene
):
    """On every slot filled, few pairs overlapping, the graph answers exactly the pairs the
    torch head answers (overlapping, not one object, with the contact skip masks that touch),
    with its probabilities, whichever slots they take; detect's slots too."""
    net, path = tiny
    if contact_skip:
        net = _tiny_v4(relation_contact_skip=True)
        path = export_onnx(net, tmp_path / "contact-skip.onnx", size=(64, 64))
    image, depth = _image(), _depth()
    for d in (None, depth):
        expected = relate(image, _sparse(), depth=d, model=net)
        got = relate(image, _sparse(), depth=d, model=path)
        answered = _answered(expected)
        assert 2 <= answered.sum() // 2 <= 5 and not answered[9, 19]
        assert (_answered(got) == answered).all()
        assert_same_scene(expected, got)
        expected, got = detect(image, net, depth=d), detect(image, path, depth=d)
        assert (_answered(got) == _answered(expected)).all()
        assert_same_scene(expected, got)


@pytest.mark.slow
def test_v4_no_answered_pair_gives_no_relation(tiny, one_thread, assert_same_scene):
    """With no pair to answer (one box; 20 disjoint ones; no box in any slot) the graph runs,
    with and without depth, and every pair is (0, 0, 1), as with torch."""
    net, path = tiny
    image, depth = _image(), _depth()
    model = load_onnx(path, threads=1)
    for boxes in ([[0, 0, 30, 30]], _DISJOINT):
        for d in (None, depth):
            expected = relate(image, boxes, depth=d, model=net)
            assert not _answered(expected).any()
            assert_same_scene(expected, relate(image, boxes, depth=d, model=path))
            n = len(boxes)
            out = model.run(image, np.asarray(boxes), np.zeros(n), np.ones(n), 2.0, d)
            assert (out["relations"] == np.array([0.0, 0.0, 1.0])).all()
    blank = np.zeros((64, 64, 3), np.uint8)
    for d in (None, depth):  # no given box, no detection above 1.5: every slot is padding
        out = model.run(blank, np.zeros((0, 4)), np.zeros(0), np.zeros(0), 1.5, d)
        assert (out["relations"] == np.array([0.0, 0.0, 1.0])).all()


@pytest.mark.slow
def test_v4_blank_image_has_no_objects(tiny):
    """No detection at all (zero masks to paste) gives an empty Scene, with or without depth."""
    _, path = tiny
    blank = np.zeros((64, 64, 3), np.uint8)
    model = load_onnx(path, threads=1)
    out = model.run(blank, np.zeros((0, 4)), np.zeros(0), np.zeros(0), 1.5, _depth())
    assert out["det_masks"].shape[1:] == (1, 64, 64)
    assert detect(blank, path, score_threshold=1.0).objects == ()
    assert detect(blank, path, depth=_depth(), score_threshold=1.0).objects == ()


@pytest.mark.slow
def test_v4_bad_depth_is_named(tiny):
    """A depth map of the wrong size or in integer millimetres is refused naming depth, by
    detect, relate and the runtime's run."""
    _, path = tiny
    image = _image()
    with pytest.raises(ValueError, match=r"depth must be \[H, W\] = \[64, 64\]"):
        detect(image, path, depth=np.ones((32, 32), np.float32))
    with pytest.raises(ValueError, match="depth must be float metres; got uint16"):
        detect(image, path, depth=np.ones((64, 64), np.uint16))
    with pytest.raises(ValueError, match=r"depth must be \[H, W\]"):
        relate(image, [[0, 0, 10, 10]], depth=np.ones((64, 65), np.float32), model=path)
    model = load_onnx(path, threads=1)
    with pytest.raises(ValueError, match=r"depth must be \[H, W\] = \[64, 64\]"):
        model.run(image, np.zeros((0, 4)), np.zeros(0), np.zeros(0), 0.5, np.ones((8, 8)))


@pytest.mark.slow
def test_an_export_newer_than_the_runtime_is_refused(tiny, tmp_path):
    """Metadata of a newer export version is refused with the version named."""
    import onnx

    _, path = tiny
    proto = onnx.load(str(path))
    entry = next(e for e in proto.metadata_props if e.key == "relgraph")
    entry.value = json.dumps({**json.loads(entry.value), "version": 99})
    newer = tmp_path / "newer.onnx"
    onnx.save(proto, str(newer))
    with pytest.raises(ValueError, match="export format version 99, newer than"):
        load_onnx(newer)


@pytest.mark.slow
@pytest.mark.parametrize(
    "overrides",
    [
        {"relation_fusion": "sum"},
        {"relation_fusion": "mean", "relation_contact_skip": True},
        {"relation_fusion": "pair", "relation_fusion_rgb": "pooled"},
        {"relation_input": "masks"},
    ],
    ids=["sum", "mean-contact-skip", "pooled-for-rgb", "masks-without-depth"],
)
def test_every_fusion_exports_and_matches(overrides, tmp_path, one_thread, assert_same_scene):
    """Each fusion of the two experts (the "mean" one through the logaddexp symbolic), the
    mask-contact skip, a fusion of its own for RGB, and a pair network without depth export
    and give the torch network's Scene with and without depth."""
    net = _tiny_v4(**overrides)
    path = export_onnx(net, tmp_path / "v4.onnx", size=(64, 64))
    image, depth = _image(), _depth()
    reads_depth = load_onnx(path, threads=1).uses_depth
    assert reads_depth == (net.config.relation_input == "masks+depth")
    for d in (None, depth):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the pair network without depth ignores it
            expected = detect(image, net, depth=d)
            got = detect(image, path, depth=d)
        assert _related_pairs(expected) >= 2
        assert_same_scene(expected, got)


# -- the shipped model, exported by the command line ------------------------------------------


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> tuple[Path, str]:
    """`relgraph-vision export --format onnx` of the shipped model, 320 x 320, and what
    the command printed."""
    import contextlib
    import io

    from relgraph_vision.cli import main

    path = tmp_path_factory.mktemp("onnx-shipped") / "model.onnx"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["export", "--format", "onnx", "--out", str(path)]) == 0
    return path, printed.getvalue()


@pytest.fixture(scope="module")
def shipped_onnx(exported) -> Path:
    return exported[0]


@pytest.fixture(scope="module")
def observations() -> list[tuple[np.ndarray, np.ndarray]]:
    """(RGB, depth) of held-out physics scenes through the simulated D435 (noise, holes)."""
    pytest.importorskip("pybullet", reason="the held-out scenes come from the physics world")
    from relgraph_vision.sim.physics import dataset_world

    out = []
    for index in range(COUNT):
        with dataset_world(SEED, index, 320) as world:
            seen = world.observe_rgbd()
        out.append((seen.rgb, seen.depth))
    return out


@pytest.mark.slow
def test_shipped_model_exports_and_runs_without_torch(
    shipped_onnx, observations, tmp_path, one_thread, without_torch, assert_same_scene
):
    """The shipped model exports through the command line; in a process where importing torch
    fails, detect (with and without depth) and relate with depth on the export give the torch
    model's Scenes: objects, boxes, grasps, masks and relations."""
    from relgraph_vision import load_model

    model = load_model()
    onnx_model = load_onnx(shipped_onnx, threads=1)
    assert (onnx_model.uses_depth, onnx_model.has_masks, onnx_model.width) == (True, True, 320)
    files = []
    for k, (image, depth) in enumerate(observations):
        files.append((tmp_path / f"image{k}.npy", tmp_path / f"depth{k}.npy"))
        np.save(files[-1][0], image)
        np.save(files[-1][1], depth)
    code = f"""
import json
import numpy as np
import relgraph_vision
out = []
for image_path, depth_path in {[(str(a), str(b)) for a, b in files]!r}:
    image, depth = np.load(image_path), np.load(depth_path)
    rgb = relgraph_vision.detect(image, model={str(shipped_onnx)!r})
    rgbd = relgraph_vision.detect(image, depth=depth, model={str(shipped_onnx)!r})
    objects = rgbd.objects
    related = relgraph_vision.relate(
        image, [o.bbox for o in objects], [o.label for o in objects], depth=depth,
        scores=[o.score for o in objects], ids=list(rgbd.ids), model={str(shipped_onnx)!r})
    out.append([rgb.model_dump_json(), rgbd.model_dump_json(), related.model_dump_json()])
print(json.dumps(out))
"""
    stdout, stderr = without_torch(code)
    assert "VerifyOutputSizes" not in stderr  # no onnxruntime warning per run
    results = json.loads(stdout)
    differ = 0.0
    for (image, depth), (rgb, rgbd, related) in zip(observations, results, strict=True):
        expected_rgb = detect(image, model)
        expected_rgbd = detect(image, model, depth=depth)
        assert len(expected_rgbd.objects) >= 2
        assert_same_scene(expected_rgb, relgraph.Scene.model_validate_json(rgb))
        assert_same_scene(expected_rgbd, relgraph.Scene.model_validate_json(rgbd))
        objects = expected_rgbd.objects
        expected_related = relate(
            image,
            [o.bbox for o in objects],
            [o.label for o in objects],
            depth=depth,
            scores=[o.score for o in objects],
            ids=list(expected_rgbd.ids),
            model=model,
        )
        assert_same_scene(expected_related, relgraph.Scene.model_validate_json(related))
        if expected_rgb.ids == expected_rgbd.ids:
            gap = np.abs(expected_rgb.to_matrix() - expected_rgbd.to_matrix())
            differ = max(differ, float(gap.max(initial=0.0)))
    assert differ > 1e-3  # depth changes the shipped model's relations: the flag is exercised


@pytest.mark.slow
def test_export_command_names_what_the_graph_reads(exported, tmp_path, capsys):
    """`relgraph-vision export` of the shipped model says the graph gives masks and takes depth;
    a bad option is still one line on stderr and exit status 2, with nothing written."""
    from relgraph_vision.cli import main

    path, said = exported
    assert said.strip() == f"wrote {path} (320x320 images, 20 box slots, masks, a depth input)"
    out = tmp_path / "m.onnx"
    assert main(["export", "--format", "onnx", "--out", str(out), "--max-boxes", "300"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "max_boxes" in err, err
    assert not out.exists()
