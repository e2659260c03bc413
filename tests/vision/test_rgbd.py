"""Tests of the RGB-D path: depth into detect / detect_batch / evaluate, temperatures per sensor."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest
import torch

from relgraph_vision import BoxError, ModelConfig, build_model, io, relate
from relgraph_vision.api import detect, detect_batch, load_depth
from relgraph_vision.evaluate import evaluate, resolve_sensor
from relgraph_vision.model import RelGraphNet

RGBD = ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64)
RGB = ModelConfig.preset("cpu", min_size=64, max_size=64)
IMAGE = np.full((48, 64, 3), 120, np.uint8)


@pytest.fixture(scope="module")
def rgbd_model() -> RelGraphNet:
    """A tiny network whose relation head reads masks and depth, random weights."""
    torch.manual_seed(0)
    return build_model(RGBD).eval()


@pytest.fixture(scope="module")
def rgb_model() -> RelGraphNet:
    """A tiny network of the paper's relation head (no depth input), random weights."""
    torch.manual_seed(0)
    return build_model(RGB).eval()


def _spy(monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """Record, for each forward pass, the depths it got and the relation temperature in use."""
    calls: list[dict] = []
    forward = RelGraphNet.forward

    def spy(self, images, targets=None, **kwargs):
        depths = kwargs.get("depths")
        calls.append(
            {
                "images": len(images),
                "depths": None if depths is None else [d.clone() for d in depths],
                "temperature": self.relation_head.temperature,
            }
        )
        return forward(self, images, targets, **kwargs)

    monkeypatch.setattr(RelGraphNet, "forward", spy)
    return calls


def test_depth_reaches_a_model_that_reads_it_with_its_rgbd_temperature(rgbd_model, monkeypatch):
    """detect passes depth [1, H, W] (NaN -> 0 = no reading) and runs at the rgbd temperature,
    then leaves the head at its rgb one; without depth it runs at the rgb one."""
    calls = _spy(monkeypatch)
    depth = np.full((48, 64), 0.75, np.float32)
    depth[0, :] = np.nan
    io.set_relation_temperature(rgbd_model, "rgb", 1.25)
    io.set_relation_temperature(rgbd_model, "rgbd", 0.8)
    try:
        detect(IMAGE, rgbd_model, depth=depth, score_threshold=0.0)
        detect(IMAGE, rgbd_model, score_threshold=0.0)
    finally:
        rgbd_model.relation_temperature_rgbd = None
        rgbd_model.relation_head.temperature = 1.0
    with_depth, without = calls
    (given,) = with_depth["depths"]
    assert given.shape == (1, 48, 64) and given.dtype == torch.float32
    assert given[0, 0].eq(0).all() and given[0, 1:].eq(0.75).all()
    assert with_depth["temperature"] == 0.8
    assert without["depths"] is None and without["temperature"] == 1.25


def test_a_depth_png_path_is_read_as_millimetres(rgbd_model, monkeypatch, tmp_path):
    """detect(depth=PATH) reads the 16-bit PNG as millimetres, the same as the array in metres."""
    path = tmp_path / "depth.png"
    cv2.imwrite(str(path), np.full((48, 64), 640, np.uint16))
    assert load_depth(path).dtype == np.float32 and np.allclose(load_depth(path), 0.64)
    calls = _spy(monkeypatch)
    detect(IMAGE, rgbd_model, depth=path, score_threshold=0.0)
    assert torch.allclose(calls[0]["depths"][0], torch.full((1, 48, 64), 0.64))


def test_load_depth_refuses_what_is_no_depth_png(tmp_path):
    """An 8-bit or colour image, or a missing file, is refused with the path and the reason."""
    colour = tmp_path / "colour.png"
    cv2.imwrite(str(colour), IMAGE)
    with pytest.raises(ValueError, match="one-channel 16-bit PNG of millimetres"):
        load_depth(colour)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_depth(tmp_path / "none.png")


@pytest.mark.parametrize(
    ("depth", "words"),
    [
        (np.ones((48, 63), np.float32), "aligned with the image"),
        (np.full((48, 64), 750, np.uint16), "float metres; got uint16"),
        (torch.full((48, 64), 7, dtype=torch.int32), "float metres; got int32"),
        (np.full((48, 64), 750.0), "looks like millimetres"),
        (np.full((48, 64), -1.0), "negative or infinite"),
    ],
)
def test_bad_depth_is_refused_with_what_is_wrong(rgbd_model, depth, words):
    """Wrong shape, integer values, millimetres and negative readings each get their message."""
    with pytest.raises(ValueError, match=words):
        detect(IMAGE, rgbd_model, depth=depth)
    with pytest.raises(BoxError, match=words):  # relate checks depth the same way
        relate(IMAGE, [[0, 0, 10, 10]], ["box"], model=rgbd_model, depth=depth)


def test_a_model_without_depth_input_warns_and_ignores_it(rgb_model, monkeypatch):
    """A paper-head model gets no depth: one UserWarning, and the same scene as without depth."""
    calls = _spy(monkeypatch)
    with pytest.warns(UserWarning, match="takes no depth input"):
        with_depth = detect(IMAGE, rgb_model, depth=np.ones((48, 64)), score_threshold=0.0)
    without = detect(IMAGE, rgb_model, score_threshold=0.0)
    assert [c["depths"] for c in calls] == [None, None]
    assert with_depth.model_dump_json() == without.model_dump_json()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        detect(IMAGE, rgb_model)  # no depth, no warning


def test_detect_batch_runs_each_sensor_apart_and_keeps_the_order(rgbd_model, monkeypatch):
    """Images with and without depth: two passes (each at its temperature), scenes in order."""
    calls = _spy(monkeypatch)
    images = [IMAGE, IMAGE[:, ::-1].copy(), IMAGE]
    depths = [None, np.full((48, 64), 0.5), None]
    scenes = detect_batch(images, rgbd_model, depths=depths, score_threshold=0.0)
    assert len(scenes) == 3
    assert [(c["images"], c["depths"] is not None) for c in calls] == [(2, False), (1, True)]
    solo = detect(images[1], rgbd_model, depth=depths[1], score_threshold=0.0)
    assert scenes[1].model_dump_json() == solo.model_dump_json()
    with pytest.raises(ValueError, match="one depth image"):
        detect_batch(images, rgbd_model, depths=depths[:2])
    with pytest.raises(ValueError, match=r"images\[1\]: depth must be \[H, W\]"):
        detect_batch(images, rgbd_model, depths=[None, np.ones((4, 4)), None])


def test_model_files_keep_each_sensors_temperature(tmp_path):
    """save/load keep the rgbd temperature beside the rgb one; a file without it (every file
    before v4) loads with the rgb temperature serving both."""
    net = build_model(RGBD)
    io.set_relation_temperature(net, "rgb", 1.3)
    path = io.save_model(net, tmp_path / "rgb-only.pt")
    loaded = io.load_model(path)
    assert loaded.relation_temperature_rgbd is None
    assert (io.relation_temperature(loaded, "rgb"), io.relation_temperature(loaded, "rgbd")) == (
        1.3,
        1.3,
    )
    io.set_relation_temperature(loaded, "rgbd", 0.7)
    again = io.load_model(io.save_model(loaded, tmp_path / "both.pt"))
    assert (io.relation_temperature(again, "rgb"), io.relation_temperature(again, "rgbd")) == (
        1.3,
        0.7,
    )
    payload = torch.load(tmp_path / "rgb-only.pt", weights_only=True)
    assert "relation_temperature_rgbd" not in payload  # an RGB file is written as before
    with pytest.raises(ValueError, match="sensor must be one of rgb, rgbd"):
        io.set_relation_temperature(net, "depth", 1.0)
    with pytest.raises(ValueError, match="finite number above 0"):
        io.set_relation_temperature(net, "rgbd", 0.0)


class _Set:
    """One image with depth (or without), its ground truth a single box."""

    def __init__(self, depth: bool) -> None:
        self.depth = depth

    def __len__(self) -> int:
        return 1

    def load_image(self, i):
        return IMAGE

    def load_depth(self, i):
        return np.full((48, 64), 0.6, np.float32) if self.depth else None

    def scene(self, i):
        from relgraph import Scene

        return Scene.from_matrix(["box"], [[[0, 0, 1]]], boxes=[[8, 8, 40, 40]])


def test_evaluate_feeds_the_datasets_depth_by_sensor(rgbd_model, rgb_model, monkeypatch):
    """evaluate runs rgbd by default for a depth model on data with depth, rgb on request;
    rgbd on data without depth is an error naming it."""
    assert resolve_sensor(rgbd_model, _Set(True), None) == "rgbd"
    assert resolve_sensor(rgb_model, _Set(True), None) == "rgb"
    assert resolve_sensor(rgbd_model, _Set(False), None) == "rgb"
    calls = _spy(monkeypatch)
    assert evaluate(rgbd_model, _Set(True), progress=False)["sensor"] == "rgbd"
    assert all(c["depths"] is not None for c in calls)  # the warm-up and the timed pass
    calls.clear()
    assert evaluate(rgbd_model, _Set(True), sensor="rgb", progress=False)["sensor"] == "rgb"
    assert all(c["depths"] is None for c in calls)
    with pytest.raises(ValueError, match="needs depth, and this dataset has none"):
        evaluate(rgbd_model, _Set(False), sensor="rgbd", progress=False)
    with pytest.raises(ValueError, match="sensor must be one of"):
        evaluate(rgbd_model, _Set(True), sensor="lidar", progress=False)


@pytest.fixture(scope="module")
def depth_data(tmp_path_factory):
    """Six 96 px synthetic scenes, three of them test, each with a depth/ image; and a copy
    without depth."""
    from relgraph_vision.datasets import VMRD, generate_synthetic, records

    root = generate_synthetic(
        tmp_path_factory.mktemp("rgbd") / "synth",
        6,
        seed=5,
        size=96,
        test_fraction=0.5,
        progress=False,
    )
    plain = tmp_path_factory.mktemp("rgb") / "synth"
    import shutil

    shutil.copytree(root, plain)
    data = VMRD(root, split="all")
    for i in range(len(data)):
        rec = data.record(i)
        depth = np.full((rec.height, rec.width), 0.8)
        for box in rec.boxes.tolist():
            x1, y1, x2, y2 = (int(round(v)) for v in box)
            depth[y1:y2, x1:x2] -= 0.03
        records.write_depth(root, rec.image_id, depth)
    return root, plain


@pytest.fixture(scope="module")
def rgbd_file(tmp_path_factory):
    """A tiny masks+depth model file (random weights, every detection kept)."""
    torch.manual_seed(0)
    config = RGBD.model_copy(
        update={"max_size": 96, "box_score_thresh": 0.0, "box_detections_per_img": 6}
    )
    return io.save_model(build_model(config), tmp_path_factory.mktemp("m") / "rgbd.pt")


def test_calibrate_fits_each_sensor_without_clobbering_the_other(depth_data, rgbd_file, tmp_path):
    """calibrate --sensor rgbd stores relation_temperature_rgbd and keeps the rgb one; then
    --sensor rgb changes the rgb one and keeps the rgbd one; the default on data with depth is
    rgbd."""
    from relgraph_vision.cli import main

    root, _ = depth_data
    base = ["calibrate", "--data", str(root), "--split", "all", "--no-progress"]
    one, two = tmp_path / "one.pt", tmp_path / "two.pt"
    assert main([*base, "--model", str(rgbd_file), "--out", str(one)]) == 0
    first = io.load_model(one)
    assert first.relation_temperature_rgbd is not None and first.relation_head.temperature == 1.0
    assert main([*base, "--model", str(one), "--out", str(two), "--sensor", "rgb"]) == 0
    second = io.load_model(two)
    assert second.relation_temperature_rgbd == first.relation_temperature_rgbd
    assert second.relation_head.temperature != 1.0


def test_sensor_options_refuse_rgbd_without_depth(depth_data, rgbd_file, tmp_path, capsys):
    """--sensor rgbd on data without depth (calibrate, eval) or without --depth (detect), and
    --depth with --sensor rgb or a colour PNG, are one line on stderr and status 2."""
    from relgraph_vision.cli import main

    _, plain = depth_data
    image = tmp_path / "image.png"
    cv2.imwrite(str(image), IMAGE)
    for argv, words in (
        (
            [
                "calibrate",
                "--data",
                str(plain),
                "--split",
                "all",
                "--out",
                str(tmp_path / "o.pt"),
                "--model",
                str(rgbd_file),
                "--sensor",
                "rgbd",
            ],
            "has no depth/ folder",
        ),
        (
            ["eval", "--data", str(plain), "--model", str(rgbd_file), "--sensor", "rgbd"],
            "has no depth/ folder",
        ),
        (["detect", str(image), "--model", str(rgbd_file), "--sensor", "rgbd"], "--depth PNG"),
        (["detect", str(image), "--depth", str(image), "--sensor", "rgb"], "drop --depth"),
        (["detect", str(image), "--depth", str(image)], "16-bit PNG of millimetres"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err


def test_detect_command_reads_the_depth_png(rgbd_file, tmp_path, monkeypatch, capsys):
    """detect IMAGE --depth PNG gives the model the PNG's millimetres as metres."""
    from relgraph_vision.cli import main

    image, depth = tmp_path / "image.png", tmp_path / "depth.png"
    cv2.imwrite(str(image), IMAGE)
    cv2.imwrite(str(depth), np.full((48, 64), 900, np.uint16))
    calls = _spy(monkeypatch)
    assert main(["detect", str(image), "--depth", str(depth), "--model", str(rgbd_file)]) == 0
    assert torch.allclose(calls[0]["depths"][0], torch.full((1, 48, 64), 0.9))
    assert "object" in capsys.readouterr().out


def test_scene_objects_carry_their_visible_masks(rgbd_file):
    """A model with a mask branch gives each object of the Scene its mask (the image's size);
    result_to_scene keeps the pixels at >= 0.5 and refuses masks that do not fit."""
    rgbd_scene = detect(IMAGE, io.load_model(rgbd_file), score_threshold=0.0)
    assert rgbd_scene.objects  # every detection kept
    for obj in rgbd_scene.objects:
        assert obj.mask is not None and obj.mask.size == (48, 64)
    from relgraph_vision.api import result_to_scene

    result = {
        "boxes": torch.tensor([[0.0, 0, 4, 4]]),
        "labels": torch.tensor([1]),
        "scores": torch.tensor([0.9]),
        "relations": torch.tensor([[[0.0, 0, 1]]]),
        "masks": torch.zeros(1, 1, 6, 8),
    }
    result["masks"][0, 0, :2, :3] = 0.7
    (obj,) = result_to_scene(result, ["box"]).objects
    assert obj.mask.area == 6 and obj.mask.to_array()[:2, :3].all()
    with pytest.raises(ValueError, match="expected \\[K, 1, H, W\\]"):
        result_to_scene({**result, "masks": torch.zeros(2, 1, 6, 8)}, ["box"])


def test_relate_passes_depth_to_a_model_that_reads_it(rgbd_model, monkeypatch):
    """relate with a masks+depth model runs its pair network on the given boxes with the depth
    planes; without depth it runs on RGB and masks alone."""
    seen: list = []
    planes = RelGraphNet._depth_planes

    def spy(self, depths, image_list):
        out = planes(self, depths, image_list)
        seen.append(None if out is None else float(out[0, 0].max()))
        return out

    monkeypatch.setattr(RelGraphNet, "_depth_planes", spy)
    boxes, labels = [[0, 0, 30, 30], [20, 20, 60, 45]], ["box", "tape"]
    with_depth = relate(IMAGE, boxes, labels, model=rgbd_model, depth=np.full((48, 64), 0.7))
    without = relate(IMAGE, boxes, labels, model=rgbd_model)
    assert seen == [pytest.approx(0.7), None]
    assert len(with_depth.objects) == len(without.objects) == 2
    assert rgbd_model.relation_head.temperature == 1.0  # restored


def test_relation_fusion_rgb_answers_images_without_depth(monkeypatch, depth_data):
    """relation_fusion_rgb="pooled": without depth the pooled-feature head answers (as a file
    of fusion "pooled" with the same weights), with depth the pair network, in relate, detect
    and calibrate's samples; the head's own fusion is left as it was."""
    from relgraph_vision.calibration import collect_relations
    from relgraph_vision.datasets import VMRD

    torch.manual_seed(0)
    net = build_model(
        RGBD.model_copy(update={"relation_fusion": "pair", "relation_fusion_rgb": "pooled"})
    ).eval()
    twins = {}
    for fusion in ("pooled", "pair"):
        twins[fusion] = build_model(RGBD.model_copy(update={"relation_fusion": fusion})).eval()
        twins[fusion].load_state_dict(net.state_dict())
    boxes, labels = [[0, 0, 30, 30], [20, 20, 60, 45]], ["box", "tape"]
    depth = np.full((48, 64), 0.7, np.float32)

    def relations(model, **kwargs):
        return relate(IMAGE, boxes, labels, model=model, **kwargs).model_dump_json()

    assert relations(net) == relations(twins["pooled"]) != relations(twins["pair"])
    assert relations(net, depth=depth) == relations(twins["pair"], depth=depth)
    assert net.relation_head.fusion == "pair"
    data = VMRD(depth_data[0], split="all")
    for sensor, twin in (("rgb", "pooled"), ("rgbd", "pair")):
        own = collect_relations(net, data, sensor=sensor).logits_ij
        assert np.array_equal(own, collect_relations(twins[twin], data, sensor=sensor).logits_ij)
    assert net.relation_head.fusion == "pair"

    seen: list[str] = []
    forward = RelGraphNet.forward

    def spy(self, images, targets=None, **kwargs):
        seen.append(self.relation_head.fusion)
        return forward(self, images, targets, **kwargs)

    monkeypatch.setattr(RelGraphNet, "forward", spy)
    detect_batch([IMAGE, IMAGE], net, depths=[None, depth], score_threshold=0.0)
    assert seen == ["pooled", "pair"] and net.relation_head.fusion == "pair"
    assert (io.relation_fusion(net, "rgb"), io.relation_fusion(net, "rgbd")) == ("pooled", "pair")
    with pytest.raises(ValueError, match="relation_fusion_rgb 'pair' reads the pair network"):
        ModelConfig.preset("cpu", relation_fusion_rgb="pair")
