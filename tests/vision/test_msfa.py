"""Tests of relgraph_vision.msfa: shapes at each output scale, arbitrary scale ratios, gradients."""

import pytest
import torch

from relgraph_vision.msfa import MSFA


def _maps(sizes=(32, 16, 8), channels=(4, 8, 16)):
    return [torch.rand(2, c, s, s) for c, s in zip(channels, sizes, strict=True)]


@pytest.mark.parametrize(("level", "size"), [(0, 32), (1, 16), (2, 8)])
def test_output_at_each_level(level, size):
    """The fused map has out_channels at the chosen scale."""
    out = MSFA((4, 8, 16), out_channels=6, output_level=level)(_maps())
    assert out.shape == (2, 6, size, size)


def test_non_power_of_two_scales():
    """Scales need not be 2x apart (the paper's 300, 100 and 40 px maps)."""
    out = MSFA((4, 8, 16), out_channels=6)(_maps(sizes=(30, 10, 4)))
    assert out.shape == (2, 6, 10, 10)


def test_every_scale_reaches_the_output():
    """Gradients flow back into all three input maps (the aggregation is really cross-scale)."""
    maps = [m.requires_grad_() for m in _maps()]
    torch.manual_seed(0)
    MSFA((4, 8, 16), out_channels=6, rounds=2)(maps).sum().backward()
    assert all(m.grad is not None and m.grad.abs().sum() > 0 for m in maps)


def test_rounds_count_and_errors():
    """Rounds set the number of aggregation blocks; bad arguments name their values."""
    assert len(MSFA((4, 8, 16), rounds=3).top_down) == 3
    with pytest.raises(ValueError, match="got 2"):
        MSFA((4, 8))
    with pytest.raises(ValueError, match="got 0"):
        MSFA((4, 8, 16), rounds=0)
    with pytest.raises(ValueError, match="got 2"):
        MSFA((4, 8, 16))(_maps()[:2])


@pytest.mark.parametrize("shape", [(2, 3, 8, 12), (1, 4, 6, 6)])
def test_downsample_by_two_equals_max_pool(shape):
    """The strided-maximum shortcut for factor 2 gives max_pool2d's values and gradient."""
    from torch.nn import functional as F

    from relgraph_vision.msfa import _downsample

    x = torch.randn(*shape, requires_grad=True)
    out = _downsample(x, torch.Size((shape[2] // 2, shape[3] // 2)))
    ref_x = x.detach().clone().requires_grad_(True)
    ref = F.max_pool2d(ref_x, 2, 2)
    assert torch.equal(out, ref)
    out.sum().backward()
    ref.sum().backward()
    assert torch.equal(x.grad, ref_x.grad)  # random floats have no ties
