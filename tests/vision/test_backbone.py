"""Tests of relgraph_vision.backbone: stages, strides, norm conversion, local weights."""

import pytest
import torch
from torch import nn
from torchvision.ops.misc import FrozenBatchNorm2d

from relgraph_vision.backbone import BACKBONE_STAGES, build_backbone, convert_norm


def test_resnet18_stage_shapes_and_strides():
    """Each returned map has its stage's channels and stride."""
    backbone = build_backbone("resnet18", return_stages=("layer1", "layer2", "layer3"))
    out = backbone(torch.rand(1, 3, 64, 96))
    assert list(out) == ["layer1", "layer2", "layer3"]
    for name, feature in out.items():
        stride = BACKBONE_STAGES["resnet18"][name]
        assert feature.shape == (1, backbone.out_channels[name], 64 // stride, 96 // stride)
    assert "layer4" not in backbone.stages  # unused deeper stages are not built


def test_vgg16_stages():
    """VGG16 splits at its pools, conv5 at stride 16 without the last pool."""
    backbone = build_backbone("vgg16", norm_layer="none", return_stages=("conv2", "conv3", "conv5"))
    out = backbone(torch.rand(1, 3, 32, 32))
    assert {k: tuple(v.shape[1:]) for k, v in out.items()} == {
        "conv2": (128, 16, 16),
        "conv3": (256, 8, 8),
        "conv5": (512, 2, 2),
    }
    assert not any(isinstance(m, nn.BatchNorm2d) for m in backbone.modules())


def test_mobilenet_v3_stages():
    """MobileNetV3-Large stages have their documented strides and channels."""
    backbone = build_backbone("mobilenet_v3", return_stages=("c2", "c3", "c4"))
    out = backbone(torch.rand(1, 3, 64, 64))
    assert {k: tuple(v.shape[1:]) for k, v in out.items()} == {
        "c2": (24, 16, 16),
        "c3": (40, 8, 8),
        "c4": (112, 4, 4),
    }


@pytest.mark.parametrize(("kind", "cls"), [("group", nn.GroupNorm), ("frozen", FrozenBatchNorm2d)])
def test_norm_choice(kind, cls):
    """norm_layer replaces every BatchNorm2d."""
    backbone = build_backbone("resnet18", return_stages=("layer2",), norm_layer=kind)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in backbone.modules())
    assert any(isinstance(m, cls) for m in backbone.modules())


def test_frozen_norm_keeps_statistics():
    """Converting to frozen BN keeps the running statistics, so outputs match eval-mode BN."""
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4))
    net[1].running_mean.uniform_()
    net[1].running_var.uniform_(0.5, 2)
    x = torch.rand(2, 3, 8, 8)
    expected = net.eval()(x)
    assert torch.allclose(convert_norm(net, "frozen")(x), expected, atol=1e-6)


def test_local_weights_are_loaded(tmp_path):
    """A torchvision state dict on disk is loaded into the stages."""
    import torchvision

    torch.manual_seed(3)
    reference = torchvision.models.resnet18(weights=None)
    path = tmp_path / "r18.pt"
    torch.save(reference.state_dict(), path)
    backbone = build_backbone("resnet18", return_stages=("layer1",), weights_path=path)
    assert torch.equal(backbone.stages["layer1"][0].conv1.weight, reference.layer1[0].conv1.weight)


def test_bad_weights_and_names(tmp_path):
    """Missing or unfitting weights files and unknown names raise errors naming them."""
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        build_backbone("resnet18", weights_path=tmp_path / "nope.pt")
    path = tmp_path / "wrong.pt"
    torch.save({"conv1.weight": torch.zeros(1)}, path)
    with pytest.raises(ValueError, match="wrong.pt"):
        build_backbone("resnet18", weights_path=path)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="garbage.pt"):
        build_backbone("resnet18", weights_path=garbage)
    with pytest.raises(ValueError, match="'alexnet'"):
        build_backbone("alexnet")
    with pytest.raises(ValueError, match="'layer9'"):
        build_backbone("resnet18", return_stages=("layer9",))
    with pytest.raises(ValueError, match="'resnet18'"):
        build_backbone("resnet18", norm_layer="none")
