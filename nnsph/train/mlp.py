"""Training of the per-cell pressure-force network (thesis 4.3, chapter 5): cost and loop.

Writes into MODEL_DIR: ``checkpoint.pt`` (every epoch, atomic), ``history.csv``, TensorBoard
logs in ``tb/``, and at the end ``model.pt`` and ``cost.png``. Reported costs are C0 per
sample (mean over the set, normalised units) so they compare across datasets (thesis 5.2).
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from torch import nn
from torch.utils.tensorboard import SummaryWriter

import nnsph
from nnsph.data.dataset import (
    DatasetError,
    choose_test_sims,
    dataset_hash,
    feature_divisors,
    load_dataset,
    split_by_simulation,
)
from nnsph.io.atomic import torch_save, write_text
from nnsph.models.mlp import DEFAULT_HIDDEN, MLP, xavier_init_
from nnsph.models.modelfile import save_model, spec_from_metadata
from nnsph.train.plots import plot_cost

CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_FORMAT = "nnsph-checkpoint"
HISTORY_NAME = "history.csv"
HISTORY_COLUMNS = ("epoch", "train_cost", "test_cost", "seconds", "train_seconds", "samples_per_s")
_REPORT_EVERY = 50  # batches between progress-bar updates (Rich redraws are not free)
_EVAL_CHUNK = 4096  # activations stay in L2 cache: ~2x faster than 64k chunks


def c0_sum(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sum over samples of C0 = |y - y_p|^2 / 2, accumulated in float64 (scalar)."""
    return 0.5 * (pred - target).square().sum(dtype=torch.float64)


def l2_term(net: MLP, l2_lambda: float, n_train: int) -> torch.Tensor:
    """lambda / (2 n) * sum of squared weights (biases excluded), n = training-set size."""
    return l2_lambda / (2.0 * n_train) * sum(linear.weight.square().sum() for linear in net.linears)


def cost(net: MLP, x: torch.Tensor, y: torch.Tensor, l2_lambda: float, n_train: int) -> torch.Tensor:
    """Thesis cost C = C0 (mean over the batch) + L2 term; differentiable reference for `cost_grad_`."""
    pred = net(x)
    return 0.5 * (pred - y).square().sum() / x.shape[0] + l2_term(net, l2_lambda, n_train)


def cost_grad_(net: MLP, x: torch.Tensor, y: torch.Tensor, grads: Sequence[torch.Tensor]) -> None:
    """Write d(C0 batch mean)/d(parameter) into ``grads`` (weight, bias per layer, in order).

    Hand-written backpropagation: for this tiny network autograd's per-node bookkeeping costs
    more than the arithmetic, and writing straight into preallocated (flat) buffers lets a
    single fused Adam step update every parameter. The L2 gradient (lambda / n) w is added by
    the caller. Must be called under ``torch.no_grad()``.
    """
    linears = net.linears
    acts = [x]
    h = x
    for k, linear in enumerate(linears):
        h = torch.addmm(linear.bias, h, linear.weight.t())
        if k < len(linears) - 1:
            h = torch.tanh(h)
        acts.append(h)
    d = (h - y).mul_(1.0 / x.shape[0])  # dC0/d(output)
    for k in range(len(linears) - 1, -1, -1):
        torch.mm(d.t(), acts[k], out=grads[2 * k])
        torch.sum(d, dim=0, out=grads[2 * k + 1])
        if k > 0:
            # tanh'(a) = 1 - tanh(a)^2, from the stored activation in one kernel.
            d = torch.ops.aten.tanh_backward(torch.mm(d, linears[k].weight), acts[k])


