"""The paper's ablation (Table I): MSFA and the intersection feature on and off, one shared stage 1;
and the same for what the relation head reads: the paper's pooled features, + the two visible
masks, + masks and depth.

``ablation`` trains and evaluates the variants of one table; ``format_ablation`` lays the rows out.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from relgraph.guard import write_atomic
from relgraph_vision.config import ModelConfig
from relgraph_vision.outputs import refuse_existing
from relgraph_vision.reporting import MISSING, percent
from relgraph_vision.train import _utils as tu
from relgraph_vision.train.config import DETECTOR_PREFIXES, TrainConfig
from relgraph_vision.train.trainer import evaluate_subset, scalar_metrics, train

__all__ = ["ABLATION_TABLES", "ABLATION_VARIANTS", "INPUT_VARIANTS", "ablation", "format_ablation"]

#: Table I's variants: (name, msfa, intersection), in the paper's row order.
ABLATION_VARIANTS = (
    ("baseline", False, False),
    ("msfa", True, False),
    ("intersection", False, True),
    ("msfa+intersection", True, True),
)
#: The relation head's inputs: (name, relation_input), every variant with the mask branch, so
#: that the networks differ only in what the relation head reads.
INPUT_VARIANTS = (
    ("paper", "paper"),
    ("masks", "masks"),
    ("masks+depth", "masks+depth"),
)
#: ``ablation``'s tables: Table I (``"msfa"``) and the relation head's inputs (``"inputs"``).
ABLATION_TABLES = ("msfa", "inputs")


def _variants(table: str) -> list[tuple[str, dict[str, Any]]]:
    """(name, model config fields) of each variant of ``table``, in the table's row order."""
    if table == "msfa":
        return [(n, {"msfa": m, "intersection": i}) for n, m, i in ABLATION_VARIANTS]
    if table == "inputs":
        return [(n, {"mask_head": True, "relation_input": r}) for n, r in INPUT_VARIANTS]
    raise ValueError(f"unknown ablation table {table!r}; tables are {', '.join(ABLATION_TABLES)}")


def ablation(
    config: TrainConfig | dict[str, Any],
    out_dir: str | Path,
    *,
    resume: bool = False,
    eval_max_images: int | None = None,
    table: str = "msfa",
) -> list[dict[str, Any]]:
    """Train and evaluate the paper's Table I: MSFA on/off × intersection feature on/off; or,
    with ``table="inputs"``, the relation head reading the paper's pooled features, + the two
    visible masks, + masks and depth.

    Stage 1 (backbone + detector) does not depend on either switch, so it is trained once,
    in ``out_dir/stage1``; each variant (its model config with ``msfa`` and ``intersection``
    set, or with the mask branch and ``relation_input`` set) then starts from that detector and
    trains its own stage 2 (the mask branch included) in ``out_dir/<variant>``.
    The variants thus differ only where the table says they do, at half the cost of four
    full runs. Each is evaluated on ``eval_split``; ``out_dir/ablation.json`` holds the rows.
    Runs in one process (one GPU or the CPU), not under torchrun.

    Parameters
    ----------
    config : TrainConfig or dict
        Shared settings of the runs.
    out_dir : str or pathlib.Path
        Receives the run directories and ``ablation.json``.
    resume : bool, default False
        Continue unfinished runs from their checkpoints; finished ones are only evaluated.
    eval_max_images : int, optional
        Evaluate on the first so many held-out images (default: all of them).
    table : {"msfa", "inputs"}, default "msfa"
        Which table (:data:`ABLATION_TABLES`). ``"inputs"`` needs a dataset with visible masks
        (``masks/``, as ``synth --world physics`` writes) and evaluates with its depth.

    Returns
    -------
    list of dict
        One row per variant, in the table's order: ``variant``, the fields the variant sets
        (``msfa`` and ``intersection``, or ``mask_head`` and ``relation_input``) and the
        evaluation's figures (``mAP``, ``OR``, ``OP``, ``IA``, ...).

    Raises
    ------
    FileExistsError
        If ``out_dir`` already holds any of the ablation's folders or ``ablation.json`` and
        ``resume`` is False.
    ValueError
        Under torchrun (``WORLD_SIZE`` > 1), for an unknown ``table``, or for ``"inputs"`` on a
        dataset without visible masks.
    """
    from relgraph_vision.datasets import VMRD
    from relgraph_vision.io import load_model

    if not isinstance(config, TrainConfig):
        config = TrainConfig.model_validate(config)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise ValueError("the ablation runs in one process; start it without torchrun")
    variants = _variants(table)
    without = [d for d in config.data_folders if not (Path(d) / "masks").is_dir()]
    if table == "inputs" and without:
        raise ValueError(
            f"the inputs table needs visible masks: '{without[0]}' has no masks/ folder "
            "(synth --world physics writes one)"
        )
    out = Path(out_dir)
    base = config.resolved_model().model_dump()
    shared = out / "stage1"
    if not resume:  # finished variants are skipped only when asked (resume)
        names = ["stage1", *(name for name, _ in variants), "ablation.json"]
        refuse_existing(
            out, names, what="an ablation", hint="resume it (--resume) or choose another --out"
        )
    if not (shared / "model.pt").exists():
        detector = config.model_copy(update={"stage2_iters": 0, "stage3_iters": 0})
        resumable = resume and (shared / "checkpoint.pt").exists()
        if not train(detector, shared, resume=resumable)["finished"]:
            raise RuntimeError(f"the shared stage 1 in '{shared}' stopped before its end")
    rows = []
    for name, fields in variants:
        model_config = ModelConfig.model_validate({**base, **fields})
        variant = config.model_copy(update={"model": model_config})
        run_dir = out / name
        if not (run_dir / "model.pt").exists():
            if not (resume and (run_dir / "checkpoint.pt").exists()):
                _fork_stage1(shared, run_dir, model_config, config.seed)
            if not train(variant, run_dir, resume=True)["finished"]:
                raise RuntimeError(f"ablation variant {name!r} stopped before its end")
        model = load_model(run_dir / "model.pt", device=tu.resolve_device(config.device, 0))
        dataset = VMRD(config.data_folders, split=config.eval_split)
        metrics = evaluate_subset(
            model, dataset, config.model_copy(update={"eval_max_images": eval_max_images})
        )
        rows.append({"variant": name, **fields, **scalar_metrics(metrics)})
    write_atomic(out / "ablation.json", json.dumps(rows, indent=2) + "\n")
    return rows


