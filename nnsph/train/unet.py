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

import json
import math
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as Fn

import nnsph
from nnsph.data.dataset import dataset_hash
from nnsph.data.frames import load_frames
from nnsph.io.atomic import save_figure, torch_save
from nnsph.models.modelfile import save_model, spec_from_metadata
from nnsph.models.unet import UNet, active_mask
from nnsph.train.mlp import TrainError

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


def read_cnn_checkpoint_config(out_dir) -> "CNNConfig | None":
    """The config of the U-Net checkpoint in out_dir, or None (for `--resume` defaults)."""
    path = Path(out_dir) / "checkpoint.pt"
    if not path.exists():
        return None
    return CNNConfig.from_json(torch.load(path, map_location="cpu", weights_only=False)["config"])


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

    @classmethod
    def from_json(cls, d: dict) -> "CNNConfig":
        return cls(**{f.name: d[f.name] for f in fields(cls) if f.name in d})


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


@dataclass
class CNNResult:
    history: list[dict]
    n_train: int
    n_test: int
    seconds: float
    files: list[Path]
    epochs_this_run: int


def _evaluate(net, data, idx, div, args, batch: int) -> tuple[float, float, float]:
    tot = cf = cd = 0.0
    n = 0
    with torch.no_grad():
        for s in range(0, len(idx), batch):
            b = idx[s: s + batch]
            out = _forward_masked(net, data["inputs"][b], div)
            t, f, d = cnn_cost(out, data["targets"][b], data["inputs"][b], data["velocity"][b], data["gravity"][b],
                               *args)
            tot, cf, cd, n = tot + float(t) * len(b), cf + float(f) * len(b), cd + float(d) * len(b), n + len(b)
    return tot / max(n, 1), cf / max(n, 1), cd / max(n, 1)


def _forward_masked(net: UNet, inputs: torch.Tensor, div: torch.Tensor) -> torch.Tensor:
    """Network output (force_max units) times the active mask of the pressure channel."""
    return net(inputs / div[None, :, None, None]) * active_mask(inputs[:, 0])[:, None]


