"""Training settings: ``TrainConfig``, its presets and the losses and modules of each stage.

The ``cpu`` preset fits a 2-core CPU; ``vgg16`` and ``resnet101`` share the paper's schedule.
"""

from __future__ import annotations

import os
from typing import Annotated, Any, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from relgraph_vision.config import ModelConfig
from relgraph_vision.model import MASK_LOSS_KEY, PAIR_LOSS_KEY

__all__ = [
    "DETECTOR_LOSSES",
    "DETECTOR_PREFIXES",
    "HEAD_LOSSES",
    "MASK_LOSSES",
    "PAPER_SCHEDULE",
    "PRESETS",
    "STAGE_LOSSES",
    "STAGE_MODULES",
    "PresetName",
    "TrainConfig",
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
#: The mask branch's and the pair network's losses, summed in stage 2 by a model that has them
#: (v4's; a stage sums the keys the model returns, so older models train as before).
MASK_LOSSES = (MASK_LOSS_KEY, PAIR_LOSS_KEY)
#: The losses each stage sums, and the modules it trains (3: the joint stage).
STAGE_LOSSES: dict[int, tuple[str, ...]] = {
    1: DETECTOR_LOSSES,
    2: HEAD_LOSSES + MASK_LOSSES,
    3: DETECTOR_LOSSES + HEAD_LOSSES + MASK_LOSSES,
}
STAGE_MODULES: dict[int, tuple[str, ...]] = {
    1: ("backbone", "rpn", "roi_heads"),
    2: ("msfa", "grasp_head", "relation_head", "mask_head"),
}
STAGE_MODULES[3] = STAGE_MODULES[1] + STAGE_MODULES[2]
DETECTOR_PREFIXES = tuple(f"{name}." for name in STAGE_MODULES[1])

PresetName = Literal["cpu", "cpu-rgbd", "vgg16", "resnet101"]

#: Iterations of one epoch of VMRD's 4,233 trainval images at the paper's batch 8 (rounded down).
_VMRD_EPOCH_ITERS = 4233 // 8

#: The paper's schedule: batch 8, lr 1e-3 divided by 10 every 10,000 iterations, 100 epochs for
#: the detector and 200 for the heads, here of VMRD's 4,233 trainval images (_VMRD_EPOCH_ITERS).
#: The paper names no optimiser: stage 1 uses SGD with momentum (Faster R-CNN's), stage 2 AdamW
#: (see TrainConfig.stage2_optimizer: with SGD the relation head of our CPU model stayed at the
#: prior). The ``vgg16`` and ``resnet101`` presets both train on it.
PAPER_SCHEDULE: dict[str, Any] = {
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
}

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
    "vgg16": dict(PAPER_SCHEDULE),
    "resnet101": dict(PAPER_SCHEDULE),
}
#: "cpu"'s schedule for "cpu"'s network with the mask branch and the relation head that reads
#: masks and depth (v4).
PRESETS["cpu-rgbd"] = dict(PRESETS["cpu"])


class TrainConfig(BaseModel):
    """Everything a training run depends on; saved as ``config.json`` in the run directory.

    Parameters
    ----------
    data : str or tuple of str
        A dataset folder in the VMRD layout (``ImageSets/Main/trainval.txt`` and ``test.txt``),
        a real VMRD copy or one written by ``relgraph-vision synth``; or several, read as one
        dataset (``VMRD`` of the folders: training draws from every folder's ``trainval``,
        the periodic evaluation reads every folder's ``eval_split``).
    model : ModelConfig or {"cpu", "cpu-rgbd", "vgg16", "resnet101"}, default "cpu"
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
    trainable_backbone_layers : int or None, default None
        In stages 1 and 3, train only the backbone's last (deepest) this many stages, as
        torchvision's detection models' argument of that name; 0 freezes the backbone, so the
        RPN and box head fine-tune on the features the other heads were trained on and those
        heads stay valid (None: the whole backbone trains).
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

    data: str | tuple[str, ...]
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
    trainable_backbone_layers: Annotated[int, Field(ge=0)] | None = None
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
        if isinstance(value, (list, tuple)):
            return tuple(os.fspath(v) if isinstance(v, os.PathLike) else v for v in value)
        return os.fspath(value) if isinstance(value, os.PathLike) else value

    @field_validator("data")
    @classmethod
    def _check_folders(cls, value: str | tuple[str, ...]) -> str | tuple[str, ...]:
        if isinstance(value, tuple):
            if not value:
                raise ValueError("no dataset folder: give one or more")
            repeated = sorted({v for v in value if value.count(v) > 1})
            if repeated:
                raise ValueError(f"dataset folders given twice: {', '.join(repeated)}")
            if len(value) == 1:
                return value[0]
        return value

    @property
    def data_folders(self) -> tuple[str, ...]:
        """``data`` as a tuple of folders (one or more)."""
        return self.data if isinstance(self.data, tuple) else (self.data,)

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
        """The preset ``name`` ("cpu", "cpu-rgbd", "vgg16", "resnet101") with ``overrides`` applied.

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
        ValueError: unknown preset 'tiny'; presets are cpu, cpu-rgbd, resnet101, vgg16
        """
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; presets are {', '.join(sorted(PRESETS))}")
        return cls.model_validate({"model": name, **PRESETS[name], **overrides})

    def resolved_model(self) -> ModelConfig:
        """The model's ``ModelConfig``, looking a preset name up."""
        if isinstance(self.model, ModelConfig):
            return self.model
        return ModelConfig.preset(self.model)