def _fork_stage1(shared: Path, run_dir: Path, model_config: ModelConfig, seed: int) -> None:
    """Start ``run_dir`` at the end of the shared stage 1, with ``model_config``'s fresh heads."""
    from relgraph_vision.config import build_model

    if (run_dir / "checkpoint.pt").exists():
        raise FileExistsError(f"'{run_dir}' already holds a run; pass resume to continue it")
    ckpt = torch.load(shared / "checkpoint.pt", map_location="cpu", weights_only=True)
    tu.seed_everything(seed)  # the heads start as in a run of this variant from scratch
    state = build_model(model_config).state_dict()
    detector = {k: v for k, v in ckpt["model"].items() if k.startswith(DETECTOR_PREFIXES)}
    unfit = [k for k, v in detector.items() if k not in state or state[k].shape != v.shape]
    if unfit:
        raise ValueError(f"the shared detector does not fit {model_config}: {', '.join(unfit[:3])}")
    state.update(detector)
    run_dir.mkdir(parents=True, exist_ok=True)
    fork = {**ckpt, "model_config": model_config.model_dump_json(), "model": state}
    fork.update(optimizer=None, scheduler=None)  # stage 2 starts with its own optimizer
    # the log first: the checkpoint is what marks the fork as made
    write_atomic(run_dir / "metrics.jsonl", (shared / "metrics.jsonl").read_bytes())
    tu.atomic_save(fork, run_dir / "checkpoint.pt")


def format_ablation(rows: Sequence[dict[str, Any]]) -> str:
    """Lay ablation rows out like the paper's Table I (percentages); rows of the inputs table
    name the relation head's input instead of the two switches.

    Examples
    --------
    >>> print(format_ablation([{"msfa": True, "intersection": False, "mAP": 0.9,
    ...                         "OR": 0.875, "OP": 0.8, "IA": 0.5}]))
    MSFA  Intersection    mAP     OR     OP     IA
    ✓                    90.0   87.5   80.0   50.0
    >>> print(format_ablation([{"relation_input": "masks", "mAP": 0.9,
    ...                         "OR": 0.875, "OP": 0.8, "IA": 0.5}]))
    Relation input        mAP     OR     OP     IA
    masks                90.0   87.5   80.0   50.0
    """
    inputs = any("relation_input" in row for row in rows)
    head = f"{'Relation input':<18}" if inputs else f"{'MSFA':<5} {'Intersection':<12}"
    lines = [f"{head} {'mAP':>6} {'OR':>6} {'OP':>6} {'IA':>6}"]
    for row in rows:
        figures = " ".join(
            f"{percent(row[k]) if isinstance(row.get(k), float) else MISSING:>6}"
            for k in ("mAP", "OR", "OP", "IA")
        )
        if inputs:
            marks = f"{row['relation_input']:<18}"
        else:
            marks = f"{'✓' if row['msfa'] else '':<5} {'✓' if row['intersection'] else '':<12}"
        lines.append(f"{marks} {figures}")
    return "\n".join(lines)
