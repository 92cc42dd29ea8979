"""Do the better features of the feature ablation also give better rollouts? (issue 7, directions 1-3)

`feature_ablation.py` measured one-step errors only: on held-out resting-pool cells the thesis's
18 features (3x3 pseudo pressure + flags) reach a relative L1 of 0.55 with per-feature
standardisation, and cubic B-spline transfers with wall particles, 5x5 blocks of pseudo
pressure, flags and density plus the 3x3 bilinear weight sum ("b3wp 5x5 + rho + wsum", 84
features) reach 0.31. `error_budget.md` says the bars tolerate about half of today's rollout
error. This trial trains both feature sets the same way (same data, same 3 x 20 tanh network,
same standardisation and epochs; only the features differ) and runs them in simulation:

- data: the thesis model 3 recipe, `resting_fluid` at gravity x1, x5, x15, four rotations,
  WCSPH forces splatted to the cells (`feature_ablation.simulate_all` / `build_grids`); cells
  whose 3x3 neighbourhood holds a fluid particle; frames >= 75% of the run held out;
- runtime: the same grids from the current positions every step, the network on every cell
  whose 3x3 neighbourhood holds a fluid particle (zero force elsewhere, so no bias removal is
  needed), bilinear interpolation back to the particles (thesis 4.4), the project's time step
  with its viscosity and collision enforcement;
- evaluation: `nnsph evaluate` on the three thesis scenes and three held-out ones.

Both feature sets also run with the ablation's "local" normalisation: pressure features divided
by their RMS s (+ rho0 g dx), log(s / rho0 g dx) as an extra feature, and the network predicts
f / (s dx), so a pressure field k times larger gives a k times larger force (the restoring
force cannot saturate when the fluid compresses beyond the training data).

    python validation/feature_rollout_trial.py [--frames 300] [--epochs 15] [--max-train 1500000]
                                               [--only "NAME;NAME"] [--out validation/results/feature_rollout]

Writes OUT/feature_rollout.json and OUT/feature_rollout.md.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

# sibling scripts: `python validation/NAME.py` puts validation/ on sys.path
import feature_ablation as fa
import model_comparison as mc
import numpy as np

from nnsph.grid.bspline import (
    make_scratch,
    pseudo_pressure_grid_bspline,
    rest_density_bspline,
)
from nnsph.grid.features import GridWorkspace, flag_grid
from nnsph.grid.transfer import grid_to_particles, particles_to_grid
from nnsph.io.atomic import write_json, write_text
from nnsph.neural.evaluate import evaluate
from nnsph.scene.config import load_scene
from nnsph.sph.solver import SPHParams

# name -> (transfer, radius of the p / flag blocks, extras [(grid, radius)], normalisation)
FEATURE_SETS = {
    "thesis 3x3, std": ("thesis", 1, [], "std"),
    "b3wp 5x5 + rho + wsum": ("b3wp", 2, [("rho", 2), ("wsum", 1)], "std"),
    "thesis 3x3, local": ("thesis", 1, [], "local"),
    "b3wp 5x5 + rho + wsum, local": ("b3wp", 2, [("rho", 2), ("wsum", 1)], "local"),
}
SCENES = ("dam_break", "resting_fluid", "falling_fluid", "block_into_pool", "two_columns", "dam_break_wide")


def features(ga, grids: dict, transfer: str, R: int, extras) -> np.ndarray:
    """Feature rows [m, n_features] float32 of the samples of Gatherer `ga`."""
    cols = [ga.block(grids[f"p_{transfer}"], R), ga.block(grids["flags"], R)]
    for kind, r in extras:
        cols.append(ga.block(grids[f"rho_{transfer}"] if kind == "rho" else grids[kind], r))
    return np.hstack(cols)


def local_scale(X: np.ndarray, n_p: int, p_floor: float) -> tuple[np.ndarray, np.ndarray]:
    """`feature_ablation.normalise`'s "local" step: s = RMS of the n_p pressure columns + rho0 g dx;
    returns (X with the pressures / s and a log(s / p_floor) column appended, s). The network
    then predicts f / (s dx), so a pressure field k times larger gives a k times larger force."""
    sc = np.sqrt(np.mean(X[:, :n_p] ** 2, axis=1)) + p_floor
    X = X.copy()
    X[:, :n_p] /= sc[:, None]
    return np.hstack([X, np.log(sc / p_floor)[:, None]]), sc


class TrialModel:
    """A trained feature set: network + standardisation, and the per-frame grids it reads."""

    def __init__(self, name, net, mu, sd, ym, ys, P: SPHParams, p0: float, p_floor: float):
        self.name, self.net, self.mu, self.sd, self.ym, self.ys = name, net, mu, sd, ym, ys
        self.transfer, self.R, self.extras, self.norm = FEATURE_SETS[name]
        self.P, self.p0, self.p_floor = P, p0, p_floor
        self.n_p = (2 * self.R + 1) ** 2

    def predict(self, X: np.ndarray) -> np.ndarray:
        import torch

        if self.norm == "local":
            X, sc = local_scale(X, self.n_p, self.p_floor)
        with torch.no_grad():
            out = self.net(torch.from_numpy(((X - self.mu) / self.sd).astype(np.float32))).numpy()
        f = out.astype(np.float64) * self.ys + self.ym
        return f * (sc[:, None] * self.P.dx) if self.norm == "local" else f


class TrialPressure:
    """`PressureModel` running a `TrialModel` in the project's time step (module doc)."""

    fuses_viscosity = False

    def __init__(self, scene, model: TrialModel):
        self.m, self.scene = model, scene
        self.name = model.name
        self.model = type("M", (), {"path": f"trial: {model.name}"})
        self.notes = []
        self.P = SPHParams.from_scene(scene)
        self.shape, self.dx = scene.shape, scene.dx
        self.ws = GridWorkspace(scene.shape, scene.dx, scene.h)
        self.scratch = make_scratch(scene.shape)
        self.flags = flag_grid(scene.solid_mask())
        self.rest_b = rest_density_bspline(self.P.m, scene.dx)
        self.f_grid = np.zeros((*scene.shape, 2))

    def grids(self, x, xb) -> dict:
        P, m, shape, dx = self.P, self.m, self.shape, self.dx
        g = {"flags": self.flags}
        if m.transfer == "thesis":
            g["p_thesis"] = self.ws.pseudo_pressure_grid(x, P.m, P.rho0, m.p0, P.gamma)[None].copy()
            g["rho_thesis"] = (self.ws.rho_grid / P.rho0 - 1.0)[None]
        else:
            pg, rg, _, _ = pseudo_pressure_grid_bspline(x, P.m, self.rest_b, m.p0, P.gamma, dx, shape, 3, self.scratch,
                                                        x_extra=xb, m_extra=P.mb, wall_pressure=True)
            g["p_b3wp"], g["rho_b3wp"] = pg[None], (rg / self.rest_b - 1.0)[None]
        wsum = np.zeros(shape)
        particles_to_grid(x, np.ones(len(x)), dx, wsum, self.scratch)
        g["wsum"] = wsum[None]
        return g

    def __call__(self, sim, rho_out, p_out, f_out, a_out):
        x = sim.x
        g = self.grids(x, sim.xb)
        nx, ny = self.shape
        ci = np.clip((x[:, 0] / self.dx).astype(np.int64), 0, nx - 1)
        cj = np.clip((x[:, 1] / self.dx).astype(np.int64), 0, ny - 1)
        occ = np.zeros((1, nx, ny))
        occ[0, ci, cj] = 1.0
        _, i, j = np.nonzero(fa._neigh3_any(occ))
        zeros = np.zeros(len(i), np.int64)
        X = features(fa.Gatherer(zeros, zeros, i, j), g, self.m.transfer, self.m.R, self.m.extras)
        self.f_grid.fill(0.0)
        self.f_grid[i, j] = self.m.predict(X)
        grid_to_particles(self.f_grid, self.dx, x, f_out)
        rho_out.fill(self.P.rho0)
        p_out.fill(0.0)


