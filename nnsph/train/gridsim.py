"""Training of the learned grid simulator (`nnsph.gridsim`) on particle frames.

Data: a whole-frame dataset generated with ``particles = true`` (e.g. the bundled config
``gridsim_default``): every shard holds one WCSPH run's fluid positions X_t [n, 2] at frames
t = 0..F-1, one frame interval (the learned step, K WCSPH steps) apart, and its scene.

A sample is a window of S + 1 frames starting at t: the state is x = X_t + noise (N(0,
noise^2) cells per component), the step-average velocities V = (X_t - X_{t-1}) / step and
V' = (X_{t-1} - X_{t-2}) / step (the initial velocity, 0, before the first frame; a window
starting at t = 0 takes the run's first step, `nnsph.gridsim.step`). The
differentiable step (`nnsph.gridsim.differentiable.learned_step`) is unrolled S = ``unroll``
times, gradients flowing through the whole unroll; the cost, averaged over the S steps, is

    C = mean_p |x_p - X_{t+s, p}|^2 / dx^2  +  volume_weight * mean_c (phi_c(x) - phi_c(X_{t+s}))^2

(particle position error plus the grid volume term, phi the B-spline volume fraction on the
step's window). One optimizer step per sample (windows differ in size), Adam, learning rate
cosine-annealed from ``learning_rate`` to ``learning_rate * lr_end`` over all epochs. The
network is mirror-equivariant by construction (`nnsph.models.gridnet`), so mirror augmentation
is implicit. Test cost: the same cost without noise on ``test_samples`` fixed windows of the
test simulations (whole runs, `nnsph.data.dataset.choose_test_sims` over shards).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch

import nnsph
from nnsph.data.dataset import DatasetError, choose_test_sims, dataset_hash, read_metadata
from nnsph.gridsim.differentiable import learned_step, volume_fraction
from nnsph.gridsim.spec import GridSimSpec
from nnsph.models.gridnet import GridNet
from nnsph.models.modelfile import save_model
from nnsph.scene.config import scene_from_dict
from nnsph.train.loop import Architecture, TrainResult, config_to_json, fit


_SPEC = GridSimSpec()  # the run-time spec's defaults, one place (`nnsph.gridsim.spec`)


@dataclass(frozen=True)
class GridSimConfig:
    """Training options, then the spec fields a training chooses (`SPEC_FIELDS`, validated by
    `GridSimSpec` with its ranges); the rest of the spec comes from the dataset (cell size,
    frame interval, gravity, the fastest training speed)."""

    epochs: int = 40
    steps_per_epoch: int = 250
    unroll: int = 3
    noise: float = 0.02             # cells
    learning_rate: float = 2e-3
    lr_end: float = 0.05
    volume_weight: float = 1.0
    widths: tuple[int, ...] = _SPEC.widths
    substeps: int = _SPEC.substeps
    accel_scale: float = _SPEC.accel_scale
    velocity_scale: float = _SPEC.velocity_scale
    pad: int = _SPEC.pad
    flip: float = _SPEC.flip
    corrector_iterations: int = _SPEC.corrector_iterations
    corrector_beta: float = _SPEC.corrector_beta
    corrector_walls: str = _SPEC.corrector_walls
    output: str = _SPEC.output
    test_samples: int = 48
    seed: int = 0

    SPEC_FIELDS = ("widths", "substeps", "accel_scale", "velocity_scale", "pad", "flip", "corrector_iterations",
                   "corrector_beta", "corrector_walls", "output")

    def __post_init__(self):
        if self.epochs < 1 or self.steps_per_epoch < 1 or self.unroll < 1:
            raise ValueError("epochs, steps_per_epoch and unroll must be at least 1")
        if not self.learning_rate > 0 or self.noise < 0 or self.volume_weight < 0:
            raise ValueError("learning_rate > 0, noise >= 0 and volume_weight >= 0 are required")
        self.spec_for()  # the spec fields with GridSimSpec's types and ranges

    def spec_for(self, **dataset) -> GridSimSpec:
        """The model's spec: this config's `SPEC_FIELDS` and the dataset's fields; ValueError
        naming the field and its range."""
        from pydantic import ValidationError

        from nnsph.scene.config import format_validation

        chosen = {k: getattr(self, k) for k in self.SPEC_FIELDS}
        try:
            return GridSimSpec(**chosen, multiple=2 ** (len(self.widths) - 1), **dataset)
        except ValidationError as err:
            raise ValueError(format_validation(err, "gridsim training config", "option")) from None


@dataclass(frozen=True, eq=False)
class Run:
    """One training simulation: positions X [F, n, 2] float64, solid (nx, ny), gravity, step [s]."""

    X: np.ndarray
    solid: np.ndarray
    gravity: np.ndarray
    step: float
    dt: float
    name: str


def load_runs(dataset_dir: Path) -> tuple[list[Run], dict]:
    """Every shard of a particle-frame dataset as a `Run`; `DatasetError` if it has no particles."""
    meta = read_metadata(dataset_dir)
    runs = []
    for name in meta["shards"]:
        path = Path(dataset_dir) / name
        try:
            with h5py.File(path, "r") as f:
                if "positions" not in f or "scene" not in f.attrs:
                    raise DatasetError(f"{path}: no particle positions; generate with particles = true "
                                       f"(e.g. the bundled config gridsim_default)")
                X = f["positions"][...].astype(np.float64)
                scene = scene_from_dict(tomllib.loads(f.attrs["scene"]), source=str(path))
        except OSError as exc:
            raise DatasetError(f"{path}: unreadable shard ({exc})") from None
        runs.append(Run(X, scene.solid_mask(), scene.g, 1.0 / scene.time.fps, scene.time_step(), scene.name))
    if not runs:
        raise DatasetError(f"{dataset_dir}: the dataset lists no shards")
    steps = {round(r.step, 12) for r in runs}
    if len(steps) != 1:
        raise DatasetError(f"{dataset_dir}: shards have different frame intervals {sorted(steps)}")
    return runs, meta


def fastest_speed(run: Run) -> float:
    """The fastest step-average particle speed [length / s] of a run (at least 1e-9)."""
    if run.X.shape[0] < 2:
        return 1e-9
    d = np.diff(run.X, axis=0)
    return max(float(np.sqrt((d ** 2).sum(-1).max())) / run.step, 1e-9)


def initial_state(run: Run, t: int):
    """(x, V, V') at frame t of a run (velocities 0 before the first frame)."""
    X, h = run.X, run.step
    V = (X[t] - X[t - 1]) / h if t >= 1 else np.zeros_like(X[0])
    Vp = (X[t - 1] - X[t - 2]) / h if t >= 2 else np.zeros_like(X[0])
    return X[t], V, Vp


class GridSimTrainer:
    """`nnsph.train.loop.Trainer` of the module docstring."""

    def __init__(self, dataset_dir: Path, config: GridSimConfig):
        import numba

        numba.set_num_threads(1)  # Numba's idle pool would compete with torch's thread for the core
        self.runs, self.meta = load_runs(dataset_dir)
        self.config, self.dataset_dir = config, Path(dataset_dir)
        r0 = self.runs[0]
        S = config.unroll
        longest = max(r.X.shape[0] for r in self.runs)
        if longest <= S:
            raise DatasetError(f"{dataset_dir}: unroll = {S} needs runs of more than {S} frames; the longest run "
                               f"has {longest}: set unroll below {longest} or generate longer runs")
        gravities = {tuple(np.round(r.gravity, 12)) for r in self.runs}
        if len(gravities) != 1:
            raise DatasetError(f"{dataset_dir}: shards have different gravities {sorted(gravities)}; a model "
                               "records one training gravity")
        dx = float(self.meta["cell_size"])
        self.spec = config.spec_for(cell_size=dx, K=int(round(r0.step / r0.dt)), dt=r0.dt, step_seconds=r0.step,
                                    gravity=tuple(float(g) for g in r0.gravity),
                                    max_speed_cells=max(fastest_speed(r) for r in self.runs) / dx)
        test = set(choose_test_sims(np.arange(len(self.runs)), self.meta))
        self.train_ids = [k for k in range(len(self.runs)) if k not in test and self.runs[k].X.shape[0] > S]
        self.test_ids = [k for k in sorted(test) if self.runs[k].X.shape[0] > S]
        self.n_train = config.steps_per_epoch
        rng = np.random.default_rng([config.seed, 1])
        self.test_windows = [(k, int(rng.integers(0, self.runs[k].X.shape[0] - S)))
                             for k in (rng.choice(self.test_ids, config.test_samples) if self.test_ids else [])]
        self.n_test = len(self.test_windows)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.net = GridNet(4, 2, *self.spec.net_outputs, tuple(config.widths))
        self.opt = torch.optim.Adam(self.net.parameters(), lr=config.learning_rate)
        self.step_count = 0
        self.recent: list[tuple[float, float, float]] = []

    def _cost(self, k: int, t: int, noise: float, rng) -> tuple[torch.Tensor, float, float]:
        """(cost, position RMS [cells] after the last step, volume term) of one window."""
        run, cfg, dx = self.runs[k], self.config, self.spec.cell_size
        x, V, Vp = initial_state(run, t)
        if noise > 0:
            x = x + rng.normal(0.0, noise * dx, x.shape)
        x, V, Vp = (torch.from_numpy(np.ascontiguousarray(a)) for a in (x, V, Vp))
        total = torch.zeros((), dtype=torch.float64)
        pos = vol = 0.0
        for s in range(1, cfg.unroll + 1):
            x, V_new, _, w = learned_step(self.net, self.spec, run.solid, run.gravity, x, V, Vp,
                                          first=(t == 0 and s == 1))
            Vp, V = V, V_new
            target = torch.from_numpy(run.X[t + s])
            e_pos = ((x - target) ** 2).sum(1).mean() / dx ** 2
            e_vol = ((volume_fraction(x, dx, w) - volume_fraction(target, dx, w)) ** 2).mean()
            total = total + (e_pos + cfg.volume_weight * e_vol) / cfg.unroll
            pos, vol = float(e_pos.detach()) ** 0.5, float(e_vol.detach())
        return total, pos, vol

    def state(self) -> dict:
        return {"net": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
                "opt": self.opt.state_dict(), "step_count": self.step_count}

    def load_state(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        self.step_count = int(state["step_count"])

    def _lr(self) -> float:
        cfg = self.config
        f = min(self.step_count / (cfg.epochs * cfg.steps_per_epoch), 1.0)
        return cfg.learning_rate * (cfg.lr_end + (1.0 - cfg.lr_end) * 0.5 * (1.0 + math.cos(math.pi * f)))

    def train_epoch(self, epoch: int, report: Callable[[int], None]) -> None:
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, epoch])
        self.net.train()
        self.recent = []
        for i in range(cfg.steps_per_epoch):
            k = int(rng.choice(self.train_ids))
            t = int(rng.integers(0, self.runs[k].X.shape[0] - cfg.unroll))
            for group in self.opt.param_groups:
                group["lr"] = self._lr()
            self.opt.zero_grad()
            loss, pos, vol = self._cost(k, t, cfg.noise, rng)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), 1.0)
            self.opt.step()
            self.step_count += 1
            self.recent.append((float(loss.detach()), pos, vol))
            if i % 10 == 0:
                report(i + 1)
        self.net.eval()

    def evaluate(self) -> dict[str, float]:
        tr = np.mean(self.recent, axis=0) if self.recent else (math.nan,) * 3
        te = (math.nan,) * 3
        if self.test_windows:
            with torch.no_grad():
                te = np.mean([[float(c), p, v] for c, p, v in (self._cost(k, t, 0.0, None)
                                                              for k, t in self.test_windows)], axis=0)
        return {"train_cost": float(tr[0]), "test_cost": float(te[0]), "train_pos_rms": float(tr[1]),
                "test_pos_rms": float(te[1]), "train_volume": float(tr[2]), "test_volume": float(te[2]),
                "lr": self._lr()}

    def save_model(self, out_dir: Path, history: list[dict]) -> Path:
        meta = {
            "feature_spec": self.spec.to_json(),
            "training": {"config": config_to_json(self.config), "epochs_done": len(history),
                         "optimizer_steps": self.step_count, "n_runs": len(self.runs),
                         "train_runs": len(self.train_ids), "test_runs": len(self.test_ids),
                         "test_cost": history[-1]["test_cost"], "test_pos_rms": history[-1]["test_pos_rms"],
                         "seconds": sum(r["seconds"] for r in history), "threads": torch.get_num_threads(),
                         "cost": "position MSE [cells^2] + volume_weight * phi MSE, mean over the unroll"},
            "dataset_hash": dataset_hash(self.dataset_dir), "dataset": str(self.dataset_dir),
            "nnsph_version": nnsph.__version__,
        }
        return save_model(out_dir, self.net, meta)

    def plot(self, history: list[dict], path: Path) -> Path:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        ep = [r["epoch"] for r in history]
        for key in ("train_pos_rms", "test_pos_rms"):
            ax.plot(ep, [r[key] for r in history], label=key)
        ax.set_xlabel("epoch")
        ax.set_ylabel("position RMS after the unroll [cells]")
        ax.set_yscale("log")
        ax.legend()
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
        return path


ARCH = Architecture(name="gridsim", summary="the learned grid simulator (nnsph.gridsim) on a particle-frame "
                                            "dataset (`nnsph generate gridsim_default`)",
                    config=GridSimConfig, prepare=GridSimTrainer, unit="window", threads=1)


def train(dataset_dir, out_dir, config: GridSimConfig = GridSimConfig(), **options) -> TrainResult:
    """Train the learned grid simulator: `nnsph.train.loop.fit` with `ARCH`."""
    return fit(ARCH, dataset_dir, out_dir, config, **options)
