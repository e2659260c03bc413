"""Relation head: on / under / no_rel for every ordered pair of objects, from pooled pair features.

Each pair pools its subject, object, union and intersection boxes; both orders are averaged at test
time. An optional pair network (:mod:`~relgraph_vision.pair_head`) adds what the two visible masks
and depth say.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torchvision.ops import box_iou, roi_align

from ._boxes import intersection_boxes, union_boxes
from .pair_head import PairHead, PairInputs, masks_touch, pair_crops, pair_log_probs

__all__ = [
    "FUSIONS",
    "RelationHead",
    "average_orders",
    "check_related_odds",
    "check_temperature",
    "lean_related",
    "pair_probabilities",
    "relation_matrix",
]

#: How a pair network's answer meets the pooled-feature head's (``RelationHead(fusion=...)``).
FUSIONS = ("sum", "pair", "mean", "pooled")


def average_orders(probs_ij: Tensor, probs_ji: Tensor) -> Tensor:
    """Combine the predictions of both orders of each pair into one mirror-consistent one.

    "i on j" said from (i, j) is "j under i" said from (j, i), so
    P(i on j) = (p_ij[on] + p_ji[under]) / 2, P(i under j) = (p_ij[under] + p_ji[on]) / 2 and
    P(none) = (p_ij[none] + p_ji[none]) / 2.

    Parameters
    ----------
    probs_ij, probs_ji : Tensor
        float [M, 3] (on, under, no_rel) of "i ... j" and of "j ... i".

    Returns
    -------
    Tensor
        float [M, 3] (on, under, no_rel) of "i ... j"; still sums to 1.

    Examples
    --------
    >>> average_orders(torch.tensor([[0.5, 0.25, 0.25]]), torch.tensor([[0.0, 1.0, 0.0]])).tolist()
    [[0.75, 0.125, 0.125]]
    """
    on = (probs_ij[:, 0] + probs_ji[:, 1]) / 2
    under = (probs_ij[:, 1] + probs_ji[:, 0]) / 2
    none = (probs_ij[:, 2] + probs_ji[:, 2]) / 2
    return torch.stack([on, under, none], dim=1)


def check_temperature(value: object) -> float:
    """``value`` as a softmax temperature: a finite number above zero.

    Raises
    ------
    ValueError
        If ``value`` is not a real number, not finite, or not positive (a bool is no number).

    Examples
    --------
    >>> check_temperature(1.5)
    1.5
    >>> check_temperature(0)
    Traceback (most recent call last):
    ...
    ValueError: relation temperature must be a finite number above 0; got 0
    """
    return _finite_positive(value, "relation temperature")


def _finite_positive(value: object, what: str) -> float:
    """``value`` as a float when it is a finite real number above 0 (not a bool), else a
    ``ValueError`` naming ``what``."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{what} must be a finite number above 0; got {value!r}")
    return float(value)


def check_related_odds(value: object) -> float:
    """``value`` as a related-odds factor (:func:`lean_related`): as :func:`check_temperature`.

    Examples
    --------
    >>> check_related_odds(2)
    2.0
    >>> check_related_odds(-1)
    Traceback (most recent call last):
    ...
    ValueError: related odds must be a finite number above 0; got -1
    """
    return _finite_positive(value, "related odds")


def lean_related(probs: Tensor, odds: float) -> Tensor:
    """(on, under, no_rel) with the odds of "related" against no_rel multiplied by ``odds``.

    P(on) and P(under) are both multiplied by ``odds``, then the three renormalised: the
    direction among related pairs stays, the odds (P(on) + P(under)) / P(no_rel) become
    ``odds`` times what they were. Above 1 the head leans toward calling pairs related: a
    planner that misses a support pulls a pile apart, one that invents a relation only takes a
    pick more. A pair answered (0, 0, 1) stays so. At 1 the input is returned as it is.

    Examples
    --------
    >>> [round(p, 3) for p in lean_related(torch.tensor([[0.2, 0.1, 0.7]]), 2.0)[0].tolist()]
    [0.308, 0.154, 0.538]
    """
    if odds == 1.0:
        return probs
    related = probs[:, :2] * odds
    return torch.cat([related, probs[:, 2:]], dim=1) / (related.sum(1) + probs[:, 2])[:, None]


