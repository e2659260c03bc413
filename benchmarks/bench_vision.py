"""Speed of the vision network: full RelGraphNet against a bare torchvision FasterRCNN, and the
relation head's cost for 2 to 30 objects with and without skipping disjoint pairs.

Run: ``python benchmarks/bench_vision.py [--preset cpu] [--repeats 10] [--threads 2] [--sensor both]
[--model relgraph_vision/weights/default.pt]``.
Times are the best of ``--repeats`` runs; the ratio is the median over
consecutive (full, bare) pairs. Both detectors share backbone, RPN and box-head weights, so they return the same detections;
timings are interleaved (full, bare, full, ...) so a busy machine slows both alike. Prints
Markdown tables for docs/performance.md.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch
from torch import nn
from torchvision.models.detection import FasterRCNN

from relgraph_vision.config import ModelConfig, build_model
from relgraph_vision.io import uses_depth


class _DetectorMap(nn.Module):
    """The staged backbone cut at the detector stage, in FasterRCNN's backbone format."""

    def __init__(self, backbone, stage: str) -> None:
        super().__init__()
        self.body = backbone
        self.stage = stage
        self.out_channels = backbone.out_channels[stage]

    def forward(self, x):
        return {"0": self.body(x)[self.stage]}


def bare_faster_rcnn(model) -> FasterRCNN:
    """A torchvision FasterRCNN with the same backbone (cut at the detector map), RPN and box
    head as ``model``, weights included."""
    cfg = model.config
    stage = model.detector_stage
    backbone = type(model.backbone)(
        dict(model.backbone.stages.items()),
        model.backbone.out_channels,
        model.backbone.strides,
        (stage,),
    )
    bare = FasterRCNN(
        _DetectorMap(backbone, stage),
        num_classes=None,
        min_size=cfg.min_size,
        max_size=cfg.max_size,
        image_mean=list(cfg.image_mean),
        image_std=list(cfg.image_std),
        rpn_anchor_generator=model.rpn.anchor_generator,
        rpn_head=model.rpn.head,
        box_roi_pool=model.roi_heads.box_roi_pool,
        box_head=model.roi_heads.box_head,
        box_predictor=model.roi_heads.box_predictor,
        rpn_pre_nms_top_n_test=cfg.rpn_pre_nms_top_n_test,
        rpn_post_nms_top_n_test=cfg.rpn_post_nms_top_n_test,
        rpn_nms_thresh=cfg.rpn_nms_thresh,
        box_score_thresh=cfg.box_score_thresh,
        box_nms_thresh=cfg.box_nms_thresh,
        box_detections_per_img=cfg.box_detections_per_img,
    )
    return bare.eval()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time(fn, device: torch.device) -> float:
    _sync(device)
    start = time.perf_counter()
    fn()
    _sync(device)
    return (time.perf_counter() - start) * 1000.0


def bench_detectors(
    model,
    device: torch.device,
    repeats: int,
    image_size=(480, 640),
    image=None,
    relation_min_score: float = 0.0,
    depth=None,
) -> dict:
    """Median ms per image of the full model and the bare FasterRCNN, interleaved.

    ``image``: a float [3, H, W] image to time on (default: uniform noise of ``image_size``).
    ``relation_min_score``: passed to the full model (``detect`` passes its score threshold).
    ``depth``: a float [1, H, W] metres map the full model also gets (the rgbd sensor).
    """
    bare = bare_faster_rcnn(model).to(device)
    model = model.to(device).eval()
    torch.manual_seed(0)
    if image is None:
        image = torch.rand(3, *image_size)
    images = [image.to(device)]
    extra = {} if depth is None else {"depths": [depth.to(device)]}
    full_ms, bare_ms = [], []
    with torch.inference_mode():
        for _ in range(2):  # warm-up
            model(images, **extra)
            bare(images)
        for _ in range(repeats):
            full_ms.append(
                _time(lambda: model(images, relation_min_score=relation_min_score, **extra), device)
            )
            bare_ms.append(_time(lambda: bare(images), device))
        out = model(images, **extra)[0]
        bare_out = bare(images)[0]
    return {
        "full": min(full_ms),
        "bare": min(bare_ms),
        # Each full run is paired with the bare run right after it, so load drift cancels.
        "ratio": statistics.median(f / b for f, b in zip(full_ms, bare_ms, strict=True)),
        "objects": int(out["boxes"].shape[0]),
        "grasps": int(out["grasps"].shape[0]),
        "same_boxes": bool(torch.allclose(out["boxes"], bare_out["boxes"])),
    }


