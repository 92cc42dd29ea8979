"""Training of the whole-field U-Net (`nnsph.models.unet`) on whole-frame datasets.

Cost (per frame; F_c target cell force, F^_c = A_c * net_c * force_max, W_c the particle
weight of cell c (`nnsph.data.frames`), M = {c : W_c > 0} the cells holding fluid):

    C_F = sum_{c in M} |F^_c - F_c|^2 / (force_max^2 |M|)                       (force error)

(force_max: here the RMS of |F| over the fluid cells of the training frames, `robust_scales`;
the input pressure is likewise divided by its RMS, not by the dataset maximum).

    u'_c = u_c + tau (g + F^_c / (m W_c))        for W_c > w_min, tau = k dt      (k steps ahead)
    D_c  = (u'x[i+1,j] - u'x[i-1,j] + u'y[i,j+1] - u'y[i,j-1]) / (2 dx)          (divergence)
    C_D  = sum_{c in I} max(-tau D_c, 0)^2 / |I|                                   (compression)

with u the cell velocity, g the frame's gravity, m the particle mass and I the interior fluid
cells (the cell and its four neighbours above w_min). C_D is Tompson's divergence term in the
form that matters for a weakly compressible fluid: the fraction by which the velocity field,
advanced k steps with the predicted forces, compresses the fluid (expansion is not penalised:
free surfaces and splashes expand). Total cost C = C_F + lambda_D C_D (``div_weight``, default
1; 0 gives the plain force regression). Costs are means over frames of the per-frame values.
The history also reports C_F relative to the zero-force prediction's C_F on the same frames
(``*_force_rel``: 1 = no better than predicting no pressure force at all).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as Fn

import nnsph
from nnsph.data.dataset import dataset_hash
from nnsph.data.frames import load_frames
from nnsph.models.modelfile import save_model, spec_from_metadata
from nnsph.models.unet import UNet, active_mask
from nnsph.train.loop import Architecture, TrainResult, config_to_json, fit
from nnsph.train.plots import plot_force_and_compression

W_MIN = 0.25  # particle weight below which a cell is not treated as fluid in the divergence term


def divergence(u: torch.Tensor, dx: float) -> torch.Tensor:
    """Central-difference divergence (B, nx, ny) of a velocity grid u (B, 2, nx, ny); 0 on the rim."""
    d = torch.zeros(u.shape[0], *u.shape[2:], dtype=u.dtype)
    d[:, 1:-1, :] += (u[:, 0, 2:, :] - u[:, 0, :-2, :]) / (2 * dx)
    d[:, :, 1:-1] += (u[:, 1, :, 2:] - u[:, 1, :, :-2]) / (2 * dx)
    return d


def interior(weight: torch.Tensor, w_min: float = W_MIN) -> torch.Tensor:
    """Cells (B, nx, ny) whose weight and whose four neighbours' weights exceed w_min."""
    f = (weight > w_min).to(weight.dtype)[:, None]
    k = torch.tensor([[0.0, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 0.0]], dtype=weight.dtype)[None, None]
    return (Fn.conv2d(f, k, padding=1)[:, 0] > 4.5).to(weight.dtype)


def cnn_cost(pred: torch.Tensor, targets: torch.Tensor, inputs: torch.Tensor, velocity: torch.Tensor,
             gravity: torch.Tensor, force_max: float, m: float, dx: float, tau: float, div_weight: float):
    """(total, C_F, C_D) of the module docstring for a batch. pred: masked network output
    (B, 2, nx, ny) in force_max units; targets, velocity (B, 2, nx, ny) and inputs (B, C, nx, ny)
    physical; gravity (B, 2)."""
    weight = inputs[:, 3]
    fluid = (weight > 0).to(pred.dtype)
    err = ((pred - targets / force_max) ** 2).sum(1)
    c_f = (err * fluid).sum() / fluid.sum().clamp(min=1.0)
    cell_mass = m * weight.clamp(min=W_MIN)[:, None]
    acc = gravity[:, :, None, None] + pred * force_max / cell_mass
    u = velocity + tau * acc * (weight > W_MIN).to(pred.dtype)[:, None]
    inner = interior(weight)
    comp = torch.relu(-tau * divergence(u, dx)) ** 2
    c_d = (comp * inner).sum() / inner.sum().clamp(min=1.0)  # reported also when div_weight = 0
    return (c_f + div_weight * c_d if div_weight else c_f), c_f, c_d


