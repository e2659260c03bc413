"""The four task policies side by side: success, collapses, failed grasps, picks, ms per decision.

Run: ``python benchmarks/bench_task.py --world flat|physics [--episodes 100] [--seed 0]
[--model PATH] [--threads 1] [--json OUT] [--strip PNG --strip-policy closed --strip-episode I]``.
Every policy runs on the same piles (episode ``i`` is pile ``(seed, i)``); the network is loaded
once. Prints a Markdown table for docs/sim.md and docs/performance.md, with the machine.
``--strip`` draws episode ``--strip-episode`` of ``--strip-policy`` step by step as a PNG.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import torch

from relgraph_vision.images import write_rgb
from relgraph_vision.io import load_model
from relgraph_vision.sim import POLICIES, SENSORS, episode_strip, run_episode, run_episodes
from relgraph_vision.sim.episodes import episode_target, world_factory


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", choices=("flat", "physics"), default="flat")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=320)
    parser.add_argument("--model", default=None, help="model file (default: the shipped one)")
    parser.add_argument("--policies", nargs="+", choices=POLICIES, default=list(POLICIES))
    parser.add_argument("--sensor", choices=SENSORS, help="rgb or rgbd (default: the world's)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--json", type=Path, help="write every summary here (a list)")
    parser.add_argument("--strip", type=Path, help="write one episode's picture strip here")
    parser.add_argument("--strip-policy", choices=POLICIES, default="closed")
    parser.add_argument("--strip-episode", type=int, default=0)
    parser.add_argument("--strip-height", type=int, default=180)
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    model = load_model(args.model)
    summaries = []
    for policy in args.policies:
        summary = run_episodes(
            args.world,
            policy,
            args.episodes,
            args.seed,
            model=model,
            size=args.size,
            progress=sys.stderr.isatty(),
            sensor=args.sensor,
        )
        summaries.append(summary)
        print(f"{policy}: done", file=sys.stderr)

    print(
        f"\n{args.world} world, {args.episodes} episodes, seed {args.seed}, {args.size} px, "
        f"model {args.model or 'shipped default'}; {platform.machine()}, "
        f"{os.cpu_count()} CPUs, torch {torch.__version__}, {args.threads} thread(s)\n"
    )
    print(
        "| policy | success | collapse | failed grasps | picks | oracle picks | looks "
        "| moved (cm) | ms / decision "
        "| outcomes (target / collapse / 2 failed grasps / pick limit / gave up) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for s in summaries:
        outcomes = " / ".join(str(v) for v in s["outcomes"].values())
        print(
            f"| {s['policy']} | {s['success_rate']:.0%} | {s['collapse_rate']:.0%} "
            f"| {s['failed_grasp_rate']:.1%} | {s['mean_picks']:.2f} | {s['mean_picks_oracle']:.2f} "
            f"| {s['mean_looks']:.2f} | {s['mean_displacement_cm']:.1f} "
            f"| {s['ms_per_decision']:.1f} | {outcomes} |"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(summaries, indent=2) + "\n")

    if args.strip is not None:
        _, make_world = world_factory(args.world)
        i = args.strip_episode
        label = episode_target(args.seed, i)
        world = make_world(args.seed, i, mode="stack", under=label, size=args.size)
        try:
            episode = run_episode(world, args.strip_policy, target=label, model=model, frames=True)
        finally:
            if hasattr(world, "close"):
                world.close()
        write_rgb(args.strip, episode_strip(episode, height=args.strip_height), str(args.strip))
        print(
            f"\nwrote {args.strip}: {args.strip_policy}, episode {i} ({label}), "
            f"{episode.outcome}, {episode.picks} picks",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
