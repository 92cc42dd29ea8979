"""A learned equation of state on the energy-consistent grid structure (issue 7, direction 5).

`--model grid_eos` writes the pressure force as -m sum_c phi_c grad w_c(x_i) with phi_c a function
of the cell's own B-spline density, so it is -dE/dx_i of a grid energy and cannot pump energy
into the fluid (`nnsph/neural/grid_pressure.py`); it is the calmest model here. Its phi is the
Tait EOS of WCSPH, written for SPH densities, not for grid densities. This trial learns phi
instead, from the WCSPH data of the thesis model 3 recipe, with a structure that keeps what
made the grid EOS work:

    phi_c = (B / rho0) g(t_c),   t_c = max(rho_c / rho_rest - 1, 0),
    g(t) = sum_k softplus(v_k) [softplus(softplus(w_k) s t + c_k) - softplus(c_k)],  s = 100,

a one-hidden-layer network (8 units) that is zero at rest and increasing in t for any weights:
a convex grid energy, so the force stays energy-consistent and the restoring response grows
with compression, also beyond the training states. It is fitted by force matching: minimise
sum_i |f_i(theta) - f_i^WCSPH|^2 / sum_i |f_i^WCSPH|^2 over the fluid particles of the
training frames (resting pool at gravity x1 / x5 / x15, every 3rd frame of 300, WCSPH
positions), Adam, full batch. The frames in the last quarter are held out for the one-step
error. Then the 300-frame runs of the three thesis scenes and three held-out ones, against
WCSPH, for the learned EOS and for the grid EOS.

    python validation/learned_eos_trial.py [--frames 300] [--steps 600] [--out validation/results/learned_eos]

Writes OUT/learned_eos.json and OUT/learned_eos.md; OUT/eos.png plots g(t) against the Tait one.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

# sibling scripts: `python validation/NAME.py` puts validation/ on sys.path
import feature_ablation as fa
import model_comparison as mc
import numpy as np

from nnsph.io.atomic import save_figure, write_json, write_text
from nnsph.neural.evaluate import evaluate
from nnsph.neural.grid_pressure import GridEOSPressure
from nnsph.scene.config import load_scene
from nnsph.sph.solver import SPHParams

SCENES = ("dam_break", "resting_fluid", "falling_fluid", "block_into_pool", "two_columns", "dam_break_wide")
S = 100.0  # t scale inside the network: compressions are 1e-3 .. 1e-1


def cubic_weights(x: np.ndarray, dx: float, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cubic B-spline cells and weight gradients of particles x [n, 2]: (flat cell index [n, 16],
    grad w [n, 16, 2] [1 / length], valid [n, 16]); the same weights as `nnsph.grid.bspline`."""
    nx, ny = shape
    cols, grads, ok = [], [], []
    u = x / dx - 0.5
    base = np.floor(u).astype(np.int64) - 1
    f = u - base
    d1, d2 = f - 1.0, 2.0 - f
    N = np.stack([(2.0 - f) ** 3 / 6.0, 0.5 * d1**3 - d1**2 + 2.0 / 3.0, 0.5 * d2**3 - d2**2 + 2.0 / 3.0, d1**3 / 6.0])
    dN = np.stack([-0.5 * (2.0 - f) ** 2, 1.5 * d1**2 - 2.0 * d1, -(1.5 * d2**2 - 2.0 * d2), 0.5 * d1**2])
    for a in range(4):
        for b in range(4):
            i, j = base[:, 0] + a, base[:, 1] + b
            valid = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
            cols.append(np.where(valid, np.clip(i, 0, nx - 1) * ny + np.clip(j, 0, ny - 1), 0))
            grads.append(np.stack([dN[a, :, 0] * N[b, :, 1], N[a, :, 0] * dN[b, :, 1]], 1) / dx)
            ok.append(valid)
    return np.stack(cols, 1), np.stack(grads, 1) * np.stack(ok, 1)[..., None], np.stack(ok, 1)


