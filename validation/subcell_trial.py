"""Sub-cell terms on top of the grid EOS (issue 7): can the grid model keep SPH-like local order?

The grid-EOS model (`--model grid_eos`) keeps the fluid's volume like WCSPH (`volume_error_mean`)
but its SPH-summation compression (`density_error_mean`, the bar's metric) is 13-73x WCSPH's:
its force does not act on the particles' sub-cell arrangement (`docs/ablation/error_budget.md`).
This trial adds, to the grid-EOS force, one of three energy- and momentum-conserving sub-cell
terms and runs a seeded random falling scene of the training-data generator (never a scene the
models are judged on), each against WCSPH:

- `fine`: a quadratic energy of the fine-grid (dx / 2, cubic B-spline) particle count above
  n_ref, E = K/2 sum_c max(n_c - n_ref, 0)^2, K = kappa m c0^2 (grid-mediated, no neighbours);
- `apress`: Monaghan's (2000) artificial pressure in the neighbour pass the step already makes
  for the viscosity, f_i -= m sum_j m_j R_ij (W_ij / W(dx))^4 grad W_ij, with
  R_ij = eps (p_i + p_j) / rho0^2 from the grid pressure plus c_r B / rho0^2;
- `contact`: a linear contact spring between particles closer than r_c,
  f_i += k sum_j (r_c - r_ij) / r_c xhat_ij, k = kappa m c0^2 / dx.

    python validation/subcell_trial.py [--seed 7] [--out validation/results/subcell]

Prints one line per variant and writes OUT/subcell.json.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

# sibling scripts: `python validation/NAME.py` puts validation/ on sys.path
import model_comparison as mc
import numpy as np
from numba import njit, prange

from nnsph.grid.bspline import grad_interp_bspline, make_scratch, splat_bspline
from nnsph.io.atomic import write_json
from nnsph.neural.evaluate import evaluate
from nnsph.neural.grid_pressure import GridEOSPressure
from nnsph.scene.generator import random_falling_scene
from nnsph.sph.kernel import W, dW_over_r


@njit(parallel=True, fastmath=True, cache=True)
def artificial_pressure(x, a, cell_start, xb, cell_start_b, inv, ncx, ncy, m, mb, h, w_dp, eps, c_r, f_out):
    """f_out[i] -= m sum_j m_j (eps (a_i + a_j) + c_r) (W_ij / w_dp)^4 grad W_ij (Monaghan 2000);
    a = p / rho0^2 per fluid particle, boundary particles take a_b = a_i."""
    r2max = 4.0 * h * h
    for i in prange(x.shape[0]):
        xi, yi = x[i, 0], x[i, 1]
        cx = min(max(int(xi * inv), 0), ncx - 1)
        cy = min(max(int(yi * inv), 0), ncy - 1)
        fx = fy = bx = by = 0.0
        x0, x1 = max(cx - 2, 0), min(cx + 2, ncx - 1) + 1
        for gy in range(max(cy - 2, 0), min(cy + 3, ncy)):
            row = gy * ncx
            for j in range(cell_start[row + x0], cell_start[row + x1]):
                dx, dy = xi - x[j, 0], yi - x[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max and j != i:
                    r = math.sqrt(r2)
                    s = (eps * (a[i] + a[j]) + c_r) * (W(r, h) / w_dp) ** 4 * dW_over_r(r, h)
                    fx += s * dx
                    fy += s * dy
            for j in range(cell_start_b[row + x0], cell_start_b[row + x1]):
                dx, dy = xi - xb[j, 0], yi - xb[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max:
                    r = math.sqrt(r2)
                    s = (eps * 2.0 * a[i] + c_r) * (W(r, h) / w_dp) ** 4 * dW_over_r(r, h)
                    bx += s * dx
                    by += s * dy
        f_out[i, 0] -= m * (m * fx + mb * bx)
        f_out[i, 1] -= m * (m * fy + mb * by)


@njit(parallel=True, fastmath=True, cache=True)
def contact_spring(x, cell_start, xb, cell_start_b, inv, ncx, ncy, rc, k, f_out):
    """f_out[i] += k sum_j (rc - r_ij) / rc xhat_ij over fluid and boundary neighbours with r_ij < rc <= h."""
    rc2 = rc * rc
    for i in prange(x.shape[0]):
        xi, yi = x[i, 0], x[i, 1]
        cx = min(max(int(xi * inv), 0), ncx - 1)
        cy = min(max(int(yi * inv), 0), ncy - 1)
        fx = fy = 0.0
        x0, x1 = max(cx - 1, 0), min(cx + 1, ncx - 1) + 1
        for gy in range(max(cy - 1, 0), min(cy + 2, ncy)):
            row = gy * ncx
            for j in range(cell_start[row + x0], cell_start[row + x1]):
                dx, dy = xi - x[j, 0], yi - x[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < rc2 and j != i and r2 > 0.0:
                    r = math.sqrt(r2)
                    s = (rc - r) / (rc * r)
                    fx += s * dx
                    fy += s * dy
            for j in range(cell_start_b[row + x0], cell_start_b[row + x1]):
                dx, dy = xi - xb[j, 0], yi - xb[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < rc2 and r2 > 0.0:
                    r = math.sqrt(r2)
                    s = (rc - r) / (rc * r)
                    fx += s * dx
                    fy += s * dy
        f_out[i, 0] += k * fx
        f_out[i, 1] += k * fy


class SubcellGridEOS(GridEOSPressure):
    """The grid-EOS `PressureModel` plus one sub-cell term (module doc)."""

    def __init__(self, scene, kind: str, **par):
        super().__init__(scene)
        self.kind, self.par = kind, par
        self.name = kind + " " + " ".join(f"{k}={v:g}" for k, v in par.items())
        P = self.P
        if kind == "fine":
            self.fshape = (2 * scene.shape[0], 2 * scene.shape[1])
            self.n, self.phi_f = np.zeros(self.fshape), np.zeros(self.fshape)
            self.fscratch, self.nb = make_scratch(self.fshape), None
        elif kind == "apress":
            self.w_dp = W(scene.dx, scene.h)
        self.a = None

    def __call__(self, sim, rho_out, p_out, f_out, a_out):
        super().__call__(sim, rho_out, p_out, f_out, a_out)
        P, nb, par = self.P, sim.nbrs, self.par
        if self.kind == "fine":
            df = self.dx / 2
            if self.nb is None:
                self.nb = np.zeros(self.fshape)
                if len(sim.xb):
                    splat_bspline(sim.xb, np.ones(len(sim.xb)), df, self.nb, self.fscratch, 3)
                self.ones, self.g2 = np.ones(len(sim.x)), np.empty((len(sim.x), 2))
            splat_bspline(sim.x, self.ones, df, self.n, self.fscratch, 3)
            self.n += self.nb
            np.maximum(self.n - par["n_ref"], 0.0, out=self.phi_f)
            grad_interp_bspline(self.phi_f, df, sim.x, self.g2, 3)
            f_out -= par["kappa"] * P.m * P.c0**2 * self.g2
        elif self.kind == "apress":
            if self.a is None or self.a.shape != p_out.shape:
                self.a = np.empty_like(p_out)
            np.maximum(p_out, 0.0, out=self.a)
            self.a /= P.rho0**2
            artificial_pressure(sim.x, self.a, nb.cell_start, sim.xb, nb.cell_start_b, nb.inv, nb.grid.ncx,
                                nb.grid.ncy, P.m, P.mb, P.h, self.w_dp, par["eps"], par["c_r"] * P.B / P.rho0**2,
                                f_out)
        else:
            contact_spring(sim.x, nb.cell_start, sim.xb, nb.cell_start_b, nb.inv, nb.grid.ncx, nb.grid.ncy,
                           par["r_c"] * self.dx, par["kappa"] * P.m * P.c0**2 / self.dx, f_out)


VARIANTS = [("grid_eos", {}),
            ("fine", {"kappa": 0.1, "n_ref": 4 / 9}), ("fine", {"kappa": 10.0, "n_ref": 4 / 9}),
            ("fine", {"kappa": 1.0, "n_ref": 0.4}), ("fine", {"kappa": 1.0, "n_ref": 0.35}),
            ("fine", {"kappa": 1.0, "n_ref": 0.33}), ("fine", {"kappa": 1.0, "n_ref": 0.3}),
            ("apress", {"eps": 0.2, "c_r": 0.0}), ("apress", {"eps": 0.5, "c_r": 0.0}), ("apress", {"eps": 1.0, "c_r": 0.0}),
            ("apress", {"eps": 0.0, "c_r": 0.003}), ("apress", {"eps": 0.0, "c_r": 0.01}),
            ("apress", {"eps": 0.0, "c_r": 0.03}),
            ("contact", {"kappa": 0.01, "r_c": 0.8}), ("contact", {"kappa": 0.1, "r_c": 0.8}),
            ("contact", {"kappa": 1.0, "r_c": 0.7})]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=7, help="random falling scene of the generator")
    ap.add_argument("--out", default="validation/results/subcell")
    a = ap.parse_args()
    out = Path(a.out)
    scene = random_falling_scene(a.seed)
    rows = []
    for kind, par in VARIANTS:
        t0 = time.perf_counter()
        model = "grid_eos" if kind == "grid_eos" else SubcellGridEOS(scene, kind, **par)
        name = "grid_eos" if kind == "grid_eos" else model.name
        rep = evaluate(scene, model, out / "runs" / name.replace(" ", "_"), progress=False, video=False)
        rows.append({"variant": name, **mc.versus_wcsph(rep)})
        print(mc.versus_line(name, rows[-1], time.perf_counter() - t0), flush=True)
    write_json(out / "subcell.json", {"scene": scene.name, "seed": a.seed, "rows": rows})


if __name__ == "__main__":
    main()