@dataclass(frozen=True)
class CNNConfig:
    """Training of the U-Net. ``lookahead_steps`` k sets tau = k dt of the divergence term."""

    width: int = 8
    levels: int = 3
    epochs: int = 30
    batch_size: int = 8
    learning_rate: float = 2e-3
    div_weight: float = 1.0
    lookahead_steps: int = 10
    seed: int = 0

    def __post_init__(self):
        if self.epochs < 1 or self.batch_size < 1 or self.width < 1 or self.levels < 1 or self.lookahead_steps < 1:
            raise ValueError("epochs, batch_size, width, levels and lookahead_steps must be at least 1")
        if not self.learning_rate > 0 or not self.div_weight >= 0:
            raise ValueError("learning_rate must be > 0 and div_weight >= 0")


def robust_scales(inputs: np.ndarray, targets: np.ndarray) -> tuple[float, float]:
    """(pressure scale, force scale): RMS of the pressure and of |force| over the cells that hold
    fluid (weight > 0). Unlike the dataset maxima (thesis 4.3.1), a single impact or the deepest
    gravity-multiplied pool does not crush the typical values to ~1e-3."""
    fluid = inputs[:, 3] > 0
    p = inputs[:, 0][fluid].astype(np.float64)
    f2 = (targets.astype(np.float64) ** 2).sum(1)[fluid]
    return float(np.sqrt((p ** 2).mean())) if p.size else 1.0, float(np.sqrt(f2.mean())) if f2.size else 1.0


def channel_divisors(pressure_scale: float) -> list[float]:
    """Input scaling per channel: pressure / pressure_scale, flag, density, weight. The density
    channel rho / rho0 - 1 stays unscaled: it is -1 in empty cells, so scaling up its ~1%
    variations inside the fluid would turn the air into inputs of -100 (the pseudo pressure
    already carries the compression, amplified by the EOS)."""
    return [float(pressure_scale) or 1.0, 1.0, 1.0, 1.0]


_EVAL_BATCH = 32  # frames per evaluation forward pass
_LR_END = 0.05  # the learning rate decays geometrically to this fraction of its start over `epochs`


def _forward_masked(net, inputs: torch.Tensor, div: torch.Tensor) -> torch.Tensor:
    """Network output (force_max units) times the active mask of the pressure channel."""
    return net(inputs / div[None, :, None, None]) * active_mask(inputs[:, 0])[:, None]


def _ratio(a: float, b: float) -> float:
    return a / b if b else math.nan


def _zero_force(inputs: torch.Tensor) -> torch.Tensor:
    """The zero-force prediction, the reference of the ``*_force_rel`` columns."""
    return torch.zeros((inputs.shape[0], 2, *inputs.shape[2:]))