class MonotoneEOS:
    """g(t) of the module doc (torch parameters), zero at t = 0 and increasing."""

    def __init__(self, hidden: int = 8, seed: int = 0):
        import torch

        gen = torch.Generator().manual_seed(seed)
        self.v = (-4.0 + 0.1 * torch.randn(hidden, generator=gen, dtype=torch.float64)).requires_grad_()  # about Tait's scale
        self.w = (0.1 * torch.randn(hidden, generator=gen, dtype=torch.float64)).requires_grad_()
        self.c = torch.linspace(-2.0, 2.0, hidden, dtype=torch.float64).requires_grad_()

    def params(self):
        return [self.v, self.w, self.c]

    def __call__(self, t):
        import torch.nn.functional as F

        z = F.softplus(self.w) * (S * t[..., None]) + self.c
        return (F.softplus(self.v) * (F.softplus(z) - F.softplus(self.c))).sum(-1)

    def numpy(self, t: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            return self(torch.from_numpy(np.ascontiguousarray(t, dtype=np.float64))).numpy()


class LearnedEOSPressure(GridEOSPressure):
    """The grid-EOS `PressureModel` with phi_c = (B / rho0) g(t_c) from a fitted `MonotoneEOS`
    (B, rho0 of the training scene: the network's pressure scale, as the thesis's p0)."""

    def __init__(self, scene, eos: MonotoneEOS, B_train: float):
        super().__init__(scene)
        self.eos, self.scale = eos, B_train / self.P.rho0
        self.name = "learned_eos"
        self.model = type("M", (), {"path": "learned_eos (trial)"})

    def __call__(self, sim, rho_out, p_out, f_out, a_out):
        rho = self.density_grid(sim.x, sim.xb)
        t = np.maximum(rho / self.rho_rest - 1.0, 0.0)
        self.phi[:] = self.scale * self.eos.numpy(t)
        self.p[:] = self.phi * rho * self.rho_scale
        self.forces(sim.x, rho, rho_out, p_out, f_out)


def training_frames(frames: int, every: int = 3):
    """WCSPH frames of the thesis model 3 recipe: per frame (x, xb, f, gravity, frame index)."""
    base = load_scene("resting_fluid")
    sims = fa.simulate_all((1.0, 5.0, 15.0), frames)
    out = []
    for s in sims:
        for k in range(0, len(s["x"]), every):
            out.append((s["x"][k], s["xb"], s["f"][k], s["gravity"], k))
    return base, out


def fit(frames: int, steps: int, seed: int, log=print):
    import torch

    base, data = training_frames(frames)
    P = SPHParams.from_scene(base)
    model = GridEOSPressure(base)
    shape, dx = base.shape, base.dx
    rows = {"train": [], "test": []}
    for x, xb, f, g, k in data:
        rho = model.density_grid(np.ascontiguousarray(x), np.ascontiguousarray(xb)).copy()
        t = np.maximum(rho / model.rho_rest - 1.0, 0.0).ravel()
        cells, grad, _ = cubic_weights(x, dx, shape)
        part = "test" if k >= int(0.75 * frames) else "train"
        rows[part].append((torch.from_numpy(t), torch.from_numpy(cells), torch.from_numpy(grad), torch.from_numpy(f)))
    eos = MonotoneEOS(seed=seed)
    opt = torch.optim.Adam(eos.params(), lr=0.05)
    scale = model.P.B / P.rho0

    def loss_of(part):
        num = den = 0.0
        for t, cells, grad, f in rows[part]:
            phi = scale * eos(t)
            pred = -P.m * (phi[cells][..., None] * grad).sum(1)
            num = num + ((pred - f) ** 2).sum()
            den = den + (f**2).sum()
        return num / den

    t0 = time.perf_counter()
    for it in range(steps):
        opt.zero_grad()
        loss = loss_of("train")
        loss.backward()
        opt.step()
        if it % 100 == 0 or it == steps - 1:
            log(f"step {it}: train {loss.item():.4f} ({time.perf_counter() - t0:.0f} s)")

    def rel_l1(part, phi_fn):
        num = den = 0.0
        for t, cells, grad, f in rows[part]:
            pred = -P.m * (phi_fn(t)[cells][..., None] * grad).sum(1)
            num += float((pred - f).abs().sum())
            den += float(f.abs().sum())
        return num / den

    g_tait = lambda t: scale * (((1 + t) ** P.gamma - 1) / (1 + t))  # noqa: E731 - grid_eos's phi
    with torch.no_grad():
        errs = {"learned_train": rel_l1("train", lambda t: scale * eos(t)),
                "learned_test": rel_l1("test", lambda t: scale * eos(t)),
                "tait_test": rel_l1("test", g_tait), "zero_test": 1.0}
    log("one-step rel. L1 (held-out frames): learned {learned_test:.3f}, grid EOS (Tait) {tait_test:.3f}".format(**errs))
    return eos, model.P.B, errs, P.gamma


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-frames", type=int, default=None)
    ap.add_argument("--out", default="validation/results/learned_eos")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    eos, B_train, errs, gamma = fit(a.frames, a.steps, a.seed)
    # the fitted g against the grid EOS's Tait g
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.linspace(0.0, 0.08, 200)
    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=110)
    ax.plot(t, eos.numpy(t), label="learned g(t)")
    ax.plot(t, ((1 + t) ** gamma - 1) / (1 + t), "--", label="Tait (grid_eos)")
    ax.set_xlabel("grid compression t = rho_c / rho_rest - 1")
    ax.set_ylabel("phi / (B / rho0)")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, out / "eos.png")
    rows = {}
    for name in ("learned_eos", "grid_eos"):
        for sn in SCENES:
            scene = load_scene(sn)
            model = LearnedEOSPressure(scene, eos, B_train) if name == "learned_eos" else "grid_eos"
            t0 = time.perf_counter()
            rep = evaluate(scene, model, out / "runs" / name / sn, frames=a.eval_frames, progress=False, video=False)
            rows.setdefault(name, {})[sn] = r = mc.versus_wcsph(rep)
            print(mc.versus_line(f"{name} / {sn}", r, time.perf_counter() - t0), flush=True)
    tt = np.array([0.001, 0.003, 0.01, 0.03, 0.1])
    write_json(out / "learned_eos.json", {"args": vars(a), "one_step": errs,
                                           "g": {"t": tt.tolist(), "learned": eos.numpy(tt).tolist(),
                                                 "tait": (((1 + tt) ** gamma - 1) / (1 + tt)).tolist()},
                                           "rollouts": rows})
    md = mc.versus_table(rows, SCENES)
    head = (f"One-step rel. L1 on held-out frames: learned {errs['learned_test']:.3f}, grid EOS (Tait) "
            f"{errs['tait_test']:.3f} (zero force 1.0); g(t) at t = {tt.tolist()}: learned "
            f"{np.round(eos.numpy(tt), 4).tolist()}, Tait {np.round(((1 + tt) ** gamma - 1) / (1 + tt), 4).tolist()}")
    write_text(out / "learned_eos.md", head + "\n\n" + "\n".join(md) + "\n")
    print(head + "\n\n" + "\n".join(md))


if __name__ == "__main__":
    main()
