"""Machinery behind the training loop: resumable sampling, RNG capture, torchrun setup, run files.

Kept apart from the training loop so each piece stays small and testable on its own.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import Dataset
from torch.utils.data.distributed import DistributedSampler

from relgraph.guard import atomic_file, one_line, write_atomic

# ----------------------------------------------------------------------------- random states


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (all devices) with one integer."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def get_rng_state() -> dict[str, Any]:
    """Capture every global RNG a training step may touch, in a form ``torch.load`` accepts.

    numpy's state holds an ndarray, which ``torch.load(weights_only=True)`` refuses, so it
    travels as a tensor.
    """
    name, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": (name, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, cached),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`get_rng_state` captured."""
    random.setstate(_as_python_state(state["python"]))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _as_python_state(state: Any) -> tuple:
    # random.setstate insists on tuples; a round trip through torch.save may yield lists.
    version, internal, gauss = state
    return (version, tuple(internal), gauss)


@contextlib.contextmanager
def preserved_rng() -> Iterator[None]:
    """Run a block without disturbing any global RNG (evaluation, per-sample augmentation)."""
    state = get_rng_state()
    try:
        yield
    finally:
        set_rng_state(state)


def sample_seed(seed: int, epoch: int, rank: int, position: int) -> int:
    """A well-mixed 32-bit seed for one sample draw; depends only on where it sits in the run."""
    return int(np.random.SeedSequence([seed, epoch, rank, position]).generate_state(1)[0])


def worker_init_fn(worker_id: int) -> None:
    """Seed python and numpy in a DataLoader worker from the seed torch gave it."""
    seed = torch.initial_seed() % 2**32
    random.seed(seed)
    np.random.seed(seed)


# ----------------------------------------------------------------------------- data


class ResumableSampler(DistributedSampler):
    """A :class:`DistributedSampler` that can start mid-epoch and tags each index with a seed.

    It yields ``(index, seed)`` pairs: the index is DistributedSampler's (same shuffle for a
    given ``seed + epoch``, same split across ranks), the seed drives that sample's augmentation,
    so a resumed run draws exactly the samples and augmentations an uninterrupted run would,
    whatever the number of DataLoader workers.
    """

    def __init__(self, dataset: Dataset, *, num_replicas: int, rank: int, seed: int) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=True, seed=seed)
        self.start = 0

    def set_position(self, epoch: int, start: int) -> None:
        """Choose the epoch and how many of this rank's samples of it to skip."""
        self.set_epoch(epoch)
        self.start = start

    def __iter__(self) -> Iterator[tuple[int, int]]:  # type: ignore[override]
        indices = list(super().__iter__())
        for position in range(self.start, len(indices)):
            yield indices[position], sample_seed(self.seed, self.epoch, self.rank, position)

    def __len__(self) -> int:
        return self.num_samples - self.start


class SeededDataset(Dataset):
    """Wrap a dataset so that ``dataset[(i, seed)]`` applies ``transform`` under that seed.

    The global RNGs are restored afterwards, so in the main process (``num_workers=0``) the
    augmentation does not shift the random stream the model's samplers use.
    """

    def __init__(self, base: Dataset, transform: Any = None) -> None:
        self.base = base
        self.transform = transform

    def __len__(self) -> int:
        return len(self.base)  # type: ignore[arg-type]

    def __getitem__(self, key: tuple[int, int]) -> Any:
        index, seed = key
        item = self.base[index]
        if self.transform is None:
            return item
        with preserved_rng():
            seed_everything(seed)
            return self.transform(*item)


class BatchStream:
    """An endless stream of batches that can start at any global batch number.

    Batch ``b`` is always the same batch: epoch ``b // batches_per_epoch``, shuffled by the
    sampler's seed and epoch, so resuming only needs the number of batches consumed.
    """

    def __init__(self, loader: torch.utils.data.DataLoader, sampler: ResumableSampler) -> None:
        self.loader = loader
        self.sampler = sampler
        self.per_rank_batch = loader.batch_size
        per_epoch = sampler.num_samples // self.per_rank_batch
        # A set smaller than one batch still yields one (short) batch per epoch.
        self.batches_per_epoch = max(1, per_epoch)

    def __call__(self, start: int) -> Iterator[Any]:
        """Yield batches ``start``, ``start + 1``, ... for ever."""
        batch = start
        while True:
            epoch, within = divmod(batch, self.batches_per_epoch)
            self.sampler.set_position(epoch, within * self.per_rank_batch)
            for item in self.loader:
                yield item
                batch += 1
                if batch % self.batches_per_epoch == 0:
                    break


