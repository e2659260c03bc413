"""evaluate(), format_table() and the eval CLI of relgraph_vision.evaluate."""

from __future__ import annotations

import argparse
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

from relgraph import Grasp, Scene
from relgraph_vision.commands.eval import configure_eval, run_eval
from relgraph_vision.evaluate import evaluate, format_table

CLASSES = ("tape", "box", "notebook")
KEYS = {"mAP", "OR", "OP", "IA", "IA_by_count", "mAP_G", "ms_per_image", "tp", "fp", "gt_pairs"}


def _truth(n: int) -> Scene:
    """n objects in a row, each resting on the next, each with one grasp."""
    labels = [CLASSES[i % 3] for i in range(n)]
    boxes = [[20 * i, 10, 20 * i + 15, 40] for i in range(n)]
    grasps = [[Grasp(x=20 * i + 7.5, y=25, w=12, h=4, theta=0)] for i in range(n)]
    probs = np.zeros((n, n, 3))
    probs[..., 2] = 1.0
    for i in range(n - 1):
        probs[i, i + 1], probs[i + 1, i] = (1, 0, 0), (0, 1, 0)
    return Scene.from_matrix(labels, probs, boxes=boxes, grasps=grasps)


class _Scenes:
    """A dataset of blank 64x120 images whose pixel value is the image index."""

    def __init__(self, counts=(2, 3, 4, 5)) -> None:
        self.scenes = [_truth(n) for n in counts]

    def __len__(self) -> int:
        return len(self.scenes)

    def load_image(self, i: int) -> np.ndarray:
        return np.full((64, 120, 3), i, np.uint8)

    def scene(self, i: int) -> Scene:
        return self.scenes[i]


class _Oracle(nn.Module):
    """A stand-in network that answers each image with its ground truth (optionally spoiled)."""

    def __init__(
        self, dataset: _Scenes, flip_first_relation: bool = False, drop_last: bool = False
    ) -> None:
        super().__init__()
        self.config = SimpleNamespace(classes=CLASSES)
        self.dataset = dataset
        self.flip = flip_first_relation
        self.drop_last = drop_last

    def forward(self, images, targets=None):
        results = []
        for image in images:
            gt = self.dataset.scene(round(float(image[0, 0, 0]) * 255))
            if self.drop_last:  # the network misses each image's last object
                gt = Scene(objects=gt.objects[:-1], relations=())
            k = len(gt.objects)
            rel = gt.to_matrix()
            if self.flip:
                rel[[0, 1], [1, 0]] = rel[[1, 0], [0, 1]]
            results.append(
                {
                    "boxes": torch.tensor([o.bbox for o in gt.objects], dtype=torch.float32),
                    "labels": torch.tensor([CLASSES.index(o.label) + 1 for o in gt.objects]),
                    "scores": torch.linspace(0.99, 0.9, k),
                    "relations": torch.tensor(rel, dtype=torch.float32),
                    "grasps": torch.tensor(
                        [[g.x, g.y, g.w, g.h, g.theta] for o in gt.objects for g in o.grasps]
                    ),
                    "grasp_scores": torch.ones(k),
                    "grasp_labels": torch.ones(k, dtype=torch.int64),
                    "grasp_object": torch.arange(k),
                }
            )
        return results


def test_oracle_scores_perfectly():
    """A network that returns the ground truth gets every figure at 1 and all keys."""
    data = _Scenes()
    results = evaluate(_Oracle(data), data, progress=False)
    assert KEYS <= set(results)
    assert [results[k] for k in ("mAP", "OR", "OP", "IA", "mAP_G")] == [1.0] * 5
    assert results["IA_by_count"] == {2: 1.0, 3: 1.0, 4: 1.0, 5: 1.0}
    assert results["gt_pairs"] == 1 + 3 + 6 + 10 and results["images"] == 4
    assert results["ms_per_image"] >= 0.0


def test_spoiled_relation_costs_one_pair_per_image():
    """Swapping the first pair's relation in every image loses one TP per image, and all IA."""
    data = _Scenes()
    results = evaluate(_Oracle(data, flip_first_relation=True), data, progress=False)
    assert (results["tp"], results["fp"]) == (20 - 4, 4)
    assert results["IA"] == 0.0 and results["mAP"] == 1.0


