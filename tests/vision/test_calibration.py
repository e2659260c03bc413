"""Tests of relgraph_vision.calibration: temperature fitting, ECE, the model-file field, detect, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from relgraph_vision import ModelConfig, build_model, detect
from relgraph_vision.calibration import (
    collect_relations,
    expected_calibration_error,
    fit_temperature,
    ordered_pairs,
    relation_report,
    reliability,
    write_reliability_diagram,
)
from relgraph_vision.cli import main
from relgraph_vision.io import ModelFileError, load_model, save_model
from relgraph_vision.relation_head import pair_probabilities

TINY = ModelConfig.preset(
    "cpu",
    min_size=64,
    max_size=96,
    box_score_thresh=0.0,
    box_detections_per_img=6,
    classes=("box", "tape", "cup", "pen", "knife"),
)


@pytest.fixture(scope="module", autouse=True)
def _one_thread(one_thread):
    """Every test of this module on one intra-op thread (the shared ``one_thread`` fixture)."""


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(TINY).eval()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from relgraph_vision.datasets import VMRD, generate_synthetic

    root = generate_synthetic(
        tmp_path_factory.mktemp("calib") / "synth",
        6,
        seed=5,
        size=96,
        test_fraction=0.5,
        progress=False,
    )
    return root, VMRD(root, split="all")


def _synthetic_logits(temperature, m=6000, seed=0):
    """Logits of both orders and labels drawn from the output at ``temperature``."""
    gen = torch.Generator().manual_seed(seed)
    l_ij = 3 * torch.randn(m, 3, generator=gen, dtype=torch.float64)
    l_ji = l_ij[:, [1, 0, 2]] + 0.5 * torch.randn(m, 3, generator=gen, dtype=torch.float64)
    probs = pair_probabilities(l_ij, l_ji, temperature)
    labels = torch.multinomial(probs, 1, generator=gen).squeeze(1)
    return l_ij, l_ji, labels


@pytest.mark.parametrize("true_t", [0.5, 1.0, 2.5])
def test_fit_recovers_a_known_temperature(true_t):
    """Labels drawn from the output at T0 give back T0 (within 8 %, 6,000 pairs)."""
    l_ij, l_ji, labels = _synthetic_logits(true_t)
    fitted = fit_temperature(l_ij, l_ji, labels)
    assert abs(fitted - true_t) / true_t < 0.08, fitted


def test_fit_minimises_the_nll_it_states():
    """The fitted T has a lower NLL than T 10 % either side of it."""
    l_ij, l_ji, labels = _synthetic_logits(1.7, m=2000, seed=3)
    fitted = fit_temperature(l_ij, l_ji, labels)

    def nll(t):
        probs = pair_probabilities(l_ij, l_ji, t)
        mirror = torch.tensor([1, 0, 2])
        a = -probs[torch.arange(len(labels)), labels].log().mean()
        b = -probs[:, mirror][torch.arange(len(labels)), mirror[labels]].log().mean()
        return float((a + b) / 2)

    assert nll(fitted) < nll(0.9 * fitted) and nll(fitted) < nll(1.1 * fitted)


def test_fit_stays_in_bounds_when_pairs_are_separable():
    """Every pair right with a margin: the NLL falls as T -> 0; T goes well below 1, within bounds."""
    logits = torch.tensor([[4.0, 0.0, 0.0], [0.0, 0.0, 4.0]]).repeat(50, 1)
    labels = torch.tensor([0, 2]).repeat(50)
    fitted = fit_temperature(logits, logits[:, [1, 0, 2]], labels, bounds=(0.1, 10.0))
    assert 0.1 <= fitted < 0.5


def test_fit_refuses_bad_input():
    """No pairs, labels outside 0-2, mismatched shapes and bad bounds are ValueErrors."""
    empty = np.zeros((0, 3))
    with pytest.raises(ValueError, match="no labelled pairs"):
        fit_temperature(empty, empty, np.zeros(0, int))
    logits = np.zeros((2, 3))
    with pytest.raises(ValueError, match="labels_ij"):
        fit_temperature(logits, logits, [0, 3])
    with pytest.raises(ValueError, match="want"):
        fit_temperature(logits, np.zeros((3, 3)), [0, 1])
    with pytest.raises(ValueError, match="bounds"):
        fit_temperature(logits, logits, [0, 1], bounds=(2.0, 1.0))


def test_ece_hand_computed():
    """Four predictions in three 10-bins: ECE = (|2 - 1.1| + |0 - 0.75| + |1 - 0.85|) / 4 = 0.45."""
    probs = [[0.75, 0.15, 0.1], [0.05, 0.85, 0.1], [0.55, 0.45, 0.0], [0.2, 0.25, 0.55]]
    labels = [1, 1, 0, 2]  # the first is wrong, the rest right
    r = reliability(probs, labels, bins=10)
    # (0.5, 0.6] holds 0.55 and 0.55 (both right), (0.7, 0.8] 0.75 (wrong), (0.8, 0.9] 0.85
    assert r["count"] == [0, 0, 0, 0, 0, 2, 0, 1, 1, 0]
    assert r["accuracy"][5] == 1.0 and r["accuracy"][7] == 0.0 and r["accuracy"][8] == 1.0
    assert math.isclose(r["confidence"][5], 0.55) and math.isnan(r["accuracy"][0])
    assert math.isclose(r["ece"], 0.45) and r["n"] == 4
    assert math.isclose(expected_calibration_error(probs, labels, bins=10), 0.45)


def test_ece_bins_are_closed_on_the_right():
    """A confidence on a bin edge goes to the bin below it; 1.0 to the last one."""
    r = reliability([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]], [0, 0], bins=4)
    assert r["count"] == [0, 1, 0, 1]
    assert math.isclose(r["ece"], 0.25)  # the 0.5-sure prediction is right: |1 - 0.5| / 2
    with pytest.raises(ValueError, match="bins"):
        reliability([[1.0, 0.0]], [0], bins=0)


def test_saved_temperature_loads_back(model, tmp_path):
    """A model saved with T stores it as relation_temperature and loads with the same T."""
    model.relation_head.temperature = 1.75
    try:
        path = save_model(model, tmp_path / "calibrated.pt")
    finally:
        model.relation_head.temperature = 1.0
    assert torch.load(path, weights_only=True)["relation_temperature"] == 1.75
    assert load_model(path).relation_head.temperature == 1.75


def test_file_without_temperature_loads_with_one_and_identical_outputs(model, tmp_path):
    """A file written before the field existed loads with T = 1 and gives the exact outputs."""
    path = save_model(model, tmp_path / "model.pt")
    payload = torch.load(path, weights_only=True)
    del payload["relation_temperature"]
    old = tmp_path / "old.pt"
    torch.save(payload, old)
    loaded = load_model(old)
    assert loaded.relation_head.temperature == 1.0
    torch.manual_seed(1)
    images = [torch.rand(3, 64, 80), torch.rand(3, 72, 64)]
    with torch.no_grad():
        for a, b in zip(model(images), loaded(images), strict=True):
            assert a["relations"].shape[0] >= 2  # there are relations to compare
            for key in a:
                assert torch.equal(a[key], b[key]), key


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "warm", True])
def test_malformed_temperature_in_file_is_a_model_file_error(model, tmp_path, bad):
    """A relation_temperature that is not a finite number above 0 is named in a ModelFileError."""
    path = save_model(model, tmp_path / "model.pt")
    payload = torch.load(path, weights_only=True)
    payload["relation_temperature"] = bad
    torch.save(payload, path)
    with pytest.raises(ModelFileError, match="relation temperature"):
        load_model(path)


def _scored_probs(scene):
    """(on, under, no_rel) of the object pairs the head scored (not the fixed (0, 0, 1))."""
    m = scene.to_matrix()
    i, j = np.triu_indices(len(m), 1)
    probs = m[i, j]
    return probs[~np.isclose(probs[:, 2], 1.0)]


def test_detect_applies_the_temperature(model):
    """detect's relation probabilities get sharper with T < 1, flatter with T > 1, near 1/3 at T = 100."""
    torch.manual_seed(2)
    image = (torch.rand(80, 96, 3) * 255).to(torch.uint8).numpy()
    results = {}
    try:
        for t in (0.25, 1.0, 4.0, 100.0):
            model.relation_head.temperature = t
            results[t] = _scored_probs(detect(image, model, score_threshold=0.0))
    finally:
        model.relation_head.temperature = 1.0
    assert len(results[1.0]) >= 3
    top = {t: p.max(axis=1).mean() for t, p in results.items()}
    assert top[0.25] > top[1.0] > top[4.0] > top[100.0]
    np.testing.assert_allclose(results[100.0], 1 / 3, atol=0.02)


