"""Online augmentation for training: horizontal flip, HSV colour jitter and (optional) random scale.

Each transform maps ``(image, target)`` to a new pair, moving boxes, grasps, relations and, when
present, the per-pixel ``masks`` [N, H, W] and ``depth`` [1, H, W] along.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torchvision.transforms import functional as TF

__all__ = ["ColorJitterHSV", "Compose", "RandomHorizontalFlip", "RandomScale", "train_transforms"]

Target = dict[str, torch.Tensor]

#: Target entries that are images themselves ([C, H, W]): they move pixel for pixel with it.
_PIXEL_KEYS = ("masks", "depth")


def _fold(theta: torch.Tensor) -> torch.Tensor:
    """Grasp angles (degrees) folded into (-90, 90]."""
    t = torch.remainder(theta, 180.0)
    t = torch.where(t > 90.0, t - 180.0, t)
    return torch.where(t <= -90.0, t + 180.0, t)


def _uniform(low: float, high: float, generator: torch.Generator | None) -> float:
    return float(low + (high - low) * torch.rand((), generator=generator))


class Compose:
    """Apply transforms in order.

    Examples
    --------
    >>> t = Compose([RandomHorizontalFlip(p=1.0), RandomHorizontalFlip(p=1.0)])
    >>> image = torch.rand(3, 4, 6)
    >>> target = {"boxes": torch.tensor([[0.0, 0.0, 2.0, 3.0]])}
    >>> out, tgt = t(image, target)
    >>> torch.equal(out, image), tgt["boxes"].tolist()
    (True, [[0.0, 0.0, 2.0, 3.0]])
    """

    def __init__(self, transforms: Sequence[Callable]) -> None:
        self.transforms = list(transforms)

    def __call__(self, image: torch.Tensor, target: Target) -> tuple[torch.Tensor, Target]:
        for t in self.transforms:
            image, target = t(image, target)
        return image, target

    def __repr__(self) -> str:
        return f"Compose({self.transforms!r})"


class RandomHorizontalFlip:
    """Mirror the image left-right with probability ``p``.

    Pixel column ``x`` goes to ``W - 1 - x`` (coordinates are pixel indices), so boxes become
    ``(W-1-x2, y1, W-1-x1, y2)``, grasp centres move the same way and grasp angles θ become
    -θ (folded into (-90, 90]); relations do not change: a mirrored stack is the same stack.

    Examples
    --------
    >>> target = {"boxes": torch.tensor([[1.0, 0.0, 3.0, 2.0]]),
    ...           "grasps": torch.tensor([[2.0, 1.0, 4.0, 2.0, 30.0]])}
    >>> _, t = RandomHorizontalFlip(p=1.0)(torch.zeros(3, 4, 10), target)
    >>> t["boxes"].tolist(), t["grasps"].tolist()
    ([[6.0, 0.0, 8.0, 2.0]], [[7.0, 1.0, 4.0, 2.0, -30.0]])
    """

    def __init__(self, p: float = 0.5, *, generator: torch.Generator | None = None) -> None:
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p must be in [0, 1]; got {p!r}")
        self.p = p
        self.generator = generator

    def __call__(self, image: torch.Tensor, target: Target) -> tuple[torch.Tensor, Target]:
        if float(torch.rand((), generator=self.generator)) >= self.p:
            return image, target
        right = image.shape[-1] - 1
        target = dict(target)
        if "boxes" in target:
            b = target["boxes"].clone()
            b[:, 0], b[:, 2] = right - target["boxes"][:, 2], right - target["boxes"][:, 0]
            target["boxes"] = b
        if "grasps" in target:
            g = target["grasps"].clone()
            g[:, 0] = right - g[:, 0]
            g[:, 4] = _fold(-g[:, 4])
            target["grasps"] = g
        for key in _PIXEL_KEYS:
            if key in target:
                target[key] = target[key].flip(-1)
        return image.flip(-1), target

    def __repr__(self) -> str:
        return f"RandomHorizontalFlip(p={self.p})"


class RandomScale:
    """Resize the image by a factor drawn uniformly from ``scale_range`` (bilinear).

    Coordinates follow pixel centres, ``x' = (x + 0.5) * sx - 0.5``; grasp sizes scale by the
    mean factor and angles keep (the aspect ratio is kept up to rounding of the new size).

    Examples
    --------
    >>> target = {"boxes": torch.tensor([[1.5, 1.5, 3.5, 3.5]]),
    ...           "grasps": torch.tensor([[2.5, 2.5, 2.0, 1.0, 10.0]])}
    >>> image, t = RandomScale((2.0, 2.0))(torch.rand(3, 8, 8), target)
    >>> tuple(image.shape), t["boxes"].tolist(), t["grasps"].tolist()
    ((3, 16, 16), [[3.5, 3.5, 7.5, 7.5]], [[5.5, 5.5, 4.0, 2.0, 10.0]])
    """

    def __init__(
        self,
        scale_range: tuple[float, float] = (0.8, 1.2),
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        low, high = (float(v) for v in scale_range)
        if not 0.0 < low <= high:
            raise ValueError(
                f"scale_range must be (low, high) with 0 < low <= high; got {scale_range!r}"
            )
        self.scale_range = (low, high)
        self.generator = generator

    def __call__(self, image: torch.Tensor, target: Target) -> tuple[torch.Tensor, Target]:
        s = _uniform(*self.scale_range, self.generator)
        height, width = image.shape[-2:]
        new_h, new_w = max(1, round(height * s)), max(1, round(width * s))
        if (new_h, new_w) == (height, width):
            return image, target
        sy, sx = new_h / height, new_w / width
        out = F.interpolate(
            image[None],
            size=(new_h, new_w),
            mode="bilinear",
            align_corners=False,
            antialias=s < 1.0,
        )[0].clamp_(0.0, 1.0)
        target = dict(target)
        if "boxes" in target:
            b = target["boxes"].clone()
            b[:, 0::2] = (b[:, 0::2] + 0.5) * sx - 0.5
            b[:, 1::2] = (b[:, 1::2] + 0.5) * sy - 0.5
            target["boxes"] = b
        if "grasps" in target:
            g = target["grasps"].clone()
            g[:, 0] = (g[:, 0] + 0.5) * sx - 0.5
            g[:, 1] = (g[:, 1] + 0.5) * sy - 0.5
            g[:, 2:4] *= (sx + sy) / 2
            target["grasps"] = g
        for key in _PIXEL_KEYS:
            if key in target:  # nearest: a mask stays 0/1 and depth never mixes with "missing"
                pixels = target[key]
                resized = pixels.new_zeros((pixels.shape[0], new_h, new_w))
                if pixels.shape[0]:
                    resized = F.interpolate(
                        pixels[None].float(), size=(new_h, new_w), mode="nearest-exact"
                    )[0].to(pixels.dtype)
                target[key] = resized
        return out, target

    def __repr__(self) -> str:
        return f"RandomScale({self.scale_range})"


class ColorJitterHSV:
    """Random hue shift and saturation/value gains, in HSV; the target is untouched.

    ``hue`` is the largest shift as a fraction of the colour circle (<= 0.5); ``saturation``
    and ``value`` draw gains from ``[1 - x, 1 + x]``.

    Examples
    --------
    >>> image = torch.rand(3, 4, 4)
    >>> out, _ = ColorJitterHSV(hue=0.05, saturation=0.3, value=0.3)(image, {})
    >>> out.shape == image.shape and 0.0 <= float(out.min()) and float(out.max()) <= 1.0
    True
    """

    def __init__(
        self,
        hue: float = 0.02,
        saturation: float = 0.3,
        value: float = 0.3,
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        if not 0.0 <= hue <= 0.5:
            raise ValueError(f"hue must be in [0, 0.5]; got {hue!r}")
        for name, v in (("saturation", saturation), ("value", value)):
            if not 0.0 <= v < 1.0:
                raise ValueError(f"{name} must be in [0, 1); got {v!r}")
        self.hue, self.saturation, self.value = hue, saturation, value
        self.generator = generator

    def __call__(self, image: torch.Tensor, target: Target) -> tuple[torch.Tensor, Target]:
        h = _uniform(-self.hue, self.hue, self.generator)
        s = _uniform(1 - self.saturation, 1 + self.saturation, self.generator)
        v = _uniform(1 - self.value, 1 + self.value, self.generator)
        out = TF.adjust_brightness(image, v)  # scales V in HSV
        out = TF.adjust_saturation(out, s)
        if h != 0.0:
            out = TF.adjust_hue(out, h)
        return out.clamp(0.0, 1.0), target

    def __repr__(self) -> str:
        return f"ColorJitterHSV(hue={self.hue}, saturation={self.saturation}, value={self.value})"


def train_transforms(
    *,
    flip_p: float = 0.5,
    scale_range: tuple[float, float] | None = None,
    hue: float = 0.02,
    saturation: float = 0.3,
    value: float = 0.3,
    generator: torch.Generator | None = None,
) -> Compose:
    """The training augmentation: horizontal flip and HSV jitter (for training only).

    Scale augmentation belongs to the network, not here: ``RelGraphNet`` resizes every image
    to its ``min_size`` (torchvision's ``GeneralizedRCNNTransform``), which undoes any resize
    done before it, so multi-scale training is ``ModelConfig.train_scales``. ``scale_range``
    puts a ``RandomScale`` first, for a model that does not resize its inputs.

    Examples
    --------
    >>> t = train_transforms()
    >>> [type(s).__name__ for s in t.transforms]
    ['RandomHorizontalFlip', 'ColorJitterHSV']
    >>> [type(s).__name__ for s in train_transforms(scale_range=(0.8, 1.2)).transforms][0]
    'RandomScale'
    """
    steps = [] if scale_range is None else [RandomScale(scale_range, generator=generator)]
    return Compose(
        [
            *steps,
            RandomHorizontalFlip(flip_p, generator=generator),
            ColorJitterHSV(hue, saturation, value, generator=generator),
        ]
    )
