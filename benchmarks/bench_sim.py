"""Throughput of ``relgraph-vision synth`` per world (flat drawings, PyBullet piles).

Run ``python benchmarks/bench_sim.py [--n N] [--size PX] [--jobs 1 2]``; it writes datasets to a
temporary folder and prints a Markdown table (scenes per second, wall time, load average).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

from relgraph_vision.datasets import generate_synthetic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=80, help="scenes per run (default 80)")
    parser.add_argument("--size", type=int, default=320, help="image side (default 320)")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2], help="worker counts")
    parser.add_argument("--worlds", nargs="+", default=["flat", "physics"], help="worlds to time")
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.python_version()}")
    print()
    print("| world | jobs | scenes | size | wall s | scenes/s | load avg (1 min) before / after |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for world in args.worlds:
        for jobs in args.jobs:
            with tempfile.TemporaryDirectory() as tmp:
                before = os.getloadavg()[0]
                start = time.perf_counter()
                generate_synthetic(
                    tmp, args.n, 0, size=args.size, jobs=jobs, progress=False, world=world
                )
                wall = time.perf_counter() - start
                after = os.getloadavg()[0]
            print(
                f"| {world} | {jobs} | {args.n} | {args.size} | {wall:.1f} | "
                f"{args.n / wall:.2f} | {before:.1f} / {after:.1f} |"
            )


if __name__ == "__main__":
    main()