def pair_probabilities(
    logits_ij: Tensor,
    logits_ji: Tensor,
    temperature: float | Tensor = 1.0,
    related_odds: float = 1.0,
) -> Tensor:
    """The head's output for some pairs: both orders' softmax at ``temperature``, averaged,
    then leaned by ``related_odds`` (:func:`lean_related`).

    Temperature scaling divides the logits by T before the softmax: T > 1 flattens the
    probabilities, T < 1 sharpens them, the argmax of each order stays. Inference
    (``RelationHead.forward``) and calibration (:mod:`relgraph_vision.calibration`) both use
    this function, so the fitted T is the one applied.

    Parameters
    ----------
    logits_ij, logits_ji : Tensor
        float [M, 3] (on, under, no_rel) logits of "i ... j" and of "j ... i".
    temperature : float or Tensor, default 1.0
        T > 0 (a 0-d tensor when fitting it by gradient). At 1.0 the logits are used as they
        are.
    related_odds : float, default 1.0
        The factor on the odds of related against no_rel; 1.0 leaves the output as it is.

    Returns
    -------
    Tensor
        float32 [M, 3] (float64 for float64 logits) (on, under, no_rel) of "i ... j",
        mirror-consistent (:func:`average_orders`).

    Examples
    --------
    >>> l_ij, l_ji = torch.tensor([[2.0, 0.0, 0.0]]), torch.tensor([[0.0, 2.0, 0.0]])
    >>> [round(p, 3) for p in pair_probabilities(l_ij, l_ji)[0].tolist()]
    [0.787, 0.107, 0.107]
    >>> [round(p, 3) for p in pair_probabilities(l_ij, l_ji, temperature=2.0)[0].tolist()]
    [0.576, 0.212, 0.212]
    """
    # float16 / bfloat16 (autocast) go to float32; float64 (calibration's fitting) stays
    dtype = torch.promote_types(logits_ij.dtype, torch.float32)
    logits_ij, logits_ji = logits_ij.to(dtype), logits_ji.to(dtype)
    if isinstance(temperature, Tensor) or temperature != 1.0:  # a tensor may carry a gradient
        logits_ij, logits_ji = logits_ij / temperature, logits_ji / temperature
    return lean_related(
        average_orders(logits_ij.softmax(dim=1), logits_ji.softmax(dim=1)), related_odds
    )


def relation_matrix(num_objects: int, pairs: Tensor, probs: Tensor) -> Tensor:
    """Fill the [K, K, 3] relation matrix from the probabilities of some unordered pairs.

    Parameters
    ----------
    num_objects : int
        K.
    pairs : Tensor
        int64 [M, 2] pairs (i, j), each unordered pair at most once.
    probs : Tensor
        float [M, 3] (on, under, no_rel) of "i ... j".

    Returns
    -------
    Tensor
        float [K, K, 3]: [i, j] = probs, [j, i] its mirror (on and under swapped); every other
        pair, and the diagonal, (0, 0, 1).

    Examples
    --------
    >>> m = relation_matrix(3, torch.tensor([[0, 2]]), torch.tensor([[0.5, 0.25, 0.25]]))
    >>> m[0, 2].tolist(), m[2, 0].tolist(), m[0, 1].tolist()
    ([0.5, 0.25, 0.25], [0.25, 0.5, 0.25], [0.0, 0.0, 1.0])
    """
    out = probs.new_zeros((num_objects, num_objects, 3))
    out[..., 2] = 1.0
    if pairs.shape[0]:
        i, j = pairs[:, 0], pairs[:, 1]
        out[i, j] = probs
        out[j, i] = probs[:, [1, 0, 2]]
    return out


