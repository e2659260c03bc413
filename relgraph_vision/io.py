"""Model files: one ``.pt`` file holding format version, config, class names and weights.

``save_model`` writes it, ``load_model`` rebuilds the network from it (``weights_only`` loading).

A model file is a ``torch.save``-d dict::

    {"format": "relgraph-vision-model", "format_version": 1,
     "config": "<ModelConfig as JSON>", "classes": ["box", ...],
     "half": False, "state_dict": {name: tensor, ...},
     "relation_temperature": 1.0, "relation_temperature_rgbd": 1.0}

``relation_temperature`` (the relation head's softmax temperature, fitted by
``relgraph-vision calibrate``) was added within format version 1: a file without it loads with
1.0, the raw softmax, exactly as before. ``relation_temperature_rgbd`` (optional, added within
version 1 too) is the temperature fitted with depth (``calibrate --sensor rgbd``) for a model
that reads depth; without it ``relation_temperature`` serves both sensors
(:func:`relation_temperature`). ``relation_related_odds`` and ``relation_related_odds_rgbd``
(optional, added within version 1 too; ``calibrate --related-odds``) are the factors on the
odds of related against no_rel for each sensor (:func:`relation_related_odds`); a file without
them answers as the softmax says (1.0).

Only plain containers, strings, numbers and tensors are stored, so ``torch.load`` reads it with
``weights_only=True`` and loading a file never runs code from it.
"""

from __future__ import annotations

import contextlib
import os
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pydantic_core
import torch

from relgraph import RelGraphError
from relgraph.guard import atomic_file

if TYPE_CHECKING:
    from torch import nn

__all__ = [
    "DEFAULT_MODEL_PATH",
    "FORMAT",
    "FORMAT_VERSION",
    "ModelFileError",
    "ModelNotFoundError",
    "SENSORS",
    "check_crc",
    "check_state",
    "load_failure",
    "load_model",
    "load_weights",
    "rebuild_model",
    "relation_fusion",
    "relation_related_odds",
    "relation_temperature",
    "save_model",
    "sensor_relations",
    "set_relation_related_odds",
    "set_relation_temperature",
    "uses_depth",
]

#: The sensors a model runs with: a colour image alone, or with an aligned depth image.
SENSORS = ("rgb", "rgbd")

FORMAT = "relgraph-vision-model"
FORMAT_VERSION = 1

#: ModelConfig fields added after model files were first written, and the value an older file
#: (one without the field) was built with.
_ADDED_OPTIONS: dict[str, Any] = {"relation_norm": False}

#: Where ``load_model()`` without a path looks; read at call time, so tests can monkeypatch it.
DEFAULT_MODEL_PATH = Path(__file__).resolve().parent / "weights" / "default.pt"

_TRAIN_HINT = (
    "train one with `relgraph-vision train ...` (see `relgraph-vision train --help`) "
    "and pass its path, e.g. load_model('model.pt') or `relgraph-vision detect IMAGE --model model.pt`"
)


class ModelFileError(RelGraphError, ValueError):
    """A model file is corrupt, not a model file, or does not fit the network it describes.

    Examples
    --------
    >>> issubclass(ModelFileError, ValueError)
    True
    """


class ModelNotFoundError(ModelFileError, FileNotFoundError):
    """There is no model file at the given path (or no default model is installed).

    Examples
    --------
    >>> issubclass(ModelNotFoundError, FileNotFoundError)
    True
    """


