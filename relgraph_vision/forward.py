"""What a forward pass of the torch network needs: the model resolved and on its device, the
image as its input tensor and checked against its resize.

Shared by :func:`relgraph_vision.detect` and :func:`relgraph_vision.relate`. torch is imported
inside the functions, so importing this module stays cheap.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from relgraph_vision.images import describe

if TYPE_CHECKING:
    import torch
    from torch import nn

__all__ = ["check_resizable", "model_device", "resolve_model", "to_tensor"]


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 (H, W, 3) -> float [3, H, W] in [0, 1], the network's input."""
    import torch

    return torch.from_numpy(image).permute(2, 0, 1).float().div_(255.0)


def resolve_model(model: nn.Module | None, device: str | torch.device | None) -> nn.Module:
    """The network to run: ``model`` moved to ``device``, or the default model (loaded once).

    Raises
    ------
    TypeError
        If ``model`` is not a relgraph_vision network.
    ValueError
        If ``device`` is no device this machine has; ``model`` is not moved then.
    relgraph_vision.ModelFileError
        If ``model`` is None and no default model is installed.
    """
    from relgraph_vision.device import check_device

    # Checked before anything moves: model.to("meta") would throw the weights away.
    checked = None if device is None else check_device(device)
    if model is None:
        from relgraph_vision.io import load_model

        return _default_model(str(checked or "cpu"), load_model)
    if not hasattr(model, "config") or not callable(model):
        raise TypeError(
            "model must be a relgraph_vision network (as build_model or load_model return); "
            f"got {describe(model)}"
        )
    if checked is not None:
        model.to(checked)
    return model


def check_resizable(image: np.ndarray, model: nn.Module) -> None:
    """Refuse an image so elongated that the model's resize would make it 0 pixels wide or tall.

    The network's transform scales the short side to ``min_size`` unless the long side would
    then pass ``max_size``; a 10000 x 10 image at ``max_size`` 1000 would be 1 x 0 pixels.
    """
    transform = getattr(model, "transform", None)
    min_size, max_size = getattr(transform, "min_size", None), getattr(transform, "max_size", None)
    if min_size is None or max_size is None:
        return  # another transform: it knows its own limits
    target = min(min_size) if isinstance(min_size, (tuple, list)) else min_size
    h, w = image.shape[:2]
    short, long = min(h, w), max(h, w)
    # As torchvision's GeneralizedRCNNTransform: a float32 scale, then floor(side * scale).
    scale = min(np.float32(target) / np.float32(short), np.float32(max_size) / np.float32(long))
    if math.floor(short * float(scale)) < 1:
        raise ValueError(
            f"image of {w}x{h} pixels is too elongated for this model: resized to at most "
            f"{max_size} pixels on its long side it would be under 1 pixel on its short side; "
            f"crop or pad it to an aspect ratio below {max_size}:1"
        )


_DEFAULT_CACHE: dict[tuple[str, str, int], nn.Module] = {}


def _default_model(device: str, load_model: Any) -> nn.Module:
    """The default model on ``device``, loaded once per file version (path and mtime)."""
    from relgraph_vision import io

    path = Path(io.DEFAULT_MODEL_PATH)
    key = (str(path), device, path.stat().st_mtime_ns if path.exists() else -1)
    if key not in _DEFAULT_CACHE:
        _DEFAULT_CACHE.clear()
        _DEFAULT_CACHE[key] = load_model(None, device=device)
    return _DEFAULT_CACHE[key]


def model_device(model: nn.Module) -> torch.device:
    """The device of ``model``'s parameters (the CPU for a model without any)."""
    import torch

    for tensor in model.parameters():
        return tensor.device
    return torch.device("cpu")