def test_box_relation_logits_agree_with_inference(model):
    """The relation head on given boxes gives what forward gives on the same (detected) boxes."""
    torch.manual_seed(3)
    image = torch.rand(3, 70, 90)
    with torch.no_grad():
        result = model([image])[0]
        out = model.box_relation_logits([image], [result["boxes"]])[0]
    from relgraph_vision.relation_head import relation_matrix

    probs = pair_probabilities(out["logits_ij"], out["logits_ji"])
    matrix = relation_matrix(len(result["boxes"]), out["pairs"], probs)
    assert out["pairs"].shape[0] >= 1
    torch.testing.assert_close(matrix, result["relations"], atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="expected"):
        model.box_relation_logits([image], [torch.zeros(3)])


def test_report_counts_every_ordered_pair(model, dataset):
    """Over a dataset every ordered pair is counted once; T changes the ECE, not the pair counts."""
    _, data = dataset
    samples = collect_relations(model, data)
    sizes = [len(data.target(i)["boxes"]) for i in range(len(data))]
    total = sum(k * (k - 1) for k in sizes)
    every = ordered_pairs(samples, 1.0)
    assert len(every["labels"]) == total and every["scored"].sum() == 2 * len(samples.labels_ij)
    before, after = relation_report(samples, 1.0), relation_report(samples, 3.0)
    assert before["ordered_pairs"] == after["ordered_pairs"] == total
    assert sum(b["pairs"] for b in before["by_width"]) == total
    relations = np.concatenate([data.target(i)["relations"].numpy().ravel() for i in range(6)])
    assert before["on_under_pairs"] == int((relations < 2).sum())
    assert before["ece_scored"] != after["ece_scored"]
    assert 0.0 <= before["ece"] <= 1.0 and 0.0 <= before["on_under_accuracy"] <= 1.0


