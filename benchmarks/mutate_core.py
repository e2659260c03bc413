"""Mutation testing of the core: realistic one-line bugs, each run against the tests of its module.

Each mutant is a copy of the repository's ``relgraph/`` and ``tests/`` (plus ``examples/`` and
``docs/``) in a temporary folder with one line changed; the test files named for it run there
with the deterministic ``ci`` hypothesis profile. A mutant is *caught* when those tests fail.
The working tree is never modified. Prints one row per mutant and the score::

    python benchmarks/mutate_core.py            # every mutant
    python benchmarks/mutate_core.py -k floor   # the mutants whose name contains "floor"

The score and the survivors are recorded in docs/reliability.md.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COPIED = ("relgraph", "tests", "examples", "docs", "README.md", "pyproject.toml")


@dataclass(frozen=True)
class Mutant:
    """One realistic bug: ``old`` (found exactly once in ``path``) replaced by ``new``."""

    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTANTS = (
    Mutant(
        "heuristic_order: local search takes moves that lower the value",
        "relgraph/_resolve.py",
        "later = -np.cumsum(row[i + 1 :])",
        "later = np.cumsum(row[i + 1 :])",
        ("tests/test_resolve.py",),
    ),
    Mutant(
        "best_order: a blocked item may go once any blocker is placed",
        "relgraph/_resolve.py",
        "free &= (masks[None, :] & need) == need",
        "free &= ((masks[None, :] & need) != 0) | (need == 0)",
        ("tests/test_resolve.py", "tests/test_plan.py"),
    ),
    Mutant(
        "resolve_table: a conflicting pair keeps the less likely of forward and none",
        "relgraph/_resolve.py",
        "pick = np.where(fwd_log > lr[:, NONE], forward, NONE)",
        "pick = np.where(fwd_log < lr[:, NONE], forward, NONE)",
        ("tests/test_resolve.py",),
    ),
    Mutant(
        "strong_components: single nodes of the remainder labelled as components",
        "relgraph/_resolve.py",
        "if len(members) > 1:",
        "if len(members) >= 1:",
        ("tests/test_resolve.py",),
    ),
    Mutant(
        "resolve: the exact limit off by one (15-object components solved by the DP)",
        "relgraph/_resolve.py",
        "if len(members) <= EXACT_LIMIT:",
        "if len(members) <= EXACT_LIMIT + 1:",
        ("tests/test_resolve.py", "tests/test_testing.py"),
    ),
    Mutant(
        "greedy order: highest risk first",
        "relgraph/_order.py",
        "return (zeros[x] > 0, 0.0 if zeros[x] else -round(survival[x], 10), x)",
        "return (zeros[x] > 0, 0.0 if zeros[x] else round(survival[x], 10), x)",
        ("tests/test_plan.py",),
    ),
    Mutant(
        "step risks: counted from the objects already picked",
        "relgraph/_order.py",
        "live = (position[x] < n) & (position[k] > position[x])",
        "live = (position[x] < n) & (position[k] < position[x])",
        ("tests/test_plan.py",),
    ),
    Mutant(
        "exact order: the gain of k before x read transposed",
        "relgraph/_order.py",
        "gain[lk[inner], lx[inner]] = -log_survival(res.marg_q[inner])",
        "gain[lx[inner], lk[inner]] = -log_survival(res.marg_q[inner])",
        ("tests/test_plan.py",),
    ),
    Mutant(
        "check_floor: a floor of 0 refused",
        "relgraph/_floor.py",
        "if not 0.0 <= value <= 1.0:  # also rejects NaN",
        "if not 0.0 < value <= 1.0:  # also rejects NaN",
        ("tests/test_plan.py", "tests/test_value.py"),
    ),
    Mutant(
        "floor_rank: among plans reaching the floor the safest, not the shortest",
        "relgraph/_floor.py",
        "return (0, len(choice.order), -choice.success)",
        "return (0, -choice.success, len(choice.order))",
        ("tests/test_plan.py",),
    ),
    Mutant(
        "exact floor search: the floor read as log(floor) instead of -log(floor)",
        "relgraph/_floor.py",
        "    limit = -math.log(floor)\n    meets",
        "    limit = math.log(floor)\n    meets",
        ("tests/test_plan.py",),
    ),
    Mutant(
        "greedy floor search: drops an added object that rests on a member",
        "relgraph/_floor.py",
        "continue  # x rests on a member, so the plan must pick it",
        "pass  # x rests on a member, so the plan must pick it",
        ("tests/test_plan.py", "tests/test_value.py"),
    ),
    Mutant(
        "validate_plan: blocked by what lies below instead of above",
        "relgraph/_plan.py",
        "blocking = tuple(ids[u] for u in res.above[x] if u not in picked)",
        "blocking = tuple(ids[u] for u in res.below[x] if u not in picked)",
        ("tests/test_plan.py",),
    ),
    Mutant(
        "layers: waves follow the objects above",
        "relgraph/_plan.py",
        "            for y in res.below[x]:\n                waiting[y] -= 1",
        "            for y in res.above[x]:\n                waiting[y] -= 1",
        ("tests/test_plan.py",),
    ),
    Mutant(
        "target by label: the lower success wins among equal lengths",
        "relgraph/_plan.py",
        "key = (len(c.order), -c.success, -o.score, o.id)",
        "key = (len(c.order), c.success, -o.score, o.id)",
        ("tests/test_plan.py",),
    ),
    Mutant(
        "repairs: cost with the wrong sign",
        "relgraph/_resolved.py",
        "cost=float(logs[r, ml] - logs[r, ch]),",
        "cost=float(logs[r, ch] - logs[r, ml]),",
        ("tests/test_resolve.py", "tests/test_plan.py"),
    ),
    Mutant(
        "on marginals: P(b on a) read from the wrong column",
        "relgraph/_probability.py",
        "q = np.concatenate([self.p[:, A_ON_B], self.p[:, B_ON_A]])",
        "q = np.concatenate([self.p[:, A_ON_B], self.p[:, A_ON_B]])",
        ("tests/test_probability.py", "tests/test_plan.py"),
    ),
    Mutant(
        "value of information: the sign of the gain",
        "relgraph/_value.py",
        "value += weight * (choice.success - before)",
        "value += weight * (before - choice.success)",
        ("tests/test_value.py",),
    ),
    Mutant(
        "to_dot: on and under swapped in _kind_edge",
        "relgraph/_export.py",
        '    if kind == "on":\n        return (subject, obj)\n    if kind == "under":\n'
        "        return (obj, subject)",
        '    if kind == "under":\n        return (subject, obj)\n    if kind == "on":\n'
        "        return (obj, subject)",
        ("tests/test_export.py",),
    ),
    Mutant(
        "to_pddl: blocked-by from the full graph, not its transitive reduction",
        "relgraph/_export.py",
        "blockers = {x: sorted(reduced.predecessors(x), key=ids.index) for x in ids}",
        "blockers = {x: sorted(resolved.predecessors(x), key=ids.index) for x in ids}",
        ("tests/test_export.py",),
    ),
    Mutant(
        "to_networkx: averaged probabilities of an edge in the wrong order",
        "relgraph/_export.py",
        "on=mean[0],\n            under=mean[1],",
        "on=mean[1],\n            under=mean[0],",
        ("tests/test_export.py",),
    ),
    Mutant(
        "check_output_path: extensions compared case-sensitively",
        "relgraph/guard.py",
        "if out.suffix.lower() not in allowed:",
        "if out.suffix not in allowed:",
        ("tests/test_guard.py",),
    ),
    Mutant(
        "check_output_path: an existing read-only file accepted",
        "relgraph/guard.py",
        "if out.exists() and not os.access(out, os.W_OK):",
        "if out.exists() and not os.access(out, os.R_OK):",
        ("tests/test_guard.py",),
    ),
    Mutant(
        "read_json: a UTF-8 byte-order mark refused",
        "relgraph/guard.py",
        'text = path.read_text(encoding="utf-8-sig")',
        'text = path.read_text(encoding="utf-8")',
        ("tests/test_guard.py", "tests/test_cli.py"),
    ),
    Mutant(
        "format_plan: a floor reported met whenever one was asked",
        "relgraph/_format.py",
        'met = "met" if plan.min_success_met else',
        'met = "met" if plan.min_success is not None else',
        ("tests/test_format.py", "tests/test_cli.py"),
    ),
    Mutant(
        "run_command: an unknown target exits 2",
        "relgraph/cli.py",
        "return _refuse(label, err, EXIT_TARGET)",
        "return _refuse(label, err, EXIT_USAGE)",
        ("tests/test_cli.py",),
    ),
    Mutant(
        "run_command: Ctrl-C while the parser is built escapes as a traceback",
        "relgraph/cli.py",
        "    except KeyboardInterrupt:\n        return _interrupted(prog)\n",
        "",
        ("tests/test_cli.py",),
    ),
    Mutant(
        "Scene.remove: keeps the relations of the removed objects",
        "relgraph/_scene.py",
        "if r.subject not in gone and r.object not in gone",
        "if r.subject not in gone or r.object not in gone",
        ("tests/test_scene.py", "tests/test_plan.py"),
    ),
)


def _copy_tree(into: Path) -> None:
    for name in COPIED:
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(source, into / name, ignore=shutil.ignore_patterns("__pycache__"))
        elif source.exists():
            shutil.copy2(source, into / name)


def _run_tests(where: Path, tests: tuple[str, ...], timeout: float) -> tuple[bool, float]:
    """Run ``tests`` in ``where``; return (they passed, seconds)."""
    env = {**os.environ, "PYTHONPATH": str(where), "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider"]
    command += ["--hypothesis-profile=ci", *tests]
    start = time.perf_counter()
    try:
        result = subprocess.run(
            command, cwd=where, env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return False, time.perf_counter() - start  # a mutant that hangs the tests is caught
    return result.returncode == 0, time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    """Run the mutants; print a table and the score; return 0 (1 if the baseline fails)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-k", default="", help="run only the mutants whose name has this text")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds per mutant")
    args = parser.parse_args(argv)
    chosen = [m for m in MUTANTS if args.k.lower() in m.name.lower()]
    with tempfile.TemporaryDirectory(prefix="relgraph-mutants-") as tmp:
        # Readable by all: a test runs a child as an unprivileged user that imports the copy.
        Path(tmp).chmod(0o755)
        base = Path(tmp) / "base"
        _copy_tree(base)
        every = tuple(sorted({t for m in chosen for t in m.tests}))
        passed, seconds = _run_tests(base, every, args.timeout)
        print(f"baseline: {' '.join(every)}: {'pass' if passed else 'FAIL'} ({seconds:.0f} s)")
        if not passed:
            return 1
        caught = 0
        print(f"| {'mutant':<78} | result | s |")
        print(f"|{'-' * 80}|--------|---|")
        for mutant in chosen:
            work = Path(tmp) / "mutant"
            if work.exists():
                shutil.rmtree(work)
            _copy_tree(work)
            path = work / mutant.path
            text = path.read_text()
            if text.count(mutant.old) != 1:
                raise SystemExit(f"{mutant.name}: the line to change is not in {mutant.path} once")
            path.write_text(text.replace(mutant.old, mutant.new))
            passed, seconds = _run_tests(work, mutant.tests, args.timeout)
            caught += not passed
            result = "caught" if not passed else "MISSED"
            print(f"| {mutant.name:<78} | {result} | {seconds:.0f} |", flush=True)
        print(f"score: {caught} of {len(chosen)} caught ({100.0 * caught / len(chosen):.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
