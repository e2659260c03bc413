"""``relgraph-vision export``: the whole network as one ONNX graph, for runtimes without PyTorch.

Writes what :func:`relgraph_vision.export.export_onnx` makes (the shipped model included: masks and
a depth input); the graph-to-plan step stays in Python.
"""

from __future__ import annotations

import argparse

from relgraph.guard import InputError, check_output_path

__all__ = ["configure_export", "run_export"]


def configure_export(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``relgraph-vision export`` to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_export(parser)
    >>> parser.parse_args(["--format", "onnx", "--out", "m.onnx", "--size", "480", "640"]).size
    [480, 640]
    """
    parser.add_argument("--format", required=True, choices=["onnx"], help="output format")
    parser.add_argument("--out", required=True, metavar="PATH", help="file to write (.onnx)")
    parser.add_argument(
        "--model", metavar="PATH", help="model file from save_model (default: the shipped model)"
    )
    parser.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=[320, 320],
        metavar=("H", "W"),
        help="the one image size the graph takes (default 320 320)",
    )
    parser.add_argument(
        "--max-boxes",
        type=int,
        metavar="N",
        help="relation slots: most boxes `relate` takes (default: the model's detections per "
        "image, 20 for the shipped model)",
    )


def run_export(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision export`` with parsed ``args``; return the exit status."""
    out = check_output_path(args.out, "--out", (".onnx",))
    try:
        import onnx  # noqa: F401  (the metadata step needs it; fail before the trace)
    except ImportError as err:
        raise InputError(f"export needs onnx: pip install 'relgraph[onnx]' ({err})") from err
    from relgraph_vision.export import export_onnx, onnx_input_names, onnx_output_names
    from relgraph_vision.io import load_model

    model = load_model(args.model)
    export_onnx(model, out, size=tuple(args.size), max_boxes=args.max_boxes)
    slots = args.max_boxes or model.roi_heads.detections_per_img
    reads = [f"{args.size[0]}x{args.size[1]} images", f"{slots} box slots"]
    if "det_masks" in onnx_output_names(model):
        reads.append("masks")
    if "depth" in onnx_input_names(model):
        reads.append("a depth input")
    print(f"wrote {out} ({', '.join(reads)})")
    return 0