def test_reliability_diagram_is_a_png(tmp_path):
    """The diagram writer draws one panel per entry to a PNG, headless."""
    r = reliability([[0.9, 0.1], [0.6, 0.4], [0.3, 0.7]], [0, 1, 1])
    path = write_reliability_diagram(tmp_path / "r.png", {"before": r, "after": r}, title="t")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(FileNotFoundError, match="does not exist"):
        write_reliability_diagram(tmp_path / "no" / "r.png", {"before": r})


def test_cli_fits_writes_and_reports(model, dataset, tmp_path, capsys):
    """calibrate writes a model file with the fitted T, the diagram and the JSON, and prints ECE."""
    root, _ = dataset
    start = save_model(model, tmp_path / "in.pt")
    out, png, js = tmp_path / "out.pt", tmp_path / "r.png", tmp_path / "r.json"
    argv = ["calibrate", "--data", str(root), "--split", "trainval", "--eval-split", "test"]
    argv += ["--model", str(start), "--out", str(out), "--diagram", str(png), "--json", str(js)]
    assert main([*argv, "--no-progress"]) == 0
    printed = capsys.readouterr().out
    figures = json.loads(js.read_text())
    fitted = figures["temperature"]
    assert load_model(out).relation_head.temperature == pytest.approx(fitted)
    assert "ECE all" in printed and "on/under" in printed and f"T = {fitted:.3f}" in printed
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert set(figures["reports"]) == {"before (T = 1.00)", f"after (T = {fitted:.2f})"}


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--split", "trainval"], ["--out"]),
        (["--out", "m.pt"], ["--split"]),
        (["--split", "bogus", "--out", "m.pt"], ["bogus"]),
        (["--split", "test", "--out", "m.pt", "--bins", "0"], ["--bins"]),
        (["--split", "test", "--out", "m.pt", "--bins", "many"], ["many"]),
        (["--split", "test", "--out", "m.pt", "--diagram", "no/such/r.png"], ["--diagram"]),
        (["--split", "test", "--out", "m.pt", "--diagram", "r.jpg"], [".png"]),
    ],
)
def test_cli_bad_arguments_exit_2_with_one_line(dataset, extra, words, capsys):
    """Bad or missing options print one line on stderr and return 2, before any model loads."""
    root, _ = dataset
    assert main(["calibrate", "--data", str(root), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for word in words:
        assert word in err


def test_cli_missing_dataset_or_model_exit_2(dataset, tmp_path, capsys):
    """A missing dataset folder or model file is one line on stderr and status 2."""
    root, _ = dataset
    missing = tmp_path / "nowhere"
    for argv, word in (
        (["--data", str(missing), "--model", str(tmp_path / "m.pt")], "nowhere"),
        (["--data", str(root), "--model", str(missing / "m.pt")], "m.pt"),
    ):
        code = main(["calibrate", *argv, "--split", "test", "--out", str(tmp_path / "o.pt")])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and word in err, err
