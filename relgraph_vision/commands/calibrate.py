"""``relgraph-vision calibrate``: fit the relation temperature on held-out ground truth; write the model.

Prints ECE and accuracy before and after; ``--diagram`` and ``--json`` keep them.
``--related-odds K`` stores a lean toward related pairs with the sensor's temperature
(``relation_head.lean_related``), applied after it; the temperature is fitted without it.
"""

from __future__ import annotations

import argparse
import json

from relgraph.guard import check_output_path, write_atomic
from relgraph_vision.calibration import DEFAULT_BINS
from relgraph_vision.commands._options import UsageError, add_sensor_option, check_data_sensor
from relgraph_vision.reporting import jsonable

__all__ = ["configure_calibrate", "run_calibrate"]

#: The most ECE bins ``--bins`` takes: finer than any held-out set can fill.
MAX_BINS = 10_000

#: The largest ``--related-odds``: a lean past it would call nearly every overlapping pair related.
MAX_RELATED_ODDS = 1000.0

#: The image sets of a VMRD-layout dataset.
SPLITS = ("trainval", "test", "all")


def configure_calibrate(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``relgraph-vision calibrate`` to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_calibrate(parser)
    >>> args = parser.parse_args(["--data", "d", "--split", "trainval", "--out", "m.pt"])
    >>> args.model, args.eval_split, args.bins
    (None, None, 10)
    """
    parser.add_argument("--data", required=True, metavar="DIR", help="dataset in the VMRD layout")
    parser.add_argument(
        "--split",
        required=True,
        choices=SPLITS,
        help="held-out image set to fit the temperature on (not the training images)",
    )
    parser.add_argument(
        "--model", metavar="IN", help="model file to calibrate (default: the shipped model)"
    )
    parser.add_argument(
        "--out", required=True, metavar="OUT", help="calibrated model file to write"
    )
    parser.add_argument(
        "--eval-split",
        choices=SPLITS,
        metavar="S",
        help="report before/after on this image set of --data (default: the fitting set)",
    )
    parser.add_argument(
        "--bins",
        type=int,
        default=DEFAULT_BINS,
        metavar="B",
        help=f"equal-width confidence bins of the ECE (default {DEFAULT_BINS})",
    )
    parser.add_argument("--diagram", metavar="PNG", help="write the reliability diagram here")
    parser.add_argument("--json", metavar="PATH", help="write the figures as JSON here")
    add_sensor_option(
        parser,
        default="rgbd where the data has depth and the model reads it; each sensor's "
        "temperature is fitted and stored apart",
    )
    parser.add_argument(
        "--related-odds",
        type=float,
        metavar="K",
        help="multiply the odds of related (on or under) against no_rel by K for this sensor, "
        "after the temperature, and store K in the file (T is fitted without it). Above 1 "
        "the relations lean toward calling pairs related (a missed support collapses a pile, "
        "an invented one costs a pick). Default: the model's own (1 where it has none)",
    )
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _label(name: str, temperature: float, odds: float, show_odds: bool) -> str:
    """A report row's name: "before (T = 1.03)", with the odds where any row has some."""
    odds_part = f", odds {odds:g}" if show_odds else ""
    return f"{name} (T = {temperature:.2f}{odds_part})"


def run_calibrate(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision calibrate``: fit T, write the model, print the figures; return 0.

    Raises
    ------
    UsageError, ValueError, OSError
        On bad options, a missing or malformed dataset or model file (one line, exit 2).
    """
    from relgraph_vision.calibration import (
        collect_relations,
        fit_temperature,
        format_report,
        relation_report,
        write_reliability_diagram,
    )

    if not 1 <= args.bins <= MAX_BINS:  # 10**12 bins once ran the whole fit, then MemoryError
        raise UsageError(f"--bins {args.bins}: must be 1 to {MAX_BINS}")
    odds_option = getattr(args, "related_odds", None)
    if odds_option is not None and not 0 < odds_option <= MAX_RELATED_ODDS:  # NaN fails too
        raise UsageError(
            f"--related-odds {odds_option:g}: must be above 0 and at most {MAX_RELATED_ODDS:g}"
        )
    # every output checked before the fit: nothing is lost to a file that cannot be written
    out = check_output_path(args.out, "--out")
    if args.diagram is not None:
        check_output_path(args.diagram, "--diagram", (".png",))
    if args.json is not None:
        check_output_path(args.json, "--json")

    import torch

    from relgraph_vision.datasets import VMRD
    from relgraph_vision.io import (
        load_model,
        relation_related_odds,
        relation_temperature,
        save_model,
        set_relation_related_odds,
        set_relation_temperature,
        uses_depth,
    )

    fit_data = VMRD(args.data, split=args.split)
    sensor = check_data_sensor(args, fit_data)
    eval_split = args.eval_split or args.split
    eval_data = fit_data if eval_split == args.split else VMRD(args.data, split=eval_split)
    try:
        device = torch.device(args.device)
    except RuntimeError as err:
        raise UsageError(f"--device {args.device!r}: not a torch device ({err})") from err
    model = load_model(args.model, device=device)
    if args.sensor is None and not uses_depth(model):
        sensor = "rgb"
    if sensor == "rgbd" and not uses_depth(model):
        raise UsageError(
            f"--sensor rgbd: {args.model or 'the default model'} takes no depth input; "
            "its one temperature is the rgb one (--sensor rgb)"
        )
    start_t = relation_temperature(model, sensor)
    start_odds = relation_related_odds(model, sensor)
    odds = start_odds if odds_option is None else float(odds_option)
    progress = not args.no_progress
    fit_samples = collect_relations(model, fit_data, sensor=sensor, progress=progress)
    if len(fit_samples.labels_ij) == 0:
        raise ValueError(
            f"{args.data} ({args.split}): no pair of ground-truth boxes overlaps; nothing to fit on"
        )
    # T is the network's calibration, fitted on the softmax as it is: fitted with the lean
    # applied it would sharpen the output to take the lean back (the NLL is lowest unleaned).
    temperature = fit_temperature(
        fit_samples.logits_ij, fit_samples.logits_ji, fit_samples.labels_ij, fit_samples.labels_ji
    )
    eval_samples = (
        fit_samples
        if eval_data is fit_data
        else collect_relations(model, eval_data, sensor=sensor, progress=progress)
    )
    show_odds = start_odds != 1.0 or odds != 1.0
    reports = {
        _label("before", start_t, start_odds, show_odds): relation_report(
            eval_samples, start_t, bins=args.bins, related_odds=start_odds
        ),
        _label("after", temperature, odds, show_odds): relation_report(
            eval_samples, temperature, bins=args.bins, related_odds=odds
        ),
    }
    set_relation_temperature(model, sensor, temperature)  # the other sensor's stays
    set_relation_related_odds(model, sensor, odds)
    # An fp16 file (the shipped model) loads as fp16-exact floats: keep it fp16, losing nothing.
    half = all(
        torch.equal(t, t.half().float())
        for t in model.state_dict().values()
        if t.is_floating_point()
    )
    save_model(model, out, half=half)

    fit_pairs = 2 * len(fit_samples.labels_ij)
    print(
        f"fitted T = {temperature:.3f} for {sensor} on {args.data} ({args.split}, {len(fit_data)} "
        f"images, {fit_pairs} scored ordered pairs; NLL of the relation softmax, L-BFGS on log T)"
    )
    print(f"evaluated on {args.data} ({eval_split}, {len(eval_data)} images, ground-truth boxes):")
    print(format_report(reports))
    suffix = "_rgbd" if sensor == "rgbd" else ""
    stored = f"relation_temperature{suffix} {temperature:.4f}"
    if show_odds:
        stored += f", relation_related_odds{suffix} {odds:g}"
    print(f"wrote {out} ({stored})")
    if args.diagram is not None:
        write_reliability_diagram(
            args.diagram,
            {name: r["reliability_scored"] for name, r in reports.items()},
            title=f"relations on ground-truth boxes, {eval_split}, {sensor}: overlapping pairs",
        )
        print(f"wrote {args.diagram}")
    if args.json is not None:
        payload = {
            "sensor": sensor,
            "fit_split": args.split,
            "eval_split": eval_split,
            "temperature": temperature,
            "related_odds": odds,
            "reports": reports,
        }
        write_atomic(args.json, json.dumps(jsonable(payload), indent=2) + "\n", option="--json")
        print(f"wrote {args.json}")
    return 0
