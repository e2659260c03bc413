"""Tests of the related odds: a per-sensor lean of the relation output toward related pairs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from relgraph_vision import ModelConfig, build_model, io
from relgraph_vision.api import detect
from relgraph_vision.calibration import relation_report
from relgraph_vision.io import ModelFileError
from relgraph_vision.model import RelGraphNet
from relgraph_vision.relation_head import lean_related, pair_probabilities

RGBD = ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64)
IMAGE = np.full((48, 64, 3), 120, np.uint8)


def _random_probs(seed: int, n: int = 200) -> torch.Tensor:
    """Rows of (on, under, no_rel) probabilities, some extreme, some (0, 0, 1)."""
    g = torch.Generator().manual_seed(seed)
    probs = (4 * torch.randn(n, 3, generator=g, dtype=torch.float64)).softmax(1)
    probs[:5] = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    return probs


@pytest.mark.parametrize("odds", [0.25, 1.0, 2.0, 7.5])
@pytest.mark.parametrize("seed", [0, 1])
def test_lean_multiplies_the_related_odds_and_keeps_the_direction(odds, seed):
    probs = _random_probs(seed)
    leaned = lean_related(probs, odds)
    assert torch.allclose(leaned.sum(1), torch.ones(len(probs), dtype=torch.float64))
    assert torch.equal(leaned[:5], probs[:5])  # an unanswered pair stays (0, 0, 1)
    rest, out = probs[5:], leaned[5:]
    before = rest[:, :2].sum(1) / rest[:, 2]
    after = out[:, :2].sum(1) / out[:, 2]
    assert torch.allclose(after, odds * before, rtol=1e-9)
    assert torch.allclose(out[:, 0] * rest[:, 1], out[:, 1] * rest[:, 0], atol=1e-15)
    if odds > 1:  # no pair becomes less likely related
        assert bool((out[:, :2].sum(1) >= rest[:, :2].sum(1) - 1e-12).all())


def test_odds_of_one_is_the_softmax_as_it_was():
    l_ij = torch.randn(30, 3, generator=torch.Generator().manual_seed(3))
    l_ji = torch.randn(30, 3, generator=torch.Generator().manual_seed(4))
    plain = pair_probabilities(l_ij, l_ji, 1.4)
    assert torch.equal(pair_probabilities(l_ij, l_ji, 1.4, 1.0), plain)
    assert torch.allclose(pair_probabilities(l_ij, l_ji, 1.4, 2.0), lean_related(plain, 2.0))


def test_model_files_keep_each_sensors_odds(tmp_path):
    """save/load keep both sensors' odds; a file without them answers at 1, and one with
    the rgb odds alone serves both sensors with it, as the temperatures do."""
    net = build_model(RGBD)
    plain = io.load_model(io.save_model(net, tmp_path / "plain.pt"))
    assert (io.relation_related_odds(plain, "rgb"), io.relation_related_odds(plain, "rgbd")) == (
        1.0,
        1.0,
    )
    payload = torch.load(tmp_path / "plain.pt", weights_only=True)
    assert not any("odds" in key for key in payload)  # files without a lean are written as before
    io.set_relation_related_odds(net, "rgb", 1.5)
    one = io.load_model(io.save_model(net, tmp_path / "one.pt"))
    assert (io.relation_related_odds(one, "rgb"), io.relation_related_odds(one, "rgbd")) == (
        1.5,
        1.5,
    )
    io.set_relation_related_odds(one, "rgbd", 2.0)
    both = io.load_model(io.save_model(one, tmp_path / "both.pt"))
    assert (io.relation_related_odds(both, "rgb"), io.relation_related_odds(both, "rgbd")) == (
        1.5,
        2.0,
    )
    rebuilt = io.rebuild_model(both, relation_crop_size=64)
    assert io.relation_related_odds(rebuilt, "rgbd") == 2.0
    with pytest.raises(ValueError, match="sensor must be one of rgb, rgbd"):
        io.set_relation_related_odds(net, "depth", 2.0)
    for bad in (0.0, -1.0, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="related odds must be a finite number above 0"):
            io.set_relation_related_odds(net, "rgbd", bad)


@pytest.mark.parametrize("key", ["relation_related_odds", "relation_related_odds_rgbd"])
@pytest.mark.parametrize("bad", [0.0, -2.0, float("nan"), "2"])
def test_malformed_odds_in_a_file_is_a_model_file_error(tmp_path, key, bad):
    path = io.save_model(build_model(RGBD), tmp_path / "m.pt")
    payload = torch.load(path, weights_only=True)
    payload[key] = bad
    torch.save(payload, path)
    with pytest.raises(ModelFileError, match=r"m\.pt'.*related odds"):
        io.load_model(path)


def test_detect_leans_each_sensor_by_its_odds_and_restores_the_head(monkeypatch):
    """detect runs with the rgbd odds where depth is given and the rgb ones without, and the
    Scene's relations are the lean of the ones at odds 1; the head is left as it was."""
    torch.manual_seed(0)
    net = build_model(RGBD.model_copy(update={"box_score_thresh": 0.0})).eval()
    torch.nn.init.normal_(net.relation_head.pair_head.fc[-1].weight, std=0.5)
    seen: list[float] = []
    forward = RelGraphNet.forward

    def spy(self, images, targets=None, **kwargs):
        seen.append(self.relation_head.related_odds)
        return forward(self, images, targets, **kwargs)

    monkeypatch.setattr(RelGraphNet, "forward", spy)
    depth = np.full((48, 64), 0.7, np.float32)
    depth[10:30, 10:40] = 0.65
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    plain = detect(image, net, depth=depth, score_threshold=0.0)
    io.set_relation_related_odds(net, "rgb", 1.5)
    io.set_relation_related_odds(net, "rgbd", 4.0)
    leaned = detect(image, net, depth=depth, score_threshold=0.0)
    detect(image, net, score_threshold=0.0)
    assert seen == [1.0, 4.0, 1.5]
    assert net.relation_head.related_odds == 1.5  # the rgb value, as stored
    a, b = plain.to_matrix(), leaned.to_matrix()
    answered = a[..., 2] < 1.0
    assert answered.sum() >= 2
    expected = lean_related(torch.from_numpy(a[answered]), 4.0).numpy()
    np.testing.assert_allclose(b[answered], expected, atol=1e-5)