def save_model(model: nn.Module, path: str | os.PathLike[str], *, half: bool = False) -> Path:
    """Write ``model`` (config, class names and weights) to one file at ``path``.

    The file is written to a temporary name, flushed to disk and renamed into place
    (:func:`relgraph.guard.atomic_file`), so an interrupted save never leaves a truncated model
    behind; a write-protected file is refused, a replaced one keeps its permissions.

    Parameters
    ----------
    model : RelGraphNet
        The network; it must carry its ``config`` (a :class:`~relgraph_vision.ModelConfig`).
    path : str or os.PathLike
        Destination file (conventionally ``.pt``); missing parent folders are created.
    half : bool, default False
        Store floating-point weights as float16, halving the file. ``load_model`` casts them
        back to the network's dtype; outputs then differ from the original by fp16 rounding.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    TypeError
        If ``model`` is not an ``nn.Module`` with a ``config`` attribute.
    relgraph.guard.InputError
        If ``path`` is write-protected or cannot be written (a ``ValueError``).

    Examples
    --------
    >>> import tempfile, os
    >>> from relgraph_vision import ModelConfig, build_model
    >>> model = build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=64))
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = save_model(model, os.path.join(tmp, "model.pt"), half=True)
    ...     load_model(path).config == model.config
    True
    """
    from torch import nn

    config = getattr(model, "config", None)
    if not isinstance(model, nn.Module) or config is None or not hasattr(config, "model_dump_json"):
        raise TypeError(
            "save_model needs a relgraph_vision network (an nn.Module with a ModelConfig "
            f"`config`, as build_model returns); got {type(model).__name__}"
        )
    state: dict[str, torch.Tensor] = {}
    for name, tensor in model.state_dict().items():
        tensor = tensor.detach().cpu()
        if half and tensor.is_floating_point():
            tensor = tensor.half()
        state[name] = tensor.clone()  # a view would save its whole storage
    payload: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config.model_dump_json(),
        "classes": list(config.classes),
        "half": bool(half),
        "state_dict": state,
        "relation_temperature": float(
            getattr(getattr(model, "relation_head", None), "temperature", 1.0)
        ),
    }
    rgbd = getattr(model, "relation_temperature_rgbd", None)
    if rgbd is not None:
        payload["relation_temperature_rgbd"] = float(rgbd)
    odds = float(getattr(getattr(model, "relation_head", None), "related_odds", 1.0))
    if odds != 1.0:  # a file without the key answers at 1, so one is written only when set
        payload["relation_related_odds"] = odds
    odds_rgbd = getattr(model, "relation_related_odds_rgbd", None)
    if odds_rgbd is not None:
        payload["relation_related_odds_rgbd"] = float(odds_rgbd)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as handle:  # flushed to disk, then renamed; a read-only file refused
        torch.save(payload, handle)
    return path


def load_failure(err: BaseException) -> str:
    """Why ``torch.load(..., weights_only=True)`` failed, in one line of our own words.

    torch's refusal of a file holding Python objects advises loading with
    ``weights_only=False``, which runs code from the file: that advice is never repeated.

    Examples
    --------
    >>> import pickle
    >>> why = load_failure(pickle.UnpicklingError("Weights only load failed: weights_only=False"))
    >>> why.startswith("it holds Python objects"), "weights_only" in why
    (True, False)
    """
    import pickle

    if isinstance(err, pickle.UnpicklingError) and "weights_only" in str(err).lower():
        return (
            "it holds Python objects other than tensors, which are not loaded "
            "(that would run code from the file)"
        )
    return (str(err).strip().splitlines() or [type(err).__name__])[0]


