"""``relgraph-vision relate``: relations and grasps for boxes another detector found.

Reads an image and a boxes JSON file, prints (or writes) the Scene JSON.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from relgraph.guard import InputError, check_output_path, read_json, write_atomic

__all__ = ["boxes_from_json", "configure_relate", "run_relate"]

_FIELDS = ("box", "label", "score", "id")


def boxes_from_json(data: Any, name: str) -> dict[str, Any]:
    """The ``relate`` keyword arguments of a boxes file: ``{"objects": [{"box": [...], ...}]}``.

    Each object has ``box`` ([x1, y1, x2, y2] pixels) and optionally ``label``, ``score`` and
    ``id``; an optional field is given for every object or for none.

    Raises
    ------
    relgraph.guard.InputError
        If the layout is not that one; ``name`` starts the message.

    Examples
    --------
    >>> boxes_from_json({"objects": [{"box": [0, 0, 9, 9], "label": "tape"}]}, "b.json")
    {'boxes': [[0, 0, 9, 9]], 'labels': ['tape'], 'scores': None, 'ids': None}
    >>> boxes_from_json({"objects": [{"label": "tape"}]}, "b.json")
    Traceback (most recent call last):
    ...
    relgraph.guard.InputError: b.json: objects[0] has no "box"
    """
    objects = data.get("objects") if isinstance(data, dict) else None
    if not isinstance(objects, list):
        raise InputError(f'{name}: expected {{"objects": [{{"box": [x1, y1, x2, y2], ...}}]}}')
    for k, obj in enumerate(objects):
        if not isinstance(obj, dict) or "box" not in obj:
            raise InputError(f'{name}: objects[{k}] has no "box"')
        unknown = sorted(set(obj) - set(_FIELDS))
        if unknown:
            raise InputError(f"{name}: objects[{k}] has unknown field {unknown[0]!r}")
    out: dict[str, Any] = {"boxes": [obj["box"] for obj in objects]}
    for field, key in (("label", "labels"), ("score", "scores"), ("id", "ids")):
        present = [field in obj for obj in objects]
        if any(present) and not all(present):
            missing = present.index(False)
            raise InputError(f"{name}: objects[{missing}] has no {field!r} but others have one")
        out[key] = [obj[field] for obj in objects] if objects and all(present) else None
    return out


def configure_relate(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``relgraph-vision relate`` to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_relate(parser)
    >>> parser.parse_args(["pile.png", "--boxes", "b.json"]).boxes
    'b.json'
    """
    parser.add_argument("image", metavar="IMAGE", help="image file (PNG, JPEG, ...)")
    parser.add_argument(
        "--boxes",
        required=True,
        metavar="FILE.json",
        help='boxes of another detector: {"objects": [{"box": [x1, y1, x2, y2], "label": ..., '
        '"score": ..., "id": ...}]} (- reads stdin)',
    )
    parser.add_argument(
        "--model",
        metavar="PATH",
        help="model file (.pt from save_model, or .onnx from export; default: the shipped model)",
    )
    parser.add_argument("--out", metavar="SCENE.json", help="write the Scene JSON here")


def run_relate(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision relate`` with parsed ``args``; return the exit status."""
    from relgraph_vision.external import check_boxes, relate
    from relgraph_vision.images import load_image
    from relgraph_vision.onnx_runtime import is_onnx_model

    image = load_image(args.image)
    given = boxes_from_json(read_json(args.boxes, what="--boxes"), f"--boxes {args.boxes}")
    check_boxes(given["boxes"], image.shape, given["labels"], given["ids"], given["scores"])
    out = check_output_path(args.out, "--out") if args.out is not None else None
    model: Any = args.model
    if model is not None and not is_onnx_model(model):
        from relgraph_vision.io import load_model  # imports torch: only once the input is good

        model = load_model(model)
    try:
        scene = relate(image, model=model, **given)
    except ImportError as err:  # onnxruntime missing for a .onnx model
        raise InputError(str(err)) from err
    text = scene.model_dump_json(indent=2)
    if out is None:
        print(text)
    else:
        write_atomic(out, text + "\n", option="--out")
        print(f"wrote {os.fspath(out)}", file=sys.stderr)
    return 0