def _pile(k: int, width: int, height: int, generator: torch.Generator) -> torch.Tensor:
    """k boxes of 15-30 % of the image side scattered over it (a cluttered table)."""
    side = torch.tensor([width, height], dtype=torch.float32)
    size = (torch.rand(k, 2, generator=generator) * 0.15 + 0.15) * side
    top_left = torch.rand(k, 2, generator=generator) * (side - size)
    return torch.cat([top_left, top_left + size], dim=1)


def _pair_inputs(model, features, batch, boxes, depth: bool):
    """What a relation head that reads masks (and depth) needs besides the map; None if not."""
    if model.relation_head.pair_head is None:
        return None
    from relgraph_vision.pair_head import PairInputs, depth_planes

    sizes = [tuple(batch.shape[-2:])]
    masks = model._predicted_box_masks({"0": features[model.detector_stage]}, boxes, sizes)
    planes = None
    if depth and model.relation_head.pair_head.use_depth:
        flat = torch.full((1, *sizes[0]), 0.8, device=batch.device)
        planes = depth_planes([flat], sizes, sizes[0])
    return PairInputs(batch, masks, planes)


def bench_relations(
    model, device: torch.device, repeats: int, counts=(2, 5, 10, 20, 30), depth: bool = False
) -> list[dict]:
    """Relation-head ms for k objects, skipping disjoint pairs and not.

    A head that reads masks gets the mask branch's masks of the boxes (computed once per k,
    not timed: the full model's row counts them) and, with ``depth``, a flat depth map.
    """
    model = model.to(device).eval()
    cfg = model.config
    batch = torch.rand(1, 3, cfg.min_size, round(cfg.min_size * 4 / 3 / 32) * 32, device=device)
    head = model.relation_head
    rows = []
    with torch.inference_mode():
        features = model.backbone(batch)
        relation_map = model.relation_map(features)
        scale = relation_map.shape[-1] / batch.shape[-1]
        generator = torch.Generator().manual_seed(0)
        for k in counts:
            boxes = [_pile(k, batch.shape[-1], batch.shape[-2], generator).to(device)]
            inputs = _pair_inputs(model, features, batch, boxes, depth)
            row = {"objects": k, "pairs": k * (k - 1) // 2}
            for skip in (True, False):
                head.skip_disjoint = skip
                run = lambda boxes=boxes, inputs=inputs: head(relation_map, boxes, scale, inputs)  # noqa: E731
                run()
                row["skip" if skip else "all"] = min(_time(run, device) for _ in range(repeats))
                if skip:
                    row["touching"] = int(head.candidate_pairs(boxes[0]).shape[0])
            rows.append(row)
        head.skip_disjoint = cfg.skip_disjoint_pairs
        msfa_ms = min(_time(lambda: model.relation_map(features), device) for _ in range(repeats))
    return rows, msfa_ms


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu", help="ModelConfig preset (default cpu)")
    parser.add_argument("--min-size", type=int, default=None, help="override the preset's min_size")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (CPU)")
    parser.add_argument(
        "--device", action="append", help="cpu and/or cuda (default: cpu, plus cuda if present)"
    )
    parser.add_argument(
        "--model",
        metavar="PATH",
        help="time this trained model file (e.g. the shipped relgraph_vision/weights/default.pt) "
        "on a rendered 640x480 synthetic pile instead of the preset's random weights on noise",
    )
    parser.add_argument(
        "--sensor",
        choices=("rgb", "rgbd", "both"),
        default=None,
        help="time the full model without depth, with a depth map, or both "
        "(default: both for a model that reads depth, else rgb)",
    )
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = args.device or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    overrides = {} if args.min_size is None else {"min_size": args.min_size}
    # Grasp threshold 0: every image sends grasp_pre_nms_top_n candidates through rotated NMS,
    # as a trained network does, instead of the near-zero confidences of random weights.
    cfg = ModelConfig.preset(args.preset, grasp_score_thresh=0.0, **overrides)
    image, what = (
        None,
        f"preset {args.preset} ({cfg.backbone}, min_size {cfg.min_size}), random weights",
    )
    trained = None
    if args.model is not None:
        from relgraph_vision.datasets import render_scene
        from relgraph_vision.io import load_model

        trained = load_model(args.model)
        cfg = trained.config
        pile, truth = render_scene(0, size=(480, 640), require_under="tape")
        image = torch.from_numpy(pile).permute(2, 0, 1).float() / 255.0
        what = (
            f"model {args.model} ({cfg.backbone}, min_size {cfg.min_size}) on a synthetic pile "
            f"of {len(truth.objects)} objects"
        )
    print(
        f"{what}, "
        f"best of {args.repeats}, torch {torch.__version__}, {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} CPU threads"
    )
    for name in devices:
        device = torch.device(name)
        label = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
        torch.manual_seed(0)
        model = build_model(cfg) if trained is None else trained
        reads_depth = uses_depth(model)
        sensors = {"rgb": ["rgb"], "rgbd": ["rgbd"], "both": ["rgb", "rgbd"]}[
            args.sensor or ("both" if reads_depth else "rgb")
        ]
        h, w = (480, 640) if image is None else tuple(image.shape[-2:])
        # a table plane 0.8 m away with centimetre noise: what the rgbd path reads
        depth = 0.8 + 0.01 * torch.rand(1, h, w, generator=torch.Generator().manual_seed(1))
        print(f"\n### {label}: full model vs bare FasterRCNN, one 640x480 image\n")
        print("| model | sensor | ms / image (best) | ratio (median of paired runs) |")
        print("| --- | --- | --- | --- |")
        for sensor in sensors:
            given = depth if sensor == "rgbd" else None
            d = bench_detectors(model, device, args.repeats, image=image, depth=given)
            if sensor == sensors[0]:
                print(
                    "| torchvision FasterRCNN (same backbone, RPN, box head) | rgb "
                    f"| {d['bare']:.1f} | 1.00 |"
                )
            parts = "grasps, MSFA, relations" + (", masks" if model.mask_head is not None else "")
            print(f"| RelGraphNet (+ {parts}) | {sensor} | {d['full']:.1f} | {d['ratio']:.2f} |")
            if args.model is not None:
                # what detect(image) runs: relations only among detections scoring >= 0.5
                dd = bench_detectors(
                    model, device, args.repeats, image=image, relation_min_score=0.5, depth=given
                )
                print(
                    "| RelGraphNet as detect() runs it (relations among detections scoring "
                    f"≥ 0.5) | {sensor} | {dd['full']:.1f} | {dd['ratio']:.2f} |"
                )
        print(
            f"\n{d['objects']} detections and {d['grasps']} grasps per image; "
            f"identical boxes in both: {d['same_boxes']}"
        )
        rows, msfa_ms = bench_relations(model, device, args.repeats, depth="rgbd" in sensors)
        print(
            f"\n### {label}: relation head, {sensors[-1]} (MSFA map computed once: "
            f"{msfa_ms:.1f} ms)\n"
        )
        print("| objects | pairs | touching pairs | ms, skip disjoint | ms, all pairs |")
        print("| --- | --- | --- | --- | --- |")
        for r in rows:
            print(
                f"| {r['objects']} | {r['pairs']} | {r['touching']} | {r['skip']:.1f} | {r['all']:.1f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
