"""Tests of the pair network trained alone: fusion "pair", crops of given boxes, the training
loop and the ``train-pair`` command."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from relgraph_vision import ModelConfig, build_model, io
from relgraph_vision.pair_head import PairHead, pair_log_probs
from relgraph_vision.relation_head import RelationHead
from relgraph_vision.train.pair import (
    PairExamples,
    collect_pair_examples,
    pair_accuracy,
    resize_pair_head,
    train_pair_head,
)

RGBD = ModelConfig.preset("cpu-rgbd", min_size=96, max_size=96)


def test_pair_fusion_needs_a_pair_network():
    """relation_fusion 'pair' with the paper's head, or an unknown fusion, is refused by name."""
    with pytest.raises(ValueError, match="relation_fusion 'pair' reads the pair network.*needs"):
        ModelConfig.preset("cpu", relation_fusion="pair")
    with pytest.raises(ValueError, match="fusion must be one of sum, pair"):
        RelationHead(16, fusion="product")
    with pytest.raises(ValueError, match="pass a pair_head"):
        RelationHead(16, fusion="pair")


def test_pair_fusion_answers_with_the_pair_network_alone():
    """With fusion 'pair' the logits are the pair network's log-probabilities, whatever the
    pooled-feature branches hold; with 'sum' they change when those branches do."""
    torch.manual_seed(0)
    crops_head = PairHead(use_depth=True, crop_size=16, channels=(4, 8), hidden=8)
    torch.nn.init.normal_(crops_head.fc[-1].weight)
    heads = {
        f: RelationHead(16, channels=8, hidden=16, pair_head=crops_head, fusion=f).eval()
        for f in ("sum", "pair")
    }
    from relgraph_vision.pair_head import PairInputs

    boxes = [torch.tensor([[0.0, 0, 20, 20], [10.0, 10, 40, 40]])]
    pairs = [torch.tensor([[0, 1]])]
    inputs = PairInputs(torch.rand(1, 3, 48, 48), [torch.rand(2, 14, 14)], None)
    feature = torch.rand(1, 16, 6, 6)
    with torch.no_grad():
        out = {f: h.pair_outputs(feature, boxes, pairs, 1 / 8, inputs) for f, h in heads.items()}
        expected = pair_log_probs(out["pair"]["related"], out["pair"]["direction"])
        assert torch.allclose(out["pair"]["logits_ij"], expected)
        assert torch.allclose(out["pair"]["logits_ji"], expected[:, [1, 0, 2]])
        for h in heads.values():
            torch.nn.init.normal_(h.fc[-1].weight)
        again = {f: h.pair_outputs(feature, boxes, pairs, 1 / 8, inputs) for f, h in heads.items()}
    assert torch.equal(again["pair"]["logits_ij"], out["pair"]["logits_ij"])
    assert not torch.allclose(again["sum"]["logits_ij"], out["sum"]["logits_ij"])


def test_mean_fusion_averages_the_two_experts_probabilities():
    """fusion 'mean' answers log((softmax(pooled) + pair probabilities) / 2) for both orders:
    the pooled logits are those 'sum' adds the pair network's log-probabilities to; it needs a
    pair network, and a config with the paper's head refuses it by name."""
    from relgraph_vision.pair_head import PairInputs

    torch.manual_seed(0)
    crops_head = PairHead(use_depth=True, crop_size=16, channels=(4, 8), hidden=8)
    torch.nn.init.normal_(crops_head.fc[-1].weight)
    summed = RelationHead(16, channels=8, hidden=16, pair_head=crops_head, fusion="sum").eval()
    mean = RelationHead(16, channels=8, hidden=16, pair_head=crops_head, fusion="mean").eval()
    mean.load_state_dict(summed.state_dict())
    boxes = [torch.tensor([[0.0, 0, 20, 20], [10.0, 10, 40, 40], [5.0, 5, 30, 25]])]
    pairs = [torch.tensor([[0, 1], [0, 2], [1, 2]])]
    inputs = PairInputs(torch.rand(1, 3, 48, 48), [torch.rand(3, 14, 14)], None)
    feature = torch.rand(1, 16, 6, 6)
    with torch.no_grad():
        a = summed.pair_outputs(feature, boxes, pairs, 1 / 8, inputs)
        b = mean.pair_outputs(feature, boxes, pairs, 1 / 8, inputs)
    lp = pair_log_probs(a["related"], a["direction"])
    for key, own in (("logits_ij", lp), ("logits_ji", lp[:, [1, 0, 2]])):
        pooled = a[key] - own
        expected = ((pooled.softmax(1) + own.exp()) / 2).log()
        assert torch.allclose(b[key], expected, atol=1e-6)
        assert torch.allclose(b[key].exp().sum(1), torch.ones(3))
    # "pooled": the pooled logits alone, without running the pair network (no inputs needed)
    summed.fusion = "pooled"
    with torch.no_grad():
        c = summed.pair_outputs(feature, boxes, pairs, 1 / 8, None)
    assert set(c) == {"logits_ij", "logits_ji"}
    assert torch.allclose(c["logits_ij"], a["logits_ij"] - lp, atol=1e-6)
    summed.fusion = "product"
    with pytest.raises(ValueError, match="fusion must be one of sum, pair, mean, pooled"):
        summed.pair_outputs(feature, boxes, pairs, 1 / 8, inputs)
    with pytest.raises(ValueError, match="fusion 'mean' reads the pair network"):
        RelationHead(16, fusion="mean")
    with pytest.raises(ValueError, match="relation_fusion 'mean' reads the pair network"):
        ModelConfig.preset("cpu", relation_fusion="mean")


