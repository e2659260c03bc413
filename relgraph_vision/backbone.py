"""Backbones split into named stages, returning the detector map and the MSFA maps.

ResNet-18/34/50/101, VGG16 and MobileNetV3-Large from torchvision, randomly initialised or from a local file.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path

import torch
import torchvision
from torch import Tensor, nn
from torchvision.models.vgg import cfgs as vgg_cfgs
from torchvision.models.vgg import make_layers
from torchvision.ops.misc import FrozenBatchNorm2d

__all__ = [
    "BACKBONE_STAGES",
    "DEFAULT_DETECTOR_STAGE",
    "DEFAULT_MSFA_STAGES",
    "StagedBackbone",
    "build_backbone",
    "convert_norm",
]

#: Stage names of each backbone, shallow to deep, with their output stride.
BACKBONE_STAGES: dict[str, dict[str, int]] = {
    **{
        name: {"stem": 4, "layer1": 4, "layer2": 8, "layer3": 16, "layer4": 32}
        for name in ("resnet18", "resnet34", "resnet50", "resnet101")
    },
    "vgg16": {"conv1": 1, "conv2": 2, "conv3": 4, "conv4": 8, "conv5": 16},
    "mobilenet_v3": {"stem": 2, "c2": 4, "c3": 8, "c4": 16, "c5": 32},
}

#: The map the RPN, the box head and the grasp head read (stride 16, as Faster R-CNN C4).
DEFAULT_DETECTOR_STAGE: dict[str, str] = {
    **{name: "layer3" for name in ("resnet18", "resnet34", "resnet50", "resnet101")},
    "vgg16": "conv5",
    "mobilenet_v3": "c4",
}

#: The three MSFA scales (strides 4, 8, 16).
DEFAULT_MSFA_STAGES: dict[str, tuple[str, str, str]] = {
    **{
        name: ("layer1", "layer2", "layer3")
        for name in ("resnet18", "resnet34", "resnet50", "resnet101")
    },
    "vgg16": ("conv3", "conv4", "conv5"),
    "mobilenet_v3": ("c2", "c3", "c4"),
}


class StagedBackbone(nn.Module):
    """A feature extractor made of named stages run in sequence.

    Parameters
    ----------
    stages : OrderedDict[str, nn.Module]
        Stages in order; each takes the previous stage's output.
    out_channels : dict[str, int]
        Channels of each stage's output.
    strides : dict[str, int]
        Output stride of each stage relative to the input image.
    return_stages : sequence of str
        Stages whose outputs ``forward`` returns; later stages are not built into the
        computation at all.

    Examples
    --------
    >>> backbone = build_backbone("resnet18", return_stages=("layer1", "layer3"))
    >>> {k: tuple(v.shape) for k, v in backbone(torch.zeros(1, 3, 64, 64)).items()}
    {'layer1': (1, 64, 16, 16), 'layer3': (1, 256, 4, 4)}
    """

    def __init__(
        self,
        stages: OrderedDict[str, nn.Module],
        out_channels: dict[str, int],
        strides: dict[str, int],
        return_stages: Sequence[str],
    ) -> None:
        super().__init__()
        names = list(stages)
        for name in return_stages:
            if name not in stages:
                raise ValueError(f"unknown backbone stage {name!r}; stages are {', '.join(names)}")
        last = max(names.index(name) for name in return_stages)
        # Only the stages up to the deepest returned one are kept, so unused weights never exist.
        self.stages = nn.ModuleDict(OrderedDict((n, stages[n]) for n in names[: last + 1]))
        self.return_stages = tuple(return_stages)
        self.out_channels = {n: out_channels[n] for n in self.stages}
        self.strides = {n: strides[n] for n in self.stages}

    def forward(self, x: Tensor) -> OrderedDict[str, Tensor]:
        """Run the stages on a normalised image batch [B, 3, H, W]; return the requested maps."""
        out: OrderedDict[str, Tensor] = OrderedDict()
        for name, stage in self.stages.items():
            x = stage(x)
            if name in self.return_stages:
                out[name] = x
        return out


def convert_norm(module: nn.Module, kind: str) -> nn.Module:
    """Replace every BatchNorm2d in ``module`` by the norm ``kind``, keeping affine parameters.

    Parameters
    ----------
    module : nn.Module
        Module to convert in place (its children are swapped).
    kind : {"batch", "frozen", "group"}
        "batch" leaves the module as is; "frozen" gives ``FrozenBatchNorm2d`` with the running
        statistics copied (right for pretrained weights and tiny batches); "group" gives
        ``GroupNorm`` with 32 groups or fewer (right for training from random weights).

    Returns
    -------
    nn.Module
        The converted module.

    Examples
    --------
    >>> m = convert_norm(nn.Sequential(nn.Conv2d(3, 8, 3), nn.BatchNorm2d(8)), "group")
    >>> type(m[1]).__name__, m[1].num_groups
    ('GroupNorm', 8)
    """
    if kind not in ("batch", "frozen", "group"):
        raise ValueError(f"unknown norm kind {kind!r}; use 'batch', 'frozen' or 'group'")
    if kind == "batch":
        return module
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            channels = child.num_features
            if kind == "frozen":
                new: nn.Module = FrozenBatchNorm2d(channels, eps=child.eps)
                new.weight.copy_(child.weight.detach())
                new.bias.copy_(child.bias.detach())
                new.running_mean.copy_(child.running_mean)
                new.running_var.copy_(child.running_var)
            else:
                groups = next(g for g in (32, 16, 8, 4, 2, 1) if channels % g == 0)
                new = nn.GroupNorm(groups, channels, eps=child.eps)
                with torch.no_grad():
                    new.weight.copy_(child.weight)
                    new.bias.copy_(child.bias)
            setattr(module, name, new)
        else:
            convert_norm(child, kind)
    return module


def _load_weights(model: nn.Module, weights_path: str | Path, prefix: str = "") -> None:
    """Load a torchvision state dict; with ``prefix`` only its keys under that prefix."""
    path = Path(weights_path)
    if not path.is_file():
        raise FileNotFoundError(f"backbone weights file {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise ValueError(f"backbone weights file {str(path)!r} is not a torch state dict") from err
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(
            f"backbone weights file {str(path)!r} holds {type(state).__name__}, not a state dict"
        )
    if prefix and any(str(k).startswith(prefix) for k in state):
        state = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        raise ValueError(
            f"backbone weights file {str(path)!r} does not fit {type(model).__name__}: {err}"
        ) from err


def _resnet_stages(
    name: str, weights_path: str | Path | None
) -> tuple[OrderedDict, dict[str, int]]:
    net = getattr(torchvision.models, name)(weights=None)
    if weights_path is not None:
        _load_weights(net, weights_path)
    stages = OrderedDict(
        stem=nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool),
        layer1=net.layer1,
        layer2=net.layer2,
        layer3=net.layer3,
        layer4=net.layer4,
    )
    expansion = 1 if name in ("resnet18", "resnet34") else 4
    channels = {
        "stem": 64,
        "layer1": 64 * expansion,
        "layer2": 128 * expansion,
        "layer3": 256 * expansion,
        "layer4": 512 * expansion,
    }
    return stages, channels


def _vgg16_stages(
    batch_norm: bool, weights_path: str | Path | None
) -> tuple[OrderedDict, dict[str, int]]:
    # Only the convolutional part: VGG's classifier (120 M parameters) is never used.
    features = make_layers(vgg_cfgs["D"], batch_norm=batch_norm)
    if weights_path is not None:
        _load_weights(features, weights_path, prefix="features.")
    layers = list(features)
    # Split before each max-pool; the last pool is dropped (conv5_3 at stride 16, as Faster R-CNN).
    pools = [i for i, layer in enumerate(layers) if isinstance(layer, nn.MaxPool2d)]
    bounds = [0, *pools[:4], pools[4]]
    stages = OrderedDict(
        (f"conv{k + 1}", nn.Sequential(*layers[bounds[k] : bounds[k + 1]])) for k in range(5)
    )
    channels = {"conv1": 64, "conv2": 128, "conv3": 256, "conv4": 512, "conv5": 512}
    return stages, channels


def _mobilenet_v3_stages(weights_path: str | Path | None) -> tuple[OrderedDict, dict[str, int]]:
    net = torchvision.models.mobilenet_v3_large(weights=None)
    if weights_path is not None:
        _load_weights(net, weights_path)
    f = net.features
    # Cut where the stride changes; c4 (stride 16) ends with the last 112-channel block.
    stages = OrderedDict(stem=f[0:2], c2=f[2:4], c3=f[4:7], c4=f[7:13], c5=f[13:17])
    channels = {"stem": 16, "c2": 24, "c3": 40, "c4": 112, "c5": 960}
    return stages, channels


def build_backbone(
    name: str = "resnet18",
    *,
    return_stages: Sequence[str] | None = None,
    norm_layer: str = "batch",
    weights_path: str | Path | None = None,
) -> StagedBackbone:
    """Build a staged backbone from torchvision without downloading anything.

    Parameters
    ----------
    name : {"resnet18", "resnet34", "resnet50", "resnet101", "vgg16", "mobilenet_v3"}
        Architecture ("mobilenet_v3" is torchvision's MobileNetV3-Large).
    return_stages : sequence of str, optional
        Stages to return (see ``BACKBONE_STAGES``); default the detector stage plus the
        default MSFA stages.
    norm_layer : {"batch", "frozen", "group", "none"}
        Normalisation; "none" is the plain VGG16 of the paper (VGG16 only).
    weights_path : str or Path, optional
        Local file with a torchvision ImageNet state dict of that architecture (for VGG16 with
        ``norm_layer="none"`` a ``vgg16`` one, otherwise ``vgg16_bn``).

    Returns
    -------
    StagedBackbone

    Raises
    ------
    ValueError
        On an unknown name, stage or norm, or a weights file that does not fit.
    FileNotFoundError
        When ``weights_path`` does not exist.

    Examples
    --------
    >>> build_backbone("vgg16", norm_layer="none").strides["conv5"]
    16
    """
    if name not in BACKBONE_STAGES:
        raise ValueError(f"unknown backbone {name!r}; choose one of {', '.join(BACKBONE_STAGES)}")
    if norm_layer == "none" and name != "vgg16":
        raise ValueError(f"norm_layer 'none' is only for vgg16, not {name!r}")
    if name == "vgg16":
        stages, channels = _vgg16_stages(norm_layer != "none", weights_path)
    elif name == "mobilenet_v3":
        stages, channels = _mobilenet_v3_stages(weights_path)
    else:
        stages, channels = _resnet_stages(name, weights_path)
    if norm_layer in ("frozen", "group"):
        for stage in stages.values():
            convert_norm(stage, norm_layer)
    if return_stages is None:
        return_stages = tuple(
            dict.fromkeys((*DEFAULT_MSFA_STAGES[name], DEFAULT_DETECTOR_STAGE[name]))
        )
    return StagedBackbone(stages, channels, BACKBONE_STAGES[name], return_stages)