def _read(path: Path) -> dict[str, Any]:
    """The checked payload dict of the model file at ``path``."""
    if not path.exists():
        raise ModelNotFoundError(f"no model file at '{path}'")
    if path.is_dir():
        raise ModelFileError(f"'{path}' is a folder, not a model file")
    check_crc(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except OSError:
        raise
    except Exception as err:  # pickle, zip and weights_only errors all mean "not ours"
        first = load_failure(err)
        raise ModelFileError(
            f"'{path}' is not a readable relgraph-vision model file (corrupt or another "
            f"format): {first}"
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        kind = (
            "a plain state dict or another program's checkpoint"
            if isinstance(payload, dict)
            else f"a {type(payload).__name__}"
        )
        raise ModelFileError(
            f"'{path}' is not a relgraph-vision model file: it holds {kind}; "
            "write model files with relgraph_vision.save_model"
        )
    version = payload.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ModelFileError(
            f"'{path}': field 'format_version' must be a positive int, got {version!r}"
        )
    if version > FORMAT_VERSION:
        raise ModelFileError(
            f"'{path}' has model-file format version {version!r}; this relgraph-vision reads "
            f"versions up to {FORMAT_VERSION} (upgrade relgraph)"
        )
    missing = [k for k in ("config", "classes", "state_dict") if k not in payload]
    if missing:
        raise ModelFileError(f"'{path}' is an incomplete model file: no {', '.join(missing)}")
    for field, ok, kind in (
        ("config", isinstance(payload["config"], str), "a JSON str"),
        (
            "classes",
            isinstance(payload["classes"], (list, tuple))
            and all(isinstance(c, str) for c in payload["classes"]),
            "a list of str",
        ),
        ("half", isinstance(payload.get("half", False), bool), "a bool"),
    ):
        if not ok:
            raise ModelFileError(
                f"'{path}': field {field!r} must be {kind}, got {_kind(payload.get(field))}"
            )
    state = payload["state_dict"]
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise ModelFileError(f"'{path}': field 'state_dict' is not a dict of named tensors")
    _check_finite(path, state)
    return payload


def _kind(value: Any) -> str:
    """``a list`` / ``an int 5``: how a message names a wrong value."""
    text = repr(value)
    shown = f" {text}" if len(text) <= 40 else ""
    name = type(value).__name__
    return f"{'an' if name[0] in 'aeiou' else 'a'} {name}{shown}"


def check_crc(path: Path, what: str = "relgraph-vision model file") -> None:
    """Raise ``ModelFileError`` if a member of the file's zip archive fails its CRC-32.

    ``torch.save`` writes a zip archive with a CRC-32 per member, but ``torch.load`` does not
    check them, so flipped bytes inside a weight tensor load silently as other weights.
    Reading every member once through ``zipfile`` checks them all (about 20 ms for the
    shipped 12 MB model). A file that is not a zip archive is left to ``torch.load``.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip()
    except zipfile.BadZipFile:
        return  # not a zip (legacy format or garbage): torch.load says what it is
    except (OSError, EOFError, ValueError, RuntimeError, NotImplementedError) as err:
        raise ModelFileError(
            f"'{path}' is not a readable {what} (corrupt archive): "
            f"{' '.join(str(err).split()) or type(err).__name__}"
        ) from err
    if damaged is not None:
        raise ModelFileError(
            f"'{path}' is corrupt: the checksum (CRC-32) of its member {damaged!r} does not match "
            "its bytes; the file was damaged after it was written (copy it again)"
        )


def _check_finite(path: Path, state: dict[str, torch.Tensor]) -> None:
    """Raise ``ModelFileError`` naming the first weight that holds NaN or infinity.

    numpy's ``isfinite`` runs single-threaded: torch's reductions, 114 small ones for the
    shipped model, took ten times longer on a loaded 2-core machine (thread contention).
    """
    import numpy as np

    for name, tensor in state.items():
        if not tensor.is_floating_point():
            continue
        if tensor.dtype not in (torch.float16, torch.float32, torch.float64):
            tensor = tensor.float()  # bfloat16 and friends have no numpy dtype
        if not np.isfinite(tensor.detach().cpu().numpy()).all():
            raise ModelFileError(
                f"'{path}': weight {name!r} holds NaN or infinite values (a diverged run or a "
                "damaged file); it cannot be used"
            )


def _resolve(path: str | os.PathLike[str] | None) -> Path:
    """``path``, or the shipped default model's path when None (which must exist)."""
    if path is not None:
        return Path(path)
    default = Path(DEFAULT_MODEL_PATH)
    if not default.exists():
        raise ModelNotFoundError(
            f"no default model is installed (looked for '{default}'); {_TRAIN_HINT}"
        )
    return default


def check_state(path: Path, model: nn.Module, state: dict[str, torch.Tensor]) -> None:
    """Raise ``ModelFileError`` listing how ``state`` does not fit ``model``."""
    expected = model.state_dict()
    problems = []
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    shapes = [
        f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state and tuple(state[k].shape) != tuple(v.shape)
    ]
    for what, names in (
        ("missing weights", missing),
        ("unexpected weights", unexpected),
        ("shape mismatches (file vs network)", shapes),
    ):
        if names:
            more = f" and {len(names) - 3} more" if len(names) > 3 else ""
            problems.append(f"{len(names)} {what}: {', '.join(names[:3])}{more}")
    if problems:
        raise ModelFileError(
            f"'{path}': the weights do not fit the network its config describes ("
            + "; ".join(problems)
            + ")"
        )


def load_model(
    path: str | os.PathLike[str] | None = None, device: str | torch.device = "cpu"
) -> nn.Module:
    """Load a network written by :func:`save_model`, in eval mode on ``device``.

    Parameters
    ----------
    path : str or os.PathLike, optional
        The model file. Default: the shipped default model,
        ``relgraph_vision/weights/default.pt`` (``DEFAULT_MODEL_PATH``).
    device : str or torch.device, default "cpu"
        Where to put the network, e.g. ``"cuda"``.

    Returns
    -------
    RelGraphNet
        The network with its ``config``, in eval mode; its relation head's ``temperature``
        is the file's ``relation_temperature`` (1.0 for a file without one).

    Raises
    ------
    ModelNotFoundError
        If there is no file at ``path``, or ``path`` is None and no default model is installed
        (the message says how to train one). Never falls back to random weights.
    ModelFileError
        If the file is corrupt (a zip member fails its CRC-32, or a weight holds NaN or
        infinity), not a relgraph-vision model file, from a newer format version, has a field
        of the wrong type (the message names it), or its weights do not fit its config
        (missing or unexpected names, wrong shapes), or its ``relation_temperature`` is not a
        finite number above 0.
    ValueError, TypeError
        If ``device`` is no device this machine can run on (``"bogus"``, ``"meta"``,
        ``"cuda:7"`` without that GPU); checked before the file is read.

    Examples
    --------
    >>> import tempfile, os, torch
    >>> from relgraph_vision import ModelConfig, build_model
    >>> model = build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=64)).eval()
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     loaded = load_model(save_model(model, os.path.join(tmp, "model.pt")))
    >>> all(torch.equal(a, b) for a, b in zip(model.state_dict().values(),
    ...                                       loaded.state_dict().values()))
    True
    >>> loaded.training
    False
    """
    from relgraph_vision.device import check_device

    device = check_device(device)  # before the file is read: a bad device fails fast
    path = _resolve(path)
    payload = _read(path)

    from pydantic import ValidationError

    from relgraph_vision.config import ModelConfig, build_model

    try:
        fields = pydantic_core.from_json(payload["config"])  # bounded nesting, unlike json
        if isinstance(fields, dict):
            # options added since format version 1, with the value that older files mean
            for name, before in _ADDED_OPTIONS.items():
                fields.setdefault(name, before)
        config = ModelConfig.model_validate(fields)
    except (ValidationError, TypeError, ValueError) as err:
        raise ModelFileError(
            f"'{path}': its config does not fit this relgraph-vision's ModelConfig: "
            + " ".join(str(err).split())
        ) from err
    classes = list(payload["classes"])
    if classes != list(config.classes):
        raise ModelFileError(
            f"'{path}': its class names ({len(classes)}) differ from its config's "
            f"({len(config.classes)})"
        )
    state = payload["state_dict"]
    model = build_model(config)
    check_state(path, model, state)
    # load_state_dict copies into the network's own tensors, casting fp16 files back.
    model.load_state_dict(state, strict=True)
    from relgraph_vision.relation_head import check_related_odds, check_temperature

    try:
        model.relation_head.temperature = check_temperature(
            payload.get("relation_temperature", 1.0)
        )
        if payload.get("relation_temperature_rgbd") is not None:
            model.relation_temperature_rgbd = check_temperature(
                payload["relation_temperature_rgbd"]
            )
        model.relation_head.related_odds = check_related_odds(
            payload.get("relation_related_odds", 1.0)
        )
        if payload.get("relation_related_odds_rgbd") is not None:
            model.relation_related_odds_rgbd = check_related_odds(
                payload["relation_related_odds_rgbd"]
            )
    except ValueError as err:
        raise ModelFileError(f"'{path}': {err}") from err
    return model.to(device).eval()


def load_weights(
    model: nn.Module, path: str | os.PathLike[str] | None = None, *, strict: bool = True
) -> list[str]:
    """Copy the weights of a model file into an existing network (to fine-tune it).

    Parameters
    ----------
    model : torch.nn.Module
        The network to fill, e.g. ``build_model(config)``; changed in place.
    path : str or os.PathLike, optional
        The model file; default the shipped default model.
    strict : bool, default True
        True: every weight must match by name and shape (else ``ModelFileError``, and
        ``model`` is left unchanged). False: copy the weights that match and leave the rest
        as they are, e.g. a box predictor for other classes; at least one must match.

    Returns
    -------
    list of str
        The names of ``model``'s weights the file did not provide (empty when strict).

    Raises
    ------
    ModelNotFoundError, ModelFileError
        As :func:`load_model`; also when nothing in the file fits ``model``.

    Examples
    --------
    >>> import tempfile, os
    >>> from relgraph_vision import ModelConfig, build_model
    >>> small = ModelConfig(backbone="resnet18", min_size=64, max_size=64)
    >>> other = small.model_copy(update={"classes": ["cup", "pen"]})
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = save_model(build_model(small), os.path.join(tmp, "model.pt"))
    ...     fresh = load_weights(build_model(other), path, strict=False)
    >>> sorted({name.split(".")[0] for name in fresh})  # the class-specific layers
    ['grasp_head', 'roi_heads']
    """
    path = _resolve(path)
    state = _read(path)["state_dict"]
    if strict:
        check_state(path, model, state)
    expected = model.state_dict()
    matching = _fitting(state, expected)
    if not matching:
        raise ModelFileError(f"'{path}': none of its weights fit this network (names or shapes)")
    model.load_state_dict(matching, strict=False)
    return [k for k in expected if k not in matching]


def _fitting(state: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]) -> dict:
    """The entries of ``state`` whose name and shape ``expected`` (a state dict) has."""
    return {k: v for k, v in state.items() if k in expected and v.shape == expected[k].shape}


def rebuild_model(model: nn.Module, **update: Any) -> nn.Module:
    """``model``'s network rebuilt from its config with ``update``, keeping what still fits.

    Every weight whose name and shape the new network has is copied (as
    :func:`load_weights` with ``strict=False``); the rest start afresh from torch's global
    generator. The relation temperatures and related odds come along: the colour ones
    always, the depth ones where the new network reads depth. ``model`` itself is left as it was.

    Raises
    ------
    pydantic.ValidationError
        (a ``ValueError``) If the updated config is not valid.

    Examples
    --------
    >>> from relgraph_vision import ModelConfig, build_model
    >>> net = build_model(ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64))
    >>> set_relation_temperature(net, "rgb", 1.5)
    >>> wide = rebuild_model(net, relation_crop_size=64)
    >>> wide.config.relation_crop_size, relation_temperature(wide, "rgb")
    (64, 1.5)
    """
    from relgraph_vision.config import ModelConfig, build_model

    config = ModelConfig.model_validate({**model.config.model_dump(), **update})
    rebuilt = build_model(config)
    rebuilt.load_state_dict(_fitting(model.state_dict(), rebuilt.state_dict()), strict=False)
    rebuilt.relation_head.temperature = model.relation_head.temperature
    rebuilt.relation_head.related_odds = getattr(model.relation_head, "related_odds", 1.0)
    if uses_depth(rebuilt):
        rebuilt.relation_temperature_rgbd = getattr(model, "relation_temperature_rgbd", None)
        rebuilt.relation_related_odds_rgbd = getattr(model, "relation_related_odds_rgbd", None)
    return rebuilt


def _check_sensor(sensor: str) -> str:
    if sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {', '.join(SENSORS)}; got {sensor!r}")
    return sensor


def uses_depth(model: Any) -> bool:
    """Whether ``model``'s relation head reads depth (``relation_input="masks+depth"``).

    Examples
    --------
    >>> from relgraph_vision import ModelConfig, build_model
    >>> uses_depth(build_model(ModelConfig.preset("cpu", min_size=64, max_size=64)))
    False
    """
    head = getattr(getattr(model, "relation_head", None), "pair_head", None)
    return bool(getattr(head, "use_depth", False))


def relation_temperature(model: Any, sensor: str = "rgb") -> float:
    """The relation softmax temperature ``model`` uses with ``sensor`` ("rgb" or "rgbd").

    "rgbd" is the temperature fitted with depth when the model has one, else the "rgb" one
    (the head's ``temperature``, which every file before v4 holds alone).

    Examples
    --------
    >>> from relgraph_vision import ModelConfig, build_model
    >>> net = build_model(ModelConfig.preset("cpu", min_size=64, max_size=64))
    >>> set_relation_temperature(net, "rgb", 1.5)
    >>> relation_temperature(net, "rgb"), relation_temperature(net, "rgbd")
    (1.5, 1.5)
    >>> set_relation_temperature(net, "rgbd", 0.9)
    >>> relation_temperature(net, "rgb"), relation_temperature(net, "rgbd")
    (1.5, 0.9)
    """
    return _get_for_sensor(model, sensor, "temperature")


def relation_related_odds(model: Any, sensor: str = "rgb") -> float:
    """The factor on the odds of related against no_rel that ``model`` applies with ``sensor``
    (:func:`~relgraph_vision.relation_head.lean_related`; 1.0: the softmax as it is).

    "rgbd" is the depth one when the model has one, else the "rgb" one (the head's
    ``related_odds``), as :func:`relation_temperature` falls back.

    Examples
    --------
    >>> from relgraph_vision import ModelConfig, build_model
    >>> net = build_model(ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64))
    >>> relation_related_odds(net, "rgbd")
    1.0
    >>> set_relation_related_odds(net, "rgbd", 2.0)
    >>> relation_related_odds(net, "rgb"), relation_related_odds(net, "rgbd")
    (1.0, 2.0)
    """
    return _get_for_sensor(model, sensor, "related_odds")


def relation_fusion(model: Any, sensor: str = "rgb") -> str:
    """How ``model``'s relation head answers with ``sensor``: the head's ``fusion`` (the file's
    ``relation_fusion``), or for "rgb" the file's ``relation_fusion_rgb`` when it sets one.

    Examples
    --------
    >>> from relgraph_vision import ModelConfig, build_model
    >>> config = ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64)
    >>> net = build_model(config.model_copy(update={"relation_fusion": "pair"}))
    >>> relation_fusion(net, "rgb"), relation_fusion(net, "rgbd")
    ('pair', 'pair')
    >>> net.config = net.config.model_copy(update={"relation_fusion_rgb": "pooled"})
    >>> relation_fusion(net, "rgb"), relation_fusion(net, "rgbd")
    ('pooled', 'pair')
    """
    rgb = getattr(getattr(model, "config", None), "relation_fusion_rgb", None)
    if _check_sensor(sensor) == "rgb" and rgb:
        return rgb
    return model.relation_head.fusion


@contextlib.contextmanager
def sensor_relations(model: Any, sensor: str):
    """Run a block with the relation temperature, related odds and fusion ``model`` has for
    ``sensor``.

    Both are restored afterwards, also when the block raises; a model without a relation
    head (or without those attributes) runs the block unchanged.
    """
    head = getattr(model, "relation_head", None)
    if head is None or not hasattr(head, "temperature"):
        yield
        return
    temperature, fusion = head.temperature, getattr(head, "fusion", None)
    odds = getattr(head, "related_odds", 1.0)
    head.temperature = relation_temperature(model, sensor)
    head.related_odds = relation_related_odds(model, sensor)
    if fusion is not None:
        head.fusion = relation_fusion(model, sensor)
    try:
        yield
    finally:
        head.temperature = temperature
        head.related_odds = odds
        if fusion is not None:
            head.fusion = fusion


def set_relation_temperature(model: Any, sensor: str, value: float) -> None:
    """Set the temperature ``model`` uses with ``sensor``, leaving the other sensor's as it is.

    Raises
    ------
    ValueError
        If ``sensor`` is not "rgb" or "rgbd", or ``value`` is not a finite number above 0.
    """
    from relgraph_vision.relation_head import check_temperature

    _set_for_sensor(model, sensor, check_temperature(value), "temperature")


def set_relation_related_odds(model: Any, sensor: str, value: float) -> None:
    """Set the related odds ``model`` applies with ``sensor``, leaving the other sensor's as it
    is (:func:`relation_related_odds`).

    Raises
    ------
    ValueError
        If ``sensor`` is not "rgb" or "rgbd", or ``value`` is not a finite number above 0.
    """
    from relgraph_vision.relation_head import check_related_odds

    _set_for_sensor(model, sensor, check_related_odds(value), "related_odds")


def _get_for_sensor(model: Any, sensor: str, name: str) -> float:
    """The head's attribute ``name`` (1.0 where it has none) for "rgb"; for "rgbd" the model's
    ``relation_<name>_rgbd`` where it is set, else the rgb one."""
    rgb = float(getattr(model.relation_head, name, 1.0))
    if _check_sensor(sensor) == "rgbd":
        rgbd = getattr(model, f"relation_{name}_rgbd", None)
        return rgb if rgbd is None else float(rgbd)
    return rgb


def _set_for_sensor(model: Any, sensor: str, value: float, name: str) -> None:
    """The rgb value is the head's attribute ``name``; the rgbd one ``relation_<name>_rgbd`` of
    the model (None: the rgb one serves both)."""
    if _check_sensor(sensor) == "rgbd":
        setattr(model, f"relation_{name}_rgbd", value)
    else:
        setattr(model.relation_head, name, value)
