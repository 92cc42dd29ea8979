"""Training pieces of the per-cell pressure-force network (thesis 4.3, chapter 5).

The thesis cost C = C0 + L2 term, its hand-written gradient and `FlatAdam` (one fused Adam step
over a flat parameter buffer), the per-epoch pass, and `MLPTrainer`, the `Trainer` that
`nnsph.train.loop.fit` drives (`ARCH`). Reported costs are C0 per sample (mean over the set,
normalised units), so they compare across datasets (thesis 5.2).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

import nnsph
from nnsph.data.dataset import (
    DatasetError,
    choose_test_sims,
    dataset_hash,
    feature_divisors,
    load_dataset,
    split_by_simulation,
)
from nnsph.models.mlp import DEFAULT_HIDDEN, MLP, xavier_init_
from nnsph.models.modelfile import save_model, spec_from_metadata
from nnsph.train.loop import Architecture, TrainResult, config_to_json, fit
from nnsph.train.plots import plot_cost

_REPORT_EVERY = 50  # batches between progress-bar updates (Rich redraws are not free)
_EVAL_CHUNK = 4096  # rows per evaluation chunk: the activations stay in L2 cache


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


class MLPTrainer:
    """The per-cell MLP's `Trainer`: Xavier init (seed), shuffling (seed + 1), `FlatAdam` steps."""

    def __init__(self, dataset_dir: Path, config: TrainConfig):
        (self.x_tr, self.y_tr, self.x_te, self.y_te), self.model_meta = _prepare(Path(dataset_dir))
        self.config = config
        self.n_train, self.n_test = self.x_tr.shape[0], self.x_te.shape[0]
        self.net = MLP(self.x_tr.shape[1], config.hidden, self.y_tr.shape[1])
        xavier_init_(self.net, torch.Generator().manual_seed(config.seed))
        # FlatAdam takes the weights over as views of its flat buffer, so it comes after the init;
        # load_state copies into those views in place.
        self.adam = FlatAdam(self.net, config.learning_rate, config.l2_lambda, max(self.n_train, 1))
        self.shuffle = torch.Generator().manual_seed(config.seed + 1)

    def state(self) -> dict:
        return {"model": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
                "optimizer": self.adam.optimizer.state_dict(), "generator": self.shuffle.get_state()}

    def load_state(self, state: dict) -> None:
        self.net.load_state_dict(state["model"])
        self.adam.optimizer.load_state_dict(state["optimizer"])
        self.shuffle.set_state(state["generator"])

    def train_epoch(self, epoch: int, report: Callable[[int], None]) -> None:
        bs = self.config.batch_size
        train_epoch(self.adam, self.x_tr, self.y_tr, bs, self.shuffle, lambda b: report(min(b * bs, self.n_train)))

    def evaluate(self) -> dict[str, float]:
        return {"train_cost": mean_c0(self.net, self.x_tr, self.y_tr),
                "test_cost": mean_c0(self.net, self.x_te, self.y_te)}

    def save_model(self, out_dir: Path, history: list[dict]) -> Path:
        final = history[-1]
        training = {**config_to_json(self.config), "epochs_done": len(history), "n_train": self.n_train,
                    "n_test": self.n_test, "final_train_cost": final["train_cost"],
                    "final_test_cost": final["test_cost"]}
        return save_model(out_dir, self.net, {**self.model_meta, "training": training})

    def plot(self, history: list[dict], path: Path) -> Path:
        return plot_cost(history, path)


# One torch thread: at batch 1000 the per-op overhead dominates and a second thread only adds
# synchronisation; in a process that also ran Numba's parallel kernels the two thread pools
# contend (docs/benchmarks.md).
ARCH = Architecture(name="mlp", summary="the per-cell network (thesis 4.2) on a per-cell dataset",
                    config=TrainConfig, prepare=MLPTrainer, unit="sample", threads=1)


def train(dataset_dir, out_dir, config: TrainConfig = TrainConfig(), **options) -> TrainResult:
    """Train the per-cell MLP: `nnsph.train.loop.fit` with `ARCH` (options: those of `fit`)."""
    return fit(ARCH, dataset_dir, out_dir, config, **options)
