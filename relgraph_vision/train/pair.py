"""The relation head's pair network trained alone, on crops of ground-truth pairs.

In the joint stage the pair network shares the relation loss with the pooled-feature head and
learns little of its own (v4 run 1: on/under 57 % for the pair network alone on unseen scenes).
Here the rest of the network is frozen: each training image's ground-truth pairs are cropped
once (:func:`collect_pair_examples`, with the mask branch's masks and with the true ones), and
the pair network is fitted on those crops with its own loss (relatedness weighted so that a
missed support costs as much as the many unrelated pairs, direction on related pairs). A model
then answers with the pair network alone (``relation_fusion="pair"``). The command is
``relgraph-vision train-pair``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from relgraph_vision.losses import relation_pair_loss
from relgraph_vision.pair_head import PairHead, pair_log_probs

__all__ = [
    "PairExamples",
    "balanced_related_weight",
    "collect_pair_examples",
    "pair_accuracy",
    "resize_pair_head",
    "train_pair_head",
]

#: The crops' two depth channels (``pair_head.pair_crops``: relative depth, validity).
_DEPTH_CHANNELS = slice(7, 9)


@dataclass(frozen=True)
class PairExamples:
    """Crops and labels of the ground-truth pairs of some images.

    Attributes
    ----------
    predicted : Tensor
        float16 [M, C, S, S] crops with the mask branch's masks.
    truth : Tensor
        float16 [M, C, S, S] the same pairs with the true visible masks.
    labels : Tensor
        int64 [M] relation of each pair (i, j), i < j: 0 i on j, 1 i under j, 2 none.
    images : int
        Images the pairs come from.
    """

    predicted: Tensor
    truth: Tensor
    labels: Tensor
    images: int

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def save(self, path: Any) -> None:
        """Write the examples to ``path`` (``torch.save``)."""
        from relgraph.guard import atomic_file

        with atomic_file(path, "wb") as handle:
            torch.save({**self.__dict__}, handle)

    @classmethod
    def load(cls, path: Any) -> PairExamples:
        """Read examples written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file does not hold pair examples.
        """
        data = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(data, dict) or set(data) != {"predicted", "truth", "labels", "images"}:
            raise ValueError(f"{path} does not hold pair examples (PairExamples.save)")
        return cls(**data)

    def channels(self, n: int) -> PairExamples:
        """The same pairs with their first ``n`` crop channels: 7 drops the depth channels
        (a cache collected for a network with depth, read by one without).

        Raises
        ------
        ValueError
            If the crops have fewer than ``n`` channels.
        """
        have = int(self.predicted.shape[1])
        if n == have:
            return self
        if n > have:
            raise ValueError(f"the crops hold {have} channels; the pair network reads {n}")
        return PairExamples(self.predicted[:, :n], self.truth[:, :n], self.labels, self.images)

    @classmethod
    def concatenate(cls, parts: Sequence[PairExamples]) -> PairExamples:
        """The examples of several sets as one."""
        return cls(
            torch.cat([p.predicted for p in parts]),
            torch.cat([p.truth for p in parts]),
            torch.cat([p.labels for p in parts]),
            sum(p.images for p in parts),
        )


def resize_pair_head(model: Any, crop_size: int) -> Any:
    """A copy of ``model`` whose pair network reads crops of ``crop_size`` pixels.

    Every weight keeps its value where its shape allows: the whole network but the pair
    network's first fully connected layer, whose input grows with the crop (it starts afresh,
    seeded by torch's global generator); the temperatures too
    (:func:`~relgraph_vision.io.rebuild_model`). ``model`` itself is left as it was.

    Parameters
    ----------
    model : RelGraphNet
        A network with a pair network (``relation_input`` "masks" or "masks+depth").
    crop_size : int
        The new crop side; a multiple of ``2 ** len(relation_pair_channels)``.

    Returns
    -------
    RelGraphNet
        In eval mode, on ``model``'s device.

    Raises
    ------
    ValueError
        If ``model`` has no pair network, or the crop size does not suit its conv stages.

    Examples
    --------
    >>> from relgraph_vision import ModelConfig, build_model
    >>> net = build_model(ModelConfig.preset("cpu-rgbd", min_size=64, max_size=64))
    >>> wider = resize_pair_head(net, 64)
    >>> wider.config.relation_crop_size, wider.relation_head.pair_head.crop_size
    (64, 64)
    >>> net.relation_head.pair_head.crop_size
    32
    """
    from relgraph_vision.io import rebuild_model

    if model.relation_head.pair_head is None:
        raise ValueError("the model's relation head has no pair network (relation_input 'paper')")
    resized = rebuild_model(model, relation_crop_size=int(crop_size))
    return resized.to(next(model.parameters()).device).eval()


def collect_pair_examples(
    model: Any,
    dataset: Any,
    *,
    jitter: float = 0.0,
    seed: int = 0,
    progress: bool = False,
) -> PairExamples:
    """Crop the ground-truth pairs of every image of ``dataset`` that has masks and depth.

    Parameters
    ----------
    model : RelGraphNet
        A network with a pair network (``relation_input`` "masks" or "masks+depth"); run in
        eval mode without gradients.
    dataset : VMRD or similar
        Has ``len()``, ``load_image(i)`` (uint8 [H, W, 3]), ``load_depth(i)`` (float metres or
        None), ``load_masks(i)`` (uint8 [N, H, W] or None) and ``target(i)`` with ``boxes``
        and ``relations`` (as :class:`~relgraph_vision.datasets.VMRD`). Images without masks
        are skipped; images without depth give crops whose depth channels are 0.
    jitter : float, default 0.0
        Standard deviation of the Gaussian noise added to each box coordinate, as a share of
        the box's width or height (detections are not exact boxes).
    seed : int, default 0
        Seed of the jitter.
    progress : bool, default False
        Show a progress bar on stderr.

    Returns
    -------
    PairExamples

    Raises
    ------
    ValueError
        If no image of the dataset has masks.
    """
    generator = torch.Generator().manual_seed(seed)
    device = next(model.parameters()).device
    indices: Any = range(len(dataset))
    if progress:
        from tqdm.auto import tqdm

        indices = tqdm(indices, desc="pairs", unit="image")
    parts: dict[str, list[Tensor]] = {"predicted": [], "truth": [], "labels": []}
    images = 0
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            for i in indices:
                masks = dataset.load_masks(i)
                if masks is None:
                    continue
                images += 1
                target = dataset.target(i)
                boxes = torch.as_tensor(target["boxes"], dtype=torch.float32).reshape(-1, 4)
                if jitter:
                    size = (boxes[:, 2:] - boxes[:, :2]).repeat(1, 2)
                    boxes = boxes + jitter * size * torch.randn(boxes.shape, generator=generator)
                image = torch.from_numpy(dataset.load_image(i)).permute(2, 0, 1).float() / 255
                depth = dataset.load_depth(i)
                out = model.relation_crops(
                    image.to(device),
                    boxes.to(device),
                    depth=None if depth is None else torch.as_tensor(depth)[None].to(device),
                    masks=torch.as_tensor(masks).to(device),
                )
                pairs = out["pairs"].cpu()
                relations = torch.as_tensor(target["relations"], dtype=torch.int64)
                parts["predicted"].append(out["predicted"].half().cpu())
                parts["truth"].append(out["truth"].half().cpu())
                parts["labels"].append(relations[pairs[:, 0], pairs[:, 1]])
    finally:
        model.train(was_training)
    if images == 0:
        raise ValueError(f"no image of {dataset!r} has visible masks (masks/ in the dataset)")
    return PairExamples(
        torch.cat(parts["predicted"]),
        torch.cat(parts["truth"]),
        torch.cat(parts["labels"]),
        images,
    )


def _batch(
    examples: PairExamples,
    index: Tensor,
    generator: torch.Generator,
    predicted_share: float,
    depth_dropout: float,
) -> Tensor:
    """Training crops: predicted or true masks, depth dropped, mirrored left-right at random."""
    n = len(index)
    use_predicted = torch.rand(n, generator=generator) < predicted_share
    crops = torch.where(
        use_predicted[:, None, None, None], examples.predicted[index], examples.truth[index]
    ).float()
    if crops.shape[1] > _DEPTH_CHANNELS.start:
        drop = torch.rand(n, generator=generator) < depth_dropout
        crops[drop, _DEPTH_CHANNELS] = 0.0
    flip = torch.rand(n, generator=generator) < 0.5
    crops[flip] = crops[flip].flip(-1)
    return crops


def pair_accuracy(
    head: PairHead,
    examples: PairExamples,
    *,
    masks: str = "predicted",
    depth: bool = True,
    batch_size: int = 512,
) -> dict[str, float]:
    """How the pair network alone answers the examples (argmax of its three probabilities).

    Parameters
    ----------
    head : PairHead
    examples : PairExamples
    masks : {"predicted", "truth"}, default "predicted"
        Which crops to read.
    depth : bool, default True
        False zeroes the depth channels (an RGB camera).
    batch_size : int, default 512

    Returns
    -------
    dict
        ``on_under``: share of true on/under ordered pairs answered right; ``three_way``: share
        of all ordered pairs answered right; ``missed``: share of true on/under pairs called
        none; ``false_related``: share of unrelated pairs called on or under.

    Examples
    --------
    >>> head = PairHead(use_depth=True, crop_size=8, channels=(4,), hidden=4)
    >>> crops = torch.zeros(2, 9, 8, 8, dtype=torch.float16)
    >>> ex = PairExamples(crops, crops, torch.tensor([0, 2]), 1)
    >>> pair_accuracy(head, ex)  # an untrained head says none (0.5) to every pair
    {'on_under': 0.0, 'three_way': 0.5, 'missed': 1.0, 'false_related': 0.0}
    """
    if masks not in ("predicted", "truth"):
        raise ValueError(f"masks must be 'predicted' or 'truth'; got {masks!r}")
    source = getattr(examples, masks)
    right = related = correct = total = missed = false = 0
    was_training = head.training
    head.eval()
    try:
        with torch.no_grad():
            for start in range(0, len(examples), batch_size):
                crops = source[start : start + batch_size].float()
                if not depth and crops.shape[1] > _DEPTH_CHANNELS.start:
                    crops[:, _DEPTH_CHANNELS] = 0.0
                log_probs = pair_log_probs(*head(crops))
                y = examples.labels[start : start + batch_size]
                mirrored = torch.tensor([1, 0, 2])[y]
                for pred, truth in (
                    (log_probs.argmax(1), y),
                    (log_probs[:, [1, 0, 2]].argmax(1), mirrored),
                ):
                    rel = truth < 2
                    right += int((pred[rel] == truth[rel]).sum())
                    related += int(rel.sum())
                    correct += int((pred == truth).sum())
                    total += len(truth)
                    missed += int((pred[rel] == 2).sum())
                    false += int((pred[~rel] < 2).sum())
    finally:
        head.train(was_training)
    return {
        "on_under": right / max(related, 1),
        "three_way": correct / max(total, 1),
        "missed": missed / max(related, 1),
        "false_related": false / max(total - related, 1),
    }


def balanced_related_weight(labels: Tensor) -> float:
    """The weight of a related pair that makes both kinds weigh the same in all: unrelated /
    related pairs among ``labels`` (0 = on, 1 = under, 2 = none); :func:`train_pair_head`'s
    default.

    Examples
    --------
    >>> balanced_related_weight(torch.tensor([0, 1, 2, 2, 2, 2]))
    2.0
    """
    related = int((labels < 2).sum())
    return (len(labels) - related) / max(related, 1)


def train_pair_head(
    head: PairHead,
    examples: PairExamples,
    *,
    epochs: int = 10,
    lr: float = 2e-3,
    batch_size: int = 128,
    predicted_share: float = 0.7,
    depth_dropout: float = 0.3,
    related_weight: float | None = None,
    seed: int = 0,
    on_epoch: Callable[[int, float], None] | None = None,
) -> list[float]:
    """Fit ``head`` (in place) on ``examples`` with its own loss; AdamW, one-cycle schedule.

    Parameters
    ----------
    head : PairHead
        The pair network, trained from its current weights.
    examples : PairExamples
        Training crops (:func:`collect_pair_examples`).
    epochs : int, default 10
    lr : float, default 2e-3
        Peak learning rate.
    batch_size : int, default 128
    predicted_share : float, default 0.7
        Share of training crops read with the mask branch's masks (the rest with the true
        ones): inference sees predicted masks.
    depth_dropout : float, default 0.3
        Share of training crops whose depth channels are zeroed, so one network serves both
        sensors.
    related_weight : float, optional
        ``relation_pair_loss``'s weight of related pairs. Default: unrelated / related pairs
        of ``examples``, so both kinds weigh the same.
    seed : int, default 0
    on_epoch : callable, optional
        Called as ``on_epoch(epoch, mean_loss)`` after each epoch (1-based).

    Returns
    -------
    list of float
        Mean loss of each epoch.

    Raises
    ------
    ValueError
        If ``examples`` is empty or a setting is out of range.

    Examples
    --------
    >>> head = PairHead(use_depth=True, crop_size=8, channels=(4,), hidden=4)
    >>> crops = torch.rand(6, 9, 8, 8).half()
    >>> ex = PairExamples(crops, crops, torch.tensor([0, 1, 2, 2, 0, 2]), 2)
    >>> losses = train_pair_head(head, ex, epochs=2, batch_size=4)
    >>> len(losses), all(loss > 0 for loss in losses)
    (2, True)
    """
    if len(examples) == 0:
        raise ValueError("no pair examples to train on")
    if epochs < 1 or batch_size < 1 or not lr > 0:
        raise ValueError(
            f"epochs, batch_size and lr must be positive; got {epochs}, {batch_size}, {lr}"
        )
    for name, value in (("predicted_share", predicted_share), ("depth_dropout", depth_dropout)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in [0, 1]; got {value}")
    if related_weight is not None and not related_weight > 0:
        raise ValueError(f"related_weight must be positive; got {related_weight}")
    labels = examples.labels
    if related_weight is None:
        related_weight = balanced_related_weight(labels)
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=1e-4)
    steps = epochs * math.ceil(len(labels) / batch_size)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=lr, total_steps=steps, pct_start=0.1
    )
    history = []
    head.train()
    for epoch in range(1, epochs + 1):
        order = torch.randperm(len(labels), generator=generator)
        total = 0.0
        for start in range(0, len(labels), batch_size):
            index = order[start : start + batch_size]
            related, direction = head(
                _batch(examples, index, generator, predicted_share, depth_dropout)
            )
            loss = relation_pair_loss(related, direction, labels[index], related_weight)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            total += float(loss.detach()) * len(index)
        history.append(total / len(labels))
        if on_epoch is not None:
            on_epoch(epoch, history[-1])
    head.eval()
    return history
