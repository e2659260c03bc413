"""Throughput of ``relgraph-vision synth`` per world (flat drawings, PyBullet piles).

Run ``python benchmarks/bench_sim.py [--n N] [--size PX] [--jobs 1 2] [--phases N]``; it writes
datasets to a temporary folder and prints a Markdown table (scenes per second, CPU seconds per
scene of this process and its workers, wall time, load average). ``--phases N`` adds where one
process spends its time on N physics scenes (cProfile), as shares: they hold on a loaded
machine, where absolute times do not.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import platform
import pstats
import resource
import tempfile
import time

from relgraph_vision.sim.worlds import generate_dataset

# (row, module file, function): the stages of one physics scene, each timed with what it calls.
PHASES = (
    ("settle after each placement", "sim/physics.py", "_settle"),
    ("visibility check per placement (small render)", "sim/_pile.py", "visible_enough"),
    ("removal test (on truth)", "sim/_truth.py", "support_pairs"),
    (
        "unload tests (lift each load; datasets skip the 3-s at-rest trial)",
        "sim/_pile.py",
        "unloads_cleanly",
    ),
    ("image and truth (render, masks, grasps)", "sim/physics.py", "_ensure_truth"),
    ("depth noise", "sim/depth.py", "apply"),
    ("JPEG, XML and grasps file", "datasets/records.py", "write_record"),
    ("depth PNG", "datasets/records.py", "write_depth"),
    ("mask PNG", "datasets/records.py", "write_masks"),
)


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and of its children that have ended."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def throughput(args: argparse.Namespace) -> None:
    """Print one row per world and worker count."""
    print(
        "| world | jobs | scenes | size | wall s | scenes/s | CPU s/scene | load avg before / after |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for world in args.worlds:
        for jobs in args.jobs:
            with tempfile.TemporaryDirectory() as tmp:
                before = os.getloadavg()[0]
                cpu, start = cpu_seconds(), time.perf_counter()
                generate_dataset(world, tmp, args.n, 0, size=args.size, jobs=jobs, progress=False)
                wall, cpu = time.perf_counter() - start, cpu_seconds() - cpu
                after = os.getloadavg()[0]
            print(
                f"| {world} | {jobs} | {args.n} | {args.size} | {wall:.1f} | "
                f"{args.n / wall:.2f} | {cpu / args.n:.3f} | {before:.1f} / {after:.1f} |"
            )


def phases(n: int, size: int) -> None:
    """Print the share of one process's time that each stage of a physics scene takes."""
    profile = cProfile.Profile(time.process_time)  # CPU time: shares that hold under load
    with tempfile.TemporaryDirectory() as tmp:
        start = time.process_time()
        profile.runcall(generate_dataset, "physics", tmp, n, 0, size=size, progress=False)
        total = time.process_time() - start
    stats = pstats.Stats(profile).stats  # (file, line, name) -> (calls, ..., cumulative, ...)
    print(f"| stage ({n} physics scenes, {size} px, one process) | calls | share of time |")
    print("| --- | --- | --- |")
    timed = 0.0
    for row, path, name in PHASES:
        hits = [v for (f, _, fn), v in stats.items() if fn == name and f.endswith(path)]
        calls, cumulative = sum(v[1] for v in hits), sum(v[3] for v in hits)
        timed += cumulative
        print(f"| {row} | {calls} | {100 * cumulative / total:.1f} % |")
    print(
        f"| other (building bodies, textures, start-up) | | {100 * (total - timed) / total:.1f} % |"
    )
    print(f"| total | | {total:.1f} CPU s (with the profiler's overhead) |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=80, help="scenes per run (default 80)")
    parser.add_argument("--size", type=int, default=320, help="image side (default 320)")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2], help="worker counts")
    parser.add_argument("--worlds", nargs="+", default=["flat", "physics"], help="worlds to time")
    parser.add_argument(
        "--phases", type=int, default=0, metavar="N", help="profile N physics scenes (default 0)"
    )
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.python_version()}")
    print()
    throughput(args)
    if args.phases:
        print()
        phases(args.phases, args.size)


if __name__ == "__main__":
    main()
