"""Trial (issue 7, direction 5): pressure forces as the gradient of a *pressure field on the grid*
instead of per-cell force regression, with and without a network.

Models, all with WCSPH artificial viscosity and the shared step (collision enforcement):

- ``grid_eos`` (no network; `nnsph.neural.grid_pressure`, ``--model grid_eos``): cubic B-spline density grid of the fluid and the static boundary
  particles, rho_c = sum_j m_j w_c(x_j) / dx^2 (partition of unity: a rest lattice reads
  exactly m / dx^2 = rho_rest at any offset), clamped Tait EOS on the grid
  p_c = max(0, B ((rho_c / rho_rest)^gamma - 1)), and the energy-consistent force
  f_i = -m sum_c (p_c / rho_c) grad w_c(x_i) (the gradient of E = sum_c dx^2 e(rho_c)
  with respect to x_i through rho_c; `nnsph.grid.bspline.grad_interp_bspline`).
- ``pnet`` / ``pnet_residual``: the same force with p_c / B predicted by a 3 x 20 tanh MLP from
  the 3x3 grid density (rho_c / rho_rest - 1) and 3x3 flags; targets are the WCSPH particle
  pressures (fluid and Adami wall pressures) splatted to the grid with cubic B-spline weights,
  Shepard-normalised. ``pnet_residual`` learns the difference to the grid EOS and adds it.
  Training data: 8 random falling scenes (thesis 5.1) and 6 random pools with an obstacle,
  150 frames each; none of the evaluation scenes.

    python validation/grid_pressure_trial.py [--frames 150] [--epochs 15] [--models grid_eos,pnet,pnet_residual]
                                             [--scenes resting_fluid,dam_break,falling_fluid] [--out DIR]

Prints and writes OUT/grid_pressure_trial.{json,md}: the evaluate metrics of each model and of
WCSPH on each scene.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch
from nnsph.grid.bspline import splat_bspline
from nnsph.grid.features import flag_grid
from nnsph.neural.evaluate import evaluate
from nnsph.neural.grid_pressure import ORDER, GridEOSPressure, eos_on_grid
from nnsph.run import simulate
from nnsph.scene.config import load_scene, scene_from_dict
from nnsph.scene.generator import random_falling_scene


class GridPressure(GridEOSPressure):
    """`GridEOSPressure` with p_c from the grid EOS, from `predict(features)` (p_c / B), or both
    (residual=True: EOS + prediction)."""

    def __init__(self, scene, name="grid_eos", predict=None, residual=False):
        super().__init__(scene)
        self.name = name
        self.predict, self.residual = predict, residual
        self.flags = flag_grid(scene.solid_mask())

        class _M:  # what `evaluate` reports as the model path
            path = name

        self.model = _M

    def density(self, x, xb):
        """(density grid, fluid weight per cell) for the data generation."""
        rho = self.density_grid(x, xb).copy()
        return rho, (rho - self.rho_b) / self.rho_rest

    def __call__(self, sim, rho_out, p_out, f_out, a_out):
        if self.predict is None:
            return super().__call__(sim, rho_out, p_out, f_out, a_out)
        P = self.P
        rho = self.density_grid(sim.x, sim.xb)
        wf = (rho - self.rho_b) / self.rho_rest
        if self.residual:
            eos_on_grid(rho, self.rho_rest, P.B, P.gamma, self.rho_scale, self.p, self.phi)
        else:
            self.p[:] = 0.0
        sel = wf > 0.05
        q = self.predict(features(rho, self.rho_rest, self.flags)[sel]) * P.B
        self.p[sel] = np.maximum(self.p[sel] + q if self.residual else q, 0.0)
        self.phi[:] = np.where(rho > 0, self.p / np.maximum(rho * self.rho_scale, 1e-12), 0.0)
        self.forces(sim.x, rho, rho_out, p_out, f_out)


def _stencil(g, fill):
    nx, ny = g.shape
    gp = np.pad(g, 1, constant_values=fill)
    return np.stack([gp[1 + di: 1 + di + nx, 1 + dj: 1 + dj + ny] for di in (-1, 0, 1) for dj in (-1, 0, 1)], -1)


def features(rho, rho_rest, flags):
    """(nx, ny, 18): 3x3 of rho / rho_rest - 1 (outside: -1), then 3x3 flags (outside: 0)."""
    return np.concatenate([_stencil(rho / rho_rest - 1.0, -1.0), _stencil(flags, 0.0)], -1)


def training_scenes():
    scenes = [random_falling_scene(s) for s in range(8)]
    rng = np.random.default_rng(123)
    for k in range(6):
        depth = float(round(rng.uniform(10, 26)))
        ob, ow = int(rng.integers(8, 50)), int(rng.integers(3, 8))
        oh = int(rng.integers(3, int(depth) - 8))
        top = 1.0 + depth - (6 if k % 2 else 0)
        fluid = [{"min": [1.0, 1.0], "max": [float(ob), top], "hydrostatic": True},
                 {"min": [float(ob + ow), 1.0], "max": [63.0, top], "hydrostatic": True},
                 {"min": [float(ob), 1.0 + oh], "max": [float(ob + ow), top], "hydrostatic": True}]
        if k % 2:
            fluid.append({"min": [20.0 + 2 * k, top + 4], "max": [34.0 + 2 * k, top + 14]})
        scenes.append(scene_from_dict({
            "name": f"pool_{k}", "domain": {"cells": [64, 64], "cell_size": 1.0, "wall": 1}, "fluid": fluid,
            "obstacle": [{"min": [ob, 1], "max": [ob + ow, 1 + oh]}], "physics": {"viscosity": 0.08},
            "time": {"dt": 0.001, "frames": 150, "fps": 30}}))
    return scenes


def target_pressure(sim, P, dx, shape, scr):
    """WCSPH pressures of fluid and boundary particles, B-spline splat, Shepard-normalised."""
    pb = sim.ab * P.rho0**2  # ab = p_b / rho_b^2; rho_b from the EOS, by fixed point
    for _ in range(6):
        pb = sim.ab * (P.rho0 * (np.maximum(pb, 0.0) / P.B + 1.0) ** (1.0 / P.gamma)) ** 2
    xs = np.concatenate([sim.x, sim.xb])
    pg, wg = np.zeros(shape), np.zeros(shape)
    splat_bspline(xs, np.concatenate([sim.p, pb]), dx, pg, scr, ORDER)
    splat_bspline(xs, np.ones(len(xs)), dx, wg, scr, ORDER)
    return np.where(wg > 1e-6, pg / np.maximum(wg, 1e-6), 0.0)


def make_data(frames: int):
    X, Y, R = [], [], []
    for sc in training_scenes():
        gp = GridPressure(sc)
        P = gp.P

        def cb(frame, sim, gp=gp, P=P, sc=sc):
            rho, wf = gp.density(sim.x, sim.xb)
            sel = wf > 0.05
            X.append(features(rho, gp.rho_rest, gp.flags)[sel].astype(np.float32))
            Y.append((target_pressure(sim, P, sc.dx, sc.shape, gp.scratch) / P.B)[sel].astype(np.float32))
            R.append(np.maximum((rho[sel] / gp.rho_rest) ** P.gamma - 1.0, 0.0).astype(np.float32))

        simulate(sc, frames=frames, progress=False, on_frame=cb, threads=1)
    return np.concatenate(X), np.concatenate(Y), np.concatenate(R)


def fit(X, Y, epochs: int, seed: int = 0):
    """3 x 20 tanh MLP on standardised inputs and targets (Adam, cosine schedule)."""
    torch.manual_seed(seed)
    mu, sd, ys = X.mean(0), X.std(0) + 1e-6, float(Y.std()) + 1e-12
    xt, yt = torch.from_numpy((X - mu) / sd), torch.from_numpy(Y[:, None] / ys)
    layers, a = [], X.shape[1]
    for _ in range(3):
        layers += [torch.nn.Linear(a, 20), torch.nn.Tanh()]
        a = 20
    net = torch.nn.Sequential(*layers, torch.nn.Linear(a, 1))
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    perm = torch.randperm(len(xt))
    test, train = perm[: len(xt) // 10], perm[len(xt) // 10:]
    for _ in range(epochs):
        p = train[torch.randperm(len(train))]
        for i in range(0, len(p), 1024):
            b = p[i: i + 1024]
            opt.zero_grad()
            ((net(xt[b]) - yt[b]) ** 2).mean().backward()
            opt.step()
        sched.step()
    with torch.no_grad():
        mse = float(((net(xt[test]) - yt[test]) ** 2).mean())

    def predict(F):
        with torch.no_grad():
            return net(torch.from_numpy(((F - mu) / sd).astype(np.float32)))[:, 0].numpy().astype(np.float64) * ys

    return predict, mse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=150, help="frames per evaluation run (and per training scene)")
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--models", default="grid_eos,pnet,pnet_residual")
    ap.add_argument("--scenes", default="resting_fluid,dam_break,falling_fluid")
    ap.add_argument("--out", default="validation/results/grid_pressure")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    models = a.models.split(",")
    nets = {}
    if any(m.startswith("pnet") for m in models):
        X, Y, R = make_data(a.frames)
        print(f"training data: {len(X):,} cells", flush=True)
        for m in models:
            if m.startswith("pnet"):
                residual = m == "pnet_residual"
                nets[m] = fit(X, Y - R if residual else Y, a.epochs)
                print(f"{m}: held-out MSE (standardised) {nets[m][1]:.4f}", flush=True)
    result = {}
    for m in models:
        for scene in a.scenes.split(","):
            sc = load_scene(scene)
            pm = GridPressure(sc, m, *((nets[m][0], m == "pnet_residual") if m in nets else ()))
            rep = evaluate(sc, pm, out / m / scene, frames=a.frames, progress=False, video=False)
            row = {k: rep["model"].get(k) for k in ("density_error_mean", "density_error_max", "rest_speed",
                                                    "ejected_fraction", "in_solids", "escaped", "status")}
            row.update(front_deviation=rep["front_deviation"], mse20=rep["mse20"],
                       wcsph={k: rep["reference"].get(k) for k in ("density_error_mean", "rest_speed",
                                                                   "ejected_fraction", "peak_mean_speed")})
            result[f"{m}/{scene}"] = row
            print(m, scene, json.dumps(row), flush=True)
    tmp = out / "grid_pressure_trial.json.tmp"
    tmp.write_text(json.dumps({"frames": a.frames, "epochs": a.epochs, "mse": {k: v[1] for k, v in nets.items()},
                               "runs": result}, indent=1))
    os.replace(tmp, out / "grid_pressure_trial.json")
    print(f"wrote {out / 'grid_pressure_trial.json'}")


if __name__ == "__main__":
    main()
