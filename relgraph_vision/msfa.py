"""Multi-scale feature aggregation (MSFA): fuses three backbone scales for the relation head.

Rounds of top-down then bottom-up cross-scale aggregation (PANet style), then one fused map.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["MSFA"]


def _conv(in_channels: int, out_channels: int, kernel: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel, padding=kernel // 2),
        nn.ReLU(inplace=True),
    )


class MSFA(nn.Module):
    """Aggregate three feature maps (fine to coarse) into the relation head's map.

    Each round first passes context down (coarse to fine: ``p_k = conv(x_k + up(p_{k+1}))``),
    then detail back up (fine to coarse: ``n_k = conv(p_k + down(n_{k-1}))``). Resizing is by
    the target map's size, not a fixed factor of 2, so any three backbone stages work (the
    paper's 300, 100 and 40 px maps for a 600 px input, or strides 4, 8, 16). After the last
    round the three maps are resized to the ``output_level`` map, concatenated and fused by a
    1x1 convolution.

    Parameters
    ----------
    in_channels : sequence of 3 int
        Channels of the three input maps, fine to coarse.
    out_channels : int
        Channels of every aggregated map and of the output.
    rounds : int
        Number of top-down + bottom-up rounds (the paper: 2).
    output_level : int
        Index (0 fine, 1 middle, 2 coarse) of the scale the output map has.

    Examples
    --------
    >>> msfa = MSFA((8, 16, 32), out_channels=16)
    >>> maps = [torch.rand(1, 8, 32, 32), torch.rand(1, 16, 16, 16), torch.rand(1, 32, 8, 8)]
    >>> tuple(msfa(maps).shape)
    (1, 16, 16, 16)
    """

    def __init__(
        self,
        in_channels: Sequence[int],
        out_channels: int = 128,
        *,
        rounds: int = 2,
        output_level: int = 1,
    ) -> None:
        super().__init__()
        if len(in_channels) != 3:
            raise ValueError(
                f"MSFA needs three input scales, got {len(in_channels)}: {tuple(in_channels)}"
            )
        if rounds < 1:
            raise ValueError(f"MSFA needs at least one round, got {rounds}")
        if output_level not in (0, 1, 2):
            raise ValueError(f"output_level must be 0, 1 or 2, got {output_level}")
        self.out_channels = out_channels
        self.output_level = output_level
        self.lateral = nn.ModuleList(_conv(c, out_channels, 1) for c in in_channels)
        # Per round: convs after the two top-down merges, then after the two bottom-up merges.
        self.top_down = nn.ModuleList(
            nn.ModuleList(_conv(out_channels, out_channels, 3) for _ in range(2))
            for _ in range(rounds)
        )
        self.bottom_up = nn.ModuleList(
            nn.ModuleList(_conv(out_channels, out_channels, 3) for _ in range(2))
            for _ in range(rounds)
        )
        self.fuse = _conv(3 * out_channels, out_channels, 1)

    def forward(self, features: Sequence[Tensor]) -> Tensor:
        """Aggregate three maps [B, C_k, H_k, W_k], fine to coarse, into [B, out_channels, H, W]."""
        if len(features) != 3:
            raise ValueError(f"MSFA needs three feature maps, got {len(features)}")
        x = [lateral(f) for lateral, f in zip(self.lateral, features, strict=True)]
        for top_down, bottom_up in zip(self.top_down, self.bottom_up, strict=True):
            p2 = x[2]
            p1 = top_down[0](x[1] + F.interpolate(p2, size=x[1].shape[-2:], mode="nearest"))
            p0 = top_down[1](x[0] + F.interpolate(p1, size=x[0].shape[-2:], mode="nearest"))
            n0 = p0
            n0_down = _downsample(n0, p1.shape[-2:])
            n1 = bottom_up[0](p1 + n0_down)
            n2 = bottom_up[1](p2 + _downsample(n1, p2.shape[-2:]))
            x = [n0, n1, n2]
        size = x[self.output_level].shape[-2:]
        resized = [_resize(f, size) for f in x[1:]]
        # At the middle scale the fine map's pooled copy is the last round's n0_down.
        fine = n0_down if self.output_level == 1 else _resize(x[0], size)
        return self.fuse(torch.cat([fine, *resized], dim=1))


def _resize(feature: Tensor, size: torch.Size) -> Tensor:
    """Max-pool a finer map down, bilinearly upsample a coarser one, pass an equal one."""
    if feature.shape[-2:] == size:
        return feature
    if feature.shape[-1] > size[-1]:
        return _downsample(feature, size)
    return F.interpolate(feature, size=size, mode="bilinear", align_corners=False)


def _downsample(feature: Tensor, size: torch.Size) -> Tensor:
    """Max-pool to ``size``; plain strided pooling when the sizes divide (much faster on CPU)."""
    h, w = feature.shape[-2:]
    if h % size[0] == 0 and w % size[1] == 0 and h // size[0] == w // size[1]:
        k = h // size[0]
        if k == 2:
            # The elementwise maximum of the four strided views equals max_pool2d(x, 2) and
            # took a sixth of its time here (2 CPU threads, a 32 x 80 x 112 map).
            return torch.maximum(
                torch.maximum(feature[..., ::2, ::2], feature[..., 1::2, ::2]),
                torch.maximum(feature[..., ::2, 1::2], feature[..., 1::2, 1::2]),
            )
        return F.max_pool2d(feature, k, k)
    return F.adaptive_max_pool2d(feature, size)