# ----------------------------------------------------------------------------- torchrun


@dataclass
class DistContext:
    """Where this process sits in a torchrun job (a single process is rank 0 of 1)."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    owns_group: bool

    @property
    def is_main(self) -> bool:
        """Whether this process logs and writes files."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        """Whether gradients are synchronised across processes."""
        return self.world_size > 1


def resolve_device(name: str, local_rank: int) -> torch.device:
    """Turn ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"`` into a device for this process."""
    from relgraph_vision.device import check_device

    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    device = check_device(name)  # a ValueError for meta, a missing backend or GPU index
    if device.type == "cuda":
        if device.index is None:
            # under torchrun each process takes the GPU of its local rank
            device = torch.device("cuda", local_rank)
    return device


def setup_distributed(device_name: str) -> DistContext:
    """Join the torchrun process group named by ``WORLD_SIZE``/``RANK``/``LOCAL_RANK``, if any."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(device_name, local_rank)
    owns_group = False
    if world_size > 1 and not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
        owns_group = True
    if dist.is_initialized():
        rank, world_size = dist.get_rank(), dist.get_world_size()
    return DistContext(rank, world_size, local_rank, device, owns_group)


def teardown_distributed(ctx: DistContext) -> None:
    """Leave the process group if :func:`setup_distributed` created it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def gather_objects(ctx: DistContext, obj: Any) -> list[Any]:
    """Every rank's ``obj``, in rank order, on every rank (just ``[obj]`` without torchrun)."""
    if not ctx.distributed:
        return [obj]
    out: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(out, obj)
    return out


def any_rank(ctx: DistContext, flag: bool) -> bool:
    """Whether ``flag`` holds on some rank, so that all ranks stop at the same iteration."""
    if not ctx.distributed:
        return flag
    tensor = torch.tensor([1.0 if flag else 0.0], device=ctx.device)
    dist.all_reduce(tensor, op=dist.ReduceOp.MAX)
    return bool(tensor.item())


def mean_over_ranks(ctx: DistContext, values: dict[str, float]) -> dict[str, float]:
    """The mean of each value over all ranks (every rank passes the same keys)."""
    if not ctx.distributed or not values:
        return values
    keys = sorted(values)
    tensor = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(tensor)
    return dict(zip(keys, (tensor / ctx.world_size).tolist(), strict=True))


def barrier(ctx: DistContext) -> None:
    """Wait for every rank (a no-op without torchrun)."""
    if ctx.distributed:
        dist.barrier()


# ----------------------------------------------------------------------------- files


