"""The end-to-end demo: a closed-loop task episode in the physics world, step by step, with pictures.

A pile is built with the target under at least one object; before every pick the robot looks,
detects with the shipped model, plans to the detected target and picks the plan's first step in
the world, which reports what moved. ``relgraph-vision demo`` is the README's main job;
:func:`demo` is the same from Python. The episode is :func:`relgraph_vision.sim.run_episode`
(the loop ``relgraph-vision task`` measures), kept with its frames for the printout and pictures.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import relgraph

__all__ = ["DEMO_FILES", "DemoResult", "check_output_folder", "demo", "demo_report"]

#: Height in pixels of the strip's and the animation's pictures (captions come below).
PANEL_HEIGHT = 240
#: How long each frame of the animation shows, and the last one (milliseconds).
GIF_FRAME_MS, GIF_LAST_MS = 1600, 3200


@dataclass(frozen=True)
class DemoResult:
    """What :func:`demo` produced.

    Attributes
    ----------
    world : str
        ``"physics"``, ``"flat"``, or the name of a world constructor passed in.
    policy : str
        The policy that picked (``"closed"`` by default).
    seed : int
        Seed of the pile (it is episode 0 of ``relgraph-vision task --seed S --target LABEL``).
    truth : relgraph.Scene
        The pile at the start, as the world knows it (truth ids, true relations).
    truth_plan : relgraph.Plan
        The oracle's plan at the start: the plan to the target on the true pile.
    episode : relgraph_vision.sim.Episode
        The episode, with its frames (image, decision, pick result per step; the pile at the end).
    files : dict of str to pathlib.Path
        ``"strip"`` (PNG) and, when Pillow is installed, ``"gif"`` (animated GIF).
    seconds : float
        Wall time of the episode (looks, detections, plans and picks; model loading and
        building the pile excluded).
    """

    world: str
    policy: str
    seed: int
    truth: relgraph.Scene
    truth_plan: relgraph.Plan
    episode: Any
    files: dict[str, Path]
    seconds: float

    @property
    def image(self) -> np.ndarray:
        """The first image the robot saw (uint8 RGB)."""
        return self.episode.frames[0][0]


def _check_target(target: str) -> None:
    from relgraph_vision.datasets import SYNTHETIC_CLASSES

    if target not in SYNTHETIC_CLASSES:
        raise ValueError(
            f"target {target!r} is not drawn by the synthetic generator; "
            f"choose one of {', '.join(sorted(SYNTHETIC_CLASSES))}"
        )


#: The files a demo writes in its folder.
DEMO_FILES = ("episode.png", "episode.gif")


def check_output_folder(
    out: str | Path, option: str = "out", *, gif: bool = True, replace: bool = False
) -> Path:
    """The output folder ``out``, refused before any work if it cannot hold the pictures.

    Both pictures are checked (the GIF too when ``gif``), and pictures of an earlier demo
    already there are replaced only with ``replace`` (``demo --force``).

    Raises
    ------
    NotADirectoryError
        If ``out`` exists and is not a folder; the message starts with ``option``.
    FileExistsError
        If ``out`` already holds ``episode.png`` or ``episode.gif`` and ``replace`` is False.
    relgraph.guard.InputError
        If ``out`` is empty or a picture could not be written there.

    Examples
    --------
    >>> check_output_folder("demo-out").name
    'demo-out'
    """
    from relgraph.guard import InputError, check_output_path
    from relgraph_vision.outputs import refuse_existing

    if not str(out):  # Path("") is the current folder: never written by accident
        raise InputError(f"{option}: empty path")
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"{option} {folder}: exists and is not a folder")
    names = DEMO_FILES if gif else DEMO_FILES[:1]
    for name in names:
        check_output_path(folder / name, option, (Path(name).suffix,), create_parents=True)
    if not replace:
        refuse_existing(
            folder,
            names,
            what="a demo's pictures",
            hint=f"pass --force to replace them, or choose another {option}",
        )
    return folder


def _write_gif(path: Path, panels: list[np.ndarray]) -> bool:
    """Write ``panels`` as a looping animated GIF; False (nothing written) without Pillow."""
    try:
        from PIL import Image
    except ImportError:
        return False
    from relgraph.guard import atomic_file

    frames = [Image.fromarray(p) for p in panels]
    durations = [GIF_FRAME_MS] * (len(frames) - 1) + [GIF_LAST_MS]
    with atomic_file(path) as handle:  # whole or not at all
        frames[0].save(
            handle,
            format="GIF",
            save_all=True,
            append_images=frames[1:],
            duration=durations,
            loop=0,
            optimize=False,
        )
    return True


def demo(
    *,
    target: str = "tape",
    seed: int = 0,
    out: str | Path = "demo-out",
    model: Any = None,
    world: str | Callable[..., Any] = "physics",
    policy: str = "closed",
    min_success: float | None = None,
    score_threshold: float | None = None,
    size: int = 320,
    gif: bool = True,
    sensor: str | None = None,
    replace: bool = False,
) -> DemoResult:
    """Build a pile with ``target`` under other objects and run one episode of ``policy`` on it.

    The pile is ``world(seed, 0, mode="stack", under=target, size=size)``, the same as episode
    0 of ``relgraph-vision task --world W --seed S --target LABEL``; the episode is
    :func:`relgraph_vision.sim.run_episode` with its frames kept. Whatever happens (the target
    out safely, a collapse, failed grasps, the target never detected) is the result: the
    outcome is in ``result.episode.outcome`` and :func:`demo_report` states it.

    Parameters
    ----------
    target : str
        A class the synthetic generator draws (e.g. ``"tape"``); it lies under at least one
        other object at the start.
    seed : int
        Seed of the pile (non-negative).
    out : str or pathlib.Path
        Folder for ``episode.png`` (the picture strip) and ``episode.gif`` (created).
    model : torch.nn.Module, optional
        A RelGraphNet; default the shipped model (:func:`relgraph_vision.load_model`). Not
        loaded for the ``oracle`` policy.
    world : {"physics", "flat"} or callable
        The world, by name or as a constructor with PhysicsWorld's signature.
    policy : str
        One of :data:`relgraph_vision.sim.POLICIES`; ``closed`` looks and re-plans before
        every pick; ``careful`` also plans with the unsure detections and takes closer looks
        (:class:`relgraph_vision.sim.CarefulPolicy`).
    min_success : float, optional
        The success floor passed to ``relgraph.plan`` (by the policy and the oracle's plan).
    score_threshold : float, optional
        Minimum detection score; None: the policy's default (0.5; 0.05 for ``careful``).
    size : int
        Camera image side in pixels (320, as the measured episodes of ``docs/sim.md``).
    gif : bool
        Also write the animated GIF (needs Pillow; skipped without it).
    sensor : {"rgb", "rgbd"}, optional
        What the policy looks with; default ``rgbd`` in the physics world, ``rgb`` in the flat
        one (no depth camera). The depth reaches ``detect`` only for a model that reads it.
    replace : bool, default False
        Replace the pictures of an earlier demo in ``out``; otherwise they are refused
        (:func:`check_output_folder`) before any work.

    Returns
    -------
    DemoResult

    Raises
    ------
    ValueError
        A bad argument: a target the generator never draws, a negative seed, an unknown
        policy or world, a success floor outside [0, 1] (the message names it).
    NotADirectoryError
        If ``out`` exists and is not a folder.
    FileExistsError
        If ``out`` already holds a demo's pictures and ``replace`` is False.
    ImportError
        The physics world without PyBullet (the ``sim`` extra); ``world="flat"`` needs none.

    Examples
    --------
    >>> import tempfile
    >>> result = demo(world="flat", policy="oracle", size=96, out=tempfile.mkdtemp(), gif=False)
    >>> result.episode.outcome, result.episode.success, sorted(result.files)
    ('target', True, ['strip'])
    """
    from relgraph_vision.images import write_rgb
    from relgraph_vision.sim.episodes import (
        POLICIES,
        check_min_success,
        check_sensor,
        default_sensor,
        make_policy,
        run_episode,
        world_factory,
    )
    from relgraph_vision.sim.strip import episode_panels, episode_strip

    _check_target(target)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer; got {seed!r}")
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; policies are {', '.join(POLICIES)}")
    check_min_success(min_success)
    check_sensor(sensor)
    out = check_output_folder(out, gif=gif, replace=replace)
    world_name, make_world = world_factory(world)
    if sensor == "rgbd" and default_sensor(make_world) == "rgb":
        raise ValueError(f"sensor='rgbd': the {world_name} world has no depth camera; use 'rgb'")
    if policy != "oracle" and model is None:
        from relgraph_vision.io import load_model

        model = load_model()
    chosen = make_policy(
        policy,
        model=model,
        min_success=min_success,
        score_threshold=score_threshold,
        sensor=sensor,
    )

    pile = make_world(int(seed), 0, mode="stack", under=target, size=size)
    try:
        truth = pile.truth()
        goal = next(o for o in truth.objects if o.label == target)
        truth_plan = relgraph.plan(truth, target=goal.id, min_success=min_success)
        start = time.perf_counter()
        episode = run_episode(pile, chosen, target=target, frames=True)
        seconds = time.perf_counter() - start
    finally:
        close = getattr(pile, "close", None)
        if callable(close):
            close()

    out.mkdir(parents=True, exist_ok=True)
    files = {"strip": out / "episode.png"}
    write_rgb(files["strip"], episode_strip(episode, height=PANEL_HEIGHT), str(files["strip"]))
    if gif and _write_gif(out / "episode.gif", episode_panels(episode, height=PANEL_HEIGHT)):
        files["gif"] = out / "episode.gif"
    return DemoResult(world_name, policy, int(seed), truth, truth_plan, episode, files, seconds)


# -- the printout ------------------------------------------------------------------------------
def _order(plan: relgraph.Plan) -> str:
    """The plan's steps on one line, in the core's words (``relgraph.format_plan``)."""
    return relgraph.format_plan(plan, digits=2, oneline=True, summary=False, repairs=False)


def _floor(plan: relgraph.Plan) -> str:
    if plan.min_success is None:
        return ""
    return f"; floor {plan.min_success:.2f} {'met' if plan.min_success_met else 'NOT met'}"


def _names(labels: dict[str, str], ids: Any) -> str:
    return ", ".join(f"{labels.get(i, '?')} #{i}" for i in ids)


def _moved(labels: dict[str, str], step: dict[str, Any], result: Any) -> str:
    """What a pick did to the rest of the pile, from its PickResult."""
    moved = dict(getattr(result, "moved", {}) or {})

    def amount(i: str) -> str:
        if i not in moved:
            return f"{labels.get(i, '?')} #{i}"
        metres, degrees = moved[i]
        return f"{labels.get(i, '?')} #{i} {metres * 100:.1f} cm, {degrees:.0f}°"

    if step["disturbed"]:
        return "MOVED: " + ", ".join(amount(i) for i in step["disturbed"])
    text = "nothing else moved"
    if moved:
        most = max(moved, key=lambda i: moved[i])
        metres, degrees = moved[most]
        text += f" (most: {labels.get(most, '?')} #{most} {metres * 1000:.1f} mm, {degrees:.1f}°)"
    return text


def _seen(scene: relgraph.Scene) -> str:
    if not scene.objects:
        return "nothing"
    return ", ".join(f"{o.label} {o.score:.2f}" for o in scene.objects)


def _outcome(result: DemoResult, labels: dict[str, str], never_seen: bool) -> str:
    from relgraph_vision.sim import DISTURB_DEGREES, DISTURB_METRES

    episode = result.episode
    target = episode.target
    if episode.success:
        return (
            f"outcome: target retrieved safely: the {target} came out at pick {episode.picks} "
            f"and nothing else moved more than {DISTURB_METRES * 100:.0f} cm or "
            f"{DISTURB_DEGREES:.0f}°"
        )
    if episode.outcome == "collapse":
        last = episode.steps[-1]
        what = last["picked_label"] or last["label"]
        fate = (
            f"the {target} came out with it"
            if last["picked"] == episode.target_id
            else f"the {target} was not retrieved"
        )
        return (
            f"outcome: COLLAPSE at pick {episode.picks}: taking the {what} moved "
            f"{_names(labels, last['disturbed'])}; {fate}"
        )
    unseen = f" (the {target} was never detected)" if never_seen else ""
    if episode.outcome == "failed_grasps":
        return (
            f"outcome: failed grasps: 2 grasps in a row found no object; the {target} is "
            f"still in the pile{unseen}"
        )
    if episode.outcome == "pick_limit":
        return (
            f"outcome: pick limit: {episode.picks} picks (2 x {episode.objects} objects) and "
            f"the {target} is still in the pile{unseen}"
        )
    if never_seen:
        return (
            f"outcome: target never detected: the {target} was not seen at any look, and at "
            f"the end nothing was left to pick"
        )
    note = episode.frames[-2][1].note if len(episode.frames) > 1 else "nothing to pick"
    return f"outcome: gave up ({note}); the {target} is still in the pile"


def demo_report(result: DemoResult) -> list[str]:
    """The demo's printout as lines: the pile, each step (detections, plan with risks, the pick
    and what moved), the outcome, and the oracle's plan for comparison.

    Examples
    --------
    >>> import tempfile
    >>> result = demo(world="flat", policy="oracle", size=96, out=tempfile.mkdtemp(), gif=False)
    >>> [line for line in demo_report(result) if line.startswith("outcome")]  # doctest: +ELLIPSIS
    ['outcome: target retrieved safely: the tape came out at pick ... and nothing else moved ...']
    """
    episode = result.episode
    truth = result.truth
    labels = {o.id: o.label for o in truth.objects}
    target = episode.target
    p_on = truth.to_matrix()[:, truth.ids.index(episode.target_id), 0]
    covers = [truth.ids[k] for k in np.flatnonzero(p_on > 0.5)]
    lines = [
        f"{result.world} pile, seed {result.seed}: {len(truth.objects)} objects "
        f"({', '.join(o.label for o in truth.objects)}); the {target} lies under "
        + (", ".join(f"the {_names(labels, [i])}" for i in covers) or "nothing"),
        f"policy {result.policy}: "
        + (
            "plans on the true pile before every pick"
            if result.policy == "oracle"
            else "look, detect, plan, pick"
            + (
                " the plan's first step, and again"
                if result.policy == "closed"
                else " (closer looks when unsure), and again"
                if result.policy == "careful"
                else ""
            )
        ),
    ]
    never_seen = True
    steps = iter(episode.steps)
    for number, (_, decision, pick) in enumerate(episode.frames, 1):
        if decision is None:
            continue
        if any(o.label == target for o in decision.scene.objects):
            never_seen = False
        seen = "the truth" if result.policy == "oracle" else "detected"
        lines.append(f"step {number}: {seen}: {_seen(decision.scene)}")
        if decision.plan is not None:
            plan = decision.plan
            lines.append(
                f"  plan to the {target}: {_order(plan)}; success probability "
                f"{plan.success_probability:.2f}{_floor(plan)}"
                + (f"; {len(plan.repairs)} relations dropped" if plan.repairs else "")
            )
        else:
            note = decision.note.replace(
                ": safest", ": picks the safest detection (least likely to carry another)"
            )
            lines.append(f"  no plan: {note}")
        if pick is None:
            lines.append("  no pick")
            continue
        step = next(steps)
        if step["picked"] is None:
            lines.append(f"  pick {step['label']}: the grasp found no object (nothing removed)")
            continue
        got = step["picked_label"]
        took = f"took the {got} #{step['picked']}" + (
            f" (not a {step['label']})" if got != step["label"] else ""
        )
        lines.append(f"  pick {step['label']}: {took}; {_moved(labels, step, pick)}")
    lines.append(_outcome(result, labels, never_seen and result.policy != "oracle"))
    removed = [s["picked"] for s in episode.steps if s["picked"] is not None]
    oracle = [s.object_id for s in result.truth_plan.steps]
    verdict = ""
    if episode.outcome == "target":
        verdict = " (the same objects)" if sorted(removed) == sorted(oracle) else " (other objects)"
    lines.append(
        f"ground truth: the oracle's plan at the start was {_order(result.truth_plan)}; "
        f"the {result.policy} policy took {_names(labels, removed) or 'nothing'}{verdict}"
    )
    decisions = episode.decision_ms
    lines.append(
        f"the episode took {result.seconds:.1f} s ({len(decisions)} "
        f"decision{'s' if len(decisions) != 1 else ''}, "
        f"{np.mean(decisions):.0f} ms each on average: observe, detect, plan)"
    )
    return lines