def train_cnn(dataset_dir, out_dir, config: CNNConfig = CNNConfig(), *, resume: bool = False,
              show_progress: bool = True, console=None, threads: int | None = None) -> CNNResult:
    """Train the U-Net on a whole-frame dataset; writes OUT/checkpoint.pt (every epoch),
    history.json, cost.png and model.pt. Resumes from the checkpoint with resume=True."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


    console = console or Console()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ds = load_frames(dataset_dir)
    meta = ds.metadata
    data_hash = dataset_hash(dataset_dir)
    train_mask, test_mask = ds.split()
    tr_idx, te_idx = np.flatnonzero(train_mask), np.flatnonzero(test_mask)
    p_scale, force_max = robust_scales(ds.inputs[tr_idx], ds.targets[tr_idx])
    m, dx, dt = float(meta["particle_mass"]), float(meta["cell_size"]), float(meta["dt"])
    args = (force_max, m, dx, config.lookahead_steps * dt, config.div_weight)
    div = torch.tensor(channel_divisors(p_scale), dtype=torch.float32)
    data = {k: torch.from_numpy(getattr(ds, k)) for k in ("inputs", "targets", "velocity", "gravity")}
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(config.seed)
    net = UNet(len(meta["channels"]), 2, config.width, config.levels)
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    history: list[dict] = []
    ckpt_path = out / "checkpoint.pt"
    if resume and ckpt_path.exists():
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        old = CNNConfig.from_json(ckpt["config"])
        if ckpt.get("dataset_hash") != data_hash or replace(old, epochs=config.epochs) != config:
            raise TrainError(f"{ckpt_path}: checkpoint of another dataset or config (only --epochs may change on "
                             "--resume); use a new --out")
        net.load_state_dict(ckpt["net"])
        opt.load_state_dict(ckpt["opt"])
        history = ckpt["history"]
    elif not resume and ckpt_path.exists():
        raise TrainError(f"{ckpt_path} exists: pass --resume to continue it, or choose another --out")
    sched_gamma = (0.05) ** (1.0 / config.epochs)  # learning rate decays 20x over the run
    for group in opt.param_groups:
        group["lr"] = config.learning_rate * sched_gamma ** len(history)
    zero_net = lambda x: torch.zeros((x.shape[0], 2, *x.shape[2:]))  # noqa: E731  the zero-force reference
    zero_tr = _evaluate(zero_net, data, tr_idx, div, args, 32)[1]
    zero_te = _evaluate(zero_net, data, te_idx, div, args, 32)[1] if len(te_idx) else math.nan
    rng = np.random.default_rng(config.seed + 1 + len(history))
    t0 = time.perf_counter()
    start = len(history)
    bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} epochs"),
                   TextColumn("train {task.fields[train]} test {task.fields[test]}"), TimeElapsedColumn(),
                   TimeRemainingColumn(), console=console, disable=not show_progress)
    with bar:
        job = bar.add_task("U-Net", total=config.epochs, completed=start, train="-", test="-")
        for epoch in range(start, config.epochs):
            te0 = time.perf_counter()
            net.train()
            perm = rng.permutation(tr_idx)
            for s in range(0, len(perm), config.batch_size):
                b = perm[s: s + config.batch_size]
                opt.zero_grad()
                out_b = _forward_masked(net, data["inputs"][b], div)
                loss, _, _ = cnn_cost(out_b, data["targets"][b], data["inputs"][b], data["velocity"][b],
                                      data["gravity"][b], *args)
                loss.backward()
                opt.step()
            for group in opt.param_groups:
                group["lr"] *= sched_gamma
            net.eval()
            tr = _evaluate(net, data, tr_idx, div, args, 32)
            te = _evaluate(net, data, te_idx, div, args, 32) if len(te_idx) else (math.nan,) * 3
            history.append({"epoch": epoch + 1, "train_cost": tr[0], "train_force": tr[1], "train_div": tr[2],
                            "test_cost": te[0], "test_force": te[1], "test_div": te[2],
                            "train_force_rel": tr[1] / zero_tr, "test_force_rel": te[1] / zero_te,
                            "seconds": time.perf_counter() - te0})
            torch_save({"net": net.state_dict(), "opt": opt.state_dict(), "history": history,
                          "config": asdict(config), "dataset_hash": data_hash}, ckpt_path)
            bar.update(job, advance=1, train=f"{tr[0]:.3e}", test=f"{te[0]:.3e}")
    seconds = time.perf_counter() - t0
    (out / "history.json").write_text(json.dumps(history, indent=1))
    files = [ckpt_path, out / "history.json"]
    files.append(_plot_history(history, out / "cost.png"))
    spec = spec_from_metadata(meta)
    model_meta = {
        "normalization": {"channel_divisors": channel_divisors(p_scale), "force_max": force_max,
                          "force_scale": "RMS of |target force| over fluid cells of the training frames",
                          "pressure_scale": p_scale},
        "feature_spec": spec,
        "training": {"config": asdict(config), "n_train_frames": int(len(tr_idx)), "n_test_frames": int(len(te_idx)),
                     "grid_shape": list(meta["grid_shape"]),
                     "test_cost": history[-1]["test_cost"] if history else None, "seconds": seconds,
                     "cost": "C_F + div_weight * C_D (nnsph.train.unet)"},
        "dataset_hash": data_hash, "dataset": str(dataset_dir), "nnsph_version": nnsph.__version__,
    }
    files.append(save_model(out, net, model_meta))
    return CNNResult(history=history, n_train=int(len(tr_idx)), n_test=int(len(te_idx)), seconds=seconds,
                     files=files, epochs_this_run=config.epochs - start)


def _plot_history(history: list[dict], path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ep = [h["epoch"] for h in history]
    for key, style in (("train_force", "C0-"), ("test_force", "C3-"), ("train_div", "C0--"), ("test_div", "C3--")):
        ax.semilogy(ep, [max(h[key], 1e-30) for h in history], style, label=key.replace("_", " "))
    ax.set_xlabel("epoch")
    ax.set_ylabel("cost per frame (C_F solid, C_D dashed)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)