def test_relation_crops_carry_the_true_masks_and_refuse_a_paper_head():
    """relation_crops gives the candidate pairs' crops with predicted and true masks; the true
    masks' channels are the given masks; a paper-head network or masks of the wrong shape are
    refused by name."""
    torch.manual_seed(0)
    net = build_model(RGBD).eval()
    boxes = torch.tensor([[0.0, 0, 40, 40], [20, 20, 60, 60], [70, 70, 90, 90]])
    masks = torch.zeros(3, 96, 96, dtype=torch.uint8)
    masks[0, :40, :40] = 1
    masks[1, 20:60, 20:60] = 1
    with torch.no_grad():
        out = net.relation_crops(torch.rand(3, 96, 96), boxes, masks=masks)
    assert out["pairs"].tolist() == [[0, 1]]  # box 2 overlaps neither
    assert out["predicted"].shape == out["truth"].shape == (1, 9, 32, 32)
    truth = out["truth"][0]
    assert float(truth[5].max()) == pytest.approx(1.0) and float(truth[6].max()) == pytest.approx(
        1.0
    )
    assert float(truth[5:7].min()) == 0.0  # the masks do not fill the crop's margin
    with pytest.raises(ValueError, match=r"masks has shape \(2, 96, 96\), expected \[3, 96, 96\]"):
        net.relation_crops(torch.rand(3, 96, 96), boxes, masks=masks[:2])
    paper = build_model(ModelConfig.preset("cpu", min_size=64, max_size=64)).eval()
    with pytest.raises(ValueError, match="no pair network"):
        paper.relation_crops(torch.rand(3, 64, 64), boxes)


def _separable(n: int, seed: int) -> PairExamples:
    """Crops whose label is written in them: mask a the left half, mask b the right half;
    a's side nearer in depth = a on b, b's side nearer = under, mask b empty = none."""
    g = torch.Generator().manual_seed(seed)
    labels = torch.randint(0, 3, (n,), generator=g)
    crops = torch.rand(n, 9, 8, 8, generator=g) * 0.1
    crops[:, 5:7] = 0.0
    crops[:, 5, :, :4] = 1.0
    crops[labels < 2, 6, :, 4:] = 1.0
    crops[labels == 0, 7, :, :4] = -1.0
    crops[labels == 1, 7, :, 4:] = -1.0
    crops[:, 8] = 1.0
    half = crops.half()
    return PairExamples(half, half, labels, n)


def test_training_learns_what_the_crops_say():
    """On crops that encode their relation, training takes the pair network from chance to
    above 90 % on held-out crops, and the loss falls."""
    torch.manual_seed(0)
    head = PairHead(use_depth=True, crop_size=8, channels=(8,), hidden=16)
    train, held = _separable(256, 0), _separable(128, 1)
    before = pair_accuracy(head, held)
    losses = train_pair_head(head, train, epochs=15, batch_size=32, depth_dropout=0.0)
    after = pair_accuracy(head, held)
    assert losses[-1] < losses[0]
    assert before["three_way"] < 0.5 and after["three_way"] > 0.9
    assert after["on_under"] > 0.9