def test_report_reads_the_odds():
    """relation_report's figures are those of the leaned output: on labels that follow the
    softmax at odds 1, a lean raises the NLL and calls more pairs related."""
    from relgraph_vision.calibration import RelationSamples, ordered_pairs

    g = torch.Generator().manual_seed(0)
    logits = 3 * torch.randn(400, 3, generator=g)
    labels = torch.multinomial(logits.softmax(1), 1, generator=g).squeeze(1).numpy()
    samples = RelationSamples(
        logits_ij=logits.numpy(),
        logits_ji=logits[:, [1, 0, 2]].numpy(),
        labels_ij=labels,
        labels_ji=np.array([1, 0, 2])[labels],
        widths=np.full(400, 3.0),
        image=np.arange(400) // 4,
        skipped_labels=np.zeros(0, np.int64),
        skipped_image=np.zeros(0, np.int64),
        images=100,
    )
    plain, leaned = relation_report(samples, 1.0), relation_report(samples, 1.0, related_odds=3.0)
    assert leaned["related_odds"] == 3.0 and plain["related_odds"] == 1.0
    assert leaned["nll_scored"] > plain["nll_scored"]
    called = {
        k: int((ordered_pairs(samples, related_odds=k)["probs"].argmax(1) < 2).sum())
        for k in (1.0, 3.0)
    }
    assert called[3.0] > called[1.0]
    leaned_probs = ordered_pairs(samples, 1.0, related_odds=3.0)["probs"]
    expected = lean_related(torch.from_numpy(ordered_pairs(samples, 1.0)["probs"]), 3.0)
    np.testing.assert_allclose(leaned_probs, expected.numpy(), atol=1e-6)


@pytest.fixture(scope="module")
def depth_set(tmp_path_factory):
    """Four tiny physics scenes with depth (two piles with a support)."""
    from relgraph_vision.sim import generate_physics

    return generate_physics(
        tmp_path_factory.mktemp("odds-data"), 4, seed=7, size=64, progress=False
    )


@pytest.fixture(scope="module")
def odds_file(tmp_path_factory):
    torch.manual_seed(0)
    net = build_model(RGBD.model_copy(update={"max_size": 96}))
    torch.nn.init.normal_(net.relation_head.pair_head.fc[-1].weight, std=0.5)
    return io.save_model(net, tmp_path_factory.mktemp("odds-model") / "m.pt")


def test_calibrate_stores_the_odds_of_its_sensor_and_fits_without_them(
    depth_set, odds_file, tmp_path, capsys
):
    """--related-odds K stores K for the sensor calibrated (the other keeps its own) and says
    so; T is fitted without it (the T of a calibration without the option); a later
    calibration without the option keeps the odds."""
    from relgraph_vision.cli import main

    base = ["calibrate", "--data", str(depth_set), "--split", "all", "--no-progress"]
    one, two = tmp_path / "one.pt", tmp_path / "two.pt"
    report = tmp_path / "r.json"
    args = ["--model", str(odds_file), "--out", str(one), "--json", str(report)]
    assert main([*base, *args, "--sensor", "rgbd", "--related-odds", "2.5"]) == 0
    out = capsys.readouterr().out
    assert "relation_related_odds_rgbd 2.5" in out and "after (T = " in out and "odds 2.5)" in out
    first = io.load_model(one)
    assert io.relation_related_odds(first, "rgbd") == 2.5
    assert io.relation_related_odds(first, "rgb") == 1.0
    figures = json.loads(report.read_text())
    assert figures["related_odds"] == 2.5
    after = next(v for k, v in figures["reports"].items() if k.startswith("after"))
    assert after["related_odds"] == 2.5
    assert figures["temperature"] == pytest.approx(io.relation_temperature(first, "rgbd"))
    assert main([*base, "--model", str(one), "--out", str(two), "--sensor", "rgbd"]) == 0
    assert "before (T = " in capsys.readouterr().out
    second = io.load_model(two)
    assert io.relation_related_odds(second, "rgbd") == 2.5
    plain = tmp_path / "plain.pt"
    assert main([*base, "--model", str(odds_file), "--out", str(plain), "--sensor", "rgbd"]) == 0
    assert ", odds" not in capsys.readouterr().out  # no lean anywhere: the rows as before
    unleaned = io.load_model(plain)
    assert io.relation_temperature(first, "rgbd") == io.relation_temperature(unleaned, "rgbd")
    assert io.relation_related_odds(unleaned, "rgbd") == 1.0


@pytest.mark.parametrize("value", ["0", "-1", "nan", "1001", "inf"])
def test_calibrate_refuses_bad_odds_with_one_line(depth_set, odds_file, tmp_path, capsys, value):
    from relgraph_vision.cli import main

    out = tmp_path / "never.pt"
    code = main(
        ["calibrate", "--data", str(depth_set), "--split", "all", "--model", str(odds_file)]
        + ["--out", str(out), "--related-odds", value, "--no-progress"]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--related-odds" in err and "\n" not in err
    assert not out.exists()
