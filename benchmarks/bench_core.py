"""Benchmarks of the relgraph core against the speed goals of docs/performance.md.

Run ``python benchmarks/bench_core.py [--quick]``; it prints a Markdown table of medians.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from relgraph import Scene, plan, resolve, uncertain_pairs


def median_seconds(
    fn: Callable[[Any], object],
    repeats: int,
    setup: Callable[[], Any] = lambda: None,
    warmup: int = 1,
) -> float:
    """Median wall time of ``fn(setup())`` over ``repeats`` runs, ``setup`` not timed."""
    for _ in range(warmup):
        fn(setup())
    times = []
    for _ in range(repeats):
        arg = setup()
        start = time.perf_counter()
        fn(arg)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def paired_median_seconds(
    fns: tuple[Callable[[Any], object], Callable[[Any], object]],
    repeats: int,
    setup: Callable[[], Any] = lambda: None,
    warmup: int = 1,
) -> tuple[float, float]:
    """Medians of two functions timed alternately (a, b, a, b, ...), so both see the same load."""
    for _ in range(warmup):
        for fn in fns:
            fn(setup())
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for fn, out in zip(fns, times, strict=True):
            arg = setup()
            start = time.perf_counter()
            fn(arg)
            out.append(time.perf_counter() - start)
    return statistics.median(times[0]), statistics.median(times[1])


def hardest_target(scene: Scene) -> str:
    """The object whose plain target plan has the lowest success probability (then smallest id)."""
    return min(scene.ids, key=lambda i: (plan(scene, i).success_probability, i))


def fresh(scene: Scene) -> Callable[[], Scene]:
    """A setup that re-validates ``scene`` so no cached resolution is reused between runs."""
    data = scene.model_dump()
    return lambda: Scene.model_validate(data)


def five_object_scene() -> Scene:
    """Five objects in a stack with a record for every unordered pair (10 records)."""
    ids = [f"o{k}" for k in range(5)]
    relations = []
    for a in range(5):
        for b in range(a + 1, 5):
            p_on = 0.85 if b == a + 1 else 0.1
            relations.append(
                {
                    "subject": ids[a],
                    "object": ids[b],
                    "probs": {"on": p_on, "under": 0.05, "no_rel": 0.95 - p_on},
                }
            )
    return Scene.model_validate(
        {"objects": [{"id": i, "label": f"thing{i}"} for i in ids], "relations": relations}
    )


def dense_matrix(n: int, seed: int = 0) -> np.ndarray:
    """[n, n, 3] mirrored (on, under, no_rel) probabilities of a random layered pile, all > 0."""
    rng = np.random.default_rng(seed)
    height = rng.permutation(n)
    probs = np.empty((n, n, 3))
    raw = rng.dirichlet((1.0, 1.0, 4.0), size=(n, n))
    for i in range(n):
        for j in range(n):
            if i < j:
                p = raw[i, j]
                # make the higher object more likely on the lower one, as a detector would
                on, under = (max(p[0], p[1]), min(p[0], p[1]))
                if height[i] < height[j]:
                    on, under = under, on
                probs[i, j] = (on, under, p[2])
                probs[j, i] = (under, on, p[2])
    probs[np.arange(n), np.arange(n)] = (0.0, 0.0, 1.0)
    return probs


def sparse_piles(n: int, seed: int = 0, contradictions: int = 5) -> Scene:
    """Piles of about 4 objects, ~2 records per object, and a few 3-cycles of contradiction."""
    rng = np.random.default_rng(seed)
    ids = [f"o{k}" for k in range(n)]
    relations = []
    pile = 4
    for start in range(0, n, pile):
        members = list(range(start, min(start + pile, n)))
        for a, b in zip(members, members[1:], strict=False):
            relations.append({"subject": ids[a], "object": ids[b], "kind": "on", "confidence": 0.9})
        for a, b in zip(members, members[2:], strict=False):
            relations.append(
                {
                    "subject": ids[a],
                    "object": ids[b],
                    "probs": {"on": 0.3, "under": 0.05, "no_rel": 0.65},
                }
            )
    # cross-pile "none" records bring the count to ~2n, as a detector reporting neighbours would
    while len(relations) < 2 * n - 3 * contradictions:
        a, b = rng.integers(0, n, size=2)
        if a // pile != b // pile:
            relations.append(
                {"subject": ids[a], "object": ids[b], "kind": "no_rel", "confidence": 0.8}
            )
    # each contradiction closes a pile into a cycle: bottom on top
    for start in rng.choice(np.arange(0, n - pile, pile), size=contradictions, replace=False):
        relations.append(
            {
                "subject": ids[start + pile - 1],
                "object": ids[start],
                "kind": "on",
                "confidence": 0.7,
            }
        )
    objects = [{"id": i, "label": f"label{k % 17}"} for k, i in enumerate(ids)]
    return Scene.model_validate({"objects": objects, "relations": relations})


def unsure_piles(n: int, seed: int = 0) -> Scene:
    """Piles of 4 (P(on) = 0.99 between neighbours) and, for half the objects, one weak "maybe
    on" record from an object of another pile (P(on) 0.05–0.3, most likely none): the case a
    success floor is for."""
    rng = np.random.default_rng(seed)
    ids = [f"u{k}" for k in range(n)]
    pile = 4
    relations = []
    for start in range(0, n, pile):
        members = list(range(start, min(start + pile, n)))
        for a, b in zip(members, members[1:], strict=False):
            relations.append(
                {
                    "subject": ids[a],
                    "object": ids[b],
                    "probs": {"on": 0.99, "under": 0.0, "no_rel": 0.01},
                }
            )
    for b in rng.choice(n, size=n // 2, replace=False).tolist():
        a = int(rng.integers(0, n))
        while a // pile == b // pile:
            a = int(rng.integers(0, n))
        p_on = float(rng.uniform(0.05, 0.3))
        relations.append(
            {
                "subject": ids[a],
                "object": ids[b],
                "probs": {"on": p_on, "under": 0.0, "no_rel": 1 - p_on},
            }
        )
    objects = [{"id": i, "label": f"label{k % 17}"} for k, i in enumerate(ids)]
    return Scene.model_validate({"objects": objects, "relations": relations})


def cyclic_component(n: int, seed: int = 0) -> Scene:
    """n objects whose most likely states form one strongly connected component (a big cycle)."""
    rng = np.random.default_rng(seed)
    probs = np.zeros((n, n, 3))
    probs[..., 2] = 1.0
    for i in range(n):
        for j in range(i + 1, n):
            p = rng.uniform(0.55, 0.9)
            # i on j for j = i + 1 and the wrap-around n-1 on 0, otherwise a random direction
            forward = j == i + 1 or rng.random() < 0.5
            if (i, j) == (0, n - 1):
                forward = False
            probs[i, j] = (p, 1 - p, 0.0) if forward else (1 - p, p, 0.0)
            probs[j, i] = probs[i, j][[1, 0, 2]]
    return Scene.from_matrix([f"c{k}" for k in range(n)], probs)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks and print the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args(argv)
    r = 3 if args.quick else 1

    rows: list[tuple[str, str, str, str]] = []

    scene5 = five_object_scene()
    t = median_seconds(plan, repeats=max(50, 500 // r), setup=fresh(scene5), warmup=20)
    rows.append(
        ("5 objects, all 10 pairs: `plan`", f"{t * 1e3:.3f} ms", "≤ 0.5 ms", _ok(t <= 5e-4))
    )

    labels30 = [f"obj{k}" for k in range(30)]
    probs30 = dense_matrix(30)
    t = median_seconds(
        lambda _: plan(Scene.from_matrix(labels30, probs30)), repeats=max(10, 100 // r), warmup=3
    )
    rows.append(
        (
            "30 objects dense (870 ordered pairs): `from_matrix` + `plan`",
            f"{t * 1e3:.2f} ms",
            "≤ 5 ms",
            _ok(t <= 5e-3),
        )
    )

    for n, goal in ((1000, None), (10000, 1.0)):
        scene = sparse_piles(n, contradictions=5 if n == 1000 else 20)
        result = plan(scene)
        resolved = nx.DiGraph()
        resolved.add_nodes_from(scene.ids)
        resolved.add_edges_from(result.on_edges)
        repeats = max(3, (15 if n == 1000 else 5) // r)
        t_plan = median_seconds(plan, repeats=repeats, setup=fresh(scene))
        t_topo = median_seconds(
            lambda _, g=resolved: list(nx.topological_sort(g)), repeats=repeats * 5
        )
        name = f"{n:,} objects sparse piles ({len(scene.relations):,} records, {len(result.repairs)} repairs): `plan`"
        if goal is None:
            ratio = t_plan / t_topo
            rows.append(
                (
                    name,
                    f"{t_plan * 1e3:.1f} ms = {ratio:.1f}× topological_sort ({t_topo * 1e3:.2f} ms)",
                    "≤ 25×",
                    _ok(ratio <= 25),
                )
            )
        else:
            rows.append((name, f"{t_plan * 1e3:.0f} ms", "≤ 1 s", _ok(t_plan <= goal)))

    scene14 = cyclic_component(14)
    t = median_seconds(resolve, repeats=max(3, 7 // r), setup=fresh(scene14))
    exact = plan(scene14).exact
    rows.append(
        (
            f"14-object fully cyclic component: exact `resolve` (exact={exact})",
            f"{t * 1e3:.0f} ms",
            "≤ 1 s",
            _ok(t <= 1.0 and exact),
        )
    )

    floor_rows = _floor_rows(scene5, labels30, probs30, sparse_piles(1000, contradictions=5), r)
    existence_rows = _existence_rows(labels30, probs30, r)

    print(
        f"{time.strftime('%Y-%m-%d')}: Python {platform.python_version()}, {_cpu_name()}, "
        f"{os.cpu_count()} CPUs, numpy {np.__version__}, networkx {nx.__version__}"
    )
    print()
    print("| benchmark | median | goal | met |")
    print("|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print()
    print(
        "Success floor: `plan(scene, target)` (today) and `plan(scene, target, "
        "min_success=0.95)` timed alternately; target = the object whose plain plan is least safe."
    )
    print()
    print("| scene | target plan: today → floor 0.95 | today | floor 0.95 | ratio | goal |")
    print("|---|---|---|---|---|---|")
    for row in floor_rows:
        print("| " + " | ".join(row) + " |")
    print()
    print(
        'Existence: `plan(...)` (existence=None) and `plan(..., existence="score")` timed '
        "alternately on the 30-object dense scene, scores drawn in [0.05, 1] (seed 0)."
    )
    print()
    print('| 30 objects dense: `from_matrix` + | None | "score" | ratio | goal |')
    print("|---|---|---|---|---|")
    for row in existence_rows:
        print("| " + " | ".join(row) + " |")
    return 0


def existence_scores(n: int, seed: int = 0) -> np.ndarray:
    """Detector-like scores in [0.05, 1] for ``existence="score"``."""
    return np.random.default_rng(seed).uniform(0.05, 1.0, size=n)


def _existence_rows(labels30: list[str], probs30: np.ndarray, r: int) -> list[tuple[str, ...]]:
    """Rows of the existence table: the same call with existence None and "score", same run."""
    scores = existence_scores(len(labels30))

    def make() -> Scene:
        return Scene.from_matrix(labels30, probs30, scores=scores)

    target = hardest_target(make())
    cases = [
        ("`plan` (clear the scene)", {}),
        (f"`plan` target {target!r}", {"target": target}),
        (f"`plan` target {target!r}, `min_success=0.95`", {"target": target, "min_success": 0.95}),
    ]
    out = []
    for name, kwargs in cases:
        t_none, t_score = paired_median_seconds(
            (
                lambda _, kw=kwargs: plan(make(), **kw),
                lambda _, kw=kwargs: plan(make(), **kw, existence="score"),
            ),
            repeats=max(10, 100 // r),
            warmup=3,
        )
        ratio = t_score / t_none
        out.append(
            (
                name,
                f"{t_none * 1e3:.2f} ms",
                f"{t_score * 1e3:.2f} ms",
                f"{ratio:.2f}×",
                f"≤ 2×: {_ok(ratio <= 2.0)}",
            )
        )
    return out


def _floor_rows(
    scene5: Scene, labels30: list[str], probs30: np.ndarray, scene1k: Scene, r: int
) -> list[tuple[str, ...]]:
    """Rows of the success-floor table: today's target plan beside the floor plan, same run."""
    out = []
    scene30 = Scene.from_matrix(labels30, probs30)
    cases: list[tuple[str, Scene, Callable[[], Any], Callable[[Any], Scene], int, str]] = [
        ("5 objects, all 10 pairs: `plan`", scene5, fresh(scene5), lambda s: s, 500, "—"),
        (
            "30 objects dense: `from_matrix` + `plan`",
            scene30,
            lambda: None,
            lambda _: Scene.from_matrix(labels30, probs30),
            100,
            "≤ 2×",
        ),
        ("1,000 objects sparse piles: `plan`", scene1k, fresh(scene1k), lambda s: s, 15, "—"),
    ]
    unsure = unsure_piles(1000)
    cases.append(
        ("1,000 objects unsure piles: `plan`", unsure, fresh(unsure), lambda s: s, 15, "—")
    )
    for name, scene, setup, make, repeats, goal in cases:
        target = hardest_target(scene) if scene is not unsure else _hardest_met(scene)
        plain = plan(scene, target)
        floored = plan(scene, target, min_success=0.95)
        t_today, t_floor = paired_median_seconds(
            (
                lambda arg, t=target, mk=make: plan(mk(arg), t),
                lambda arg, t=target, mk=make: plan(mk(arg), t, min_success=0.95),
            ),
            repeats=max(3, repeats // r),
            setup=setup,
            warmup=3,
        )
        ratio = t_floor / t_today
        summary = (
            f"{target!r}: {len(plain.steps)} steps, {plain.success_probability:.3g} → "
            f"{len(floored.steps)} steps (+{len(floored.added)}), "
            f"{floored.success_probability:.3g}, met={floored.min_success_met}, "
            f"exact={floored.exact}"
        )
        verdict = "" if goal == "—" else f" ({_ok(ratio <= 2.0)})"
        out.append(
            (
                name,
                summary,
                f"{t_today * 1e3:.3f} ms",
                f"{t_floor * 1e3:.3f} ms",
                f"{ratio:.2f}×",
                goal + verdict,
            )
        )
    target = hardest_target(scene5)
    t_pairs = median_seconds(
        lambda s, t=target: uncertain_pairs(s, t, min_success=0.95),
        repeats=max(3, 30 // r),
        setup=fresh(scene5),
    )
    out.append(
        (
            "5 objects: `uncertain_pairs(..., min_success=0.95)` (10 pairs)",
            f"{target!r}",
            "—",
            f"{t_pairs * 1e3:.2f} ms",
            "—",
            "—",
        )
    )
    return out


def _hardest_met(scene: Scene) -> str:
    """The object whose plain plan is least safe among those whose 0.95 floor plan is met."""
    met = [i for i in scene.ids if plan(scene, i, min_success=0.95).min_success_met]
    return min(met, key=lambda i: (plan(scene, i).success_probability, i))


def _cpu_name() -> str:
    """The CPU model from /proc/cpuinfo where there is one."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _ok(flag: bool) -> str:
    return "yes" if flag else "**no**"


if __name__ == "__main__":
    sys.exit(main())
