"""Relation calibration: the relation head judged on ground-truth boxes, and temperature scaling.

Accuracy by intersection width, ECE and reliability data; the ``relgraph-vision calibrate`` command.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from relgraph.guard import atomic_file
from relgraph_vision.reporting import markdown_table, percent

__all__ = [
    "DEFAULT_BINS",
    "TEMPERATURE_BOUNDS",
    "WIDTH_EDGES",
    "RelationSamples",
    "collect_relations",
    "expected_calibration_error",
    "fit_temperature",
    "format_report",
    "ordered_pairs",
    "relation_report",
    "reliability",
    "write_reliability_diagram",
]

#: Equal-width confidence bins of the ECE and the reliability diagram.
DEFAULT_BINS = 10

#: The range ``fit_temperature`` searches (T, not log T).
TEMPERATURE_BOUNDS = (0.05, 20.0)

#: Upper edges (relation-map cells) of the intersection-width buckets after "disjoint":
#: (0, 1], (1, 2], (2, 4], (4, 8] and above 8.
WIDTH_EDGES = (1.0, 2.0, 4.0, 8.0)

_KINDS = ("on", "under", "no_rel")


@dataclass(frozen=True)
class RelationSamples:
    """What the relation head said about the pairs of ground-truth boxes of a dataset.

    The head scores unordered pairs (i < j) and answers both orders; pairs it skips (disjoint
    boxes, with ``skip_disjoint``) get (0, 0, 1) whatever the temperature.

    Attributes
    ----------
    logits_ij, logits_ji : numpy.ndarray
        float32 [M, 3] (on, under, no_rel) logits of "i ... j" and "j ... i" of the M scored pairs.
    labels_ij, labels_ji : numpy.ndarray
        int64 [M] true relation of "i ... j" and of "j ... i" (0 on, 1 under, 2 no_rel).
    widths : numpy.ndarray
        float [M] the shorter side of each pair's box intersection, in relation-map cells
        (0 for disjoint boxes).
    image : numpy.ndarray
        int64 [M] index of each scored pair's image.
    skipped_labels : numpy.ndarray
        int64 [D] true relation of every ordered pair the head did not score.
    skipped_image : numpy.ndarray
        int64 [D] index of each skipped ordered pair's image.
    images : int
        Images read.
    """

    logits_ij: np.ndarray
    logits_ji: np.ndarray
    labels_ij: np.ndarray
    labels_ji: np.ndarray
    widths: np.ndarray
    image: np.ndarray
    skipped_labels: np.ndarray
    skipped_image: np.ndarray
    images: int


def _item(dataset: Any, i: int, with_depth: bool) -> tuple[Any, Any, Any, Any]:
    """Image ``i`` (float [3, H, W] in [0, 1]), its boxes [N, 4], relations [N, N] and, when
    ``with_depth``, its depth (float [1, H, W] metres; an error if it has none)."""
    import torch

    depth = None
    if hasattr(dataset, "load_image") and hasattr(dataset, "target"):
        image = torch.from_numpy(np.ascontiguousarray(dataset.load_image(i)))
        image = image.permute(2, 0, 1).float().div_(255.0)
        target = dataset.target(i)
        if with_depth and hasattr(dataset, "load_depth"):
            depth = dataset.load_depth(i)
    else:
        image, target = dataset[i]
        depth = target.get("depth") if with_depth else None
    for key in ("boxes", "relations"):
        if key not in target:
            raise ValueError(f"image {i}: the target has no {key!r}; it has {sorted(target)}")
    if with_depth:
        if depth is None:
            raise ValueError(f"image {i} has no depth: sensor 'rgbd' needs depth for every image")
        depth = torch.as_tensor(np.asarray(depth, np.float32)).reshape(1, *image.shape[-2:])
    return image, target["boxes"], target["relations"], depth


def collect_relations(
    model: Any,
    dataset: Any,
    *,
    sensor: str = "rgb",
    device: Any = None,
    progress: bool = False,
) -> RelationSamples:
    """Run the relation head of ``model`` on the ground-truth boxes of every image of ``dataset``.

    One image per forward pass, as ``detect`` runs (``RelGraphNet.box_relation_logits``).

    Parameters
    ----------
    model : RelGraphNet
        The network; run in eval mode without gradients.
    dataset : VMRD or similar
        Has ``len()`` and either ``load_image(i)`` (uint8 RGB [H, W, 3]) with ``target(i)``,
        or items ``(image, target)``; a target holds ``boxes`` float [N, 4] (x1, y1, x2, y2
        pixels) and ``relations`` int64 [N, N] (0 = i on j, 1 = i under j, 2 = none).
    sensor : {"rgb", "rgbd"}, default "rgb"
        "rgbd": the model also gets each image's depth (``load_depth(i)``, or the item
        target's ``depth``), as ``detect(image, depth=...)`` gives it.
    device : str or torch.device, optional
        Where to run (default: where the model is).
    progress : bool, default False
        Show a progress bar on stderr.

    Returns
    -------
    RelationSamples

    Raises
    ------
    ValueError
        If the dataset is empty, a target lacks boxes or relations or has the wrong shape,
        the sensor is unknown, or it is "rgbd" and an image has no depth.

    Examples
    --------
    >>> import torch
    >>> from relgraph_vision import ModelConfig, build_model
    >>> box = torch.tensor([[0.0, 0, 30, 30], [20, 20, 50, 60], [55, 0, 60, 10]])
    >>> rel = torch.tensor([[2, 0, 2], [1, 2, 2], [2, 2, 2]])  # box 0 lies on box 1
    >>> data = [(torch.rand(3, 64, 64), {"boxes": box, "relations": rel})]
    >>> net = build_model(ModelConfig.preset("cpu", min_size=64, max_size=64))
    >>> s = collect_relations(net, data)
    >>> s.labels_ij.tolist(), s.labels_ji.tolist(), sorted(s.skipped_labels.tolist())
    ([0], [1], [2, 2, 2, 2])
    """
    import torch

    from relgraph_vision._boxes import intersection_boxes
    from relgraph_vision.io import SENSORS, sensor_relations

    if sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {', '.join(SENSORS)}; got {sensor!r}")
    n = len(dataset)
    if n == 0:
        raise ValueError(f"cannot calibrate on an empty dataset ({dataset!r})")
    if device is not None:
        model.to(device)
    target_device = next(model.parameters()).device
    indices: Any = range(n)
    if progress:
        from tqdm.auto import tqdm

        indices = tqdm(indices, desc="relations", unit="image")
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("l_ij", "l_ji", "y_ij", "y_ji", "w", "img", "skip", "skip_img")
    }
    was_training = model.training
    model.eval()
    try:  # the sensor's fusion (relation_fusion_rgb); the logits are taken before temperature
        with torch.inference_mode(), sensor_relations(model, sensor):
            for i in indices:
                image, boxes, relations, depth = _item(dataset, i, sensor == "rgbd")
                boxes = torch.as_tensor(boxes, dtype=torch.float32).reshape(-1, 4)
                relations = torch.as_tensor(relations, dtype=torch.int64)
                k = boxes.shape[0]
                if tuple(relations.shape) != (k, k):
                    raise ValueError(
                        f"image {i}: relations has shape {tuple(relations.shape)} for {k} boxes"
                    )
                depths = None if depth is None else [depth.to(target_device)]
                out = model.box_relation_logits([image.to(target_device)], [boxes], depths=depths)[
                    0
                ]
                pairs = out["pairs"].cpu()
                a, b = pairs[:, 0], pairs[:, 1]
                inter, _ = intersection_boxes(boxes[a], boxes[b])
                side = (inter[:, 2:] - inter[:, :2]).min(dim=1).values
                parts["l_ij"].append(out["logits_ij"].cpu().numpy())
                parts["l_ji"].append(out["logits_ji"].cpu().numpy())
                parts["y_ij"].append(relations[a, b].numpy())
                parts["y_ji"].append(relations[b, a].numpy())
                parts["w"].append(side.numpy() * float(out["cells_per_pixel"]))
                parts["img"].append(np.full(len(pairs), i, np.int64))
                scored = torch.zeros((k, k), dtype=torch.bool)
                scored[a, b] = scored[b, a] = True
                scored.fill_diagonal_(True)
                parts["skip"].append(relations[~scored].numpy())
                parts["skip_img"].append(np.full(int((~scored).sum()), i, np.int64))
    finally:
        model.train(was_training)

    def cat(key: str, dtype: Any, width: int | None = None) -> np.ndarray:
        shape = (0, width) if width else (0,)
        return np.concatenate([np.empty(shape, dtype), *parts[key]]).astype(dtype)

    return RelationSamples(
        logits_ij=cat("l_ij", np.float32, 3),
        logits_ji=cat("l_ji", np.float32, 3),
        labels_ij=cat("y_ij", np.int64),
        labels_ji=cat("y_ji", np.int64),
        widths=cat("w", np.float64),
        image=cat("img", np.int64),
        skipped_labels=cat("skip", np.int64),
        skipped_image=cat("skip_img", np.int64),
        images=n,
    )


def _probabilities(
    samples: RelationSamples, temperature: float, related_odds: float = 1.0
) -> np.ndarray:
    """[M, 3] output probabilities of "i ... j" of the scored pairs at ``temperature``, leaned
    by ``related_odds``."""
    import torch

    from relgraph_vision.relation_head import pair_probabilities

    return pair_probabilities(
        torch.from_numpy(samples.logits_ij),
        torch.from_numpy(samples.logits_ji),
        temperature,
        related_odds,
    ).numpy()


def ordered_pairs(
    samples: RelationSamples,
    temperature: float = 1.0,
    *,
    scored_only: bool = False,
    related_odds: float = 1.0,
) -> dict[str, np.ndarray]:
    """Every ordered pair (i, j), i != j, as the network outputs it at ``temperature`` and
    ``related_odds`` (:func:`~relgraph_vision.relation_head.lean_related`).

    Each scored pair gives "i ... j" and its mirror "j ... i" (on and under swapped); each
    skipped ordered pair gives (0, 0, 1).

    Parameters
    ----------
    samples : RelationSamples
    temperature : float, default 1.0
    scored_only : bool, default False
        Leave out the pairs the head did not score.
    related_odds : float, default 1.0

    Returns
    -------
    dict of numpy.ndarray
        ``probs`` float [P, 3], ``labels`` int64 [P], ``widths`` float [P] (relation-map
        cells, 0 for skipped pairs), ``image`` int64 [P], ``scored`` bool [P].
    """
    probs = _probabilities(samples, temperature, related_odds).astype(np.float64)
    parts = [
        (probs, samples.labels_ij, samples.widths, samples.image, True),
        (probs[:, [1, 0, 2]], samples.labels_ji, samples.widths, samples.image, True),
    ]
    if not scored_only:
        d = len(samples.skipped_labels)
        fixed = np.tile([0.0, 0.0, 1.0], (d, 1))
        parts.append((fixed, samples.skipped_labels, np.zeros(d), samples.skipped_image, False))
    return {
        "probs": np.concatenate([p[0] for p in parts]).reshape(-1, 3),
        "labels": np.concatenate([p[1] for p in parts]).astype(np.int64),
        "widths": np.concatenate([p[2] for p in parts]).astype(np.float64),
        "image": np.concatenate([p[3] for p in parts]).astype(np.int64),
        "scored": np.concatenate([np.full(len(p[1]), p[4]) for p in parts]).astype(bool),
    }


def reliability(probs: Any, labels: Any, bins: int = DEFAULT_BINS) -> dict[str, Any]:
    """Reliability-diagram data and the expected calibration error of top-class predictions.

    The confidence of a prediction is the probability of its predicted (argmax) class; it is
    correct when that class is the label. Confidences fall in ``bins`` equal-width bins
    ``((b - 1) / B, b / B]`` (the first also takes 0), and

    ``ECE = sum over bins of (n_b / N) * |accuracy_b - mean confidence_b|``

    (Guo et al., "On Calibration of Modern Neural Networks", 2017).

    Parameters
    ----------
    probs : array-like
        float [N, C], rows summing to 1.
    labels : array-like
        int [N] true classes.
    bins : int, default 10
        Number of equal-width bins on [0, 1].

    Returns
    -------
    dict
        ``ece`` (float; nan for N = 0), ``bins``, ``count`` (int per bin), ``lower`` and
        ``upper`` (bin edges), ``confidence`` and ``accuracy`` (per bin means, nan where empty),
        ``n`` (N) and ``accuracy_overall``.

    Raises
    ------
    ValueError
        If shapes disagree or ``bins`` < 1.

    Examples
    --------
    >>> r = reliability([[0.9, 0.1], [0.75, 0.25], [0.3, 0.7]], [0, 1, 1], bins=5)
    >>> r["count"], [round(a, 2) for a in r["accuracy"] if a == a]
    ([0, 0, 0, 2, 1], [0.5, 1.0])
    >>> round(r["ece"], 4)  # (2 * |0.5 - 0.725| + 1 * |1 - 0.9|) / 3
    0.1833
    """
    probs = np.asarray(probs, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    if int(bins) < 1:
        raise ValueError(f"bins must be at least 1; got {bins!r}")
    bins = int(bins)
    if probs.ndim != 2 or probs.shape[0] != labels.shape[0]:
        raise ValueError(
            f"probs has shape {probs.shape} and labels {labels.shape}; want [N, C] and [N]"
        )
    confidence = probs.max(axis=1) if len(probs) else np.zeros(0)
    correct = probs.argmax(axis=1) == labels if len(probs) else np.zeros(0, bool)
    index = np.clip(np.ceil(confidence * bins).astype(np.int64) - 1, 0, bins - 1)
    count = np.bincount(index, minlength=bins)
    conf_sum = np.bincount(index, weights=confidence, minlength=bins)
    hit_sum = np.bincount(index, weights=correct.astype(np.float64), minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_conf = np.where(count > 0, conf_sum / count, np.nan)
        accuracy = np.where(count > 0, hit_sum / count, np.nan)
    n = len(labels)
    ece = float(np.abs(hit_sum - conf_sum).sum() / n) if n else math.nan
    edges = np.arange(bins + 1) / bins
    return {
        "ece": ece,
        "bins": bins,
        "count": count.tolist(),
        "lower": edges[:-1].tolist(),
        "upper": edges[1:].tolist(),
        "confidence": mean_conf.tolist(),
        "accuracy": accuracy.tolist(),
        "n": n,
        "accuracy_overall": float(correct.mean()) if n else math.nan,
    }


def expected_calibration_error(probs: Any, labels: Any, bins: int = DEFAULT_BINS) -> float:
    """The ECE of :func:`reliability` (top-class confidence, ``bins`` equal-width bins).

    Examples
    --------
    >>> round(expected_calibration_error([[0.6, 0.4], [0.6, 0.4]], [0, 1]), 6)  # 60 % sure, 50 % right
    0.1
    """
    return reliability(probs, labels, bins)["ece"]


def _nll(probs: Any, labels: Any) -> Any:
    """Mean negative log-likelihood of the labels (numpy or torch), floored at 1e-300."""
    if isinstance(probs, np.ndarray):
        picked = probs[np.arange(len(labels)), labels]
        return float(-np.log(np.maximum(picked, 1e-300)).mean()) if len(labels) else math.nan
    picked = probs.gather(1, labels[:, None]).squeeze(1)
    return -picked.clamp_min(1e-300).log().mean()


def fit_temperature(
    logits_ij: Any,
    logits_ji: Any,
    labels_ij: Any,
    labels_ji: Any | None = None,
    *,
    bounds: tuple[float, float] = TEMPERATURE_BOUNDS,
) -> float:
    """The temperature T minimising the NLL of the relation output on labelled pairs.

    The output is :func:`~relgraph_vision.relation_head.pair_probabilities` (both orders'
    softmax at T, averaged), the probabilities ``detect`` returns; the loss is its mean
    negative log-likelihood over "i ... j" and "j ... i". One parameter: L-BFGS (torch, strong
    Wolfe line search) on log T, with log T = lo + (hi - lo) sigmoid(u) so T stays within
    ``bounds`` even when the pairs are separable (the NLL then falls as T -> 0), starting at
    T = 1 (u at the value for log T = 0, or the middle of the range when 1 is outside it).

    Parameters
    ----------
    logits_ij, logits_ji : array-like
        float [M, 3] (on, under, no_rel) logits of "i ... j" and "j ... i".
    labels_ij : array-like
        int [M] true relation of "i ... j" (0 on, 1 under, 2 no_rel).
    labels_ji : array-like, optional
        int [M] true relation of "j ... i"; default the mirror of ``labels_ij``.
    bounds : (float, float), default (0.05, 20)
        Lowest and highest T.

    Returns
    -------
    float
        The fitted T.

    Raises
    ------
    ValueError
        With no pairs, mismatched shapes, labels outside 0-2, or bad bounds.

    Examples
    --------
    >>> import torch
    >>> torch.manual_seed(0) and None
    >>> logits = 4 * torch.randn(4000, 3)  # over-confident: the labels follow logits / 2
    >>> labels = torch.multinomial((logits / 2).softmax(1), 1).squeeze(1)
    >>> mirror = logits[:, [1, 0, 2]]  # "j ... i" says the same as "i ... j"
    >>> round(fit_temperature(logits, mirror, labels), 1)
    2.0
    """
    import torch

    from relgraph_vision.relation_head import pair_probabilities

    l_ij = torch.as_tensor(np.asarray(logits_ij), dtype=torch.float64)
    l_ji = torch.as_tensor(np.asarray(logits_ji), dtype=torch.float64)
    y_ij = torch.as_tensor(np.asarray(labels_ij), dtype=torch.int64).reshape(-1)
    if labels_ji is None:
        y_ji = torch.tensor([1, 0, 2])[y_ij.clamp(0, 2)]
    else:
        y_ji = torch.as_tensor(np.asarray(labels_ji), dtype=torch.int64).reshape(-1)
    m = y_ij.shape[0]
    if m == 0:
        raise ValueError("no labelled pairs to fit the temperature on")
    if l_ij.shape != (m, 3) or l_ji.shape != (m, 3) or y_ji.shape != (m,):
        raise ValueError(
            f"logits {tuple(l_ij.shape)} and {tuple(l_ji.shape)}, labels {tuple(y_ij.shape)} "
            f"and {tuple(y_ji.shape)}: want [M, 3], [M, 3], [M], [M]"
        )
    for name, y in (("labels_ij", y_ij), ("labels_ji", y_ji)):
        if bool(((y < 0) | (y > 2)).any()):
            raise ValueError(f"{name} must be 0 (on), 1 (under) or 2 (no_rel)")
    low, high = (float(b) for b in bounds)
    if not 0 < low < high or not math.isfinite(high):
        raise ValueError(f"bounds must be 0 < low < high < inf; got {bounds!r}")
    lo, hi = math.log(low), math.log(high)
    start = min(max((0.0 - lo) / (hi - lo), 1e-3), 1 - 1e-3)
    u = torch.tensor(math.log(start / (1 - start)), dtype=torch.float64, requires_grad=True)
    mirror = torch.tensor([1, 0, 2])

    def log_t() -> torch.Tensor:
        return lo + (hi - lo) * torch.sigmoid(u)

    def loss() -> torch.Tensor:
        probs = pair_probabilities(l_ij, l_ji, log_t().exp())
        return (_nll(probs, y_ij) + _nll(probs[:, mirror], y_ji)) / 2

    optimizer = torch.optim.LBFGS(
        [u], lr=1.0, max_iter=100, tolerance_grad=1e-9, line_search_fn="strong_wolfe"
    )

    def closure() -> torch.Tensor:
        optimizer.zero_grad()
        value = loss()
        value.backward()
        return value

    optimizer.step(closure)
    return float(log_t().exp().detach())


def relation_report(
    samples: RelationSamples,
    temperature: float = 1.0,
    *,
    bins: int = DEFAULT_BINS,
    width_edges: Sequence[float] = WIDTH_EDGES,
    related_odds: float = 1.0,
) -> dict[str, Any]:
    """Accuracy, calibration and accuracy by intersection width of the relation output.

    Over the ordered pairs (i, j), i != j, of every image's ground-truth boxes, as the network
    outputs them at ``temperature`` and ``related_odds`` (:func:`ordered_pairs`); a
    prediction is the argmax of (on, under, no_rel).

    Parameters
    ----------
    samples : RelationSamples
    temperature : float, default 1.0
    related_odds : float, default 1.0
    bins : int, default 10
        Equal-width confidence bins of the ECE.
    width_edges : sequence of float
        Upper edges of the width buckets after "disjoint" (relation-map cells).

    Returns
    -------
    dict
        ``temperature``; ``related_odds``; ``images``; ``ordered_pairs`` and ``scored_pairs``
        (ordered pairs the head ran on); ``on_under_pairs`` (true relation on or under) and on them
        ``on_under_accuracy`` (argmax equals the truth) and ``on_under_order_accuracy``
        (P(true direction) > P(other direction): on told from under, no_rel aside);
        ``three_way_accuracy`` over all ordered pairs; ``scene_accuracy`` (share of images with
        every ordered pair right); ``ece`` and ``reliability`` over all ordered pairs (the
        skipped ones at confidence 1), ``ece_scored``, ``nll_scored`` and
        ``reliability_scored`` over the scored ones; ``by_width``: per bucket ``bucket``,
        ``lower``, ``upper``, ``pairs``, ``three_way_accuracy``, ``on_under_pairs``,
        ``on_under_accuracy``.

    Examples
    --------
    >>> s = RelationSamples(
    ...     logits_ij=np.array([[3.0, 0, 0], [0, 0, 3.0]], np.float32),
    ...     logits_ji=np.array([[0, 3.0, 0], [0, 0, 3.0]], np.float32),
    ...     labels_ij=np.array([0, 1]), labels_ji=np.array([1, 0]),
    ...     widths=np.array([0.5, 3.0]), image=np.array([0, 0]),
    ...     skipped_labels=np.array([2, 2]), skipped_image=np.array([0, 0]), images=1)
    >>> r = relation_report(s)
    >>> r["ordered_pairs"], r["on_under_pairs"], r["on_under_accuracy"], r["three_way_accuracy"]
    (6, 4, 0.5, 0.6666666666666666)
    >>> [(b["bucket"], b["pairs"]) for b in r["by_width"] if b["pairs"]]
    [('disjoint', 2), ('(0, 1]', 2), ('(2, 4]', 2)]
    """
    t = float(temperature)
    every = ordered_pairs(samples, t, related_odds=float(related_odds))
    probs, labels = every["probs"], every["labels"]
    predicted = probs.argmax(axis=1) if len(probs) else np.zeros(0, np.int64)
    correct = predicted == labels
    related = labels < 2
    # the probability of the true direction against the other one (on <-> under)
    rows = np.arange(len(labels))
    true_dir = probs[rows, np.minimum(labels, 1)]
    other_dir = probs[rows, 1 - np.minimum(labels, 1)]
    scored = every["scored"]
    wrong_images = set(every["image"][~correct].tolist())

    def share(mask: np.ndarray, hits: np.ndarray) -> float:
        return float(hits[mask].mean()) if mask.any() else math.nan

    buckets = []
    edges = [0.0, *(float(e) for e in width_edges), math.inf]
    widths = every["widths"]
    masks = [("disjoint", 0.0, 0.0, widths <= 0)]
    for low, high in zip(edges[:-1], edges[1:], strict=True):
        name = f"({low:g}, {high:g}]" if math.isfinite(high) else f"> {low:g}"
        masks.append((name, low, high, (widths > low) & (widths <= high)))
    for name, low, high, mask in masks:
        buckets.append(
            {
                "bucket": name,
                "lower": low,
                "upper": high,
                "pairs": int(mask.sum()),
                "three_way_accuracy": share(mask, correct),
                "on_under_pairs": int((mask & related).sum()),
                "on_under_accuracy": share(mask & related, correct),
            }
        )
    all_rel = reliability(probs, labels, bins)
    scored_rel = reliability(probs[scored], labels[scored], bins)
    return {
        "temperature": t,
        "related_odds": float(related_odds),
        "images": samples.images,
        "ordered_pairs": int(len(labels)),
        "scored_pairs": int(scored.sum()),
        "on_under_pairs": int(related.sum()),
        "on_under_accuracy": share(related, correct),
        "on_under_order_accuracy": share(related, true_dir > other_dir),
        "three_way_accuracy": share(np.ones_like(correct), correct),
        "scene_accuracy": 1.0 - len(wrong_images) / samples.images if samples.images else math.nan,
        "ece": all_rel["ece"],
        "ece_scored": scored_rel["ece"],
        "nll_scored": _nll(probs[scored], labels[scored]),
        "bins": int(bins),
        "reliability": all_rel,
        "reliability_scored": scored_rel,
        "by_width": buckets,
    }


def format_report(reports: Mapping[str, Mapping[str, Any]]) -> str:
    """Markdown tables of some :func:`relation_report` results, one column group per name.

    Examples
    --------
    >>> r = {"temperature": 1.0, "on_under_accuracy": 0.8, "on_under_order_accuracy": 0.85,
    ...      "three_way_accuracy": 0.9, "scene_accuracy": 0.6, "ece": 0.04,
    ...      "ece_scored": 0.1, "nll_scored": 0.5, "by_width": []}
    >>> print(format_report({"before": r}))
    | model  | T    | on/under | on vs under | 3-way | scenes | ECE all | ECE scored | NLL scored |
    | ------ | ---- | -------- | ----------- | ----- | ------ | ------- | ---------- | ---------- |
    | before | 1.00 | 80.0     | 85.0        | 90.0  | 60.0   | 0.040   | 0.100      | 0.500      |
    """
    rows = [
        [
            name,
            f"{r['temperature']:.2f}",
            percent(r["on_under_accuracy"]),
            percent(r["on_under_order_accuracy"]),
            percent(r["three_way_accuracy"]),
            percent(r["scene_accuracy"]),
            f"{r['ece']:.3f}",
            f"{r['ece_scored']:.3f}",
            f"{r['nll_scored']:.3f}",
        ]
        for name, r in reports.items()
    ]
    header = ["model", "T", "on/under", "on vs under", "3-way", "scenes"]
    lines = markdown_table([*header, "ECE all", "ECE scored", "NLL scored"], rows)
    first = next(iter(reports.values()), {})
    if first.get("by_width"):
        names = list(reports)
        head = ["intersection (cells)", "pairs", "on/under pairs"]
        for name in names:
            head += [f"3-way {name}", f"on/under {name}"]
        width_rows = []
        for k, bucket in enumerate(first["by_width"]):
            row = [bucket["bucket"], str(bucket["pairs"]), str(bucket["on_under_pairs"])]
            for name in names:
                b = reports[name]["by_width"][k]
                row += [percent(b["three_way_accuracy"]), percent(b["on_under_accuracy"])]
            width_rows.append(row)
        lines += ["", *markdown_table(head, width_rows)]
    return "\n".join(lines)


def write_reliability_diagram(
    path: str | Path,
    reliabilities: Mapping[str, Mapping[str, Any]],
    *,
    title: str | None = None,
) -> Path:
    """Draw reliability diagrams (one panel per entry) to a PNG file, headless.

    Each panel shows the accuracy of each confidence bin (bars), the bin's mean confidence
    (red tick, joined to the bar by the gap), the diagonal of perfect calibration, the ECE,
    and below, the share of predictions per bin.

    Parameters
    ----------
    path : str or pathlib.Path
        The PNG to write; its folder must exist.
    reliabilities : mapping of str to dict
        Panel title -> a :func:`reliability` result.
    title : str, optional
        Figure title.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ValueError
        With no panels.
    FileNotFoundError
        If the folder of ``path`` does not exist.

    Examples
    --------
    >>> import tempfile, os
    >>> r = reliability([[0.9, 0.1], [0.7, 0.3]], [0, 1])
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     out = write_reliability_diagram(os.path.join(tmp, "r.png"), {"T = 1": r})
    ...     out.stat().st_size > 0
    True
    """
    # Figure + savefig uses the Agg canvas without touching pyplot's global backend.
    from matplotlib.figure import Figure

    if not reliabilities:
        raise ValueError("no reliability data to draw")
    path = Path(path)
    if not path.resolve().parent.is_dir():
        raise FileNotFoundError(f"folder '{path.parent}' does not exist")
    n = len(reliabilities)
    fig = Figure(figsize=(4.2 * n, 5.2), layout="constrained")
    axes = fig.subplots(2, n, squeeze=False, gridspec_kw={"height_ratios": [3, 1]}, sharex=True)
    for k, (name, rel) in enumerate(reliabilities.items()):
        top, bottom = axes[0, k], axes[1, k]
        lower, upper = np.asarray(rel["lower"]), np.asarray(rel["upper"])
        width = upper - lower
        accuracy = np.nan_to_num(np.asarray(rel["accuracy"], dtype=float))
        confidence = np.asarray(rel["confidence"], dtype=float)
        count = np.asarray(rel["count"], dtype=float)
        top.bar(
            lower,
            accuracy,
            width,
            align="edge",
            color="tab:blue",
            edgecolor="k",
            lw=0.5,
            label="accuracy",
        )
        full = count > 0
        centre = (lower + upper) / 2
        top.vlines(centre[full], accuracy[full], confidence[full], color="tab:red", lw=1.5)
        top.plot(
            centre[full],
            confidence[full],
            "_",
            color="tab:red",
            ms=12,
            mew=2,
            label="mean confidence",
        )
        top.plot([0, 1], [0, 1], "k--", lw=1)
        top.set(xlim=(0, 1), ylim=(0, 1), ylabel="accuracy", title=name)
        top.text(
            0.04,
            0.92,
            f"ECE {rel['ece']:.3f}\nN = {rel['n']}",
            transform=top.transAxes,
            va="top",
            fontsize=9,
            bbox={"fc": "white", "alpha": 0.8, "lw": 0},
        )
        top.legend(loc="lower right", fontsize=8)
        total = max(count.sum(), 1.0)
        bottom.bar(lower, count / total, width, align="edge", color="grey", edgecolor="k", lw=0.5)
        bottom.set(
            xlabel="confidence (probability of the predicted relation)", ylabel="share", ylim=(0, 1)
        )
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    with atomic_file(path) as handle:  # whole or not at all
        fig.savefig(handle, dpi=90, format="png")
    return path
