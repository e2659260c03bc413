"""``relgraph-vision train-pair``: train a model's pair network alone on ground-truth pair crops.

Writes a model that answers relations with the pair network alone (``relation_fusion="pair"``)
or, with ``--fusion mean``, with the mean of its and the pooled-feature head's probabilities;
``--fusion-rgb`` may give images without depth another answer (``pooled``: the pooled-feature
head alone). Its temperatures and related odds reset to 1 (run ``calibrate`` per sensor next).
"""

from __future__ import annotations

import argparse

from relgraph.guard import check_output_path
from relgraph_vision.commands._options import UsageError
from relgraph_vision.reporting import markdown_table, percent

__all__ = ["configure_train_pair", "run_train_pair"]

#: The most epochs ``--epochs`` takes.
MAX_EPOCHS = 1000


def configure_train_pair(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``relgraph-vision train-pair`` to ``parser``.

    Examples
    --------
    >>> parser = argparse.ArgumentParser()
    >>> configure_train_pair(parser)
    >>> args = parser.parse_args(["--data", "a", "--data", "b", "--model", "m.pt", "--out", "o.pt"])
    >>> args.data, args.epochs, args.jitter
    (['a', 'b'], 10, 0.03)
    """
    parser.add_argument(
        "--data",
        required=True,
        action="append",
        metavar="DIR",
        help="training dataset with masks/ and depth/ (its trainval images); repeat for more",
    )
    parser.add_argument(
        "--model",
        required=True,
        metavar="IN",
        help="model file with a pair network (relation_input masks or masks+depth)",
    )
    parser.add_argument("--out", required=True, metavar="OUT", help="model file to write")
    parser.add_argument(
        "--heldout",
        metavar="DIR",
        help="dataset (all its images) to report the pair network on after each epoch",
    )
    parser.add_argument(
        "--examples",
        metavar="PATH",
        help="cache of the training crops: read if it exists, else collected and written here",
    )
    parser.add_argument("--epochs", type=int, default=10, help="passes over the crops (default 10)")
    parser.add_argument("--lr", type=float, default=2e-3, help="peak learning rate (default 2e-3)")
    parser.add_argument("--batch-size", type=int, default=128, help="crops per step (default 128)")
    parser.add_argument(
        "--jitter",
        type=float,
        default=0.03,
        help="box noise as a share of the box size when cropping (default 0.03)",
    )
    parser.add_argument(
        "--crop-size",
        type=int,
        metavar="PX",
        help="crop side of the pair network (default: the model's); another size keeps every "
        "weight but the pair network's first fully connected layer",
    )
    parser.add_argument(
        "--relation-input",
        choices=("masks", "masks+depth"),
        help="what the pair network reads besides the colour crop and the two boxes: the two "
        "visible masks, or the masks and depth (default: the model's); another choice "
        "keeps every weight but the pair network's first convolution",
    )
    parser.add_argument(
        "--fusion",
        choices=("pair", "mean"),
        default="pair",
        help="what the written model answers relations with: the pair network alone (pair, "
        "the default) or the mean of its probabilities and the pooled-feature head's (mean)",
    )
    parser.add_argument(
        "--fusion-rgb",
        choices=("pair", "mean", "pooled"),
        default=None,
        help="what the written model answers images without depth with (default: --fusion); "
        "pooled: the pooled-feature head alone, the paper's",
    )
    parser.add_argument(
        "--related-weight",
        type=float,
        metavar="W",
        help="weight of a related pair in the relatedness loss (default: unrelated / related "
        "pairs of the crops, so both kinds weigh the same); above it a missed support costs "
        "more than a false relation",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of jitter and shuffling")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check(args: argparse.Namespace) -> None:
    if not 1 <= args.epochs <= MAX_EPOCHS:
        raise UsageError(f"--epochs {args.epochs}: must be 1 to {MAX_EPOCHS}")
    if args.batch_size < 1:
        raise UsageError(f"--batch-size {args.batch_size}: must be at least 1")
    if not 0.0 < args.lr <= 1.0:
        raise UsageError(f"--lr {args.lr}: must be above 0 and at most 1")
    if not 0.0 <= args.jitter <= 0.5:
        raise UsageError(f"--jitter {args.jitter}: must be 0 to 0.5")
    if args.crop_size is not None and not 8 <= args.crop_size <= 256:
        raise UsageError(f"--crop-size {args.crop_size}: must be 8 to 256 pixels")
    if args.related_weight is not None and not 0.0 < args.related_weight <= 1000.0:
        raise UsageError(
            f"--related-weight {args.related_weight}: must be above 0 and at most 1000"
        )


def _percents(scores: dict[str, float]) -> list[str]:
    """``pair_accuracy``'s four figures as table cells."""
    return [percent(scores[k]) for k in ("on_under", "three_way", "missed", "false_related")]


def run_train_pair(args: argparse.Namespace) -> int:
    """Run ``relgraph-vision train-pair``; return 0.

    Raises
    ------
    UsageError, ValueError, OSError
        On bad options, a dataset without masks, a model without a pair network, or a file
        that cannot be read or written (one line, exit 2).
    """
    _check(args)
    out = check_output_path(args.out, "--out")
    if args.examples is not None:
        check_output_path(args.examples, "--examples")
    import os

    import torch

    from relgraph_vision.datasets import VMRD
    from relgraph_vision.io import load_model, save_model, set_relation_temperature
    from relgraph_vision.pair_head import crop_channels
    from relgraph_vision.train.pair import (
        PairExamples,
        balanced_related_weight,
        collect_pair_examples,
        pair_accuracy,
        resize_pair_head,
        train_pair_head,
    )

    model = load_model(args.model)
    if model.relation_head.pair_head is None:
        raise UsageError(
            f"--model {args.model}: its relation head has no pair network (relation_input "
            "'paper'); train one with relation_input 'masks+depth' first"
        )
    progress = not args.no_progress
    if args.crop_size is not None and args.crop_size != model.config.relation_crop_size:
        torch.manual_seed(args.seed)  # the fresh FC layer's draw
        try:
            model = resize_pair_head(model, args.crop_size)
        except ValueError as err:
            stages = len(model.config.relation_pair_channels)
            raise UsageError(
                f"--crop-size {args.crop_size}: must be a multiple of {2**stages} for the "
                f"model's {stages} conv stages"
            ) from err
    if args.relation_input is not None and args.relation_input != model.config.relation_input:
        from relgraph_vision.io import rebuild_model

        torch.manual_seed(args.seed)  # the fresh convolution's draw
        model = rebuild_model(model, relation_input=args.relation_input)
    torch.manual_seed(args.seed)
    head = model.relation_head.pair_head
    if args.examples is not None and os.path.exists(args.examples):
        examples = PairExamples.load(args.examples)
        if examples.predicted.shape[-1] != head.crop_size:
            raise UsageError(
                f"--examples {args.examples}: crops of {examples.predicted.shape[-1]} pixels, "
                f"the pair network reads {head.crop_size} (--crop-size)"
            )
        print(f"read {len(examples)} pairs of {examples.images} images from {args.examples}")
        try:
            examples = examples.channels(crop_channels(head.use_depth))
        except ValueError as err:
            raise UsageError(f"--examples {args.examples}: {err} (--relation-input)") from err
    else:
        parts = [
            collect_pair_examples(
                model, VMRD(d), jitter=args.jitter, seed=args.seed + k, progress=progress
            )
            for k, d in enumerate(args.data)
        ]
        examples = PairExamples.concatenate(parts)
        print(f"cropped {len(examples)} ground-truth pairs of {examples.images} images")
        if args.examples is not None:
            examples.save(args.examples)
            print(f"wrote {args.examples}")
    heldout = None
    if args.heldout is not None:
        heldout = collect_pair_examples(model, VMRD(args.heldout, split="all"), progress=progress)
    header = ["epoch", "loss", "on/under", "3-way", "missed", "false related"]
    rows: list[list[str]] = []

    def report(epoch: int, loss: float) -> None:
        row = [str(epoch), f"{loss:.3f}"]
        if heldout is not None:
            row += _percents(pair_accuracy(head, heldout))
        rows.append(row)
        print(" | ".join(row), flush=True)

    related = int((examples.labels < 2).sum())
    weight = args.related_weight
    if weight is None:
        weight = balanced_related_weight(examples.labels)
    print(
        f"training the pair network on {len(examples)} pairs ({related} related, weight "
        f"{weight:.3g}), {args.epochs} epochs"
        + (f"; held out: {args.heldout} ({len(heldout)} pairs)" if heldout else "")
    )
    train_pair_head(
        head,
        examples,
        epochs=args.epochs,
        lr=args.lr,
        batch_size=args.batch_size,
        related_weight=weight,
        seed=args.seed,
        on_epoch=report,
    )
    if heldout is not None:
        print("\n".join(markdown_table(header, rows)))
        final = [
            [f"{masks} masks, {'rgbd' if depth else 'rgb'}"]
            + _percents(pair_accuracy(head, heldout, masks=masks, depth=depth))
            for masks in ("predicted", "truth")
            for depth in ((True, False) if head.use_depth else (False,))
        ]
        print(
            "\n".join(
                markdown_table(["held out", "on/under", "3-way", "missed", "false related"], final)
            )
        )
    model.config = model.config.model_copy(
        update={"relation_fusion": args.fusion, "relation_fusion_rgb": args.fusion_rgb}
    )
    model.relation_head.fusion = args.fusion
    set_relation_temperature(model, "rgb", 1.0)
    if head.use_depth:
        set_relation_temperature(model, "rgbd", 1.0)
    # a lean chosen for the old pair network says nothing of the new one
    model.relation_head.related_odds = 1.0
    model.relation_related_odds_rgbd = None
    save_model(model, out, half=True)
    rgb = f", without depth {args.fusion_rgb!r}" if args.fusion_rgb else ""
    reset = "temperatures and related odds 1: run calibrate next"
    print(f"wrote {out} (relation_fusion {args.fusion!r}{rgb}, {reset})")
    return 0