def test_evaluate_reads_tensor_items():
    """A dataset of (float tensor, target) items without load_image is converted to uint8."""
    data = _Scenes(counts=(3,))

    class Items:
        def __len__(self):
            return 1

        def __getitem__(self, i):
            return torch.from_numpy(data.load_image(i)).permute(2, 0, 1).float() / 255, {}

        def scene(self, i):
            return data.scene(i)

    assert evaluate(_Oracle(data), Items(), progress=False)["IA"] == 1.0


def test_evaluate_rejects_bad_input():
    """An empty dataset or a threshold outside [0, 1] is a ValueError naming it."""
    data = _Scenes(counts=())
    with pytest.raises(ValueError, match="empty dataset"):
        evaluate(_Oracle(data), data, progress=False)
    with pytest.raises(ValueError, match="score_threshold must be in"):
        evaluate(_Oracle(data), _Scenes(), score_threshold=1.5, progress=False)


def test_format_table_has_the_paper_rows():
    """The table holds Table II's columns and Table III's object counts, '–' where absent."""
    data = _Scenes(counts=(2, 3))
    table = format_table(evaluate(_Oracle(data), data, progress=False), title="oracle")
    lines = table.splitlines()
    assert lines[0] == "oracle"
    assert "| mAP   | OR    | OP    | IA    | mAP-G | time (ms) |" in lines
    assert any(line.startswith("| 100.0 | 100.0 | 100.0 | 100.0 | 100.0 |") for line in lines)
    assert "| objects in image | 2     | 3     | 4 | 5 |" in lines
    assert "| IA               | 100.0 | 100.0 | – | – |" in lines


def test_format_table_reads_json_back():
    """Results written as JSON (string keys) format the same as the original dict."""
    results = {
        "mAP": 0.5,
        "OR": 0.25,
        "OP": 1.0,
        "IA": 0.0,
        "mAP_G": 0.1,
        "ms_per_image": 12.3,
        "IA_by_count": {2: 0.5, 6: 0.0},
        "images_by_count": {2: 2, 6: 1},
    }
    again = json.loads(json.dumps(results))
    assert format_table(again) == format_table(results)
    assert "| objects in image | 2    | 3 | 4 | 5 | 6   |" in format_table(results)


def test_run_eval_writes_json(tmp_path, monkeypatch, capsys):
    """run_eval prints the tables and writes the figures with string IA_by_count keys."""
    data = _Scenes(counts=(2, 4))
    import relgraph_vision.datasets
    import relgraph_vision.io

    monkeypatch.setattr(relgraph_vision.datasets, "VMRD", lambda root, split: data)
    monkeypatch.setattr(relgraph_vision.io, "load_model", lambda path, device: _Oracle(data))
    parser = argparse.ArgumentParser()
    configure_eval(parser)
    out = tmp_path / "sub" / "results.json"
    args = parser.parse_args(["--data", str(tmp_path), "--json", str(out), "--no-progress"])
    assert run_eval(args) == 0
    written = json.loads(out.read_text())
    assert KEYS <= set(written) and written["IA_by_count"] == {"2": 1.0, "4": 1.0}
    assert "| objects in image |" in capsys.readouterr().out


@pytest.mark.slow
def test_tiny_network_on_synthetic_scenes(tmp_path):
    """An untrained tiny network on two synthetic VMRD-format scenes yields every key in range."""
    from relgraph_vision import ModelConfig, build_model
    from relgraph_vision.datasets import VMRD, generate_synthetic

    root = generate_synthetic(tmp_path / "synth", 2, seed=0, size=96, progress=False)
    data = VMRD(root, split="all")
    torch.manual_seed(0)
    model = build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=64))
    results = evaluate(model, data, progress=False)
    assert KEYS <= set(results)
    for key in ("mAP", "OR", "OP", "IA", "mAP_G"):
        assert 0.0 <= results[key] <= 1.0, key
    assert set(results["IA_by_count"]) == {len(data.scene(i).objects) for i in range(len(data))}
    assert results["images"] == 2 and results["ms_per_image"] > 0.0


