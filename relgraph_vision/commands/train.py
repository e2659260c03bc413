"""``relgraph-vision train`` and ``relgraph-vision ablation``: flags over a preset or a config file.

Both build a :class:`~relgraph_vision.train.TrainConfig` from the same options, then call the library.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from relgraph_vision.commands._options import check_folder_option
from relgraph_vision.config import ModelConfig
from relgraph_vision.reporting import percent
from relgraph_vision.train import PRESETS, TrainConfig, ablation, format_ablation, train

__all__ = ["config_from_args", "configure_ablation", "configure_train", "run_ablation", "run_train"]

#: (flag, TrainConfig field, type, help); every one overrides the preset or --config file.
OVERRIDES = (
    ("--batch-size", "batch_size", int, "images per iteration over all processes"),
    ("--lr", "lr", float, "initial learning rate of each stage"),
    ("--optimizer", "optimizer", str, "stage 1's optimizer: sgd or adamw"),
    ("--stage2-optimizer", "stage2_optimizer", str, "stage 2's optimizer (default: --optimizer)"),
    ("--stage2-lr", "stage2_lr", float, "stage 2's learning rate (default: --lr)"),
    ("--stage3-lr", "stage3_lr", float, "the joint stage's learning rate (default: stage 2's)"),
    ("--init", "init", str, "start from this model file's weights (fine-tune; matched by name)"),
    ("--lr-step", "lr_step", int, "divide the learning rate by 10 every N iterations"),
    ("--stage1-iters", "stage1_iters", int, "iterations of stage 1 (backbone + detector)"),
    ("--stage2-iters", "stage2_iters", int, "iterations of stage 2 (MSFA, grasp, relation)"),
    ("--stage3-iters", "stage3_iters", int, "iterations of the joint stage 3 (everything)"),
    (
        "--trainable-backbone-layers",
        "trainable_backbone_layers",
        int,
        "stages 1 and 3 train only the backbone's last N stages (0: frozen; default: all)",
    ),
    ("--eval-every", "eval_every", int, "evaluate every N iterations (0: at stage ends)"),
    ("--eval-max-images", "eval_max_images", int, "evaluate on at most N held-out images"),
    ("--checkpoint-every", "checkpoint_every", int, "write checkpoint.pt every N iterations"),
    ("--log-every", "log_every", int, "write a metrics.jsonl record every N iterations"),
    ("--num-workers", "num_workers", int, "DataLoader worker processes per process"),
    ("--seed", "seed", int, "random seed"),
    ("--device", "device", str, "auto, cpu, cuda or cuda:N"),
    ("--threads", "threads", int, "CPU threads per process (torch.set_num_threads)"),
)


def _add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data",
        metavar="DIR",
        action="append",
        help="dataset folder in the VMRD layout; repeat it to train on several as one",
    )
    parser.add_argument(
        "--config", metavar="CFG.json", help="TrainConfig JSON (a run's config.json works)"
    )
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="settings preset (default: cpu unless --config is given)",
    )
    for flag, field, kind, text in OVERRIDES:
        parser.add_argument(
            flag, dest=field, type=kind, metavar="N" if kind is int else None, help=text
        )
    parser.add_argument(
        "--backbone-weights",
        metavar="PATH",
        help="torchvision state dict to start the backbone from (e.g. ImageNet VGG16 weights)",
    )
    parser.add_argument(
        "--no-augment",
        dest="augment",
        action="store_false",
        default=None,
        help="train without online augmentation",
    )
    parser.add_argument(
        "--amp",
        dest="amp",
        action="store_true",
        default=None,
        help="mixed precision (fp16 on CUDA, bf16 on CPU)",
    )
    parser.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        default=None,
        help="no progress bars",
    )


def configure_train(parser: argparse.ArgumentParser) -> None:
    """Add the ``relgraph-vision train`` arguments to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_train(parser)
    >>> args = parser.parse_args(["--data", "d", "--out", "run", "--stage1-iters", "5"])
    >>> args.stage1_iters, args.resume
    (5, False)
    """
    _add_config_arguments(parser)
    parser.add_argument("--out", required=True, metavar="RUN_DIR", help="run directory")
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in RUN_DIR from its checkpoint"
    )
    parser.add_argument(
        "--until",
        type=int,
        metavar="N",
        help="stop with a checkpoint after iteration N (both stages)",
    )
    parser.add_argument(
        "--time-limit", type=float, metavar="MINUTES", help="stop with a checkpoint after MINUTES"
    )


def config_from_args(args: argparse.Namespace, run_dir: Path | None = None) -> TrainConfig:
    """Preset or JSON file (or, resuming, the run's config.json), then the flags on top."""
    from pydantic import ValidationError

    values: dict[str, Any] = {}
    if args.preset is not None or args.config is None:
        saved = run_dir / "config.json" if run_dir is not None else None
        if args.preset is None and saved is not None and saved.exists():
            from relgraph.guard import read_json

            values = read_json(saved, what="TrainConfig JSON object")
            if not isinstance(values, dict):
                raise ValueError(f"{saved}: expected a JSON object of TrainConfig fields")
        else:
            values = {"model": args.preset or "cpu", **PRESETS[args.preset or "cpu"]}
    if args.config is not None:
        from relgraph.guard import InputError, read_json

        loaded = read_json(args.config, what="TrainConfig JSON object")  # one-line errors
        if not isinstance(loaded, dict):
            raise InputError(
                f"{args.config}: expected a JSON object of TrainConfig fields (as a run's "
                f"config.json), got {type(loaded).__name__}"
            )
        values.update(loaded)
    for _, field, _, _ in OVERRIDES:
        if getattr(args, field) is not None:
            values[field] = getattr(args, field)
    for field in ("augment", "amp", "progress"):
        if getattr(args, field) is not None:
            values[field] = getattr(args, field)
    if args.data:
        values["data"] = args.data[0] if len(args.data) == 1 else list(args.data)
    if getattr(args, "backbone_weights", None) is not None:
        model = values.get("model", "cpu")
        fields = ModelConfig.preset(model).model_dump() if isinstance(model, str) else dict(model)
        values["model"] = {**fields, "weights_path": args.backbone_weights}
    if "data" not in values:
        raise ValueError("no dataset: pass --data DIR (a VMRD-layout folder)")
    try:
        return TrainConfig.model_validate(values)
    except ValidationError as err:
        problems = "; ".join(
            f"{'.'.join(map(str, e['loc'])) or 'config'}: {e['msg']}" for e in err.errors()
        )
        raise ValueError(f"bad training config: {problems}") from err


def _print_metrics(metrics: dict[str, Any]) -> None:
    keys = ("mAP", "mAP_G", "OR", "OP", "IA")
    shown = [f"{k} {percent(metrics[k])}" for k in keys if isinstance(metrics.get(k), float)]
    if shown:
        print("held-out: " + ", ".join(shown))


def run_train(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision train``; return the exit status (0: trained or stopped cleanly)."""
    out = check_folder_option(args.out)  # "" would train into the current folder
    config = config_from_args(args, out if args.resume else None)
    time_limit = None if args.time_limit is None else 60.0 * args.time_limit
    result = train(config, out, resume=args.resume, until=args.until, time_limit=time_limit)
    if int(os.environ.get("RANK", "0")) != 0:
        return 0  # under torchrun, rank 0 speaks for all
    if result["finished"]:
        print(f"trained {result['iteration']} iterations; model written to {result['model']}")
    else:
        print(
            f"stopped after iteration {result['iteration']} (stage {result['stage']}); "
            f"continue with: relgraph-vision train --out {out} --resume"
        )
    _print_metrics(result["metrics"])
    return 0


def configure_ablation(parser: argparse.ArgumentParser) -> None:
    """Add the ``relgraph-vision ablation`` arguments to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_ablation(parser)
    >>> parser.parse_args(["--data", "d", "--out", "abl"]).resume
    False
    """
    _add_config_arguments(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="one run directory per variant")
    parser.add_argument("--resume", action="store_true", help="resume or skip finished variants")
    parser.add_argument(
        "--eval-images", type=int, metavar="N", help="final evaluation on at most N images"
    )
    parser.add_argument(
        "--table",
        choices=("msfa", "inputs"),
        default="msfa",
        help="msfa: the paper's Table I, MSFA x intersection feature (default); inputs: the "
        "relation head reading the paper's pooled features, + the visible masks, + masks and "
        "depth (data with masks/, as synth --world physics writes)",
    )


def run_ablation(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision ablation``: train a table's variants and print the table."""
    check_folder_option(args.out)
    config = config_from_args(args)
    rows = ablation(
        config, args.out, resume=args.resume, eval_max_images=args.eval_images, table=args.table
    )
    print(format_ablation(rows))
    return 0
