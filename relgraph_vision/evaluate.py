"""Evaluate a network on a VMRD-format dataset with the paper's protocol, and the ``eval`` command.

Runs :func:`relgraph_vision.detect` image by image, then scores with :mod:`relgraph_vision.metrics`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from relgraph_vision.metrics import detection_map, grasp_metrics, relation_metrics
from relgraph_vision.protocol import resolve_protocol
from relgraph_vision.reporting import markdown_table, percent

__all__ = ["evaluate", "format_table", "resolve_sensor"]

#: The object counts of the paper's Table III (VMRD test scenes hold 2 to 5 objects).
TABLE_COUNTS = (2, 3, 4, 5)


def _image(dataset: Any, i: int) -> np.ndarray:
    """Image ``i`` as uint8 RGB [H, W, 3], from whichever accessor the dataset has."""
    if hasattr(dataset, "load_image"):
        return dataset.load_image(i)
    item = dataset[i]
    image = item[0] if isinstance(item, tuple) else item
    if hasattr(image, "detach"):  # a float tensor [3, H, W] in [0, 1], the training format
        image = image.detach().cpu().permute(1, 2, 0).numpy()
        image = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    return np.asarray(image)


def resolve_sensor(model: Any, dataset: Any, sensor: str | None) -> str:
    """The sensor to evaluate ``model`` with on ``dataset``: ``sensor``, or by default "rgbd"
    when the model reads depth and the dataset has it (``load_depth(0)``), else "rgb".

    Raises
    ------
    ValueError
        If ``sensor`` is not "rgb", "rgbd" or None, or is "rgbd" for a dataset without depth.

    Examples
    --------
    >>> class NoDepth:
    ...     def load_depth(self, i): return None
    >>> resolve_sensor(None, NoDepth(), None)
    'rgb'
    >>> resolve_sensor(None, NoDepth(), "rgbd")
    Traceback (most recent call last):
    ...
    ValueError: sensor 'rgbd' needs depth, and this dataset has none (no depth/ folder)
    """
    from relgraph_vision.io import SENSORS, uses_depth

    if sensor is not None and sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {', '.join(SENSORS)}; got {sensor!r}")
    has_depth = hasattr(dataset, "load_depth") and dataset.load_depth(0) is not None
    if sensor == "rgbd" and not has_depth:
        raise ValueError("sensor 'rgbd' needs depth, and this dataset has none (no depth/ folder)")
    if sensor is None:
        return "rgbd" if has_depth and model is not None and uses_depth(model) else "rgb"
    return sensor


def evaluate(
    model: Any,
    dataset: Any,
    *,
    sensor: str | None = None,
    score_threshold: float = 0.5,
    map_score_threshold: float = 0.05,
    device: Any = None,
    progress: bool = True,
    protocol: str = "default",
) -> dict[str, Any]:
    """Detect on every image of a dataset and score it with the VMRN protocol.

    One :func:`relgraph_vision.detect` pass per image keeps detections scoring at least
    ``min(map_score_threshold, score_threshold)``: all of them enter the ranked detection
    metrics (mAP, mAP-G), as in VOC evaluation, and those scoring at least ``score_threshold``
    enter the relation metrics (OR, OP, IA). ``ms_per_image`` is the mean wall time of the
    ``detect`` call (image decoding excluded) after one untimed warm-up call on the first image.
    ``protocol="vmrn"`` scores as the VMRN reference code does (see
    :mod:`relgraph_vision.metrics`): thresholds keep scores strictly above them, and the
    ``difficult`` flags of ``dataset.record(i)`` (a :class:`~relgraph_vision.datasets.VMRD`
    has them) are skipped in mAP.

    Parameters
    ----------
    model : RelGraphNet or None
        The network; None loads the shipped default model (``load_model()``).
    dataset : VMRD or similar
        Has ``len()``, ``scene(i)`` (ground-truth ``relgraph.Scene`` with boxes and grasps)
        and either ``load_image(i)`` (uint8 RGB [H, W, 3]) or items whose first element is
        the image (uint8 array or float tensor [3, H, W] in [0, 1]); for ``rgbd`` also
        ``load_depth(i)`` (float [H, W] metres, as :class:`~relgraph_vision.datasets.VMRD`).
    sensor : {"rgb", "rgbd"}, optional
        Run with the image alone or with the dataset's depth too (:func:`resolve_sensor`:
        default "rgbd" for a model that reads depth on a dataset that has it, else "rgb").
    score_threshold : float, default 0.5
        Detections kept for the relation metrics (the protocol's 0.5).
    map_score_threshold : float, default 0.05
        Lowest detection score kept for mAP and mAP-G.
    device : str or torch.device, optional
        Where to run the model (default: where it is).
    progress : bool, default True
        Show a progress bar on stderr.
    protocol : {"default", "vmrn"}
        The evaluation protocol (docs/evaluation.md lists the differences).

    Returns
    -------
    dict
        ``mAP``, ``OR``, ``OP``, ``IA``, ``mAP_G``, ``grasp_accuracy`` (fractions in [0, 1]),
        ``IA_by_count`` and ``images_by_count`` ({ground-truth objects: value}),
        ``ms_per_image``, the per-class ``AP`` and ``AP_G``, the counts ``tp``, ``fp``,
        ``gt_pairs``, ``images``, ``score_threshold``, ``protocol`` and ``sensor``.

    Raises
    ------
    ValueError
        If the dataset is empty, a threshold is outside [0, 1], the protocol is unknown, or
        the sensor is unknown or "rgbd" for a dataset without depth.

    Examples
    --------
    >>> import numpy as np
    >>> from relgraph import Scene
    >>> from relgraph_vision import ModelConfig, build_model
    >>> class Tiny:  # one blank image whose ground truth is a single box
    ...     def __len__(self): return 1
    ...     def load_image(self, i): return np.zeros((64, 64, 3), np.uint8)
    ...     def scene(self, i):
    ...         return Scene.from_matrix(["box"], [[[0, 0, 1]]], boxes=[[8, 8, 40, 40]])
    >>> model = build_model(ModelConfig(backbone="resnet18", min_size=64, max_size=64))
    >>> results = evaluate(model, Tiny(), progress=False)
    >>> 0.0 <= results["mAP"] <= 1.0 and results["images"] == 1
    True
    """
    from relgraph_vision.api import detect

    proto = resolve_protocol(protocol)
    for name, value in (
        ("score_threshold", score_threshold),
        ("map_score_threshold", map_score_threshold),
    ):
        if not 0.0 <= float(value) <= 1.0:
            raise ValueError(f"{name} must be in [0, 1]; got {value!r}")
    n = len(dataset)
    if n == 0:
        raise ValueError(f"cannot evaluate on an empty dataset ({dataset!r})")
    if model is None:
        from relgraph_vision.io import load_model

        model = load_model(device=device if device is not None else "cpu")
    sensor = resolve_sensor(model, dataset, sensor)

    def depth(i: int) -> Any:
        return dataset.load_depth(i) if sensor == "rgbd" else None

    floor = min(float(map_score_threshold), float(score_threshold))
    # warm-up, untimed
    detect(_image(dataset, 0), model, depth=depth(0), score_threshold=floor, device=device)
    indices: Any = range(n)
    if progress:
        from tqdm.auto import tqdm

        indices = tqdm(indices, desc="eval", unit="image")
    predictions, truths, seconds = [], [], 0.0
    with_flags = proto.skip_difficult and hasattr(dataset, "record")
    difficult = [] if with_flags else None
    for i in indices:
        image, image_depth = _image(dataset, i), depth(i)
        start = time.perf_counter()
        predictions.append(
            detect(image, model, depth=image_depth, score_threshold=floor, device=device)
        )
        seconds += time.perf_counter() - start
        truths.append(dataset.scene(i))
        if with_flags:
            difficult.append(dataset.record(i).difficult)
    # detect() kept scores >= floor; the protocol's own comparison is applied once more
    rel = relation_metrics(predictions, truths, score_threshold=score_threshold, protocol=proto)
    det = detection_map(
        predictions, truths, score_threshold=floor, difficult=difficult, protocol=proto
    )
    grasp = grasp_metrics(predictions, truths, score_threshold=floor, protocol=proto)
    return {
        "mAP": det["mAP"],
        "OR": rel["OR"],
        "OP": rel["OP"],
        "IA": rel["IA"],
        "IA_by_count": rel["IA_by_count"],
        "images_by_count": rel["images_by_count"],
        "mAP_G": grasp["mAP_G"],
        "grasp_accuracy": grasp["grasp_accuracy"],
        "ms_per_image": 1000.0 * seconds / n,
        "AP": det["AP"],
        "AP_G": grasp["AP_G"],
        "tp": rel["tp"],
        "fp": rel["fp"],
        "gt_pairs": rel["gt_pairs"],
        "images": rel["images"],
        "score_threshold": float(score_threshold),
        "protocol": proto.name,
        "sensor": sensor,
    }


def _by_count(results: Mapping[str, Any], key: str) -> dict[int, Any]:
    # JSON round trips turn the int keys into strings
    return {int(k): v for k, v in dict(results.get(key) or {}).items()}


def format_table(results: Mapping[str, Any], *, title: str | None = None) -> str:
    """The figures of :func:`evaluate` laid out like the paper's Tables II and III.

    Table II: mAP, OR, OP, IA (percent), mAP-G and time per image (ms). Table III: IA by the
    number of ground-truth objects in the image (2, 3, 4, 5, and any other count present),
    with the number of images of each count; "–" where the dataset has no such image.

    Parameters
    ----------
    results : mapping
        The dict :func:`evaluate` returns (or its JSON, read back).
    title : str, optional
        A first line, e.g. the dataset and model. A protocol other than the default is
        named on the line after it.

    Returns
    -------
    str
        Two Markdown tables.

    Examples
    --------
    >>> print(format_table({"mAP": 0.974, "OR": 0.9, "OP": 0.898, "IA": 0.738, "mAP_G": 0.5,
    ...                     "ms_per_image": 90.0, "IA_by_count": {2: 0.9, 3: 0.7},
    ...                     "images_by_count": {2: 10, 3: 20}}))
    | mAP  | OR   | OP   | IA   | mAP-G | time (ms) |
    | ---- | ---- | ---- | ---- | ----- | --------- |
    | 97.4 | 90.0 | 89.8 | 73.8 | 50.0  | 90        |
    <BLANKLINE>
    | objects in image | 2    | 3    | 4 | 5 |
    | ---------------- | ---- | ---- | - | - |
    | images           | 10   | 20   | 0 | 0 |
    | IA               | 90.0 | 70.0 | – | – |
    """
    ms = results.get("ms_per_image")
    table2 = markdown_table(
        ["mAP", "OR", "OP", "IA", "mAP-G", "time (ms)"],
        [
            [
                percent(results.get("mAP")),
                percent(results.get("OR")),
                percent(results.get("OP")),
                percent(results.get("IA")),
                percent(results.get("mAP_G")),
                "–" if ms is None else f"{float(ms):.0f}",
            ]
        ],
    )
    ia = _by_count(results, "IA_by_count")
    images = _by_count(results, "images_by_count")
    counts = sorted(set(TABLE_COUNTS) | set(ia))
    table3 = markdown_table(
        ["objects in image", *map(str, counts)],
        [
            ["images", *(str(images.get(c, 0)) for c in counts)],
            ["IA", *(percent(ia.get(c)) for c in counts)],
        ],
    )
    protocol = results.get("protocol", "default")
    heading = [title] if title else []
    if protocol != "default":
        heading.append(f"(protocol {protocol})")
    lines = (heading + [""] if heading else []) + table2 + [""] + table3
    return "\n".join(lines)