def build(frames: int, epochs: int, max_train: int, seed: int, only=None, log=print) -> tuple[dict, dict]:
    """Train every feature set on the same samples; returns ({name: TrialModel}, one-step test errors)."""
    import torch

    torch.manual_seed(seed)
    base = load_scene("resting_fluid")
    P, p0 = SPHParams.from_scene(base), base.stiffness()
    t0 = time.perf_counter()
    sims = fa.simulate_all((1.0, 5.0, 15.0), frames)
    grids, mg, mf, _ = fa.build_grids(sims, P, p0)
    del sims
    log(f"data: {len(mf)} frames ({time.perf_counter() - t0:.0f} s)")
    s, i, j = np.nonzero(fa._neigh3_any(grids["count"]))
    s, i, j = np.repeat(s, 4), np.repeat(i, 4), np.repeat(j, 4)
    k = np.tile(np.arange(4), len(s) // 4)
    rng = np.random.default_rng(seed)
    tr = np.flatnonzero(mf[s] < int(0.7 * frames))
    te = np.flatnonzero(mf[s] >= int(math.ceil(0.75 * frames)))
    tr = np.sort(rng.choice(tr, min(max_train, len(tr)), replace=False))
    te = np.sort(rng.choice(te, min(max_train // 4, len(te)), replace=False))
    ga_tr, ga_te = fa.Gatherer(s[tr], k[tr], i[tr], j[tr]), fa.Gatherer(s[te], k[te], i[te], j[te])
    Y, Yt = ga_tr.vec(grids["force"]), ga_te.vec(grids["force"])
    models, errors = {}, {}
    p_floor = P.rho0 * float(np.hypot(*base.physics.gravity)) * P.dx
    for name, (transfer, R, extras, norm) in FEATURE_SETS.items():
        if only and name not in only:
            continue
        t1 = time.perf_counter()
        X = features(ga_tr, grids, transfer, R, extras).astype(np.float64)
        Yn = Y
        if norm == "local":
            X, sc = local_scale(X, (2 * R + 1) ** 2, p_floor)
            Yn = Y / (sc[:, None] * P.dx)
        mu, sd = X.mean(0), X.std(0)
        sd[sd == 0] = 1.0
        ym, ys = Yn.mean(0), Yn.std(0)
        net = fa.train_net((X - mu) / sd, (Yn - ym) / ys, epochs, seed)
        del X
        models[name] = TrialModel(name, net, mu, sd, ym, ys, P, p0, p_floor)
        pred = models[name].predict(features(ga_te, grids, transfer, R, extras).astype(np.float64))
        errors[name] = {"rel_l1_test": float(np.abs(Yt - pred).sum() / np.abs(Yt).sum()),
                        "n_features": int(len(mu)), "n_train": int(len(Y)), "n_test": int(len(Yt)),
                        "train_seconds": time.perf_counter() - t1}
        log(f"{name}: {len(mu)} features, held-out rel. L1 {errors[name]['rel_l1_test']:.3f} "
            f"({errors[name]['train_seconds']:.0f} s)")
    return models, errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300, help="training frames per gravity (30 fps)")
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--max-train", type=int, default=1_500_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-frames", type=int, default=None, help="frames per evaluation (default: the scenes')")
    ap.add_argument("--only", default=None, help="feature-set names separated by \";\" (default: all)")
    ap.add_argument("--out", default="validation/results/feature_rollout")
    a = ap.parse_args()
    out = Path(a.out)
    models, errors = build(a.frames, a.epochs, a.max_train, a.seed, a.only.split(";") if a.only else None)
    rows = {}
    for name, model in models.items():
        for sn in SCENES:
            scene = load_scene(sn)
            t0 = time.perf_counter()
            rep = evaluate(scene, TrialPressure(scene, model), out / "runs" / name.replace(" ", "_").replace(",", "")
                           / sn, frames=a.eval_frames, progress=False, video=False)
            rows.setdefault(name, {})[sn] = r = mc.versus_wcsph(rep)
            print(mc.versus_line(f"{name} / {sn}", r, time.perf_counter() - t0), flush=True)
    write_json(out / "feature_rollout.json", {"args": vars(a), "one_step": errors, "rollouts": rows})
    md = mc.versus_table(rows, SCENES, "feature set")
    one = "\n".join(f"- {k}: {v['n_features']} features, held-out one-step rel. L1 {v['rel_l1_test']:.3f} "
                    f"({v['n_train']:,} training samples)" for k, v in errors.items())
    write_text(out / "feature_rollout.md", one + "\n\n" + "\n".join(md) + "\n")
    print(one + "\n\n" + "\n".join(md))


if __name__ == "__main__":
    main()
