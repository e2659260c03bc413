"""Per-image latency of the ONNX export under onnxruntime against the torch network, 1 and 2 threads.

Run: ``python benchmarks/bench_onnx.py [--model PATH] [--onnx PATH] [--images 4] [--repeats 5]
[--world physics|flat] [--sensor rgb|rgbd] [--paper-head]``. Exports ``--model`` (default: the
shipped model, mask branch and pair network included; ``--paper-head``: its paper-head network,
``export.paper_head_network``, as measured before the export covered the pair network) for
320 x 320 images unless ``--onnx`` names an export, renders held-out scenes at 320 px (physics
seed 104 with the simulated camera's noisy depth, or flat seed 7), and times ``detect`` and
``relate`` (on ``detect``'s boxes) both ways, interleaved (torch, onnxruntime, torch, ...) so
load drift hits both alike; with ``--sensor rgbd`` (the physics world's default) both take the
depth image. Each figure is the median over images of the best of ``--repeats`` runs. Also
prints the largest box and relation-probability differences. Prints a Markdown table for
docs/performance.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np
import torch

from relgraph_vision import detect, export_onnx, load_model, load_onnx, relate
from relgraph_vision.export import paper_head_network


def _images(world: str, count: int) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """(image, depth in metres) of ``count`` held-out scenes; depth None in the flat world."""
    if world == "physics":
        from relgraph_vision.sim.physics import dataset_world

        views = []
        for i in range(count):
            with dataset_world(104, i, 320) as scene:
                seen = scene.observe_rgbd()
                views.append((seen.rgb, seen.depth))
        return views
    from relgraph_vision.sim.flat import FlatWorld

    return [(FlatWorld(7, i).observe(), None) for i in range(count)]


def _ms(fn) -> float:
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) * 1000.0


def _given(scene) -> dict:
    objects = scene.objects
    return {
        "boxes": [o.bbox for o in objects],
        "labels": [o.label for o in objects],
        "scores": [o.score for o in objects],
        "ids": list(scene.ids),
    }


def bench(model, onnx_path: Path, images, threads: int, repeats: int) -> dict[str, float]:
    """Median ms per image of each path at ``threads``, and the largest differences seen."""
    torch.set_num_threads(threads)
    session = load_onnx(onnx_path, threads=threads)
    rows: dict[str, list[float]] = {k: [] for k in ("torch", "onnx", "torch_rel", "onnx_rel")}
    box_diff = prob_diff = 0.0
    for image, depth in images:
        with torch.inference_mode():
            expected = detect(image, model, depth=depth)  # warm-up, and the reference
        got = detect(image, session, depth=depth)
        given = _given(expected)
        if got.ids == expected.ids:
            boxes_a = np.array([o.bbox for o in expected.objects]).reshape(-1, 4)
            boxes_b = np.array([o.bbox for o in got.objects]).reshape(-1, 4)
            box_diff = max(box_diff, float(np.abs(boxes_a - boxes_b).max(initial=0.0)))
            prob_diff = max(prob_diff, float(np.abs(expected.to_matrix() - got.to_matrix()).max()))
        else:
            box_diff = prob_diff = float("inf")  # different objects: no parity
        paths = {
            "torch": partial(detect, image, model, depth=depth),
            "onnx": partial(detect, image, session, depth=depth),
            "torch_rel": partial(relate, image, model=model, depth=depth, **given),
            "onnx_rel": partial(relate, image, model=session, depth=depth, **given),
        }
        best = dict.fromkeys(paths, float("inf"))
        for _ in range(repeats):  # interleaved: a busy spell slows every path alike
            for name, fn in paths.items():
                best[name] = min(best[name], _ms(fn))
        for name, ms in best.items():
            rows[name].append(ms)
    out = {k: statistics.median(v) for k, v in rows.items()}
    out["box_diff"], out["prob_diff"] = box_diff, prob_diff
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="model file (default: the shipped model)")
    parser.add_argument("--onnx", help="an existing export of --model (default: export one)")
    parser.add_argument("--images", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--world", choices=["physics", "flat"], default="physics")
    parser.add_argument("--sensor", choices=["rgb", "rgbd"], help="default: rgbd for physics")
    parser.add_argument(
        "--paper-head", action="store_true", help="export and time the paper-head network"
    )
    args = parser.parse_args()
    sensor = args.sensor or ("rgbd" if args.world == "physics" else "rgb")
    if sensor == "rgbd" and args.world == "flat":
        parser.error("--sensor rgbd: the flat world has no depth camera")

    model = load_model(args.model)
    if args.paper_head:
        model = paper_head_network(model)
    images = _images(args.world, args.images)
    if sensor == "rgb":
        images = [(image, None) for image, _ in images]
    with tempfile.TemporaryDirectory() as tmp:
        onnx_path = Path(args.onnx) if args.onnx else Path(tmp) / "model.onnx"
        if not args.onnx:
            start = time.perf_counter()
            export_onnx(model, onnx_path)
            print(
                f"export: {time.perf_counter() - start:.1f} s, {onnx_path.stat().st_size / 1e6:.1f} MB"
            )
        results = {t: bench(model, onnx_path, images, t, args.repeats) for t in (1, 2)}

    import onnxruntime

    print(
        f"\n{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"torch {torch.__version__}, onnxruntime {onnxruntime.__version__}; "
        f"{len(images)} {args.world} images at 320 px, sensor {sensor}"
        f"{', paper-head network' if args.paper_head else ''}, best of {args.repeats}, "
        "median over images\n"
    )
    print(
        "| threads | detect: torch ms | onnxruntime ms | ratio | relate: torch ms | onnxruntime ms | ratio |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for t, r in results.items():
        print(
            f"| {t} | {r['torch']:.1f} | {r['onnx']:.1f} | {r['onnx'] / r['torch']:.2f} "
            f"| {r['torch_rel']:.1f} | {r['onnx_rel']:.1f} | {r['onnx_rel'] / r['torch_rel']:.2f} |"
        )
    boxes = max(r["box_diff"] for r in results.values())
    probs = max(r["prob_diff"] for r in results.values())
    print(
        f"\nlargest differences, onnxruntime against torch: boxes {boxes:.2g} px, "
        f"relation probabilities {probs:.2g}"
    )


if __name__ == "__main__":
    main()