def _conv(in_channels: int, out_channels: int, kernel: int, stride: int, norm: bool) -> list:
    """Conv (+ GroupNorm) + ReLU layers."""
    conv = nn.Conv2d(in_channels, out_channels, kernel, stride, kernel // 2, bias=not norm)
    if not norm:
        return [conv, nn.ReLU(inplace=True)]
    return [conv, nn.GroupNorm(math.gcd(8, out_channels), out_channels), nn.ReLU(inplace=True)]


def _branch(channels: int, norm: bool) -> nn.Sequential:
    return nn.Sequential(
        *_conv(channels, channels, 3, 1, norm), *_conv(channels, channels, 3, 2, norm), nn.Flatten()
    )


class RelationHead(nn.Module):
    """Predict (on, under, no_rel) logits of "i ... j" for ordered pairs of boxes.

    The relation map is reduced to ``channels`` by a 1x1 conv; each box is RoI-aligned once
    and run through a subject and an object conv branch; each unordered pair pools its union
    box and (optionally) its intersection box through their own branches, shared by both
    orders. The intersection of a disjoint pair is a zero feature, and an indicator input
    says whether the pair overlaps. The concatenation goes through a hidden FC layer to three
    logits.

    Parameters
    ----------
    in_channels : int
        Channels of the relation map (the MSFA output or the backbone map).
    channels : int
        Channels after the 1x1 reduction and in every branch.
    pool_size : int
        RoI-align output size.
    hidden : int
        Width of the hidden FC layer.
    intersection : bool
        Use the intersection branch (the paper's ablation switch).
    skip_disjoint : bool
        At inference answer pairs whose boxes do not overlap with no_rel 1.0 without running
        the head, so the cost grows with touching pairs rather than all pairs.
    same_object_iou : float or None
        At inference answer pairs whose boxes have IoU above this with no_rel 1.0 without
        running the head: two such detections are one object detected under two labels (the
        detector's NMS is per class), and the head, never trained on a pair of one object,
        would call them on or under. None: run the head on them.
    norm : bool
        GroupNorm after every conv (8 groups). Trained from scratch on a frozen detector, the
        head without it measured 62 % on/under accuracy on ground-truth boxes after 600
        iterations against 67 % with it; models saved before the option existed have none.
    sampling_ratio : int
        roi_align sampling points per bin side.
    temperature : float
        Softmax temperature of the inference probabilities (:func:`pair_probabilities`);
        not a weight: a model file stores it beside the weights (``relation_temperature``,
        fitted by ``relgraph-vision calibrate``), and the attribute can be set after
        construction. Training uses the raw logits. Beside it the attribute
        ``related_odds`` (1.0 at construction; a file's ``relation_related_odds``) leans the
        inference probabilities toward related pairs (:func:`lean_related`).
    pair_head : PairHead, optional
        The pair network on crops of each pair's union box (masks, and depth when it reads
        depth). Its relatedness and direction logits become (on, under, no_rel)
        log-probabilities (:func:`~relgraph_vision.pair_head.pair_log_probs`) added to the
        pooled-feature logits of both orders (a product of the two experts); the head then
        needs ``pair_inputs``. None: the paper's head.
    fusion : {"sum", "pair", "mean"}
        With a ``pair_head``: "sum" adds its log-probabilities to the pooled-feature logits;
        "pair" answers with the pair network alone (the pooled-feature branches are not run,
        and their weights are not trained by :func:`relgraph_vision.train.pair.train_pair_head`);
        "mean" answers with the mean of the two experts' probabilities (the pooled-feature
        softmax and the pair network's), as log-probabilities: the pooled head finds more of
        the supports and invents more relations, the pair network the other way round;
        "pooled" answers with the pooled-feature head alone, the paper's (the pair network is
        not run, and not trained). The attribute may be changed after construction:
        ``detect`` sets it per sensor (``ModelConfig.relation_fusion_rgb``).
    contact_skip : bool
        With a ``pair_head``, at inference answer pairs whose visible masks do not touch
        (:func:`~relgraph_vision.pair_head.masks_touch`) with no_rel 1.0 without running the
        head: a support always touches what it carries. Off: every candidate pair is scored.

    Examples
    --------
    >>> head = RelationHead(16, channels=8, hidden=16).eval()
    >>> boxes = [torch.tensor([[0.0, 0, 20, 20], [10.0, 10, 40, 40], [50.0, 50, 60, 60]])]
    >>> probs = head(torch.rand(1, 16, 8, 8), boxes, spatial_scale=1 / 8)
    >>> tuple(probs[0].shape), probs[0][0, 2].tolist()  # boxes 0 and 2 are disjoint
    ((3, 3, 3), [0.0, 0.0, 1.0])
    """

    def __init__(
        self,
        in_channels: int,
        *,
        channels: int = 64,
        pool_size: int = 7,
        hidden: int = 256,
        intersection: bool = True,
        skip_disjoint: bool = True,
        sampling_ratio: int = 2,
        norm: bool = True,
        temperature: float = 1.0,
        same_object_iou: float | None = None,
        pair_head: PairHead | None = None,
        contact_skip: bool = False,
        fusion: str = "sum",
    ) -> None:
        super().__init__()
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {', '.join(FUSIONS)}; got {fusion!r}")
        if fusion in ("pair", "mean") and pair_head is None:
            raise ValueError(f"fusion {fusion!r} reads the pair network: pass a pair_head")
        self.fusion = fusion
        self.temperature = check_temperature(temperature)
        self.related_odds = 1.0
        self.pool_size = pool_size
        self.sampling_ratio = sampling_ratio
        self.intersection = intersection
        self.skip_disjoint = skip_disjoint
        self.same_object_iou = same_object_iou
        self.reduce = nn.Sequential(*_conv(in_channels, channels, 1, 1, norm))
        self.subject_branch = _branch(channels, norm)
        self.object_branch = _branch(channels, norm)
        self.union_branch = _branch(channels, norm)
        self.intersection_branch = _branch(channels, norm) if intersection else None
        pooled = (pool_size + 1) // 2
        flat = channels * pooled * pooled
        num_branches = 4 if intersection else 3
        self.fc = nn.Sequential(
            nn.Linear(num_branches * flat + int(intersection), hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, 3),
        )
        self.pair_head = pair_head
        self.contact_skip = contact_skip

    def _pool(self, feature: Tensor, rois: Tensor, spatial_scale: float) -> Tensor:
        return roi_align(
            feature,
            rois,
            self.pool_size,
            spatial_scale=spatial_scale,
            sampling_ratio=self.sampling_ratio,
            aligned=True,
        )

    def pair_logits(
        self,
        feature: Tensor,
        boxes: Sequence[Tensor],
        pairs: Sequence[Tensor],
        spatial_scale: float,
        pair_inputs: PairInputs | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Logits of both orders of each given pair (:meth:`pair_outputs` without the parts)."""
        out = self.pair_outputs(feature, boxes, pairs, spatial_scale, pair_inputs)
        return out["logits_ij"], out["logits_ji"]

    def pair_outputs(
        self,
        feature: Tensor,
        boxes: Sequence[Tensor],
        pairs: Sequence[Tensor],
        spatial_scale: float,
        pair_inputs: PairInputs | None = None,
    ) -> dict[str, Tensor]:
        """Logits of both orders of each given pair, and the pair network's own two logits.

        Parameters
        ----------
        feature : Tensor
            float [B, C, H, W] relation map.
        boxes : sequence of Tensor
            Per image float [K_b, 4] boxes (x1, y1, x2, y2) in the map's input pixels.
        pairs : sequence of Tensor
            Per image int64 [M_b, 2] index pairs (i, j) into that image's boxes.
        spatial_scale : float
            Map cells per input pixel.
        pair_inputs : PairInputs, optional
            Image batch, box masks (per image [K_b, R, R]) and depth; required with a
            ``pair_head``, ignored without.

        Returns
        -------
        dict of Tensor
            ``logits_ij``, ``logits_ji``: float [sum M_b, 3] (on, under, no_rel) logits of
            "i ... j" and of "j ... i"; with a ``pair_head`` also ``related`` and
            ``direction``: float [sum M_b] its logits (r symmetric, d > 0 for "i on j").

        Raises
        ------
        ValueError
            With a ``pair_head`` and no ``pair_inputs``, or box masks that do not match the
            boxes.
        """
        if self.fusion == "pair":
            return self._pair_only_outputs(boxes, pairs, pair_inputs)
        if self.fusion not in FUSIONS:  # the attribute is public; a typo must not pass as "sum"
            raise ValueError(f"fusion must be one of {', '.join(FUSIONS)}; got {self.fusion!r}")
        reduced = self.reduce(feature)
        device = feature.device
        batch = torch.cat(
            [
                torch.full((len(b), 1), k, dtype=reduced.dtype, device=device)
                for k, b in enumerate(boxes)
            ]
        )
        all_boxes = torch.cat([b.to(reduced.dtype) for b in boxes])
        starts = torch.cumsum(torch.tensor([0] + [len(b) for b in boxes[:-1]], device=device), 0)
        first = torch.cat([p[:, 0] + starts[k] for k, p in enumerate(pairs)])
        second = torch.cat([p[:, 1] + starts[k] for k, p in enumerate(pairs)])
        pair_batch = batch[first]

        # One roi_align call for the objects, the unions and the intersections.
        rois = [torch.cat([batch, all_boxes], dim=1)]
        rois.append(torch.cat([pair_batch, union_boxes(all_boxes[first], all_boxes[second])], 1))
        if self.intersection_branch is not None:
            inter, valid = intersection_boxes(all_boxes[first], all_boxes[second])
            rois.append(torch.cat([pair_batch, inter], dim=1))
        # shape[0], not len(): a traced graph (export.OnnxGraph) keeps the pair count dynamic
        sizes = [r.shape[0] for r in rois]
        pooled = self._pool(reduced, torch.cat(rois), spatial_scale).split(sizes)
        subject = self.subject_branch(pooled[0])
        obj = self.object_branch(pooled[0])
        parts = [self.union_branch(pooled[1])]
        if self.intersection_branch is not None:
            indicator = valid.to(reduced.dtype)[:, None]
            parts += [self.intersection_branch(pooled[2]) * indicator, indicator]
        shared = torch.cat(parts, dim=1)
        logits_ij = self.fc(torch.cat([subject[first], obj[second], shared], dim=1))
        logits_ji = self.fc(torch.cat([subject[second], obj[first], shared], dim=1))
        out = {"logits_ij": logits_ij, "logits_ji": logits_ji}
        if self.pair_head is None or self.fusion == "pooled":
            return out
        related, direction = self._pair_head_logits(boxes, pairs, pair_inputs)
        log_probs = pair_log_probs(related, direction).to(logits_ij.dtype)
        if self.fusion == "mean":  # log((softmax(pooled) + pair probabilities) / 2)
            half = math.log(2.0)
            out["logits_ij"] = torch.logaddexp(logits_ij.log_softmax(1), log_probs) - half
            mirrored = log_probs[:, [1, 0, 2]]
            out["logits_ji"] = torch.logaddexp(logits_ji.log_softmax(1), mirrored) - half
        else:
            out["logits_ij"] = logits_ij + log_probs
            out["logits_ji"] = logits_ji + log_probs[:, [1, 0, 2]]
        out["related"], out["direction"] = related, direction
        return out

    def _pair_only_outputs(self, boxes, pairs, pair_inputs) -> dict[str, Tensor]:
        """:meth:`pair_outputs` of ``fusion="pair"``: the pair network's log-probabilities."""
        related, direction = self._pair_head_logits(boxes, pairs, pair_inputs)
        log_probs = pair_log_probs(related, direction)
        return {
            "logits_ij": log_probs,
            "logits_ji": log_probs[:, [1, 0, 2]],
            "related": related,
            "direction": direction,
        }

    def _pair_head_logits(self, boxes, pairs, pair_inputs) -> tuple[Tensor, Tensor]:
        """The pair network's r and d for the given per-image index pairs."""
        if pair_inputs is None:
            raise ValueError(
                "this relation head reads the pairs' masks: pass pair_inputs (image batch, "
                "box masks and depth)"
            )
        counts = [len(b) for b in boxes]
        got = [len(m) for m in pair_inputs.box_masks]
        if got != counts:
            raise ValueError(f"box masks per image {got} do not match the boxes {counts}")
        return self.pair_head(self.crops(boxes, pairs, pair_inputs))

    def crops(
        self, boxes: Sequence[Tensor], pairs: Sequence[Tensor], pair_inputs: PairInputs
    ) -> Tensor:
        """The pair network's crops (depth channels as it reads them) of per-image index pairs.

        Parameters
        ----------
        boxes : sequence of Tensor
            Per image float [K_b, 4] boxes in the batch's pixels.
        pairs : sequence of Tensor
            Per image int64 [M_b, 2] index pairs (i, j) into that image's boxes.
        pair_inputs : PairInputs
            Image batch, box masks and depth planes.

        Returns
        -------
        Tensor
            float [sum M_b, C, S, S] (:func:`~relgraph_vision.pair_head.pair_crops`).
        """
        if self.pair_head is None:
            raise ValueError("this relation head has no pair network")
        all_boxes = torch.cat([b.to(torch.float32) for b in boxes])
        starts = torch.cumsum(torch.tensor([0] + [len(b) for b in boxes[:-1]]), 0).tolist()
        first = torch.cat([p[:, 0] + s for p, s in zip(pairs, starts, strict=True)])
        second = torch.cat([p[:, 1] + s for p, s in zip(pairs, starts, strict=True)])
        image = torch.cat([torch.full((p.shape[0],), k) for k, p in enumerate(pairs)])
        masks = torch.cat(list(pair_inputs.box_masks))
        return pair_crops(
            all_boxes[first],
            all_boxes[second],
            masks[first],
            masks[second],
            image.to(all_boxes.device),
            pair_inputs.image,
            pair_inputs.depth,
            self.pair_head.crop_size,
            self.pair_head.use_depth,
        )

    def _crops_of(self, boxes, pairs, pair_inputs) -> Tensor:
        """:meth:`crops` without depth (what ``contact_skip`` reads: the masks)."""
        return self.crops(boxes, pairs, PairInputs(pair_inputs.image, pair_inputs.box_masks))

    def scored_pairs(
        self, boxes: Sequence[Tensor], pair_inputs: PairInputs | None = None
    ) -> list[Tensor]:
        """Per image the unordered pairs the head is run on at inference.

        :meth:`candidate_pairs`, less (with ``contact_skip`` and a pair network) the pairs
        whose visible masks in ``pair_inputs`` do not touch. Returns int64 [M_b, 2] each.
        """
        pairs = [self.candidate_pairs(b) for b in boxes]
        if not self.contact_skip or self.pair_head is None or pair_inputs is None:
            return pairs
        if sum(len(p) for p in pairs) == 0:
            return pairs
        touch = masks_touch(self._crops_of(boxes, pairs, pair_inputs))
        return [p[t] for p, t in zip(pairs, touch.split([len(p) for p in pairs]), strict=True)]

    def candidate_pairs(self, boxes: Tensor) -> Tensor:
        """Unordered pairs (i < j) the head is run on at inference.

        All pairs, less the disjoint ones (``skip_disjoint``) and those of one object
        (``same_object_iou``). Returns int64 [M, 2].
        """
        k = boxes.shape[0]
        i, j = torch.triu_indices(k, k, offset=1, device=boxes.device)
        if i.numel():
            keep = self.answers(boxes, i, j)
            i, j = i[keep], j[keep]
        return torch.stack([i, j], dim=1)

    def answers(self, boxes: Tensor, i: Tensor, j: Tensor) -> Tensor:
        """bool [M]: whether the head is run on each pair (``boxes[i]``, ``boxes[j]``) at
        inference: not disjoint (``skip_disjoint``), not one object (``same_object_iou``).
        The rule of :meth:`candidate_pairs`, and of the ONNX graph's
        (``export.OnnxGraph``), which counts the pairs in the graph."""
        keep = torch.ones_like(i, dtype=torch.bool)
        if self.skip_disjoint:
            keep = keep & intersection_boxes(boxes[i], boxes[j])[1]
        if self.same_object_iou is not None:
            keep = keep & (box_iou(boxes, boxes)[i, j] <= self.same_object_iou)
        return keep

    def forward(
        self,
        feature: Tensor,
        boxes: Sequence[Tensor],
        spatial_scale: float,
        pair_inputs: PairInputs | None = None,
    ) -> list[Tensor]:
        """Relation probabilities of every ordered pair of each image's boxes.

        Parameters
        ----------
        feature : Tensor
            float [B, C, H, W] relation map.
        boxes : sequence of Tensor
            Per image float [K_b, 4] boxes (x1, y1, x2, y2) in the map's input pixels.
        spatial_scale : float
            Map cells per input pixel.
        pair_inputs : PairInputs, optional
            As :meth:`pair_outputs`: required with a ``pair_head``.

        Returns
        -------
        list of Tensor
            Per image float [K_b, K_b, 3] (on, under, no_rel) of ordered pair (i, j), both orders
            averaged so [i, j] and [j, i] are mirrors, at ``temperature`` and leaned by
            ``related_odds``; diagonal and skipped
            pairs (0, 0, 1).
        """
        pairs = self.scored_pairs(boxes, pair_inputs)
        if sum(p.shape[0] for p in pairs) == 0:
            return [
                relation_matrix(len(b), p, feature.new_zeros((0, 3), dtype=torch.float32))
                for b, p in zip(boxes, pairs, strict=True)
            ]
        logits_ij, logits_ji = self.pair_logits(feature, boxes, pairs, spatial_scale, pair_inputs)
        probs = pair_probabilities(logits_ij, logits_ji, self.temperature, self.related_odds)
        out, start = [], 0
        for b, p in zip(boxes, pairs, strict=True):
            out.append(relation_matrix(len(b), p, probs[start : start + len(p)]))
            start += len(p)
        return out
