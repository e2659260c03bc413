"""Training checkpoints: what one holds, and the checks before a run resumes from one.

Every problem is one line naming the file, so ``train --resume`` exits 2 instead of failing mid-run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError

from relgraph_vision.config import ModelConfig
from relgraph_vision.io import ModelFileError, check_crc, load_failure

__all__ = ["CHECKPOINT_FIELDS", "CHECKPOINT_FORMAT", "load_checkpoint"]

#: The ``format`` field of a training checkpoint (a model file's is ``io.FORMAT``).
CHECKPOINT_FORMAT = "relgraph-vision-checkpoint"

#: What a resumable checkpoint holds (``Trainer.checkpoint``), and the type of each.
CHECKPOINT_FIELDS: dict[str, tuple[type, ...]] = {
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


def load_checkpoint(path: Path, model_config: ModelConfig) -> dict[str, Any]:
    """The checkpoint at ``path``, checked: readable, ours, complete, and for ``model_config``.

    Every problem is a ``ValueError`` (``FileNotFoundError`` when absent) whose one line names
    the file and what is wrong, so ``train --resume`` exits 2 instead of failing mid-run.
    """
    if not path.exists():
        raise FileNotFoundError(f"cannot resume: no checkpoint at '{path}'")
    if path.is_dir():
        raise ValueError(f"cannot resume: '{path}' is a folder, not a checkpoint")
    try:
        check_crc(path, what="checkpoint")
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except ModelFileError as err:
        raise ValueError(f"cannot resume: {err}") from err
    except Exception as err:  # truncated zip, pickle or weights_only errors: not readable
        first = load_failure(err)
        raise ValueError(
            f"cannot resume: '{path}' is not a readable checkpoint (truncated or corrupt): {first}"
        ) from err
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        held = "a dict of other fields" if isinstance(ckpt, dict) else f"a {type(ckpt).__name__}"
        raise ValueError(
            f"cannot resume: '{path}' is not a relgraph-vision training checkpoint (it holds "
            f"{held}); a run directory's checkpoint.pt is written by `relgraph-vision train`"
        )
    missing = [k for k in CHECKPOINT_FIELDS if k not in ckpt]
    if missing:
        raise ValueError(
            f"cannot resume: '{path}' is an incomplete checkpoint: no {', '.join(missing)}"
        )
    for key, kinds in CHECKPOINT_FIELDS.items():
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
