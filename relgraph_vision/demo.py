"""The end-to-end demo: one synthetic pile → detection → a safe plan to a target → pictures.

``relgraph-vision demo`` is the README's main job; :func:`run_demo` is the same from Python.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import relgraph

__all__ = ["DemoResult", "configure_demo", "run_demo", "demo"]


@dataclass(frozen=True)
class DemoResult:
    """What :func:`demo` produced.

    Attributes
    ----------
    image : numpy.ndarray
        uint8 [H, W, 3] RGB, the rendered scene.
    truth : relgraph.Scene
        The scene's ground truth, as the generator drew it.
    scene : relgraph.Scene
        What the model detected.
    plan : relgraph.Plan
        The safe plan to the target in the detected scene.
    truth_plan : relgraph.Plan or None
        The plan to the target in the ground truth (None if the truth has no such object).
    files : dict of str to pathlib.Path
        ``"annotated"`` and ``"tree"`` PNGs written.
    seconds : float
        Wall time of detection and planning (model loading excluded).
    """

    image: np.ndarray
    truth: relgraph.Scene
    scene: relgraph.Scene
    plan: relgraph.Plan
    truth_plan: relgraph.Plan | None
    files: dict[str, Path]
    seconds: float


def _check_target(target: str) -> None:
    from relgraph_vision.datasets import SYNTHETIC_CLASSES

    if target not in SYNTHETIC_CLASSES:
        raise ValueError(
            f"target {target!r} is not drawn by the synthetic generator; "
            f"choose one of {', '.join(sorted(SYNTHETIC_CLASSES))}"
        )


def demo(
    *,
    target: str = "tape",
    seed: int = 0,
    out: str | Path = "demo-out",
    model: Any = None,
    size: int | None = None,
    score_threshold: float = 0.5,
) -> DemoResult:
    """Render a synthetic pile where ``target`` lies under other objects, detect, plan, draw.

    Parameters
    ----------
    target : str
        A class the synthetic generator draws (e.g. ``"tape"``); it is placed under at least one
        other object, and the plan is the safe way to reach it.
    seed : int
        Seed of the scene.
    out : str or pathlib.Path
        Folder for ``annotated.png`` and ``tree.png`` (created).
    model : torch.nn.Module, optional
        A RelGraphNet; default the shipped model (:func:`relgraph_vision.load_model`).
    size : int, optional
        Image side in pixels; default the model's ``min_size`` (the size it was trained at).
    score_threshold : float
        Minimum detection score.

    Returns
    -------
    DemoResult

    Raises
    ------
    ValueError
        If ``target`` is not a class the generator draws.
    relgraph.TargetNotFoundError
        If the model does not detect ``target`` in the scene (the message lists what it saw).
    """
    from relgraph_vision._image import _write_rgb
    from relgraph_vision.api import detect
    from relgraph_vision.datasets import render_scene
    from relgraph_vision.draw import draw, draw_tree
    from relgraph_vision.io import load_model

    _check_target(target)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out}: exists and is not a folder")
    if model is None:
        model = load_model()
    side = int(size if size is not None else model.config.min_size)
    image, truth = render_scene(seed, size=side, require_under=target)

    start = time.perf_counter()
    scene = detect(image, model, score_threshold=score_threshold)
    truth_plan = relgraph.plan(truth, target=target)
    try:
        plan = relgraph.plan(scene, target=target)
    except relgraph.TargetNotFoundError as err:
        raise relgraph.TargetNotFoundError(
            f"the model found no {target!r} in scene seed {seed} ({err}); try another --seed"
        ) from err
    seconds = time.perf_counter() - start

    out.mkdir(parents=True, exist_ok=True)
    files = {"annotated": out / "annotated.png", "tree": out / "tree.png"}
    for name, picture in (("annotated", draw(image, scene, plan)), ("tree", draw_tree(plan))):
        _write_rgb(files[name], picture, str(files[name]))
    return DemoResult(image, truth, scene, plan, truth_plan, files, seconds)


def configure_demo(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``relgraph-vision demo`` to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_demo(parser)
    >>> args = parser.parse_args(["--seed", "3"])
    >>> args.target, args.seed, args.out
    ('tape', 3, 'demo-out')
    """
    parser.add_argument(
        "--target", default="tape", metavar="LABEL", help="object to reach (default tape)"
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="scene seed (default 0)")
    parser.add_argument(
        "--out", default="demo-out", metavar="DIR", help="folder for the PNGs (default demo-out)"
    )
    from relgraph_vision.api import _add_model_options

    _add_model_options(parser)


def _order(plan: relgraph.Plan) -> str:
    return " -> ".join(step.label for step in plan.steps)


def run_demo(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision demo`` with parsed ``args``; return the exit status."""
    from relgraph_vision.api import plan_text, scene_text
    from relgraph_vision.io import load_model

    if not 0.0 <= args.score_threshold <= 1.0:
        raise ValueError(f"--score-threshold {args.score_threshold}: must be in [0, 1]")
    if args.seed < 0:
        raise ValueError(f"--seed {args.seed}: must be 0 or more")
    _check_target(args.target)  # before the slow model load
    model = load_model(args.model)
    result = demo(
        target=args.target,
        seed=args.seed,
        out=args.out,
        model=model,
        score_threshold=args.score_threshold,
    )
    h, w = result.image.shape[:2]
    print(f"synthetic scene seed {args.seed} ({w}x{h} px), a {args.target} under other objects")
    print("detected " + scene_text(result.scene))
    print(plan_text(result.plan))
    if result.truth_plan is not None:
        # Compare what is picked, not the order: equal-risk steps may be ordered either way.
        same = sorted(s.label for s in result.plan.steps) == sorted(
            s.label for s in result.truth_plan.steps
        )
        verdict = "picks the same objects" if same else "picks other objects"
        print(f"ground truth plan: {_order(result.truth_plan)} (the plan {verdict})")
    print(f"detection and planning took {result.seconds * 1000:.0f} ms")
    for name, path in result.files.items():
        print(f"wrote {path} ({name})")
    return 0