def test_related_weight_trades_missed_supports_for_false_relations():
    """On crops that say nothing of their relation, the network can only learn how often a
    pair is related: a heavier related weight makes it call more pairs related."""
    noise = torch.rand(192, 9, 8, 8, generator=torch.Generator().manual_seed(3)).half()
    labels = torch.randint(0, 3, (192,), generator=torch.Generator().manual_seed(4))
    examples = PairExamples(noise, noise, labels, 192)

    def related_share(weight):
        torch.manual_seed(0)
        head = PairHead(use_depth=True, crop_size=8, channels=(4,), hidden=8)
        train_pair_head(head, examples, epochs=20, lr=1e-2, batch_size=32, related_weight=weight)
        with torch.no_grad():
            related, _ = head(noise.float())
        return float(torch.sigmoid(related).mean())

    light, heavy = related_share(0.1), related_share(10.0)
    # two pairs in three related: odds 2 x weight, so P(related) 0.17 and 0.95 at the optimum
    assert light < 0.25 and heavy > 0.85


def test_training_refuses_bad_settings():
    """No examples, a share outside [0, 1], zero epochs or a related weight that is not
    positive are refused by name."""
    head = PairHead(use_depth=True, crop_size=8, channels=(4,), hidden=4)
    empty = PairExamples(torch.zeros(0, 9, 8, 8), torch.zeros(0, 9, 8, 8), torch.zeros(0), 0)
    with pytest.raises(ValueError, match="no pair examples"):
        train_pair_head(head, empty)
    with pytest.raises(ValueError, match="predicted_share must be in"):
        train_pair_head(head, _separable(4, 0), predicted_share=1.5)
    with pytest.raises(ValueError, match="must be positive"):
        train_pair_head(head, _separable(4, 0), epochs=0)
    with pytest.raises(ValueError, match="related_weight must be positive; got 0"):
        train_pair_head(head, _separable(4, 0), related_weight=0)
    with pytest.raises(ValueError, match="masks must be"):
        pair_accuracy(head, _separable(4, 0), masks="amodal")


