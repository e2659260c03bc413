"""One object detected twice under two labels: duplicate pairs and the figures, per setting.

Each ``--rows`` entry ``NMS:SAME`` sets the model's class-agnostic NMS IoU
(``agnostic_nms_thresh``) and the relation head's ``same_object_iou`` (``none``: off) and
detects and scores the dataset as ``relgraph-vision eval`` does (relations of detections
scoring >= 0.5, mAP of those >= 0.05). A *duplicate pair* is two kept detections
(score >= 0.5) whose boxes have IoU > ``--pair-iou`` (0.7); *false on* counts those the
relation head calls on or under (argmax). Prints a Markdown table.

Run: ``python benchmarks/bench_duplicates.py --data DIR [--split all] [--model PATH]
[--rows none:none 0.8:none 0.7:none none:0.7] [--threads 1]``.
"""

from __future__ import annotations

import argparse
import platform

import numpy as np
import torch

from relgraph_vision.api import detect
from relgraph_vision.datasets import VMRD
from relgraph_vision.evaluate import _image
from relgraph_vision.io import load_model
from relgraph_vision.metrics import box_iou, detection_map, relation_metrics


def duplicate_pairs(scene, score_threshold: float, pair_iou: float) -> tuple[int, int]:
    """(pairs of kept detections with IoU > ``pair_iou``, how many of them are called on/under)."""
    kept = [k for k, o in enumerate(scene.objects) if o.score >= score_threshold]
    if len(kept) < 2:
        return 0, 0
    boxes = np.array([scene.objects[k].bbox for k in kept], dtype=np.float64)
    iou = np.triu(box_iou(boxes, boxes), k=1)
    i, j = np.nonzero(iou > pair_iou)
    probs = scene.to_matrix()[np.ix_(kept, kept)]
    related = probs[i, j].argmax(axis=1) != 2
    return int(len(i)), int(related.sum())


def main() -> None:
    """Parse the arguments, run every threshold, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="dataset in the VMRD layout")
    parser.add_argument("--split", default="all", choices=["test", "trainval", "all"])
    parser.add_argument("--model", default=None, help="model file (default: the shipped model)")
    parser.add_argument(
        "--rows", nargs="+", default=["none:none", "0.8:none", "0.7:none", "none:0.7"]
    )
    parser.add_argument("--pair-iou", type=float, default=0.7)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model = load_model(args.model) if args.model else load_model()
    dataset = VMRD(args.data, split=args.split)
    images = [_image(dataset, i) for i in range(len(dataset))]
    truths = [dataset.scene(i) for i in range(len(dataset))]
    print(
        f"{len(dataset)} images of {args.data} ({args.split}); {platform.machine()}, "
        f"torch {torch.__version__}, {args.threads} thread(s)\n"
    )
    print(
        "| agnostic NMS IoU | same-object IoU | duplicate pairs | false on | mAP | OR | OP | IA |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for row in args.rows:
        nms, same = (None if v == "none" else float(v) for v in row.split(":"))
        model.agnostic_nms_thresh = nms
        model.relation_head.same_object_iou = same
        preds = [detect(image, model, score_threshold=0.05) for image in images]
        counts = np.array([duplicate_pairs(p, 0.5, args.pair_iou) for p in preds]).sum(axis=0)
        rel = relation_metrics(preds, truths, score_threshold=0.5)
        det = detection_map(preds, truths)
        values = (det["mAP"], rel["OR"], rel["OP"], rel["IA"])
        figures = " | ".join(f"{100 * v:.1f}" for v in values)
        print(f"| {nms} | {same} | {counts[0]} | {counts[1]} | {figures} |", flush=True)


if __name__ == "__main__":
    main()