class UNetTrainer:
    """The U-Net's `Trainer` on a whole-frame dataset (costs: the module docstring).

    Shuffling draws from a generator seeded by (seed, epoch) and the learning rate is a function
    of the epoch, so the state is the weights and Adam's moments.
    """

    def __init__(self, dataset_dir: Path, config: CNNConfig):
        ds = load_frames(dataset_dir)
        meta = ds.metadata
        self.config, self.meta, self.dataset_dir = config, meta, Path(dataset_dir)
        train_mask, test_mask = ds.split()
        self.tr_idx, self.te_idx = np.flatnonzero(train_mask), np.flatnonzero(test_mask)
        self.n_train, self.n_test = int(len(self.tr_idx)), int(len(self.te_idx))
        self.p_scale, force_max = robust_scales(ds.inputs[self.tr_idx], ds.targets[self.tr_idx])
        m, dx, dt = float(meta["particle_mass"]), float(meta["cell_size"]), float(meta["dt"])
        self.cost_args = (force_max, m, dx, config.lookahead_steps * dt, config.div_weight)
        self.div = torch.tensor(channel_divisors(self.p_scale), dtype=torch.float32)
        self.data = {k: torch.from_numpy(getattr(ds, k)) for k in ("inputs", "targets", "velocity", "gravity")}
        with torch.random.fork_rng(devices=[]):  # seeded init without touching the global generator
            torch.manual_seed(config.seed)
            self.net = UNet(len(meta["channels"]), 2, config.width, config.levels)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=config.learning_rate)
        self.zero_force = (self._costs(_zero_force, self.tr_idx)[1],
                           self._costs(_zero_force, self.te_idx)[1] if self.n_test else math.nan)

    def _costs(self, net, idx: np.ndarray) -> tuple[float, float, float]:
        """(C, C_F, C_D) means over the frames idx."""
        d = self.data
        tot = cf = cd = 0.0
        with torch.no_grad():
            for s in range(0, len(idx), _EVAL_BATCH):
                b = idx[s: s + _EVAL_BATCH]
                out = _forward_masked(net, d["inputs"][b], self.div)
                t, f, c = cnn_cost(out, d["targets"][b], d["inputs"][b], d["velocity"][b], d["gravity"][b],
                                   *self.cost_args)
                tot, cf, cd = tot + float(t) * len(b), cf + float(f) * len(b), cd + float(c) * len(b)
        n = max(len(idx), 1)
        return tot / n, cf / n, cd / n

    def state(self) -> dict:
        return {"net": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
                "opt": self.opt.state_dict()}

    def load_state(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])

    def train_epoch(self, epoch: int, report: Callable[[int], None]) -> None:
        cfg, d = self.config, self.data
        for group in self.opt.param_groups:
            group["lr"] = cfg.learning_rate * _LR_END ** ((epoch - 1) / cfg.epochs)
        perm = np.random.default_rng([cfg.seed, epoch]).permutation(self.tr_idx)
        self.net.train()
        for s in range(0, len(perm), cfg.batch_size):
            b = perm[s: s + cfg.batch_size]
            self.opt.zero_grad()
            out = _forward_masked(self.net, d["inputs"][b], self.div)
            loss, _, _ = cnn_cost(out, d["targets"][b], d["inputs"][b], d["velocity"][b], d["gravity"][b],
                                  *self.cost_args)
            loss.backward()
            self.opt.step()
            report(s + len(b))
        self.net.eval()

    def evaluate(self) -> dict[str, float]:
        tr = self._costs(self.net, self.tr_idx)
        te = self._costs(self.net, self.te_idx) if self.n_test else (math.nan,) * 3
        return {"train_cost": tr[0], "test_cost": te[0], "train_force": tr[1], "test_force": te[1],
                "train_div": tr[2], "test_div": te[2],
                "train_force_rel": _ratio(tr[1], self.zero_force[0]),
                "test_force_rel": _ratio(te[1], self.zero_force[1])}

    def save_model(self, out_dir: Path, history: list[dict]) -> Path:
        force_max = self.cost_args[0]
        meta = {
            "normalization": {"channel_divisors": channel_divisors(self.p_scale), "force_max": force_max,
                              "force_scale": "RMS of |target force| over fluid cells of the training frames",
                              "pressure_scale": self.p_scale},
            "feature_spec": spec_from_metadata(self.meta),
            "training": {"config": config_to_json(self.config), "epochs_done": len(history),
                         "n_train_frames": self.n_train, "n_test_frames": self.n_test,
                         "grid_shape": list(self.meta["grid_shape"]), "test_cost": history[-1]["test_cost"],
                         "seconds": sum(r["seconds"] for r in history),
                         "cost": "C_F + div_weight * C_D (nnsph.train.unet)"},
            "dataset_hash": dataset_hash(self.dataset_dir), "dataset": str(self.dataset_dir),
            "nnsph_version": nnsph.__version__,
        }
        return save_model(out_dir, self.net, meta)

    def plot(self, history: list[dict], path: Path) -> Path:
        return plot_force_and_compression(history, path)


ARCH = Architecture(name="unet", summary="the whole-field U-Net (thesis 8.2) on a whole-frame dataset "
                                         "(`nnsph generate --samples frames`)",
                    config=CNNConfig, prepare=UNetTrainer, unit="frame")


def train(dataset_dir, out_dir, config: CNNConfig = CNNConfig(), **options) -> TrainResult:
    """Train the U-Net: `nnsph.train.loop.fit` with `ARCH` (options: those of `fit`)."""
    return fit(ARCH, dataset_dir, out_dir, config, **options)