def test_examples_round_trip_and_a_foreign_file_is_refused(tmp_path):
    """PairExamples.save / load keep every tensor; a file of something else is refused."""
    ex = _separable(5, 2)
    ex.save(tmp_path / "ex.pt")
    back = PairExamples.load(tmp_path / "ex.pt")
    assert torch.equal(back.predicted, ex.predicted) and torch.equal(back.labels, ex.labels)
    assert back.images == 5
    torch.save({"weights": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="does not hold pair examples"):
        PairExamples.load(tmp_path / "other.pt")


@pytest.fixture(scope="module")
def mask_data(tmp_path_factory):
    """Four 96 px synthetic scenes with depth/ and masks/ (box rectangles, later objects in
    front), and a model file with a pair network."""
    from relgraph_vision.datasets import VMRD, generate_synthetic, records

    root = generate_synthetic(
        tmp_path_factory.mktemp("pairs") / "synth", 4, seed=3, size=96, progress=False
    )
    data = VMRD(root, split="all")
    for i in range(len(data)):
        rec = data.record(i)
        depth = np.full((rec.height, rec.width), 0.8)
        visible = np.zeros((rec.height, rec.width), np.uint16)
        for k, box in enumerate(rec.boxes.tolist()):
            x1, y1, x2, y2 = (int(round(v)) for v in box)
            depth[y1:y2, x1:x2] -= 0.02
            visible[y1:y2, x1:x2] = k + 1
        records.write_depth(root, rec.image_id, depth)
        records.write_masks(root, rec.image_id, visible)
    torch.manual_seed(0)
    model = io.save_model(build_model(RGBD), tmp_path_factory.mktemp("m") / "rgbd.pt")
    return root, model


def test_collect_reads_every_image_with_masks(mask_data):
    """collect_pair_examples crops the overlapping ground-truth pairs of each image, labels
    from the annotation, and refuses a dataset without masks."""
    from relgraph_vision.datasets import VMRD

    root, model_file = mask_data
    model = io.load_model(model_file)
    data = VMRD(root, split="all")
    ex = collect_pair_examples(model, data)
    assert ex.images == len(data) and len(ex) > 0
    assert ex.predicted.dtype == torch.float16 and ex.predicted.shape[1:] == (9, 32, 32)
    expected = []
    for i in range(len(data)):
        rel = data.target(i)["relations"]
        pairs = model.relation_head.candidate_pairs(data.target(i)["boxes"].float())
        expected += rel[pairs[:, 0], pairs[:, 1]].tolist()
    assert ex.labels.tolist() == expected

    class NoMasks:
        def __len__(self):
            return 1

        def load_masks(self, i):
            return None

    with pytest.raises(ValueError, match="no image of .* has visible masks"):
        collect_pair_examples(model, NoMasks())


def test_train_pair_command_writes_a_pair_fusion_model(mask_data, tmp_path, capsys):
    """train-pair writes a model that answers with the pair network, temperatures reset, and a
    crop cache that a second run reads instead of cropping again."""
    from relgraph_vision.cli import main

    root, model_file = mask_data
    # a calibrated input: its temperatures and odds say nothing of the new pair network
    calibrated = io.load_model(model_file)
    for sensor, value in (("rgb", 1.5), ("rgbd", 2.0)):
        io.set_relation_temperature(calibrated, sensor, value)
        io.set_relation_related_odds(calibrated, sensor, value)
    model_file = io.save_model(calibrated, tmp_path / "calibrated.pt")
    out, cache = tmp_path / "pair.pt", tmp_path / "ex.pt"
    args = ["train-pair", "--data", str(root), "--model", str(model_file), "--no-progress"]
    assert main([*args, "--out", str(out), "--examples", str(cache), "--epochs", "2"]) == 0
    assert "temperatures and related odds 1: run calibrate next" in capsys.readouterr().out
    model = io.load_model(out)
    assert model.config.relation_fusion == "pair" and model.relation_head.fusion == "pair"
    for setting in (io.relation_temperature, io.relation_related_odds):
        assert setting(model, "rgb") == setting(model, "rgbd") == 1.0
    assert cache.exists()
    capsys.readouterr()
    again = tmp_path / "again.pt"
    argv = [*args, "--out", str(again), "--examples", str(cache), "--epochs", "1"]
    assert main([*argv, "--related-weight", "4"]) == 0
    printed = capsys.readouterr().out
    assert (
        f"read {len(PairExamples.load(cache))} pairs" in printed and "related, weight 4)" in printed
    )
    mean = tmp_path / "mean.pt"
    argv = [*args, "--out", str(mean), "--examples", str(cache), "--epochs", "1"]
    assert main([*argv, "--fusion", "mean"]) == 0
    both = io.load_model(mean)
    assert both.config.relation_fusion == "mean" and both.relation_head.fusion == "mean"
    assert both.config.relation_fusion_rgb is None
    assert "relation_fusion 'mean'" in capsys.readouterr().out
    argv = [*args, "--out", str(tmp_path / "rgb.pt"), "--examples", str(cache), "--epochs", "1"]
    assert main([*argv, "--fusion-rgb", "pooled"]) == 0
    per_sensor = io.load_model(tmp_path / "rgb.pt")
    assert (per_sensor.config.relation_fusion, per_sensor.config.relation_fusion_rgb) == (
        "pair",
        "pooled",
    )
    assert "without depth 'pooled'" in capsys.readouterr().out


def test_resize_keeps_every_weight_but_the_first_fc_layer():
    """A pair network resized to 64-pixel crops keeps the convs and everything outside it;
    only its first FC layer (input 32 x 8 x 8 + evidence instead of 32 x 4 x 4 + evidence)
    is new; the model given is unchanged, and a size the conv stages cannot take is refused."""
    torch.manual_seed(0)
    net = build_model(RGBD).eval()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    wide = resize_pair_head(net, 64)
    old, new = net.state_dict(), wide.state_dict()
    changed = [k for k in old if old[k].shape != new[k].shape or not torch.equal(old[k], new[k])]
    assert changed == ["relation_head.pair_head.fc.0.weight"]
    assert new[changed[0]].shape[1] == 32 * 8 * 8 + 6 and old[changed[0]].shape[1] == 32 * 4 * 4 + 6
    assert wide.config.relation_crop_size == 64 and wide.relation_head.pair_head.crop_size == 64
    assert all(torch.equal(v, before[k]) for k, v in net.state_dict().items())
    with torch.no_grad():
        out = wide.relation_crops(
            torch.rand(3, 96, 96), torch.tensor([[0.0, 0, 40, 40], [20, 20, 60, 60]])
        )
    assert out["predicted"].shape == (1, 9, 64, 64)
    with pytest.raises(ValueError, match="multiple of"):
        resize_pair_head(net, 60)


def test_train_pair_command_resizes_the_crops(mask_data, tmp_path, capsys):
    """--crop-size writes a model whose pair network reads crops of that size; a crop cache of
    another size is refused in one line before any training."""
    from relgraph_vision.cli import main

    root, model_file = mask_data
    cache = tmp_path / "ex.pt"
    args = ["train-pair", "--data", str(root), "--model", str(model_file), "--no-progress"]
    out = tmp_path / "wide.pt"
    argv = [*args, "--out", str(out), "--examples", str(cache), "--epochs", "1"]
    assert main([*argv, "--crop-size", "64"]) == 0
    assert io.load_model(out).config.relation_crop_size == 64
    assert PairExamples.load(cache).predicted.shape[-1] == 64
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "o.pt"), "--examples", str(cache)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "crops of 64 pixels, the pair network reads 32" in err[0]
    assert main([*args, "--out", str(tmp_path / "o.pt"), "--crop-size", "60"]) == 2
    assert "must be a multiple of 8" in capsys.readouterr().err
    assert not (tmp_path / "o.pt").exists()


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--epochs", "0"], "--epochs 0: must be 1 to 1000"),
        (["--jitter", "0.9"], "--jitter 0.9: must be 0 to 0.5"),
        (["--lr", "-1"], "--lr -1.0: must be above 0"),
        (["--crop-size", "4"], "--crop-size 4: must be 8 to 256 pixels"),
        (["--related-weight", "0"], "--related-weight 0.0: must be above 0 and at most 1000"),
    ],
)
def test_train_pair_command_refuses_bad_options(mask_data, tmp_path, capsys, extra, words):
    """Bad numbers exit 2 with one line naming the option, before any work."""
    from relgraph_vision.cli import main

    root, model_file = mask_data
    base = ["train-pair", "--data", str(root), "--model", str(model_file)]
    assert main([*base, "--out", str(tmp_path / "o.pt"), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]
    assert not (tmp_path / "o.pt").exists()


def test_train_pair_command_refuses_a_paper_head_model(mask_data, tmp_path, capsys):
    """A model without a pair network exits 2 saying so."""
    from relgraph_vision.cli import main

    root, _ = mask_data
    paper = io.save_model(
        build_model(ModelConfig.preset("cpu", min_size=64, max_size=96)), tmp_path / "paper.pt"
    )
    args = ["train-pair", "--data", str(root), "--model", str(paper)]
    assert main([*args, "--out", str(tmp_path / "o.pt")]) == 2
    assert "has no pair network" in capsys.readouterr().err


def test_train_pair_command_trains_a_pair_network_without_depth(mask_data, tmp_path, capsys):
    """--relation-input masks writes a model whose pair network reads the colour crop, boxes
    and masks alone (7 channels), from a crop cache collected with depth (its depth channels
    dropped); such a 7-channel cache is refused, in one line, for a network that reads depth.
    Every weight outside the pair network is the input model's (as train-pair saves it)."""
    from relgraph_vision.cli import main

    root, model_file = mask_data
    cache = tmp_path / "ex.pt"
    args = ["train-pair", "--data", str(root), "--model", str(model_file), "--no-progress"]
    assert (
        main([*args, "--out", str(tmp_path / "d.pt"), "--examples", str(cache), "--epochs", "1"])
        == 0
    )
    out = tmp_path / "masks.pt"
    argv = [*args, "--out", str(out), "--examples", str(cache), "--epochs", "1"]
    assert main([*argv, "--relation-input", "masks"]) == 0
    model, start = io.load_model(out), io.load_model(tmp_path / "d.pt")  # both saved as halves
    assert model.config.relation_input == "masks" and not model.relation_head.pair_head.use_depth
    assert model.relation_head.pair_head.convs[0].in_channels == 7
    old, new = start.state_dict(), model.state_dict()
    changed = [k for k, v in new.items() if old[k].shape != v.shape or not torch.equal(old[k], v)]
    assert "relation_head.pair_head.convs.0.weight" in changed
    assert all(".pair_head." in k for k in changed)
    with torch.no_grad():
        crops = model.relation_crops(
            torch.rand(3, 96, 96), torch.tensor([[0.0, 0, 40, 40], [20, 20, 60, 60]])
        )
    assert crops["predicted"].shape[1] == 7
    seven = PairExamples.load(cache).channels(7)
    seven.save(tmp_path / "seven.pt")
    capsys.readouterr()
    argv = [*args, "--out", str(tmp_path / "o.pt"), "--examples", str(tmp_path / "seven.pt")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the crops hold 7 channels; the pair network reads 9" in err[0]
    assert not (tmp_path / "o.pt").exists()
