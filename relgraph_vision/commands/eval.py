"""``relgraph-vision eval``: the paper's Tables II and III of a model on a VMRD-layout dataset.

Prints the tables; ``--json`` also writes the figures.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from relgraph.guard import check_output_path, write_atomic
from relgraph_vision.commands._options import (
    add_model_options,
    add_sensor_option,
    check_data_sensor,
    check_score_threshold,
)
from relgraph_vision.protocol import PROTOCOLS
from relgraph_vision.reporting import jsonable

__all__ = ["configure_eval", "run_eval"]


def configure_eval(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``relgraph-vision eval`` to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_eval(parser)
    >>> args = parser.parse_args(["--data", "vmrd", "--json", "out.json"])
    >>> args.split, args.model, args.json, args.protocol
    ('test', None, 'out.json', 'default')
    """
    parser.add_argument("--data", required=True, metavar="DIR", help="dataset in the VMRD layout")
    parser.add_argument(
        "--split",
        choices=("test", "trainval", "all"),
        default="test",
        help="image set to evaluate (default: test)",
    )
    parser.add_argument("--json", metavar="OUT", help="also write the figures as JSON to OUT")
    add_model_options(parser)
    add_sensor_option(parser, default="rgbd where the data has depth and the model reads it")
    parser.add_argument("--device", help="torch device, e.g. cuda (default: cpu)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--protocol",
        choices=tuple(PROTOCOLS),
        default="default",
        help="scoring conventions: the project's (default) or the VMRN reference code's (vmrn)",
    )


def run_eval(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision eval``: print the tables, optionally write the JSON; return 0.

    Raises
    ------
    ValueError, OSError
        On a missing or malformed dataset or model file (the CLI prints one line, exit 2).
    """
    from relgraph_vision.datasets import VMRD
    from relgraph_vision.device import check_device
    from relgraph_vision.evaluate import evaluate, format_table
    from relgraph_vision.io import load_model, uses_depth

    if args.json:  # before the long evaluation, not after it
        check_output_path(args.json, "--json", create_parents=True)
    check_score_threshold(args)
    device = str(check_device(args.device or "cpu", what="--device"))
    dataset = VMRD(args.data, split=args.split)
    sensor = check_data_sensor(args, dataset)
    model = load_model(args.model, device=device)
    if args.sensor is None and not uses_depth(model):
        sensor = "rgb"
    results = evaluate(
        model,
        dataset,
        sensor=sensor,
        score_threshold=args.score_threshold,
        device=device,
        progress=not args.no_progress,
        protocol=args.protocol,
    )
    model_name = args.model or "default model"
    print(
        format_table(
            results,
            title=f"{args.data} ({args.split}, {len(dataset)} images), {model_name}, {sensor}",
        )
    )
    if args.json:
        path = Path(args.json)
        if path.parent != Path():
            path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, json.dumps(jsonable(results), indent=2) + "\n", option="--json")
        print(f"wrote {path}")
    return 0