def atomic_save(obj: Any, path: Path) -> None:
    """``torch.save`` through a temporary file, flushed to disk, then renamed: never half a file."""
    with atomic_file(path) as handle:
        torch.save(obj, handle)


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The records of a JSON-lines log (none when it does not exist).

    A last line cut short (a crash or a full disk while appending) is dropped with a warning:
    the records before it are whole. A bad line anywhere else is a ``ValueError`` naming the
    file and the line.

    Examples
    --------
    >>> import tempfile, warnings
    >>> log = Path(tempfile.mkdtemp()) / "metrics.jsonl"
    >>> _ = log.write_text('{"iteration": 1}\\n{"iterat')
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     read_jsonl(log), len(caught)
    ([{'iteration': 1}], 1)
    """
    if not path.exists():
        return []
    with path.open(encoding="utf-8", errors="replace") as fh:
        lines = fh.read().split("\n")
    numbered = [(n, line) for n, line in enumerate(lines, 1) if line.strip()]
    records = []
    for position, (number, line) in enumerate(numbered):
        try:
            record = json.loads(line)
            if not isinstance(record, dict):
                raise ValueError(f"a JSON {type(record).__name__}, not an object")
        except ValueError as err:
            if position == len(numbered) - 1:  # torn by an interrupted append
                warnings.warn(
                    f"{path}: dropped its last line {number}, cut short ({one_line(err)})",
                    stacklevel=2,
                )
                break
            raise ValueError(
                f"{path}: line {number} is not a JSON record: {one_line(err)}"
            ) from err
        records.append(record)
    return records


def write_jsonl(path: Path, records: list[dict[str, Any]]) -> None:
    """Replace the JSON-lines file ``path`` with ``records``, whole or not at all."""
    write_atomic(path, "".join(json.dumps(record) + "\n" for record in records))


def truncate_jsonl(path: Path, iteration: int) -> None:
    """Drop records logged after ``iteration``: a resumed run repeats those iterations."""
    write_jsonl(path, [r for r in read_jsonl(path) if r.get("iteration", 0) <= iteration])


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def plot_curves(records: list[dict[str, Any]], path: Path) -> None:
    """Draw training losses, learning rate and evaluation metrics from metrics.jsonl records."""
    # Figure + savefig uses the Agg canvas without touching pyplot's global backend.
    from matplotlib.figure import Figure

    train = [r for r in records if r.get("kind") == "train"]
    evals = [r for r in records if r.get("kind") == "eval"]
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    ax_loss, ax_lr, ax_eval = fig.subplots(1, 3)

    keys = sorted({k for r in train for k in r.get("losses", {})})
    steps = [r["iteration"] for r in train]
    # The stages sum different losses, so each stage's total is its own line.
    for stage, style in ((1, "-"), (2, "--"), (3, ":")):
        pts = [(r["iteration"], r["loss"]) for r in train if r.get("stage") == stage]
        if pts:
            ax_loss.plot(*zip(*pts, strict=True), "k" + style, lw=1.6, label=f"stage {stage} total")
    for key in keys:
        pts = [(r["iteration"], r["losses"][key]) for r in train if key in r.get("losses", {})]
        ax_loss.plot(*zip(*pts, strict=True), lw=0.9, label=key.removeprefix("loss_"))
    if any(_finite(r.get("loss")) and r["loss"] > 0 for r in train):
        ax_loss.set_yscale("log")
    ax_loss.set(title="training loss", xlabel="iteration")
    if train:
        ax_loss.legend(fontsize=7, ncol=2)
        ax_lr.plot(steps, [r["lr"] for r in train], color="tab:purple")
        ax_lr.set_yscale("log")
    ax_lr.set(title="learning rate", xlabel="iteration")

    names = ("mAP", "mAP_G", "OR", "OP", "IA")
    for name in names:
        pts = [
            (r["iteration"], r["metrics"][name]) for r in evals if _finite(r["metrics"].get(name))
        ]
        if pts:
            ax_eval.plot(*zip(*pts, strict=True), marker="o", ms=3, label=name)
    ax_eval.set(title="held-out evaluation", xlabel="iteration", ylim=(0, 1.02))
    if evals:
        ax_eval.legend(fontsize=7)

    # a dotted line where each stage after the first begins
    boundary = [
        prev["iteration"]
        for prev, rec in zip(train[:-1], train[1:], strict=True)
        if rec.get("stage", 1) > prev.get("stage", 1)
    ]
    for ax in (ax_loss, ax_lr, ax_eval):
        for x in boundary:
            ax.axvline(x, color="grey", ls=":", lw=0.8)
        ax.grid(alpha=0.3)
    with atomic_file(path) as handle:
        fig.savefig(handle, dpi=90, format="png")


class FirstImages:
    """The first ``n`` images of an evaluation dataset, for a quick periodic evaluation.

    Exposes what :func:`relgraph_vision.evaluate.evaluate` reads: ``len``, ``load_image``,
    ``load_depth`` (None where the dataset has no depth) and ``scene``.
    """

    def __init__(self, dataset: Any, n: int | None) -> None:
        self.dataset = dataset
        self.n = len(dataset) if n is None else min(n, len(dataset))

    def __len__(self) -> int:
        return self.n

    def _check(self, i: int) -> int:
        if not 0 <= i < self.n:
            raise IndexError(f"image {i} out of range for {self.n} images")
        return i

    def load_image(self, i: int) -> Any:
        """Image ``i`` of the underlying dataset."""
        return self.dataset.load_image(self._check(i))

    def load_depth(self, i: int) -> Any:
        """Depth of image ``i`` of the underlying dataset (None without one)."""
        self._check(i)
        load = getattr(self.dataset, "load_depth", None)
        return None if load is None else load(i)

    def scene(self, i: int) -> Any:
        """Ground truth of image ``i`` of the underlying dataset."""
        return self.dataset.scene(self._check(i))
