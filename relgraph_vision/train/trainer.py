"""The training loop: a small ``Trainer`` (stage, step, checkpoint, evaluate) behind :func:`train`.

One process or many under torchrun (DistributedDataParallel); a resumed run is bit-identical.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn

from relgraph.guard import write_atomic
from relgraph_vision.outputs import refuse_existing
from relgraph_vision.train import _utils as tu
from relgraph_vision.train.checkpoint import CHECKPOINT_FORMAT, load_checkpoint
from relgraph_vision.train.config import STAGE_LOSSES, STAGE_MODULES, TrainConfig

__all__ = [
    "RUN_FILES",
    "RUN_OPTION",
    "Trainer",
    "evaluate_subset",
    "make_optimizer",
    "scalar_metrics",
    "train",
]


#: The files a run writes in its folder: any of them means the folder holds a run.
RUN_FILES = ("config.json", "checkpoint.pt", "metrics.jsonl", "curves.png", "model.pt")
#: The option that names a run folder, for the messages.
RUN_OPTION = "--out"


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def _frozen_backbone_stages(model: nn.Module, layers: int | None) -> list[str]:
    """The backbone stages that ``trainable_backbone_layers=layers`` keeps frozen, shallow first."""
    if layers is None:
        return []
    stages = getattr(model.backbone, "stages", None)
    if not isinstance(stages, nn.ModuleDict):
        raise ValueError(
            "trainable_backbone_layers needs a backbone of named stages (build_backbone's); "
            f"this model's backbone is a {type(model.backbone).__name__}"
        )
    names = list(stages)
    if layers > len(names):
        raise ValueError(
            f"trainable_backbone_layers is {layers}, but the backbone has {len(names)} stages "
            f"({', '.join(names)})"
        )
    return names[: len(names) - layers]


def _set_stage(
    model: nn.Module,
    stage: int,
    trainable: dict[str, bool],
    trainable_backbone_layers: int | None = None,
) -> list[nn.Parameter]:
    """Make only ``stage``'s modules trainable; return their parameters.

    ``trainable`` holds each parameter's ``requires_grad`` as built, so parts the model
    itself keeps frozen (e.g. a backbone's first blocks) stay frozen in their stage; the
    backbone stages ``trainable_backbone_layers`` leaves out stay frozen as well.
    """
    frozen = tuple(
        f"backbone.stages.{name}."
        for name in _frozen_backbone_stages(model, trainable_backbone_layers)
    )
    owned = {
        name
        for attr in STAGE_MODULES[stage]
        if getattr(model, attr, None) is not None
        for name, _ in getattr(model, attr).named_parameters(prefix=attr)
        if not name.startswith(frozen)
    }
    params = []
    for name, param in model.named_parameters():
        param.requires_grad_(name in owned and trainable[name])
        if param.requires_grad:
            params.append(param)
    if not params:
        raise ValueError(
            f"stage {stage}: the model has no trainable parameters in "
            f"{', '.join(STAGE_MODULES[stage])}"
        )
    return params


def make_optimizer(params: list[nn.Parameter], stage: int, config: TrainConfig):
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


def _train_mode(model: nn.Module, stage: int, trainable_backbone_layers: int | None = None) -> None:
    """Train mode, except that frozen parts keep eval-mode norms and dropout: the detector in
    stage 2, the backbone stages ``trainable_backbone_layers`` leaves out in stages 1 and 3."""
    model.train()
    net = _unwrap(model)
    if stage == 2:
        frozen = [getattr(net, attr) for attr in STAGE_MODULES[1]]
    else:
        names = _frozen_backbone_stages(net, trainable_backbone_layers)
        frozen = [net.backbone.stages[name] for name in names]
    for part in frozen:
        for module in part.modules():
            if isinstance(module, (nn.modules.batchnorm._BatchNorm, nn.Dropout)):
                module.eval()


def _stage_loss(losses: dict[str, torch.Tensor], stage: int, iteration: int):
    """The stage's summed loss and its parts as floats; raises on a non-finite value."""
    keys = [k for k in STAGE_LOSSES[stage] if k in losses]
    if not keys:
        raise KeyError(
            f"stage {stage}: the model returned none of {', '.join(STAGE_LOSSES[stage])} "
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


def evaluate_subset(model: nn.Module, dataset, config: TrainConfig) -> dict[str, Any]:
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


def scalar_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """The JSON-friendly part of an evaluation result."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, (int, float)):
            out[k] = float(v)
        elif isinstance(v, dict):
            out[k] = {str(a): float(b) for a, b in v.items() if isinstance(b, (int, float))}
    return out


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


class Trainer:
    """One call of :func:`train`: the model, its data stream and the state its stages share.

    Built from a config and a run directory (checking both, loading the checkpoint when
    resuming); :meth:`run` then trains each unfinished stage (:meth:`train_stage`), one
    :meth:`step` at a time, logging, evaluating (:meth:`evaluate`) and writing checkpoints
    (:meth:`checkpoint`) on the config's schedule. Only rank 0 writes files.
    """

    def __init__(
        self, config: TrainConfig, out: Path, ctx: tu.DistContext, *, resume: bool
    ) -> None:
        from relgraph_vision.config import build_model
        from relgraph_vision.datasets import VMRD, train_transforms
        from relgraph_vision.io import check_state, load_weights

        self.config = config
        self.out = out
        self.ctx = ctx
        self.model_config = config.resolved_model()
        self.ckpt_path = out / "checkpoint.pt"
        self.metrics_path = out / "metrics.jsonl"
        self.curves_path = out / "curves.png"
        if config.batch_size % ctx.world_size:
            raise ValueError(
                f"batch_size {config.batch_size} does not divide among {ctx.world_size} processes"
            )
        self.per_rank_batch = config.batch_size // ctx.world_size
        if ctx.is_main:
            if not resume:  # a run's files are never replaced by a new run, checkpoint or not
                hint = (
                    f"resume it (--resume) or choose another {RUN_OPTION}"
                    if self.ckpt_path.exists()
                    else f"it has no checkpoint.pt to resume from; choose another {RUN_OPTION}"
                )
                refuse_existing(out, RUN_FILES, what="a run", hint=hint)
            out.mkdir(parents=True, exist_ok=True)
        ckpt = load_checkpoint(self.ckpt_path, self.model_config) if resume else None
        if ctx.is_main:
            saved = config.model_copy(update={"model": self.model_config})
            write_atomic(out / "config.json", saved.model_dump_json(indent=2) + "\n")
            if ckpt is not None:
                tu.truncate_jsonl(self.metrics_path, ckpt["iteration"])

        # the datasets first: a wrong --data fails before any model is built
        train_set = VMRD(config.data_folders, split="trainval")
        self.eval_set = VMRD(config.data_folders, split=config.eval_split) if ctx.is_main else None

        # Same initial weights on every rank (DDP also broadcasts rank 0's); then a per-rank stream.
        tu.seed_everything(config.seed)
        model = build_model(self.model_config)
        if config.init is not None and ckpt is None:
            fresh = load_weights(model, config.init, strict=False)
            self.log({"kind": "init", "iteration": 0, "from": config.init, "fresh": fresh})
            if fresh and ctx.is_main:
                print(
                    f"initialised from '{config.init}'; {len(fresh)} weights start fresh "
                    f"(listed in {self.metrics_path.name})",
                    file=sys.stderr,
                )
        self.trainable = {name: p.requires_grad for name, p in model.named_parameters()}
        model.to(ctx.device)
        self.model: nn.Module = model
        tu.seed_everything(config.seed + 1000 * ctx.rank)

        transform = train_transforms() if config.augment else None
        wrapped = tu.SeededDataset(train_set, transform)
        sampler = tu.ResumableSampler(
            wrapped, num_replicas=ctx.world_size, rank=ctx.rank, seed=config.seed
        )
        self.stream = tu.BatchStream(
            _loader(wrapped, sampler, self.per_rank_batch, config, ctx.device), sampler
        )

        self.iteration, self.batches, self.stage, self.stage_iter = 0, 0, 1, 0
        self.window = _Window()
        self.last_metrics: dict[str, Any] = {}
        if ckpt is not None:
            check_state(self.ckpt_path, model, ckpt["model"])  # ModelFileError naming the weights
            model.load_state_dict(ckpt["model"])
            self.iteration, self.batches = ckpt["iteration"], ckpt["batches"]
            self.stage, self.stage_iter = ckpt["stage"], ckpt["stage_iteration"]
            self.window = _Window(ckpt.get("window"))
            self.last_metrics = ckpt.get("metrics", {})
            rng = ckpt["rng"]
            tu.set_rng_state(rng[ctx.rank] if ctx.rank < len(rng) else rng[0])
        # The checkpoint's optimizer state, for the stage it was written in (then dropped).
        self.ckpt = ckpt
        # run() moves on past finished stages; each new stage gets a fresh optimizer.
        self.totals = {1: config.stage1_iters, 2: config.stage2_iters, 3: config.stage3_iters}

        self.amp_dtype = torch.float16 if ctx.device.type == "cuda" else torch.bfloat16
        self.scaler = torch.amp.GradScaler(
            ctx.device.type, enabled=config.amp and ctx.device.type == "cuda"
        )
        self.timings: dict[int, list[float]] = {1: [], 2: [], 3: []}
        self.started = time.monotonic()
        self.stopped = False

    # -- files written by rank 0 only

    def log(self, record: dict[str, Any]) -> None:
        """Append ``record`` to ``metrics.jsonl``."""
        if self.ctx.is_main:
            with self.metrics_path.open("a", encoding="utf-8") as fh:
                fh.write(json.dumps(record) + "\n")

    def plot(self) -> None:
        """Redraw ``curves.png`` from ``metrics.jsonl``."""
        if self.ctx.is_main:
            tu.plot_curves(tu.read_jsonl(self.metrics_path), self.curves_path)

    def checkpoint(self, optimizer: Any, scheduler: Any) -> None:
        """Write ``checkpoint.pt``: everything a resumed run needs to go on bit for bit."""
        state = {
            "format": CHECKPOINT_FORMAT,
            "model_config": self.model_config.model_dump_json(),
            "model": _unwrap(self.model).state_dict(),
            "optimizer": optimizer.state_dict() if optimizer is not None else None,
            "scheduler": scheduler.state_dict() if scheduler is not None else None,
            "scaler": self.scaler.state_dict(),
            "stage": self.stage,
            "stage_iteration": self.stage_iter,
            "iteration": self.iteration,
            "batches": self.batches,
            "window": self.window.state(),
            "metrics": self.last_metrics,
        }
        # every rank's RNG state, so that each resumes its own random stream
        rng = tu.gather_objects(self.ctx, tu.get_rng_state())
        if self.ctx.is_main:
            tu.atomic_save({**state, "rng": rng}, self.ckpt_path)
        tu.barrier(self.ctx)

    def evaluate(self) -> None:
        """Evaluate on the held-out split (rank 0) and log it; the RNG streams stay untouched."""
        if self.ctx.is_main and self.eval_set is not None:
            self.last_metrics = scalar_metrics(
                evaluate_subset(_unwrap(self.model), self.eval_set, self.config)
            )
            self.log(
                {
                    "kind": "eval",
                    "iteration": self.iteration,
                    "stage": self.stage,
                    "metrics": self.last_metrics,
                }
            )
        tu.barrier(self.ctx)
        _train_mode(self.model, self.stage, self.config.trainable_backbone_layers)

    # -- training

    def run(self, *, until: int | None, time_limit: float | None) -> dict[str, Any]:
        """Train every stage not yet done, stopping early at ``until`` or ``time_limit``."""
        self.started = time.monotonic()
        data = self.stream(self.batches)
        try:
            for stage, total in self.totals.items():
                if stage < self.stage or self.stopped or (stage > self.stage and total == 0):
                    continue
                if stage > self.stage:
                    self.stage, self.stage_iter = stage, 0
                if self.stage_iter < total:
                    self.train_stage(data, total, until=until, time_limit=time_limit)
        finally:
            data.close()
        return self.finish()

    def train_stage(
        self, data: Any, total: int, *, until: int | None, time_limit: float | None
    ) -> None:
        """Train the current stage up to ``total`` iterations with its own optimizer."""
        config, ctx, stage = self.config, self.ctx, self.stage
        params = _set_stage(
            _unwrap(self.model), stage, self.trainable, config.trainable_backbone_layers
        )
        optimizer = make_optimizer(params, stage, config)
        scheduler = torch.optim.lr_scheduler.StepLR(
            optimizer, step_size=config.lr_step or 10**12, gamma=0.1
        )
        ckpt = self.ckpt
        if ckpt is not None and ckpt["stage"] == stage and ckpt["optimizer"] is not None:
            optimizer.load_state_dict(ckpt["optimizer"])
            scheduler.load_state_dict(ckpt["scheduler"])
            # the saved state holds the old step size: a resumed run given --lr-step follows it
            scheduler.step_size = config.lr_step or 10**12
            self.scaler.load_state_dict(ckpt["scaler"])
        self.ckpt = None  # a later stage starts afresh
        model = _unwrap(self.model)
        if ctx.distributed:
            model = nn.parallel.DistributedDataParallel(
                model,
                device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None,
                # a head batch may leave a head branch unused (no grasp, no pair)
                find_unused_parameters=stage >= 2,
            )
        self.model = model
        _train_mode(model, stage, config.trainable_backbone_layers)
        bar = _progress(config, ctx, stage, self.stage_iter, total)
        while self.stage_iter < total and not self.stopped:
            lr = self.step(data, optimizer, scheduler, params)
            bar.update(1)
            bar.set_postfix(_postfix(self.window.means()), refresh=False)
            stage_done = self.stage_iter == total
            if self.iteration % config.log_every == 0 or stage_done:
                self.log_window(lr)
            if (config.eval_every and self.iteration % config.eval_every == 0) or stage_done:
                self.evaluate()
            self.stopped = until is not None and self.iteration >= until
            if time_limit is not None:
                # one rank out of time stops them all, at the same iteration
                self.stopped |= tu.any_rank(ctx, time.monotonic() - self.started > time_limit)
            if self.stopped or stage_done or self.iteration % config.checkpoint_every == 0:
                self.checkpoint(optimizer, scheduler)
                self.plot()
        bar.close()

    def step(self, data: Any, optimizer: Any, scheduler: Any, params: list[nn.Parameter]) -> float:
        """One iteration on the next batch of ``data``; return the learning rate it used."""
        config, device, stage = self.config, self.ctx.device, self.stage
        tic = time.perf_counter()
        images, targets = _to_device(*next(data), device)
        # depth is an input of the model, not a target (None for data without depth/)
        depths = [t.pop("depth", None) for t in targets]
        if all(d is None for d in depths):
            depths = None
        with torch.autocast(device.type, dtype=self.amp_dtype, enabled=config.amp):
            losses = self.model(images, targets, depths=depths, detector_only=stage == 1)
        loss, parts = _stage_loss(losses, stage, self.iteration + 1)
        optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        if config.clip_grad_norm is not None:
            self.scaler.unscale_(optimizer)
            nn.utils.clip_grad_norm_(params, config.clip_grad_norm)
        self.scaler.step(optimizer)
        self.scaler.update()
        lr = optimizer.param_groups[0]["lr"]
        scheduler.step()
        self.iteration, self.batches = self.iteration + 1, self.batches + 1
        self.stage_iter += 1
        seconds = time.perf_counter() - tic
        self.timings[stage].append(seconds)
        self.window.add(parts, seconds)
        return lr

    def log_window(self, lr: float) -> None:
        """Log the running losses since the last record (means over ranks), then reset them."""
        means = tu.mean_over_ranks(self.ctx, self.window.means())
        self.log(
            {
                "kind": "train",
                "iteration": self.iteration,
                "stage": self.stage,
                "lr": lr,
                "loss": sum(means.values()),
                "losses": means,
                "s_per_iter": self.window.seconds / max(self.window.count, 1),
            }
        )
        self.window = _Window()

    def finish(self) -> dict[str, Any]:
        """Write ``model.pt`` if every stage is done; return :func:`train`'s result."""
        from relgraph_vision.io import save_model

        totals, stage = self.totals, self.stage
        finished = self.stage_iter >= totals[stage] and not any(
            totals[s] for s in totals if s > stage
        )
        model_path = None
        if finished:
            if self.ctx.is_main:
                model_path = save_model(_unwrap(self.model).eval(), self.out / "model.pt")
            tu.barrier(self.ctx)
        if self.ctx.is_main:
            self.plot()
        return {
            "iteration": self.iteration,
            "stage": stage,
            "finished": finished,
            "model": str(model_path) if model_path else None,
            "losses": self.window.means() if self.window.count else self._last_losses(),
            "metrics": self.last_metrics,
            "seconds_per_iter": {s: sum(t) / len(t) for s, t in self.timings.items() if t},
        }

    def _last_losses(self) -> dict[str, float]:
        records = [r for r in tu.read_jsonl(self.metrics_path) if r.get("kind") == "train"]
        return records[-1]["losses"] if records else {}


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
        If ``out_dir`` already holds a run (any of :data:`RUN_FILES`, a finished run whose
        ``checkpoint.pt`` was deleted included) and ``resume`` is False.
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
    >>> from relgraph_vision.config import ModelConfig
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
        trainer = Trainer(config, out, ctx, resume=resume)
        return trainer.run(until=until, time_limit=time_limit)
    finally:
        tu.teardown_distributed(ctx)
        torch.set_num_threads(threads)  # a library call leaves the process as it found it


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