class _Flagged(_Scenes):
    """_Scenes whose last object in each image is marked difficult, as VMRD.record gives it."""

    def record(self, i: int) -> SimpleNamespace:
        n = len(self.scenes[i].objects)
        return SimpleNamespace(difficult=(False,) * (n - 1) + (True,))


def test_vmrn_protocol_oracle_scores_perfectly():
    """Under protocol 'vmrn' the ground truth still scores 1 everywhere, and says its protocol."""
    data = _Scenes()
    results = evaluate(_Oracle(data), data, progress=False, protocol="vmrn")
    assert [results[k] for k in ("mAP", "OR", "OP", "IA", "mAP_G")] == [1.0] * 5
    assert results["protocol"] == "vmrn"
    assert evaluate(_Oracle(data), data, progress=False)["protocol"] == "default"
    with pytest.raises(ValueError, match="unknown evaluation protocol 'voc'"):
        evaluate(_Oracle(data), data, progress=False, protocol="voc")


def test_vmrn_protocol_skips_the_datasets_difficult_objects():
    """Missing the (difficult) last object: box AP 6/11 by default, 1 when VMRN skips it."""
    # image 0 holds tape, box (difficult); image 1 tape, box, notebook (difficult)
    data = _Flagged(counts=(2, 3))
    default = evaluate(_Oracle(data, drop_last=True), data, progress=False)
    assert default["AP"] == {"box": pytest.approx(6 / 11), "notebook": 0.0, "tape": 1.0}
    vmrn = evaluate(_Oracle(data, drop_last=True), data, progress=False, protocol="vmrn")
    # notebook: its only object is difficult, no positive left, AP 0 as in the VOC code
    assert vmrn["AP"] == {"box": 1.0, "notebook": 0.0, "tape": 1.0}
    # relations count difficult objects under both protocols: 1 + 3 pairs, the one predicted
    # pair (tape, box of image 1, relations dropped) is wrong
    counts = [(r["tp"], r["fp"], r["gt_pairs"]) for r in (default, vmrn)]
    assert counts == [(0, 1, 4), (0, 1, 4)]


def test_format_table_names_a_non_default_protocol():
    """The tables say '(protocol vmrn)' under the title, and nothing for the default."""
    results = {"mAP": 0.5, "OR": 0.25, "OP": 1.0, "IA": 0.0, "mAP_G": 0.1}
    assert format_table({**results, "protocol": "vmrn"}, title="t").splitlines()[:3] == [
        "t",
        "(protocol vmrn)",
        "",
    ]
    assert "protocol" not in format_table({**results, "protocol": "default"}, title="t")


def test_eval_cli_takes_protocol(tmp_path, monkeypatch, capsys):
    """--protocol vmrn reaches evaluate and the JSON; an unknown protocol exits 2, one line."""
    from relgraph_vision.cli import main

    data = _Scenes(counts=(2,))
    import relgraph_vision.datasets
    import relgraph_vision.io

    monkeypatch.setattr(relgraph_vision.datasets, "VMRD", lambda root, split: data)
    monkeypatch.setattr(relgraph_vision.io, "load_model", lambda path, device: _Oracle(data))
    out = tmp_path / "r.json"
    argv = ["eval", "--data", str(tmp_path), "--json", str(out), "--no-progress"]
    assert main([*argv, "--protocol", "vmrn"]) == 0
    assert json.loads(out.read_text())["protocol"] == "vmrn"
    assert "(protocol vmrn)" in capsys.readouterr().out
    assert main([*argv, "--protocol", "voc"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "'voc'" in err


def test_json_writes_nan_as_null(tmp_path, monkeypatch):
    """A NaN AP-G (protocol vmrn, a class without positives) is written as JSON null."""
    from relgraph_vision.reporting import jsonable

    text = json.dumps(jsonable({"AP_G": {"pen": float("nan"), "cup": 1.0}, "mAP_G": 1.0}))
    assert json.loads(text) == {"AP_G": {"pen": None, "cup": 1.0}, "mAP_G": 1.0}
    assert "NaN" not in text