class TrainError(RuntimeError):
    """Training cannot start or resume (bad output folder, mismatching checkpoint, ...)."""


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters (thesis chapter 5 defaults). ``seed`` drives the Xavier draw (seed) and
    the per-epoch shuffling (seed + 1)."""

    hidden: tuple[int, ...] = DEFAULT_HIDDEN
    epochs: int = 300
    batch_size: int = 1000
    learning_rate: float = 1e-3
    l2_lambda: float = 1e-3
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden layer sizes must be positive, got {self.hidden}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("epochs and batch_size must be at least 1")
        if not self.learning_rate > 0 or not self.l2_lambda >= 0:
            raise ValueError("learning_rate must be > 0 and l2_lambda >= 0")

    def to_json(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TrainConfig":
        return cls(**{f.name: d[f.name] for f in fields(cls) if f.name in d})


@dataclass(frozen=True)
class TrainResult:
    """Outcome of `train`. Costs are the last epoch's; ``seconds`` and the rates cover every
    epoch in the history (including those before a resume)."""

    out_dir: Path
    model_path: Path
    history: tuple[dict, ...]
    epochs_this_run: int
    n_train: int
    n_test: int
    seconds: float
    samples_per_s: float  # optimizer steps only
    samples_per_s_overall: float  # including the per-epoch cost evaluation
    train_cost: float
    test_cost: float
    files: tuple[Path, ...]


class FlatAdam:
    """The net's parameters as views into one flat buffer, trained by one fused Adam step.

    One flat tensor means one optimizer kernel per batch instead of one per parameter;
    the L2 gradient (lambda / n) w is a single multiply-add with a per-entry decay vector that
    is zero on biases. This equals Adam on the thesis cost C = C0 + lambda / (2n) sum w^2.
    """

    def __init__(self, net: MLP, learning_rate: float, l2_lambda: float, n_train: int):
        self.net = net
        params = [p for linear in net.linears for p in (linear.weight, linear.bias)]
        self.flat = nn.Parameter(torch.cat([p.detach().reshape(-1) for p in params]))
        self.flat.grad = torch.zeros_like(self.flat)
        self.decay = torch.zeros_like(self.flat)
        self.grads = []
        offset = 0
        for k, p in enumerate(params):
            size = p.numel()
            p.data = self.flat.data[offset : offset + size].view_as(p)
            self.grads.append(self.flat.grad[offset : offset + size].view_as(p))
            if k % 2 == 0:  # weights (even entries); biases are not regularised
                self.decay[offset : offset + size] = l2_lambda / n_train
            offset += size
        self.optimizer = torch.optim.Adam([self.flat], lr=learning_rate, fused=True)

    def step(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """One Adam step on a batch x [B, n_in], y [B, n_out] (call under no_grad)."""
        cost_grad_(self.net, x, y, self.grads)
        self.flat.grad.addcmul_(self.decay, self.flat.data)
        self.optimizer.step()


def mean_c0(net: MLP, x: torch.Tensor, y: torch.Tensor) -> float:
    """C0 per sample over a whole set (NaN for an empty set)."""
    if x.shape[0] == 0:
        return math.nan
    total = torch.zeros((), dtype=torch.float64)
    with torch.no_grad():
        for start in range(0, x.shape[0], _EVAL_CHUNK):
            sl = slice(start, start + _EVAL_CHUNK)
            total += c0_sum(net(x[sl]), y[sl])
    return float(total) / x.shape[0]


def train_epoch(trainer: FlatAdam, x: torch.Tensor, y: torch.Tensor, batch_size: int,
                generator: torch.Generator, on_batches=None) -> None:
    """One pass over (x, y) reshuffled with ``generator``; every few batches
    ``on_batches(batches done this epoch)`` is called (progress display)."""
    perm = torch.randperm(x.shape[0], generator=generator)
    # One gather per epoch makes every batch a contiguous slice (no per-batch indexing).
    xs, ys = x.index_select(0, perm), y.index_select(0, perm)
    with torch.no_grad():
        for b, start in enumerate(range(0, x.shape[0], batch_size), 1):
            trainer.step(xs[start : start + batch_size], ys[start : start + batch_size])
            if on_batches is not None and b % _REPORT_EVERY == 0:
                on_batches(b)


def _write_history(path: Path, history: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=HISTORY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    write_text(path, buf.getvalue())


def _load_checkpoint(path: Path) -> dict:
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # any torch/zip/unpickling failure means the file is unusable
        raise TrainError(
            f"{path}: unreadable checkpoint ({type(exc).__name__}); delete it to start over"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise TrainError(f"{path}: not an nnsph training checkpoint")
    return ckpt


def read_checkpoint_config(out_dir) -> TrainConfig | None:
    """The config of the run checkpointed in ``out_dir``, or None if there is no checkpoint."""
    path = Path(out_dir) / CHECKPOINT_NAME
    return TrainConfig.from_json(_load_checkpoint(path)["config"]) if path.is_file() else None


def _check_resumable(ckpt: dict, config: TrainConfig, data_hash: str, path: Path) -> None:
    saved = TrainConfig.from_json(ckpt["config"])
    diffs = [
        f"{f.name}: checkpoint {getattr(saved, f.name)!r}, now {getattr(config, f.name)!r}"
        for f in fields(TrainConfig)
        if f.name != "epochs" and getattr(saved, f.name) != getattr(config, f.name)
    ]
    if diffs:
        raise TrainError(f"{path}: cannot resume with a different config ({'; '.join(diffs)})")
    if ckpt["dataset_hash"] != data_hash:
        raise TrainError(f"{path}: checkpoint was trained on a different dataset (metadata hash differs)")
    if len(ckpt["history"]) > config.epochs:
        raise TrainError(
            f"{path}: checkpoint already has {len(ckpt['history'])} epochs, more than epochs={config.epochs}"
        )


def _prepare(dataset_dir: Path):
    """Normalised train/test tensors and the metadata-derived pieces of the model file."""
    data = load_dataset(dataset_dir)
    meta = data.metadata
    try:
        spec = spec_from_metadata(meta)
    except KeyError as exc:
        raise DatasetError(f"{dataset_dir / 'metadata.json'}: {exc.args[0]}") from None
    divisors = feature_divisors(meta)
    force_max = float(meta["normalization"]["force_max"])
    train_mask, test_mask = split_by_simulation(data.sim, meta)
    x = torch.from_numpy(data.features) / torch.from_numpy(divisors.astype(np.float32))
    y = torch.from_numpy(data.targets) / force_max
    tensors = (x[torch.from_numpy(train_mask)], y[torch.from_numpy(train_mask)],
               x[torch.from_numpy(test_mask)], y[torch.from_numpy(test_mask)])
    model_meta = {
        "feature_spec": spec,
        "normalization": {**meta["normalization"], "feature_divisors": divisors.tolist(), "force_max": force_max},
        "dataset_hash": dataset_hash(dataset_dir),
        "dataset": {"path": str(dataset_dir.resolve()), "counts": meta["counts"],
                    "test_sims": choose_test_sims(data.sim, meta)},
        "nnsph_version": nnsph.__version__,
    }
    return tensors, model_meta


def _fmt(c: float) -> str:
    return "-" if math.isnan(c) else f"{c:.3e}"


def _progress(console: Console, disable: bool) -> Progress:
    return Progress(
        TextColumn("epoch {task.fields[epoch]}"),
        BarColumn(),
        TextColumn("{task.fields[rate]}"),
        TextColumn("train {task.fields[train]}  test {task.fields[test]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=disable,
    )


def _initial_state(net: MLP, config: TrainConfig, n_train: int, ckpt_path: Path, data_hash: str):
    """(trainer, shuffle generator, history) from the checkpoint if there is one, else fresh."""
    shuffle = torch.Generator()
    if ckpt_path.exists():
        ckpt = _load_checkpoint(ckpt_path)
        _check_resumable(ckpt, config, data_hash, ckpt_path)
        net.load_state_dict(ckpt["model"])
        trainer = FlatAdam(net, config.learning_rate, config.l2_lambda, n_train)
        trainer.optimizer.load_state_dict(ckpt["optimizer"])
        shuffle.set_state(ckpt["generator"])
        return trainer, shuffle, list(ckpt["history"])
    xavier_init_(net, torch.Generator().manual_seed(config.seed))
    shuffle.manual_seed(config.seed + 1)
    return FlatAdam(net, config.learning_rate, config.l2_lambda, n_train), shuffle, []


def _save_checkpoint(path: Path, config: TrainConfig, data_hash: str, trainer: FlatAdam,
                     shuffle: torch.Generator, history: list[dict]) -> None:
    """Everything a resumed run needs to continue bit-identically (atomic write)."""
    torch_save({
        "format": CHECKPOINT_FORMAT,
        "config": config.to_json(),
        "dataset_hash": data_hash,
        "model": {k: v.detach().clone() for k, v in trainer.net.state_dict().items()},
        "optimizer": trainer.optimizer.state_dict(),
        "generator": shuffle.get_state(),
        "history": history,
    }, path)


def _log_epoch(writer: SummaryWriter | None, row: dict) -> None:
    if writer is None:
        return
    writer.add_scalar("cost/train", row["train_cost"], row["epoch"])
    if not math.isnan(row["test_cost"]):
        writer.add_scalar("cost/test", row["test_cost"], row["epoch"])
    writer.add_scalar("speed/samples_per_s", row["samples_per_s"], row["epoch"])
    writer.flush()


def train(dataset_dir, out_dir, config: TrainConfig = TrainConfig(), *, resume: bool = False,
          show_progress: bool = True, tensorboard: bool = True, console: Console | None = None,
          threads: int | None = 1) -> TrainResult:
    """Train on DATASET_DIR into OUT_DIR (see the module docstring for the files written).

    With ``resume``, continue from ``OUT_DIR/checkpoint.pt`` at its last finished epoch
    (config must match except ``epochs``), or start fresh if there is none. Same dataset,
    config and seed give the same weights on the same machine and thread count, also across
    an interruption and resume.
    """
    if threads is not None:
        # one torch thread: at batch 1000 the per-op overhead dominates, a second thread only
        # adds synchronisation (1.3M vs 1.1M samples/s here), and in a process that also ran
        # Numba's parallel kernels the two thread pools fight (11k samples/s measured).
        torch.set_num_threads(threads)
    dataset_dir, out_dir = Path(dataset_dir), Path(out_dir)
    ckpt_path = out_dir / CHECKPOINT_NAME
    if ckpt_path.exists() and not resume:
        raise TrainError(f"{out_dir} already holds a training run ({CHECKPOINT_NAME}); "
                         "pass resume/--resume to continue it or choose another output folder")
    (x_tr, y_tr, x_te, y_te), model_meta = _prepare(dataset_dir)
    n_train, n_test = x_tr.shape[0], x_te.shape[0]
    if n_train == 0:
        raise TrainError(f"{dataset_dir}: no training samples")
    data_hash = model_meta["dataset_hash"]
    out_dir.mkdir(parents=True, exist_ok=True)
    net = MLP(x_tr.shape[1], config.hidden, y_tr.shape[1])
    trainer, shuffle, history = _initial_state(net, config, n_train, ckpt_path, data_hash)
    start_epoch = len(history)

    batches = math.ceil(n_train / config.batch_size)
    last = history[-1] if history else {"train_cost": math.nan, "test_cost": math.nan}
    # purge_step drops TensorBoard events of epochs that a resumed run redoes.
    writer = SummaryWriter(str(out_dir / "tb"), purge_step=start_epoch + 1) if tensorboard else None
    try:
        with _progress(console or Console(), disable=not show_progress) as progress:
            task = progress.add_task("train", total=config.epochs * batches, completed=start_epoch * batches,
                                     epoch=f"{start_epoch}/{config.epochs}", rate="",
                                     train=_fmt(last["train_cost"]), test=_fmt(last["test_cost"]))
            for epoch in range(start_epoch + 1, config.epochs + 1):
                t0 = time.perf_counter()

                def report(done: int) -> None:
                    progress.update(task, completed=(epoch - 1) * batches + done, epoch=f"{epoch}/{config.epochs}",
                                    rate=f"{done / (time.perf_counter() - t0):,.0f} batch/s")

                train_epoch(trainer, x_tr, y_tr, config.batch_size, shuffle, report)
                t1 = time.perf_counter()
                row = {"epoch": epoch, "train_cost": mean_c0(net, x_tr, y_tr),
                       "test_cost": mean_c0(net, x_te, y_te), "seconds": time.perf_counter() - t0,
                       "train_seconds": t1 - t0, "samples_per_s": n_train / (t1 - t0)}
                history.append(row)
                _save_checkpoint(ckpt_path, config, data_hash, trainer, shuffle, history)
                _write_history(out_dir / HISTORY_NAME, history)
                _log_epoch(writer, row)
                report(batches)
                progress.update(task, train=_fmt(row["train_cost"]), test=_fmt(row["test_cost"]))
    finally:
        if writer is not None:
            writer.close()

    final = history[-1]
    model_meta["training"] = {**config.to_json(), "epochs_done": len(history), "n_train": n_train,
                              "n_test": n_test, "final_train_cost": final["train_cost"],
                              "final_test_cost": final["test_cost"]}
    model_path = save_model(out_dir, net, model_meta)
    plot_path = plot_cost(history, out_dir / "cost.png")
    files = (model_path, out_dir / HISTORY_NAME, plot_path, ckpt_path) + ((out_dir / "tb",) if tensorboard else ())
    seconds = sum(r["seconds"] for r in history)
    return TrainResult(
        out_dir=out_dir, model_path=model_path, history=tuple(history), epochs_this_run=len(history) - start_epoch,
        n_train=n_train, n_test=n_test, seconds=seconds,
        samples_per_s=n_train * len(history) / sum(r["train_seconds"] for r in history),
        samples_per_s_overall=n_train * len(history) / seconds,
        train_cost=final["train_cost"], test_cost=final["test_cost"], files=files,
    )
