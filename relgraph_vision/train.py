"""Two-stage training of the multi-task network (the paper's schedule), on one CPU or many GPUs.

Stage 1 trains backbone + detector, stage 2 freezes them and trains MSFA, grasp and relation heads;
an optional joint stage 3 then trains everything on the whole loss.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from torch import nn

from relgraph_vision import _train_utils as tu
from relgraph_vision.config import ModelConfig

__all__ = [
    "ABLATION_VARIANTS",
    "DETECTOR_LOSSES",
    "HEAD_LOSSES",
    "PRESETS",
    "TrainConfig",
    "ablation",
    "format_ablation",
    "configure_ablation",
    "configure_train",
    "run_ablation",
    "run_train",
    "train",
]

#: Loss keys summed in stage 1 (the detector, L_O).
DETECTOR_LOSSES = ("loss_objectness", "loss_rpn_box_reg", "loss_classifier", "loss_box_reg")
#: Loss keys summed in stage 2 (α L_G + β L_R, already weighted by the model).
HEAD_LOSSES = (
    "loss_grasp_conf",
    "loss_grasp_angle",
    "loss_grasp_class",
    "loss_grasp_offset",
    "loss_relation",
)
_STAGE_LOSSES = {1: DETECTOR_LOSSES, 2: HEAD_LOSSES, 3: DETECTOR_LOSSES + HEAD_LOSSES}
_STAGE_MODULES = {1: ("backbone", "rpn", "roi_heads"), 2: ("msfa", "grasp_head", "relation_head")}
_STAGE_MODULES[3] = _STAGE_MODULES[1] + _STAGE_MODULES[2]
_DETECTOR_PREFIXES = tuple(f"{name}." for name in _STAGE_MODULES[1])

PresetName = Literal["cpu", "vgg16", "resnet101"]

#: Iterations of one epoch of VMRD's 4,233 trainval images at the paper's batch 8 (rounded down).
_VMRD_EPOCH_ITERS = 4233 // 8

#: Training settings per preset; the model part comes from ``ModelConfig``'s preset of that name.
PRESETS: dict[str, dict[str, Any]] = {
    # This 2-core CPU: a small backbone at a small input, batch 2, no worker processes (the
    # cores are busy with the forward pass; a worker would only steal from it).
    "cpu": {
        "batch_size": 2,
        "stage1_iters": 6000,
        "stage2_iters": 3000,
        "lr_step": 4000,
        "stage2_optimizer": "adamw",
        "stage2_lr": 1e-3,
        "eval_every": 1000,
        "eval_max_images": 50,
        "checkpoint_every": 250,
        "log_every": 10,
        "num_workers": 0,
    },
    # The paper's schedule: batch 8, lr 1e-3 divided by 10 every 10,000 iterations, 100 epochs
    # for the detector and 200 for the heads, here of VMRD's 4,233 trainval images
    # (_VMRD_EPOCH_ITERS). The paper names no optimiser: stage 1 uses SGD with momentum (Faster
    # R-CNN's), stage 2 AdamW (see TrainConfig.stage2_optimizer: with SGD the relation head of
    # our CPU model stayed at the prior).
    "vgg16": {
        "batch_size": 8,
        "stage1_iters": 100 * _VMRD_EPOCH_ITERS,
        "stage2_iters": 200 * _VMRD_EPOCH_ITERS,
        "lr_step": 10000,
        "stage2_optimizer": "adamw",
        "stage2_lr": 1e-4,
        "eval_every": 2000,
        "eval_max_images": 450,
        "checkpoint_every": 1000,
        "num_workers": 4,
    },
    "resnet101": {
        "batch_size": 8,
        "stage1_iters": 100 * _VMRD_EPOCH_ITERS,
        "stage2_iters": 200 * _VMRD_EPOCH_ITERS,
        "lr_step": 10000,
        "stage2_optimizer": "adamw",
        "stage2_lr": 1e-4,
        "eval_every": 2000,
        "eval_max_images": 450,
        "checkpoint_every": 1000,
        "num_workers": 4,
    },
}


class TrainConfig(BaseModel):
    """Everything a training run depends on; saved as ``config.json`` in the run directory.

    Parameters
    ----------
    data : str
        A dataset folder in the VMRD layout (``ImageSets/Main/trainval.txt`` and ``test.txt``),
        a real VMRD copy or one written by ``relgraph-vision synth``.
    model : ModelConfig or {"cpu", "vgg16", "resnet101"}, default "cpu"
        The network, or the name of a ``ModelConfig`` preset.
    batch_size : int, default 8
        Images per iteration over all processes (the paper's 8); under torchrun each of the
        ``WORLD_SIZE`` processes takes ``batch_size / WORLD_SIZE``.
    optimizer : {"sgd", "adamw"}
        Stage 1's optimizer. The paper names none; SGD with momentum is Faster R-CNN's.
    lr, momentum, weight_decay : float
        Learning rate (it starts again at its value in each stage), SGD momentum (ignored by
        AdamW) and weight decay.
    stage2_optimizer : {"sgd", "adamw"} or None
        Stage 2's optimizer; None: the same as stage 1. The ``cpu`` preset uses AdamW here:
        with SGD at lr 0.01 the relation head of the CPU model stayed at the prior (on and
        under equally likely for every touching pair), with AdamW at 1e-3 it learns.
    stage2_lr : float or None
        Stage 2's learning rate; None: ``lr``.
    stage3_lr : float or None
        The joint stage's learning rate (its optimizer is stage 2's); None: stage 2's lr.
    init : str or None
        A model file (``save_model``'s format, e.g. a run's ``model.pt`` or the shipped default
        model) whose weights start the run instead of a random initialisation: fine-tuning.
        Weights are matched by name and shape, so a model with other classes keeps its
        backbone and the rest; what did not match starts fresh and is listed in
        ``metrics.jsonl``. The model file's config need not equal ``model``.
    stage1_iters, stage2_iters : int
        Iterations of stage 1 (backbone + detector) and stage 2 (MSFA, grasp and relation heads).
    stage3_iters : int, default 0
        Iterations of an optional third, joint stage after the paper's two: every part trains
        on the paper's whole loss L_O + αL_G + βL_R, so the backbone can learn what the
        relation and grasp heads need as well (0: the paper's two-stage schedule only). Not a
        proven gain: docs/training.md has our one trial.
    lr_step : int or None
        Divide the learning rate by 10 every ``lr_step`` iterations of a stage (None: never).
    clip_grad_norm : float or None
        Clip the gradient norm to this value (None: no clipping, as in the paper).
    eval_every : int
        Evaluate on ``eval_split`` every so many iterations (0: only at the end of each stage).
    eval_max_images : int or None
        Evaluate on the first so many images of ``eval_split`` (None: all of them).
    eval_split : {"test", "trainval", "all"}
        The held-out split.
    checkpoint_every, log_every : int
        Write ``checkpoint.pt`` / a ``metrics.jsonl`` record every so many iterations.
    num_workers : int
        DataLoader worker processes per training process.
    seed : int
        Seeds model initialisation, sample order, augmentation and the detector's samplers.
    device : str
        ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    threads : int or None
        CPU threads of each process (``torch.set_num_threads``; None: torch's default).
        On a CPU shared with other jobs, 1 thread is often several times faster than two
        that wait on each other.
    augment : bool
        Online augmentation of training images (``relgraph_vision.datasets.train_transforms``).
    amp : bool
        Mixed precision (float16 with gradient scaling on CUDA, bfloat16 on CPU).
    progress : bool
        Show tqdm progress bars with running losses.

    Examples
    --------
    >>> config = TrainConfig.preset("cpu", data="data/synth", stage1_iters=10)
    >>> config.batch_size, config.stage1_iters, config.lr
    (2, 10, 0.001)
    >>> from pydantic import ValidationError
    >>> try:
    ...     TrainConfig(data="d", batch_size=0)
    ... except ValidationError as err:
    ...     print(err.errors()[0]["loc"], err.errors()[0]["msg"])
    ('batch_size',) Input should be greater than 0
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    data: str
    model: ModelConfig | PresetName = "cpu"
    batch_size: Annotated[int, Field(gt=0)] = 8
    optimizer: Literal["sgd", "adamw"] = "sgd"
    lr: Annotated[float, Field(gt=0)] = 1e-3
    momentum: Annotated[float, Field(ge=0, lt=1)] = 0.9
    weight_decay: Annotated[float, Field(ge=0)] = 1e-4
    stage2_optimizer: Literal["sgd", "adamw"] | None = None
    stage2_lr: Annotated[float, Field(gt=0)] | None = None
    stage3_lr: Annotated[float, Field(gt=0)] | None = None
    init: str | None = None
    stage1_iters: Annotated[int, Field(ge=0)] = 20000
    stage2_iters: Annotated[int, Field(ge=0)] = 20000
    stage3_iters: Annotated[int, Field(ge=0)] = 0
    lr_step: Annotated[int, Field(gt=0)] | None = 10000
    clip_grad_norm: Annotated[float, Field(gt=0)] | None = None
    eval_every: Annotated[int, Field(ge=0)] = 2000
    eval_max_images: Annotated[int, Field(gt=0)] | None = 100
    eval_split: Literal["test", "trainval", "all"] = "test"
    checkpoint_every: Annotated[int, Field(gt=0)] = 1000
    log_every: Annotated[int, Field(gt=0)] = 20
    num_workers: Annotated[int, Field(ge=0)] = 2
    seed: int = 0
    device: str = "auto"
    threads: Annotated[int, Field(gt=0)] | None = None
    augment: bool = True
    amp: bool = False
    progress: bool = True

    @field_validator("data", "init", mode="before")
    @classmethod
    def _path_to_str(cls, value: Any) -> Any:
        return os.fspath(value) if isinstance(value, os.PathLike) else value

    @model_validator(mode="after")
    def _check_device(self) -> TrainConfig:
        try:
            torch.device("cpu" if self.device == "auto" else self.device)
        except RuntimeError as err:
            raise ValueError(
                f"device {self.device!r} is not a device name (auto, cpu, cuda, cuda:N)"
            ) from err
        return self

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> TrainConfig:
        """The preset ``name`` ("cpu", "vgg16", "resnet101") with ``overrides`` applied.

        Parameters
        ----------
        name : str
            The preset; its model is ``ModelConfig``'s preset of the same name.
        **overrides
            Any field, e.g. ``data="data/synth"`` (required unless given here), ``seed=1``.

        Returns
        -------
        TrainConfig

        Raises
        ------
        ValueError
            If ``name`` is not a preset.

        Examples
        --------
        >>> TrainConfig.preset("vgg16", data="VMRD").model
        'vgg16'
        >>> TrainConfig.preset("tiny", data="d")
        Traceback (most recent call last):
        ...
        ValueError: unknown preset 'tiny'; presets are cpu, resnet101, vgg16
        """
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; presets are {', '.join(sorted(PRESETS))}")
        return cls.model_validate({"model": name, **PRESETS[name], **overrides})

    def resolved_model(self) -> ModelConfig:
        """The model's ``ModelConfig``, looking a preset name up."""
        if isinstance(self.model, ModelConfig):
            return self.model
        return ModelConfig.preset(self.model)


# ----------------------------------------------------------------------------- the run


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def _set_stage(model: nn.Module, stage: int, trainable: dict[str, bool]) -> list[nn.Parameter]:
    """Make only ``stage``'s modules trainable; return their parameters.

    ``trainable`` holds each parameter's ``requires_grad`` as built, so parts the model
    itself keeps frozen (e.g. a backbone's first blocks) stay frozen in their stage.
    """
    owned = {
        name
        for attr in _STAGE_MODULES[stage]
        if getattr(model, attr, None) is not None
        for name, _ in getattr(model, attr).named_parameters(prefix=attr)
    }
    params = []
    for name, param in model.named_parameters():
        param.requires_grad_(name in owned and trainable[name])
        if param.requires_grad:
            params.append(param)
    if not params:
        raise ValueError(
            f"stage {stage}: the model has no trainable parameters in "
            f"{', '.join(_STAGE_MODULES[stage])}"
        )
    return params


def _optimizer(params: list[nn.Parameter], stage: int, config: TrainConfig):
    """The stage's optimizer: ``optimizer``/``lr``, in stages 2 and 3 their overrides."""
    kind, lr = config.optimizer, config.lr
    if stage >= 2:
        kind = config.stage2_optimizer or kind
        lr = config.stage2_lr or lr
    if stage == 3:
        lr = config.stage3_lr or lr
    if kind == "adamw":
        return torch.optim.AdamW(params, lr=lr, weight_decay=config.weight_decay)
    return torch.optim.SGD(
        params, lr=lr, momentum=config.momentum, weight_decay=config.weight_decay
    )


def _train_mode(model: nn.Module, stage: int) -> None:
    """Train mode, except that frozen parts keep eval-mode norms and dropout in stage 2."""
    model.train()
    if stage == 2:
        for attr in _STAGE_MODULES[1]:
            for module in getattr(_unwrap(model), attr).modules():
                if isinstance(module, (nn.modules.batchnorm._BatchNorm, nn.Dropout)):
                    module.eval()


def _stage_loss(losses: dict[str, torch.Tensor], stage: int, iteration: int):
    """The stage's summed loss and its parts as floats; raises on a non-finite value."""
    keys = [k for k in _STAGE_LOSSES[stage] if k in losses]
    if not keys:
        raise KeyError(
            f"stage {stage}: the model returned none of {', '.join(_STAGE_LOSSES[stage])} "
            f"(it returned {', '.join(sorted(losses)) or 'nothing'})"
        )
    total = sum(losses[k] for k in keys)
    # one device-to-host copy for all parts, not one per loss
    values = torch.stack([losses[k].detach().float() for k in keys]).tolist()
    parts = dict(zip(keys, values, strict=True))
    if not math.isfinite(sum(values)):
        raise FloatingPointError(
            f"iteration {iteration} (stage {stage}): non-finite loss "
            + ", ".join(f"{k}={v}" for k, v in parts.items())
        )
    return total, parts


class _Window:
    """Running means of the losses since the last log record (kept in checkpoints)."""

    def __init__(self, state: dict[str, Any] | None = None) -> None:
        state = state or {}
        self.sums: dict[str, float] = dict(state.get("sums", {}))
        self.count: int = int(state.get("count", 0))
        self.seconds: float = float(state.get("seconds", 0.0))

    def add(self, parts: dict[str, float], seconds: float) -> None:
        for k, v in parts.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.count += 1
        self.seconds += seconds

    def means(self) -> dict[str, float]:
        return {k: v / max(self.count, 1) for k, v in self.sums.items()}

    def state(self) -> dict[str, Any]:
        return {"sums": dict(self.sums), "count": self.count, "seconds": self.seconds}


def _loader(dataset, sampler, per_rank_batch: int, config: TrainConfig, device):
    from relgraph_vision.datasets import collate_fn

    generator = torch.Generator().manual_seed(config.seed)
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=per_rank_batch,
        sampler=sampler,
        num_workers=config.num_workers,
        collate_fn=collate_fn,
        drop_last=sampler.num_samples >= per_rank_batch,
        pin_memory=device.type == "cuda",
        worker_init_fn=tu.worker_init_fn,
        generator=generator,
        persistent_workers=config.num_workers > 0,
    )


def _to_device(images, targets, device):
    images = [img.to(device, non_blocking=True) for img in images]
    targets = [{k: v.to(device, non_blocking=True) for k, v in t.items()} for t in targets]
    return images, targets


def _evaluate(model: nn.Module, dataset, config: TrainConfig) -> dict[str, Any]:
    """METRICS' evaluation on the first ``eval_max_images`` images, RNG untouched."""
    from relgraph_vision.evaluate import evaluate

    was_training = model.training
    model.eval()
    try:
        with tu.preserved_rng(), torch.no_grad():
            subset = tu.FirstImages(dataset, config.eval_max_images)
            return dict(evaluate(model, subset, progress=config.progress))
    finally:
        model.train(was_training)


def _scalars(metrics: dict[str, Any]) -> dict[str, Any]:
    """The JSON-friendly part of an evaluation result."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, (int, float)):
            out[k] = float(v)
        elif isinstance(v, dict):
            out[k] = {str(a): float(b) for a, b in v.items() if isinstance(b, (int, float))}
    return out


class _Run:
    """One call of :func:`train`: state shared by its stages."""

    def __init__(self, config: TrainConfig, out_dir: Path, ctx: tu.DistContext) -> None:
        self.config = config
        self.out = out_dir
        self.ctx = ctx
        self.model_config = config.resolved_model()
        self.ckpt_path = out_dir / "checkpoint.pt"
        self.metrics_path = out_dir / "metrics.jsonl"
        self.curves_path = out_dir / "curves.png"
        if config.batch_size % ctx.world_size:
            raise ValueError(
                f"batch_size {config.batch_size} does not divide among {ctx.world_size} processes"
            )
        self.per_rank_batch = config.batch_size // ctx.world_size

    # -- files written by rank 0 only

    def log(self, record: dict[str, Any]) -> None:
        if self.ctx.is_main:
            with self.metrics_path.open("a", encoding="utf-8") as fh:
                fh.write(json.dumps(record) + "\n")

    def plot(self) -> None:
        if self.ctx.is_main:
            tu.plot_curves(tu.read_jsonl(self.metrics_path), self.curves_path)

    def save_checkpoint(self, state: dict[str, Any]) -> None:
        # every rank's RNG state, so that each resumes its own random stream
        rng = tu.gather_objects(self.ctx, tu.get_rng_state())
        if self.ctx.is_main:
            tu.atomic_save({**state, "rng": rng}, self.ckpt_path)
        tu.barrier(self.ctx)


#: What a resumable checkpoint holds (``_train``'s ``checkpoint()``), and the type of each.
_CHECKPOINT_FIELDS: dict[str, tuple[type, ...]] = {
    "model_config": (str,),
    "model": (dict,),
    "optimizer": (dict, type(None)),
    "scheduler": (dict, type(None)),
    "scaler": (dict,),
    "stage": (int,),
    "stage_iteration": (int,),
    "iteration": (int,),
    "batches": (int,),
    "rng": (list, tuple),
}


def _load_checkpoint(path: Path, model_config: ModelConfig) -> dict[str, Any]:
    """The checkpoint at ``path``, checked: readable, ours, complete, and for ``model_config``.

    Every problem is a ``ValueError`` (``FileNotFoundError`` when absent) whose one line names
    the file and what is wrong, so ``train --resume`` exits 2 instead of failing mid-run.
    """
    from pydantic import ValidationError

    from relgraph_vision.io import ModelFileError, _check_crc

    if not path.exists():
        raise FileNotFoundError(f"cannot resume: no checkpoint at '{path}'")
    if path.is_dir():
        raise ValueError(f"cannot resume: '{path}' is a folder, not a checkpoint")
    try:
        _check_crc(path, what="checkpoint")
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except ModelFileError as err:
        raise ValueError(f"cannot resume: {err}") from err
    except Exception as err:  # truncated zip, pickle or weights_only errors: not readable
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ValueError(
            f"cannot resume: '{path}' is not a readable checkpoint (truncated or corrupt): {first}"
        ) from err
    if not isinstance(ckpt, dict) or ckpt.get("format") != "relgraph-vision-checkpoint":
        held = "a dict of other fields" if isinstance(ckpt, dict) else f"a {type(ckpt).__name__}"
        raise ValueError(
            f"cannot resume: '{path}' is not a relgraph-vision training checkpoint (it holds "
            f"{held}); a run directory's checkpoint.pt is written by `relgraph-vision train`"
        )
    missing = [k for k in _CHECKPOINT_FIELDS if k not in ckpt]
    if missing:
        raise ValueError(
            f"cannot resume: '{path}' is an incomplete checkpoint: no {', '.join(missing)}"
        )
    for key, kinds in _CHECKPOINT_FIELDS.items():
        value = ckpt[key]
        if not isinstance(value, kinds) or (int in kinds and isinstance(value, bool)):
            want = " or ".join("None" if k is type(None) else k.__name__ for k in kinds)
            raise ValueError(
                f"cannot resume: '{path}': field {key!r} must be {want}, got {type(value).__name__}"
            )
    try:
        saved = ModelConfig.model_validate_json(ckpt["model_config"])
    except ValidationError as err:
        problem = err.errors()[0]
        where = ".".join(map(str, problem["loc"])) or "model_config"
        raise ValueError(
            f"cannot resume: '{path}': its model config is not valid ({where}: {problem['msg']})"
        ) from err
    if saved != model_config:
        changed = sorted(
            k for k in type(saved).model_fields if getattr(saved, k) != getattr(model_config, k)
        )
        raise ValueError(
            f"cannot resume '{path}': its model config differs in {', '.join(changed)}; "
            "resume with the run's own config.json"
        )
    return ckpt


def train(
    config: TrainConfig | dict[str, Any],
    out_dir: str | Path,
    *,
    resume: bool = False,
    until: int | None = None,
    time_limit: float | None = None,
) -> dict[str, Any]:
    """Train with the paper's two-stage schedule; write the run's files to ``out_dir``.

    Stage 1 trains backbone, RPN and RoI heads on the detector losses; stage 2 freezes them
    (``requires_grad`` off, norms and dropout in eval mode) and trains MSFA, grasp and relation
    heads on the grasp and relation losses; an optional stage 3 (``stage3_iters``) trains every
    part on all the losses together. Each stage has its own optimizer (``optimizer``, in stages
    2 and 3 ``stage2_optimizer``) whose learning rate is divided by 10 every ``lr_step``
    iterations. Under ``torchrun`` the processes train
    one model with DistributedDataParallel; only rank 0 writes files.

    ``out_dir`` receives ``config.json``, ``checkpoint.pt`` (model, optimizer, scheduler, stage,
    iteration, every rank's RNG states; rewritten every ``checkpoint_every`` iterations),
    ``metrics.jsonl`` (one JSON record per line: ``kind`` "train" with running losses, or
    "eval" with held-out metrics), ``curves.png`` and, at the end, ``model.pt``
    (:func:`relgraph_vision.save_model`).

    Parameters
    ----------
    config : TrainConfig or dict
        The run's settings.
    out_dir : str or pathlib.Path
        The run directory; created if missing.
    resume : bool, default False
        Continue from ``out_dir/checkpoint.pt``: same batches, augmentations and random
        draws as an uninterrupted run with the same config. The iteration counts and
        evaluation/checkpoint settings may differ from the first call (e.g. to train longer).
    until : int, optional
        Stop (with a checkpoint) once this many iterations, counted over both stages, are
        done; resume later to go on. Lets a long run proceed in chunks.
    time_limit : float, optional
        Stop (with a checkpoint) after this many seconds of training in this call.

    Returns
    -------
    dict
        ``iteration`` (done over both stages), ``stage``, ``finished`` (both stages done and
        ``model.pt`` written), ``model`` (its path or None), ``losses`` (last running means),
        ``metrics`` (last evaluation, or {}), ``seconds_per_iter`` ({stage: mean s/iter in
        this call}).

    Raises
    ------
    FileExistsError
        If ``out_dir`` already holds a checkpoint and ``resume`` is False.
    FileNotFoundError
        If ``resume`` is True and there is no checkpoint.
    ValueError
        If the config does not fit (model config changed on resume, batch size not divisible
        among processes, no trainable parameters).
    FloatingPointError
        If a loss becomes NaN or infinite.

    Examples
    --------
    >>> import tempfile
    >>> from relgraph_vision.datasets.synthetic import generate_synthetic
    >>> tmp = tempfile.mkdtemp()
    >>> data = generate_synthetic(f"{tmp}/data", 4, seed=0, size=96, test_fraction=0.25,
    ...                           progress=False)
    >>> model = ModelConfig.preset("cpu", min_size=64, max_size=96)
    >>> config = TrainConfig.preset("cpu", data=str(data), model=model, stage1_iters=1,
    ...                             stage2_iters=1, eval_max_images=1, progress=False,
    ...                             threads=1)
    >>> result = train(config, f"{tmp}/run")
    >>> result["finished"], result["iteration"]
    (True, 2)
    """
    if not isinstance(config, TrainConfig):
        config = TrainConfig.model_validate(config)
    out = Path(out_dir)
    threads = torch.get_num_threads()
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    ctx = tu.setup_distributed(config.device)
    try:
        return _train(config, out, ctx, resume=resume, until=until, time_limit=time_limit)
    finally:
        tu.teardown_distributed(ctx)
        torch.set_num_threads(threads)  # a library call leaves the process as it found it


def _train(config, out, ctx, *, resume, until, time_limit) -> dict[str, Any]:
    from relgraph_vision.config import build_model
    from relgraph_vision.datasets import VMRD, train_transforms
    from relgraph_vision.io import load_weights, save_model

    run = _Run(config, out, ctx)
    if ctx.is_main:
        out.mkdir(parents=True, exist_ok=True)
        if run.ckpt_path.exists() and not resume:
            raise FileExistsError(
                f"'{out}' already holds a run (checkpoint.pt); resume it or choose another --out"
            )
    ckpt = _load_checkpoint(run.ckpt_path, run.model_config) if resume else None
    if ctx.is_main:
        saved = config.model_copy(update={"model": run.model_config})
        (out / "config.json").write_text(saved.model_dump_json(indent=2) + "\n", encoding="utf-8")
        if ckpt is not None:
            tu.truncate_jsonl(run.metrics_path, ckpt["iteration"])
        elif run.metrics_path.exists():
            run.metrics_path.unlink()

    # the datasets first: a wrong --data fails before any model is built
    train_set = VMRD(config.data, split="trainval")
    eval_set = VMRD(config.data, split=config.eval_split) if ctx.is_main else None

    # Same initial weights on every rank (DDP also broadcasts rank 0's); then a per-rank stream.
    tu.seed_everything(config.seed)
    model = build_model(run.model_config)
    if config.init is not None and ckpt is None:
        fresh = load_weights(model, config.init, strict=False)
        run.log({"kind": "init", "iteration": 0, "from": config.init, "fresh": fresh})
        if fresh and ctx.is_main:
            print(
                f"initialised from '{config.init}'; {len(fresh)} weights start fresh "
                f"(listed in {run.metrics_path.name})",
                file=sys.stderr,
            )
    trainable = {name: p.requires_grad for name, p in model.named_parameters()}
    model.to(ctx.device)
    tu.seed_everything(config.seed + 1000 * ctx.rank)

    transform = train_transforms() if config.augment else None
    wrapped = tu.SeededDataset(train_set, transform)
    sampler = tu.ResumableSampler(
        wrapped, num_replicas=ctx.world_size, rank=ctx.rank, seed=config.seed
    )
    stream = tu.BatchStream(
        _loader(wrapped, sampler, run.per_rank_batch, config, ctx.device), sampler
    )

    iteration, batches, stage, stage_iter = 0, 0, 1, 0
    window = _Window()
    last_metrics: dict[str, Any] = {}
    if ckpt is not None:
        from relgraph_vision.io import _check_state

        _check_state(run.ckpt_path, model, ckpt["model"])  # ModelFileError naming the weights
        model.load_state_dict(ckpt["model"])
        iteration, batches = ckpt["iteration"], ckpt["batches"]
        stage, stage_iter = ckpt["stage"], ckpt["stage_iteration"]
        window = _Window(ckpt.get("window"))
        last_metrics = ckpt.get("metrics", {})
        rng = ckpt["rng"]
        tu.set_rng_state(rng[ctx.rank] if ctx.rank < len(rng) else rng[0])
    # The loop below moves on past finished stages; each new stage gets a fresh optimizer.
    totals = {1: config.stage1_iters, 2: config.stage2_iters, 3: config.stage3_iters}

    amp_dtype = torch.float16 if ctx.device.type == "cuda" else torch.bfloat16
    scaler = torch.amp.GradScaler(ctx.device.type, enabled=config.amp and ctx.device.type == "cuda")
    timings: dict[int, list[float]] = {1: [], 2: [], 3: []}
    started = time.monotonic()
    stopped = False
    data = stream(batches)

    def checkpoint(optimizer, scheduler) -> None:
        run.save_checkpoint(
            {
                "format": "relgraph-vision-checkpoint",
                "model_config": run.model_config.model_dump_json(),
                "model": _unwrap(model).state_dict(),
                "optimizer": optimizer.state_dict() if optimizer is not None else None,
                "scheduler": scheduler.state_dict() if scheduler is not None else None,
                "scaler": scaler.state_dict(),
                "stage": stage,
                "stage_iteration": stage_iter,
                "iteration": iteration,
                "batches": batches,
                "window": window.state(),
                "metrics": last_metrics,
            }
        )

    def evaluate_now() -> None:
        nonlocal last_metrics
        if ctx.is_main and eval_set is not None:
            last_metrics = _scalars(_evaluate(_unwrap(model), eval_set, config))
            run.log(
                {"kind": "eval", "iteration": iteration, "stage": stage, "metrics": last_metrics}
            )
        tu.barrier(ctx)
        _train_mode(model, stage)

    try:
        for this_stage, total in totals.items():
            if this_stage < stage or stopped or (this_stage > stage and total == 0):
                continue
            if this_stage > stage:
                stage, stage_iter = this_stage, 0
            if stage_iter >= total:
                continue
            params = _set_stage(_unwrap(model), stage, trainable)
            optimizer = _optimizer(params, stage, config)
            scheduler = torch.optim.lr_scheduler.StepLR(
                optimizer, step_size=config.lr_step or 10**12, gamma=0.1
            )
            if ckpt is not None and ckpt["stage"] == stage and ckpt["optimizer"] is not None:
                optimizer.load_state_dict(ckpt["optimizer"])
                scheduler.load_state_dict(ckpt["scheduler"])
                scaler.load_state_dict(ckpt["scaler"])
            ckpt = None  # a later stage starts afresh
            model = _unwrap(model)
            if ctx.distributed:
                model = nn.parallel.DistributedDataParallel(
                    model,
                    device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None,
                    # a head batch may leave a head branch unused (no grasp, no pair)
                    find_unused_parameters=stage >= 2,
                )
            _train_mode(model, stage)
            bar = _progress(config, ctx, stage, stage_iter, total)
            while stage_iter < total and not stopped:
                tic = time.perf_counter()
                images, targets = _to_device(*next(data), ctx.device)
                with torch.autocast(ctx.device.type, dtype=amp_dtype, enabled=config.amp):
                    losses = model(images, targets, detector_only=stage == 1)
                loss, parts = _stage_loss(losses, stage, iteration + 1)
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                if config.clip_grad_norm is not None:
                    scaler.unscale_(optimizer)
                    nn.utils.clip_grad_norm_(params, config.clip_grad_norm)
                scaler.step(optimizer)
                scaler.update()
                lr = optimizer.param_groups[0]["lr"]
                scheduler.step()
                iteration, batches, stage_iter = iteration + 1, batches + 1, stage_iter + 1
                seconds = time.perf_counter() - tic
                timings[stage].append(seconds)
                window.add(parts, seconds)
                bar.update(1)
                bar.set_postfix(_postfix(window.means()), refresh=False)
                stage_done = stage_iter == total
                if iteration % config.log_every == 0 or stage_done:
                    means = tu.mean_over_ranks(ctx, window.means())
                    run.log(
                        {
                            "kind": "train",
                            "iteration": iteration,
                            "stage": stage,
                            "lr": lr,
                            "loss": sum(means.values()),
                            "losses": means,
                            "s_per_iter": window.seconds / max(window.count, 1),
                        }
                    )
                    window = _Window()
                if (config.eval_every and iteration % config.eval_every == 0) or stage_done:
                    evaluate_now()
                stopped = until is not None and iteration >= until
                if time_limit is not None:
                    # one rank out of time stops them all, at the same iteration
                    stopped |= tu.any_rank(ctx, time.monotonic() - started > time_limit)
                if stopped or stage_done or iteration % config.checkpoint_every == 0:
                    checkpoint(optimizer, scheduler)
                    run.plot()
            bar.close()
    finally:
        data.close()

    finished = stage_iter >= totals[stage] and not any(totals[s] for s in totals if s > stage)
    model_path = None
    if finished:
        if ctx.is_main:
            model_path = save_model(_unwrap(model).eval(), out / "model.pt")
        tu.barrier(ctx)
    if ctx.is_main:
        run.plot()
    return {
        "iteration": iteration,
        "stage": stage,
        "finished": finished,
        "model": str(model_path) if model_path else None,
        "losses": window.means() if window.count else _last_losses(run),
        "metrics": last_metrics,
        "seconds_per_iter": {s: sum(t) / len(t) for s, t in timings.items() if t},
    }


def _last_losses(run: _Run) -> dict[str, float]:
    records = [r for r in tu.read_jsonl(run.metrics_path) if r.get("kind") == "train"]
    return records[-1]["losses"] if records else {}


def _postfix(means: dict[str, float]) -> dict[str, str]:
    short = {k.removeprefix("loss_"): f"{v:.3f}" for k, v in means.items()}
    return {"loss": f"{sum(means.values()):.3f}", **short}


def _progress(config, ctx, stage: int, done: int, total: int):
    from tqdm.auto import tqdm

    return tqdm(
        total=total,
        initial=done,
        desc=f"stage {stage}",
        unit="it",
        disable=not (config.progress and ctx.is_main),
        dynamic_ncols=True,
        file=sys.stderr,
    )


# ----------------------------------------------------------------------------- ablation

#: Table I's variants: (name, msfa, intersection), in the paper's row order.
ABLATION_VARIANTS = (
    ("baseline", False, False),
    ("msfa", True, False),
    ("intersection", False, True),
    ("msfa+intersection", True, True),
)


def ablation(
    config: TrainConfig | dict[str, Any],
    out_dir: str | Path,
    *,
    resume: bool = False,
    eval_max_images: int | None = None,
) -> list[dict[str, Any]]:
    """Train and evaluate the paper's Table I: MSFA on/off × intersection feature on/off.

    Stage 1 (backbone + detector) does not depend on either switch, so it is trained once,
    in ``out_dir/stage1``; each variant (its model config with ``msfa`` and ``intersection``
    set) then starts from that detector and trains its own stage 2 in ``out_dir/<variant>``.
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

    Returns
    -------
    list of dict
        One row per variant, in Table I's order: ``variant``, ``msfa``, ``intersection`` and
        the evaluation's figures (``mAP``, ``OR``, ``OP``, ``IA``, ...).

    Raises
    ------
    FileExistsError
        If a run directory already holds a run and ``resume`` is False.
    ValueError
        Under torchrun (``WORLD_SIZE`` > 1).
    """
    from relgraph_vision.datasets import VMRD
    from relgraph_vision.io import load_model

    if not isinstance(config, TrainConfig):
        config = TrainConfig.model_validate(config)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise ValueError("the ablation runs in one process; start it without torchrun")
    out = Path(out_dir)
    base = config.resolved_model().model_dump()
    shared = out / "stage1"
    if not (shared / "model.pt").exists():
        detector = config.model_copy(update={"stage2_iters": 0, "stage3_iters": 0})
        resumable = resume and (shared / "checkpoint.pt").exists()
        if not train(detector, shared, resume=resumable)["finished"]:
            raise RuntimeError(f"the shared stage 1 in '{shared}' stopped before its end")
    rows = []
    for name, msfa, intersection in ABLATION_VARIANTS:
        model_config = ModelConfig.model_validate(
            {**base, "msfa": msfa, "intersection": intersection}
        )
        variant = config.model_copy(update={"model": model_config})
        run_dir = out / name
        if not (run_dir / "model.pt").exists():
            if not (resume and (run_dir / "checkpoint.pt").exists()):
                _fork_stage1(shared, run_dir, model_config, config.seed)
            if not train(variant, run_dir, resume=True)["finished"]:
                raise RuntimeError(f"ablation variant {name!r} stopped before its end")
        model = load_model(run_dir / "model.pt", device=tu.resolve_device(config.device, 0))
        dataset = VMRD(config.data, split=config.eval_split)
        metrics = _evaluate(
            model, dataset, config.model_copy(update={"eval_max_images": eval_max_images})
        )
        rows.append(
            {"variant": name, "msfa": msfa, "intersection": intersection, **_scalars(metrics)}
        )
    (out / "ablation.json").write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return rows


def _fork_stage1(shared: Path, run_dir: Path, model_config: ModelConfig, seed: int) -> None:
    """Start ``run_dir`` at the end of the shared stage 1, with ``model_config``'s fresh heads."""
    from relgraph_vision.config import build_model

    if (run_dir / "checkpoint.pt").exists():
        raise FileExistsError(f"'{run_dir}' already holds a run; pass resume to continue it")
    ckpt = torch.load(shared / "checkpoint.pt", map_location="cpu", weights_only=True)
    tu.seed_everything(seed)  # the heads start as in a run of this variant from scratch
    state = build_model(model_config).state_dict()
    detector = {k: v for k, v in ckpt["model"].items() if k.startswith(_DETECTOR_PREFIXES)}
    unfit = [k for k, v in detector.items() if k not in state or state[k].shape != v.shape]
    if unfit:
        raise ValueError(f"the shared detector does not fit {model_config}: {', '.join(unfit[:3])}")
    state.update(detector)
    run_dir.mkdir(parents=True, exist_ok=True)
    fork = {**ckpt, "model_config": model_config.model_dump_json(), "model": state}
    fork.update(optimizer=None, scheduler=None)  # stage 2 starts with its own optimizer
    tu.atomic_save(fork, run_dir / "checkpoint.pt")
    shutil.copyfile(shared / "metrics.jsonl", run_dir / "metrics.jsonl")


def format_ablation(rows: Sequence[dict[str, Any]]) -> str:
    """Lay ablation rows out like the paper's Table I (percentages).

    Examples
    --------
    >>> print(format_ablation([{"msfa": True, "intersection": False, "mAP": 0.9,
    ...                         "OR": 0.875, "OP": 0.8, "IA": 0.5}]))
    MSFA  Intersection    mAP     OR     OP     IA
    ✓                    90.0   87.5   80.0   50.0
    """
    lines = [f"{'MSFA':<5} {'Intersection':<12} {'mAP':>6} {'OR':>6} {'OP':>6} {'IA':>6}"]
    for row in rows:
        figures = " ".join(
            f"{100 * row[k]:6.1f}" if isinstance(row.get(k), float) else f"{'–':>6}"
            for k in ("mAP", "OR", "OP", "IA")
        )
        marks = f"{'✓' if row['msfa'] else '':<5} {'✓' if row['intersection'] else '':<12}"
        lines.append(f"{marks} {figures}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- command line

# (flag, TrainConfig field, type, help); every one overrides the preset or --config file.
_OVERRIDES = (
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
    parser.add_argument("--data", metavar="DIR", help="dataset folder in the VMRD layout")
    parser.add_argument(
        "--config", metavar="CFG.json", help="TrainConfig JSON (a run's config.json works)"
    )
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="settings preset (default: cpu unless --config is given)",
    )
    for flag, field, kind, text in _OVERRIDES:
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


def _config_from_args(args: argparse.Namespace, run_dir: Path | None = None) -> TrainConfig:
    """Preset or JSON file (or, resuming, the run's config.json), then the flags on top."""
    from pydantic import ValidationError

    values: dict[str, Any] = {}
    if args.preset is not None or args.config is None:
        saved = run_dir / "config.json" if run_dir is not None else None
        if args.preset is None and saved is not None and saved.exists():
            from relgraph._guard import read_json

            values = read_json(saved, what="TrainConfig JSON object")
            if not isinstance(values, dict):
                raise ValueError(f"{saved}: expected a JSON object of TrainConfig fields")
        else:
            values = {"model": args.preset or "cpu", **PRESETS[args.preset or "cpu"]}
    if args.config is not None:
        from relgraph._guard import InputError, read_json

        loaded = read_json(args.config, what="TrainConfig JSON object")  # one-line errors
        if not isinstance(loaded, dict):
            raise InputError(
                f"{args.config}: expected a JSON object of TrainConfig fields (as a run's "
                f"config.json), got {type(loaded).__name__}"
            )
        values.update(loaded)
    for _, field, _, _ in _OVERRIDES:
        if getattr(args, field) is not None:
            values[field] = getattr(args, field)
    for field in ("augment", "amp", "progress"):
        if getattr(args, field) is not None:
            values[field] = getattr(args, field)
    if args.data is not None:
        values["data"] = args.data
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
    shown = [f"{k} {100 * metrics[k]:.1f}" for k in keys if isinstance(metrics.get(k), float)]
    if shown:
        print("held-out: " + ", ".join(shown))


def run_train(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision train``; return the exit status (0: trained or stopped cleanly)."""
    out = Path(args.out)
    config = _config_from_args(args, out if args.resume else None)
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


def run_ablation(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision ablation``: train the four variants and print Table I."""
    config = _config_from_args(args)
    rows = ablation(config, args.out, resume=args.resume, eval_max_images=args.eval_images)
    print(format_ablation(rows))
    return 0
