"""What the model-file integrity checks cost when loading the shipped default model.

Times ``load_model()`` and its two checks (the zip CRC-32 pass and the non-finite scan) on
``relgraph_vision/weights/default.pt``; prints a table of medians. Run:
``python benchmarks/bench_model_load.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from relgraph_vision import io


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(1000.0 * (time.perf_counter() - start))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    path = io.DEFAULT_MODEL_PATH
    io.load_model()  # warm up: imports, first-touch of the file
    state = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
    rows = [
        ("zip CRC-32 pass (check_crc)", _median_ms(lambda: io.check_crc(path), args.repeats)),
        (
            "non-finite scan (_check_finite)",
            _median_ms(lambda: io._check_finite(path, state), args.repeats),
        ),
        (
            "torch.load alone",
            _median_ms(
                lambda: torch.load(path, map_location="cpu", weights_only=True), args.repeats
            ),
        ),
        ("load_model() in all", _median_ms(io.load_model, args.repeats)),
    ]
    size = path.stat().st_size / 1e6
    print(
        f"{path.name}: {size:.1f} MB, {len(state)} tensors; median of {args.repeats}, "
        f"{torch.get_num_threads()} torch threads"
    )
    print(f"{'step':<34} {'ms':>8}")
    for name, ms in rows:
        print(f"{name:<34} {ms:8.1f}")


if __name__ == "__main__":
    main()
