"""Feature ablation for the neural pressure model (issue 7): which grid transfer, features and
normalisation let a small network predict the per-cell WCSPH pressure force?

Data: the bundled `resting_fluid` scene with gravity x {1, 5, 15} (`_with_gravity`: same sound
speed, so the fluid really compresses more; p0 = Tait B of the x1 scene, as `generate.plan`
does), `--frames` frames each at 30 fps (default 90 = 3 s), WCSPH ground truth from the
project's solver. Targets exactly as in `nnsph.data.generate`: per-particle WCSPH pressure forces
(walls included) splatted to the cells with the project's reverse bilinear weights
(`GridWorkspace.forces_to_grid`). Rotations by 0/90/180/270 degrees (thesis 5.2) are applied to
the recorded grids (by index mapping, not copies), so there are 3 x 4 = 12 variations.

Samples: every cell whose 3x3 neighbourhood holds a fluid particle, the same cells for every
variant (this set contains every nonzero target). Row "thesis [drop rule]" instead uses the
thesis/generate.py drop rule (cells with a nonzero pseudo pressure in the 3x3 neighbourhood) to
reproduce the trial. Split by time, per simulation: frames < 0.7 F train, frames >= 0.75 F
test (a 5% gap against autocorrelation); --split gravity holds out the whole gravity x5
simulation instead (interpolation in pressure level). Training uses at most --max-train
samples and the test at most --max-test, drawn with fixed seeds.

Metrics on held-out samples (forces in physical units):
  rel. L1 = sum_s sum_k |f_sk - f^_sk| / sum_s sum_k |f_sk| (zero prediction = 1), for
  (a) zero, (b) least-squares linear fit with intercept in the variant's normalised space
  (the same as on raw features for the affine normalisations), (c) MLP 3 x 20 tanh (thesis 4.2,
  Xavier init, cost C0 with the project's `cost_grad_`, fused Adam lr 2e-3, batch 512,
  --epochs epochs, no L2), per gravity too; (d) Pearson correlation of the pooled force
  components with the pooled components of -grad p, the central difference of the variant's
  pressure grid (3x3 feature; outside = 0), on all test cells and on interior ones (no solid
  cell in the 5x5 neighbourhood). Oracle references that know the gravity multiplier and
  direction: the mean training force per (gravity, rotation), and that times the cell's
  bilinear weight sum (only when the test gravities are in training). The SEED_CHECK variants
  are retrained with two more seeds (MLP spread).

Transfers (pressure grids): thesis = kernel-splat density -> bilinear -> clamped Tait EOS ->
kernel splat of p V0 (GridWorkspace.pseudo_pressure_grid); actual = kernel splat of the WCSPH
particle pressures (thesis 5.3, reference only: needs neighbours); b2k = quadratic B-spline
density and interpolation, kernel pressure splat; b2 / b3 = quadratic / cubic B-spline for all
three transfers (nnsph.grid.bspline); b2w = b2 plus the WCSPH boundary particles (one per
solid cell centre, mass m) in the density grid; b2wp = b2w plus those wall particles in the
pressure grid with the Shepard mean of the nearby fluid pseudo pressures (`wall_pressure`);
b3wp = the same with cubic B-splines; b2wg = the clamped EOS applied to the b2w density grid
itself, p_c = max(0, p0 ((rho_c / rho_rest)^7 - 1)), no per-particle step.
B-spline rest density m / dx^2.

Extra features: rho = the transfer's density grid as rho / rho_rest - 1; wsum = sum of the
particles' reverse-bilinear weights per cell (the targets' own transfer); count = fluid
particles per cell; offset = mean particle offset from the cell centre / dx (2 per cell).
Normalisations: max = thesis (pressure / max pressure, others / max, targets / max |f|);
std = per-feature standardisation, targets standardised per component; rgh = pressure / (rho0
g H), targets / (m g) (g = |g| of the x1 scene, H = fluid height); log = log1p(p / (rho0 g H))
then std; local = per-sample scale s = RMS of the pressure block + rho0 g dx: pressure
features / s plus a log(s / (rho0 g dx)) feature, targets / (s dx), then std (a pressure
field scaled by k gives k times the force, so all gravities look alike and weigh alike).

Also measured: grid and particle density of a perfect lattice (one particle per cell) over 100
offsets to the cells, kernel splat vs B-spline, and the implied spurious pseudo pressure
p0 ((rho / rho0)^7 - 1) in kPa; per-particle pseudo pressure vs WCSPH pressure per transfer.

    python validation/feature_ablation.py [--frames 90] [--epochs 6] [--split time|gravity]
        [--out validation/results]

Writes OUT/feature_ablation.json and OUT/feature_ablation.md (atomically) and prints the table.
Deterministic: fixed seeds, Numba and torch on one thread. About 5 minutes on 2 (busy) CPU cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numba
import numpy as np

from nnsph.data.generate import _with_gravity
from nnsph.grid.bspline import (
    density_bspline,
    interp_bspline,
    make_scratch,
    pseudo_pressure_grid_bspline,
    rest_density_bspline,
)
from nnsph.grid.features import GridWorkspace, flag_grid, pseudo_pressure, rotate_grid, rotate_vectors
from nnsph.grid.transfer import particles_to_grid
from nnsph.scene.config import load_scene
from nnsph.sph.solver import SPHParams

TRANSFERS = ("thesis", "actual", "b2k", "b2", "b3", "b2w", "b2wp", "b3wp")

# name, transfer, radius of p/flag blocks, extras [(kind, radius)], normalisation, sample set, note
VARIANTS = [
    ("thesis [drop rule]", "thesis", 1, [], "max", "thesis", "trial reproduction: thesis features, cells and normalisation"),
    ("thesis", "thesis", 1, [], "max", "common", "kernel density, bilinear, pseudo p, kernel splat; 3x3 p + flags"),
    ("thesis, std", "thesis", 1, [], "std", "common", "per-feature standardisation"),
    ("thesis, rgh", "thesis", 1, [], "rgh", "common", "p / (rho0 g H), f / (m g)"),
    ("thesis, log", "thesis", 1, [], "log", "common", "log1p(p / rho0 g H), then std"),
    ("thesis, local", "thesis", 1, [], "local", "common", "per-sample pressure scale (RMS of the 3x3 + rho0 g dx)"),
    ("actual p (ref.)", "actual", 1, [], "std", "common", "WCSPH particle pressures, kernel splat (thesis 5.3; needs neighbours)"),
    ("actual p (ref.), local", "actual", 1, [], "local", "common", "reference with local normalisation"),
    ("b2k", "b2k", 1, [], "std", "common", "quadratic B-spline density + interpolation, kernel pressure splat"),
    ("b2", "b2", 1, [], "std", "common", "quadratic B-spline for all transfers"),
    ("b3", "b3", 1, [], "std", "common", "cubic B-spline for all transfers"),
    ("b2w", "b2w", 1, [], "std", "common", "b2 + wall particles in the density grid"),
    ("b2wp", "b2wp", 1, [], "std", "common", "b2w + wall particles with extrapolated pressure in the pressure grid"),
    ("b3wp", "b3wp", 1, [], "std", "common", "cubic b2wp"),
    ("b2wg", "b2wg", 1, [], "std", "common", "EOS applied to the B-spline density grid (walls included)"),
    ("thesis + rho + wsum + count + offset", "thesis", 1, [("rho", 1), ("wsum", 1), ("count", 1), ("offset", 1)],
     "std", "common", "thesis transfers, extra 3x3 features"),
    ("b2wp + rho", "b2wp", 1, [("rho", 1)], "std", "common", "+ 3x3 B-spline density grid"),
    ("b2wp + count + offset", "b2wp", 1, [("count", 1), ("offset", 1)], "std", "common", "+ 3x3 counts and mean offsets"),
    ("b2wp 5x5", "b2wp", 2, [], "std", "common", "5x5 pressure + flags"),
    ("b2wp 5x5 + rho 5x5", "b2wp", 2, [("rho", 2)], "std", "common", "5x5 pressure, flags, density"),
    ("thesis 5x5 + rho + wsum", "thesis", 2, [("rho", 2), ("wsum", 1)], "std", "common",
     "thesis transfers; 5x5 p, flags, rho; 3x3 wsum"),
    ("b2wp 5x5 + rho + wsum", "b2wp", 2, [("rho", 2), ("wsum", 1)], "std", "common", "5x5 p, flags, rho; 3x3 wsum"),
    ("b3wp 5x5 + rho + wsum", "b3wp", 2, [("rho", 2), ("wsum", 1)], "std", "common", "cubic"),
    ("b2wg 5x5 + rho + wsum", "b2wg", 2, [("rho", 2), ("wsum", 1)], "std", "common", "grid EOS"),
    ("b2wp 5x5 + rho + wsum + count + offset", "b2wp", 2, [("rho", 2), ("wsum", 1), ("count", 1), ("offset", 1)],
     "std", "common", "everything"),
    ("thesis 5x5 + rho + wsum, local", "thesis", 2, [("rho", 2), ("wsum", 1)], "local", "common",
     "thesis transfers, 5x5, local scale"),
    ("b2wp 5x5 + rho + wsum, local", "b2wp", 2, [("rho", 2), ("wsum", 1)], "local", "common",
     "5x5 p, flags, rho; 3x3 wsum; local scale"),
    ("b3wp 5x5 + rho + wsum, local", "b3wp", 2, [("rho", 2), ("wsum", 1)], "local", "common",
     "cubic, local scale"),
]


SEED_CHECK = ("thesis, std", "b3wp 5x5 + rho + wsum", "b3wp 5x5 + rho + wsum, local")  # MLP retrained with 2 more seeds


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- lattice test


def lattice_spread(P: SPHParams, p0: float, n_off: int = 10) -> dict:
    """Grid / particle density of a one-particle-per-cell lattice vs its offset to the cells."""
    dx, rho0, gamma = P.dx, P.rho0, P.gamma
    side, pad = 24, 2
    shape = (side + 2 * pad, side + 2 * pad)
    k = (np.arange(side) + pad + 0.5) * dx
    X, Y = np.meshgrid(k, k, indexing="ij")
    base = np.stack([X.ravel(), Y.ravel()], 1)
    inner = slice(pad + 4, pad + side - 4)  # cells >= 4 cells inside the lattice
    offs = (np.arange(n_off) / n_off) * dx
    ws = GridWorkspace(shape, dx, n=len(base))
    scratch = make_scratch(shape)
    rows = {}

    def eos(r):
        return p0 * ((r / rho0) ** gamma - 1.0) / 1e3  # kPa, unclamped

    cases = [("kernel, m = rho0/S (project)", "kernel", P.m, rho0),
             ("kernel, m = rho0 dx^2", "kernel", rho0 * dx * dx, rho0),
             ("B-spline quadratic", 2, P.m, rest_density_bspline(P.m, dx)),
             ("B-spline cubic", 3, P.m, rest_density_bspline(P.m, dx))]
    for name, kind, m, rest in cases:
        g_all, p_all = [], []
        for ox in offs:
            for oy in offs:
                x = np.ascontiguousarray(base + [ox, oy])
                deep = np.all((x > (pad + 4) * dx) & (x < (pad + side - 4) * dx), axis=1)
                if kind == "kernel":
                    ws.pseudo_pressure_grid(x, m, rho0, p0, gamma)
                    g, rp = ws.rho_grid, ws.rho
                else:
                    g = np.zeros(shape)
                    density_bspline(x, m, dx, g, scratch, kind)
                    rp = np.empty(len(x))
                    interp_bspline(g, dx, x, rp, kind)
                g_all.append(g[inner, inner].ravel() / rest)
                p_all.append(rp[deep] / rest)
        g_all, p_all = np.concatenate(g_all), np.concatenate(p_all)
        pp = eos(p_all * rho0)  # pseudo pressure of the rest lattice, kPa (relative to its rest density)
        rows[name] = {"grid_density_min": float(g_all.min()), "grid_density_max": float(g_all.max()),
                      "particle_density_min": float(p_all.min()), "particle_density_max": float(p_all.max()),
                      "pseudo_pressure_min_kPa": float(pp.min()), "pseudo_pressure_max_kPa": float(pp.max()),
                      "pseudo_pressure_spread_kPa": float(pp.max() - pp.min()),
                      "rest_density_used": rest}
    # thesis Figure 6.1, isolated 4-particle square, m0 = 1 (particle densities)
    fig = {}
    sq = np.array([[3.5, 3.5], [4.5, 3.5], [3.5, 4.5], [4.5, 4.5]]) * dx
    ws4 = GridWorkspace((8, 8), dx, n=4)
    for nm, x in (("centred", sq), ("shifted", sq + 0.5 * dx)):
        x = np.ascontiguousarray(x)
        ws4.pseudo_pressure_grid(x, 1.0, 1.0, 1.0, gamma)
        fig[f"kernel_{nm}"] = float(ws4.rho.mean())
        for order in (2, 3):
            g = np.zeros((8, 8))
            density_bspline(x, 1.0, dx, g, make_scratch((8, 8)), order)
            rp = np.empty(4)
            interp_bspline(g, dx, x, rp, order)
            fig[f"bspline{order}_{nm}"] = float(rp.mean())
    return {"offsets_per_axis": n_off, "cases": rows, "figure_6_1_isolated_square_m1": fig}


# ----------------------------------------------------------------------------- data


def simulate_all(gravities, frames):
    """Run resting_fluid x gravity; per gravity: positions, WCSPH forces and pressures per frame."""
    from nnsph.run import simulate

    base = load_scene("resting_fluid")
    out = []
    for g in gravities:
        scene = _with_gravity(base, g)
        rec = {"x": [], "f": [], "p": [], "xb": None}

        def cb(frame, sim, rec=rec):
            rec["x"].append(sim.x.copy())
            rec["f"].append(sim.f_p.copy())
            rec["p"].append(sim.p.copy())
            if rec["xb"] is None:
                rec["xb"] = sim.xb.copy()

        t0 = time.perf_counter()
        res = simulate(scene, frames=frames, progress=False, on_frame=cb, threads=1)
        if not res.ok:
            raise SystemExit(f"gravity x{g}: simulation failed: {res.status}")
        out.append({"gravity": g, "scene": scene, "seconds": time.perf_counter() - t0, **rec})
    return out


def build_grids(sims, P: SPHParams, p0: float):
    """Unrotated grids per (simulation, frame): dict name -> [S, nx, ny] or [S, nx, ny, 2]."""
    scene = sims[0]["scene"]
    shape, dx = scene.shape, scene.dx
    nx, ny = shape
    n = len(sims[0]["x"][0])
    ws = GridWorkspace(shape, dx, n=n)
    scratch = make_scratch(shape)
    rest_b = rest_density_bspline(P.m, dx)
    G = {k: [] for k in ("force", "count", "offset", "wsum", *[f"p_{t}" for t in TRANSFERS],
                         *[f"rho_{t}" for t in TRANSFERS])}
    pcmp = {t: {"sq": 0.0, "n": 0, "pairs": []} for t in TRANSFERS if t not in ("actual", "b2wp")}
    meta_g, meta_f = [], []
    tmp_p = np.empty(n)
    for s in sims:
        xb = np.ascontiguousarray(s["xb"])
        for fr, (x, f, p) in enumerate(zip(s["x"], s["f"], s["p"])):
            meta_g.append(s["gravity"])
            meta_f.append(fr)
            G["force"].append(ws.forces_to_grid(x, f).copy())
            wsum = np.zeros(shape)
            particles_to_grid(x, np.ones(n), dx, wsum, scratch)
            G["wsum"].append(wsum)
            # counts and mean offsets
            ci = np.clip(np.floor(x[:, 0] / dx).astype(np.int64), 0, nx - 1)
            cj = np.clip(np.floor(x[:, 1] / dx).astype(np.int64), 0, ny - 1)
            c = ci * ny + cj
            cnt = np.bincount(c, minlength=nx * ny).astype(np.float64)
            off = np.stack([np.bincount(c, weights=x[:, 0] / dx - (ci + 0.5), minlength=nx * ny),
                            np.bincount(c, weights=x[:, 1] / dx - (cj + 0.5), minlength=nx * ny)], 1)
            off /= np.maximum(cnt, 1.0)[:, None]
            G["count"].append(cnt.reshape(shape))
            G["offset"].append(off.reshape(nx, ny, 2))
            # thesis
            G["p_thesis"].append(ws.pseudo_pressure_grid(x, P.m, P.rho0, p0, P.gamma).copy())
            G["rho_thesis"].append(ws.rho_grid / P.rho0 - 1.0)
            pp = {"thesis": ws.p.copy()}
            # actual WCSPH pressure, kernel splat
            G["p_actual"].append(ws.pressure_grid(x, p).copy())
            G["rho_actual"].append(G["rho_thesis"][-1])
            # B-spline density + interpolation, kernel pressure splat
            rho_g = np.zeros(shape)
            density_bspline(x, P.m, dx, rho_g, scratch, 2)
            rho_p = np.empty(n)
            interp_bspline(rho_g, dx, x, rho_p, 2)
            pseudo_pressure(rho_p, rest_b, p0, P.gamma, tmp_p)
            pp["b2k"] = tmp_p.copy()
            G["p_b2k"].append(ws.pressure_grid(x, tmp_p).copy())
            G["rho_b2k"].append(rho_g / rest_b - 1.0)
            for t, order, extra, wp in (("b2", 2, None, False), ("b3", 3, None, False), ("b2w", 2, xb, False),
                                        ("b2wp", 2, xb, True), ("b3wp", 3, xb, True)):
                pg, rg, _, ppp = pseudo_pressure_grid_bspline(x, P.m, rest_b, p0, P.gamma, dx, shape, order,
                                                              scratch, x_extra=extra, m_extra=P.mb, wall_pressure=wp)
                G[f"p_{t}"].append(pg)
                G[f"rho_{t}"].append(rg / rest_b - 1.0)
                if t in pcmp:
                    pp[t] = ppp
            for t, v in pp.items():
                d = v - p
                pcmp[t]["sq"] += float(d @ d)
                pcmp[t]["n"] += len(d)
                if fr % 3 == 0:
                    pcmp[t]["pairs"].append((s["gravity"], v.copy(), p.copy()))
    grids = {k: np.stack(v) for k, v in G.items()}
    # EOS on the B-spline density grid itself (walls in the density): partition of unity makes
    # the cell density a local mass / area, so the objection of thesis Figure 4.3 does not apply
    grids["p_b2wg"] = np.maximum(p0 * ((1.0 + grids["rho_b2w"]) ** P.gamma - 1.0), 0.0)
    grids["rho_b2wg"] = grids["rho_b2w"]
    grids["flags"] = flag_grid(scene.solid_mask())
    pstats = {}
    for t, d in pcmp.items():
        row = {"rms_error_kPa": math.sqrt(d["sq"] / d["n"]) / 1e3}
        for g in sorted({a for a, _, _ in d["pairs"]}):
            v = np.concatenate([b for a, b, _ in d["pairs"] if a == g])
            p = np.concatenate([c for a, _, c in d["pairs"] if a == g])
            row[f"g{g:g}"] = {"rms_error_kPa": float(np.sqrt(np.mean((v - p) ** 2)) / 1e3),
                              "bias_kPa": float(np.mean(v - p) / 1e3),
                              "corr": float(np.corrcoef(v, p)[0, 1]) if v.std() > 0 else 0.0,
                              "mean_actual_kPa": float(p.mean() / 1e3),
                              "frac_zero_pseudo": float(np.mean(v == 0.0))}
        pstats[t] = row
    return grids, np.asarray(meta_g, np.float64), np.asarray(meta_f, np.int64), pstats


# ----------------------------------------------------------------------------- samples / features


def _rot_offset(k, di, dj):
    """Offset in the unrotated grid of the neighbour (di, dj) of a cell seen in a grid turned
    counter-clockwise k quarter turns (new[a, b] = old[b, ny - 1 - a] per turn)."""
    oi = np.choose(k, [di, dj, -di, -dj])
    oj = np.choose(k, [dj, -di, -dj, di])
    return oi, oj


def _neigh3_any(g):
    """Per-cell: does the 3x3 neighbourhood of g [S, nx, ny] hold a nonzero value?"""
    S, nx, ny = g.shape
    pad = np.zeros((S, nx + 2, ny + 2), bool)
    pad[:, 1:-1, 1:-1] = g != 0
    out = np.zeros((S, nx, ny), bool)
    for di in range(3):
        for dj in range(3):
            out |= pad[:, di:di + nx, dj:dj + ny]
    return out


class Gatherer:
    """Features of samples (s, k, i, j): cell (i, j) of unrotated frame s, seen in rotation k."""

    def __init__(self, s, k, i, j):
        self.s, self.k, self.i, self.j = s, k, i, j

    def block(self, g, R, vector=False):
        """(2R+1)^2 neighbourhood values of grid stack g [S, nx, ny] (or (nx, ny), static) or a
        vector grid [S, nx, ny, 2] (then 2 columns per neighbour, rotated); outside = 0."""
        static = g.ndim == 2 or (vector and g.ndim == 3)
        gg = g[None] if static else g
        pw = [(0, 0), (R, R), (R, R)] + ([(0, 0)] if vector else [])
        gp = np.pad(gg, pw)
        s = np.zeros_like(self.s) if static else self.s
        cols = []
        for di in range(-R, R + 1):
            for dj in range(-R, R + 1):
                oi, oj = _rot_offset(self.k, di, dj)
                v = gp[s, self.i + R + oi, self.j + R + oj]
                if vector:
                    cols.extend(rotate_k(v, self.k).T)
                else:
                    cols.append(v)
        return np.stack(cols, 1).astype(np.float32)

    def vec(self, g):
        """Vector grid [S, nx, ny, 2] at the sample cells, rotated -> [m, 2]."""
        return rotate_k(g[self.s, self.i, self.j], self.k)

    def grad(self, g):
        """-grad p by central differences of g [S, nx, ny] in the rotated frame [m, 2] (dx = 1
        cell; outside the grid = 0)."""
        gp = np.pad(g, [(0, 0), (1, 1), (1, 1)])
        s, i, j = self.s, self.i + 1, self.j + 1
        gx = 0.5 * (gp[s, i + 1, j] - gp[s, i - 1, j])
        gy = 0.5 * (gp[s, i, j + 1] - gp[s, i, j - 1])
        return -rotate_k(np.stack([gx, gy], 1), self.k)


def rotate_k(v, k):
    """Vectors v [m, 2] turned counter-clockwise by k[m] quarter turns (per row)."""
    out = np.empty_like(v)
    for r in range(4):
        sel = k == r
        if sel.any():
            out[sel] = rotate_vectors(v[sel], r)
    return out


def _self_check(grids):
    """The index-mapped rotation equals np.rot90 of the grids (features.rotate_grid)."""
    p = grids["p_thesis"][:1]
    f = grids["force"][:1]
    nx, ny = p.shape[1:]
    for k in range(4):
        ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        ga = Gatherer(np.zeros(nx * ny, np.int64), np.full(nx * ny, k), ii.ravel(), jj.ravel())
        b = ga.block(p, 1)
        # a sample's own value sits at rotated position (a, b); check the whole grid is rot90
        rot = np.ascontiguousarray(rotate_grid(p[0], k))
        # rotated coordinates of original cell (i, j): inverse of new[a, b] = old[b, ny-1-a]
        a, bb = ii.ravel(), jj.ravel()
        for _ in range(k):
            a, bb = nx - 1 - bb, a
        np.testing.assert_allclose(b[:, 4], rot[a, bb], rtol=1e-6)
        np.testing.assert_allclose(b[:, 5], np.pad(rot, 1)[a + 1, bb + 2], rtol=1e-6)  # neighbour (0, +1)
        np.testing.assert_allclose(b[:, 7], np.pad(rot, 1)[a + 2, bb + 1], rtol=1e-6)  # neighbour (+1, 0)
        fr = rotate_vectors(rotate_grid(f[0], k), k)
        np.testing.assert_allclose(ga.vec(f), fr[a, bb], rtol=1e-12)


# ----------------------------------------------------------------------------- fitting


def rel_l1(f, fh):
    return float(np.abs(f - fh).sum() / max(np.abs(f).sum(), 1e-300))


def pearson(a, b):
    a, b = a.ravel().astype(np.float64), b.ravel().astype(np.float64)
    if a.std() == 0 or b.std() == 0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def linear_fit(X, Y, Xt):
    """Least squares with intercept (normal equations in float64 on standardised columns)."""
    mu = X.mean(0, dtype=np.float64)
    sd = X.std(0, dtype=np.float64)
    sd[sd == 0] = 1.0
    A = np.zeros((X.shape[1] + 1, X.shape[1] + 1))
    b = np.zeros((X.shape[1] + 1, Y.shape[1]))
    for a in range(0, len(X), 65536):
        Z = np.hstack([(X[a:a + 65536] - mu) / sd, np.ones((len(X[a:a + 65536]), 1))])
        A += Z.T @ Z
        b += Z.T @ Y[a:a + 65536]
    A += 1e-9 * np.trace(A) / len(A) * np.eye(len(A))
    w = np.linalg.solve(A, b)
    return np.vstack([np.hstack([(Xt[a:a + 65536] - mu) / sd, np.ones((len(Xt[a:a + 65536]), 1))]) @ w
                      for a in range(0, len(Xt), 65536)])


def train_net(X, Y, epochs, seed, batch=512, lr=2e-3):
    """Thesis network 3 x 20 tanh (Xavier), Adam, cost C0 = |y - y^|^2 / 2 (batch mean) on the
    given (normalised) arrays; the project's hand-written gradient (`cost_grad_`) + fused Adam.
    Returns the trained `nnsph.nn.model.MLP`."""
    import torch

    from nnsph.nn.model import MLP, cost_grad_, xavier_init_

    gen = torch.Generator().manual_seed(seed)
    net = MLP(X.shape[1])
    xavier_init_(net, gen)
    params = list(net.parameters())
    for q in params:
        q.grad = torch.zeros_like(q)
    grads = [q.grad for q in params]
    opt = torch.optim.Adam(params, lr=lr, fused=True)
    Xs = torch.from_numpy(np.ascontiguousarray(X, np.float32))
    Ys = torch.from_numpy(np.ascontiguousarray(Y, np.float32))
    n = len(Xs)
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for a in range(0, n, batch):
            idx = perm[a:a + batch]
            with torch.no_grad():
                cost_grad_(net, Xs[idx], Ys[idx], grads)
            opt.step()
    return net


def train_mlp(X, Y, Xt, epochs, seed, batch=512, lr=2e-3):
    """`train_net` on (X, Y), then its predictions for Xt (float64)."""
    import torch

    net = train_net(X, Y, epochs, seed, batch, lr)
    with torch.no_grad():
        return net(torch.from_numpy(np.ascontiguousarray(Xt, np.float32))).numpy().astype(np.float64)


def normalise(kind, blocks, X, Xt, Y, consts):
    """Apply normalisation `kind` to features (column groups `blocks`: list of (type, ncols))
    and targets; returns X, Xt (float32), Yn and back(Pn) mapping normalised test predictions
    to forces. Statistics come from the training set only."""
    X, Xt = X.astype(np.float64), Xt.astype(np.float64)
    groups, c = [], 0
    for t, w in blocks:
        groups.append((t, slice(c, c + w)))
        c += w
    psl = groups[0][1]  # the pressure block comes first
    scale_t = None
    if kind == "log":
        for A in (X, Xt):
            A[:, psl] = np.log1p(np.maximum(A[:, psl], 0.0) / consts["p_scale"])
        kind = "std"
    if kind == "local":
        # per-sample pressure scale s = RMS of the pressure block + rho0 g dx: forces of
        # pressure origin scale with s, so gravity x1 and x15 samples look alike
        def scale(A):
            return np.sqrt(np.mean(A[:, psl] ** 2, 1)) + consts["p_floor"]

        s_tr, scale_t = scale(X), scale(Xt)
        X[:, psl] /= s_tr[:, None]
        Xt[:, psl] /= scale_t[:, None]
        X = np.hstack([X, np.log(s_tr / consts["p_floor"])[:, None]])
        Xt = np.hstack([Xt, np.log(scale_t / consts["p_floor"])[:, None]])
        Y = Y / (s_tr[:, None] * consts["dx"])
        kind = "std"
    if kind == "std":
        mu, sd = X.mean(0), X.std(0)
        sd[sd == 0] = 1.0
        ym, ys = Y.mean(0), Y.std(0)
        if scale_t is None:
            def back(Pn):
                return Pn * ys + ym
        else:
            def back(Pn):
                return (Pn * ys + ym) * scale_t[:, None] * consts["dx"]
        return ((X - mu) / sd).astype(np.float32), ((Xt - mu) / sd).astype(np.float32), (Y - ym) / ys, back
    for t, sl in groups:
        if t == "flag" or t == "offset":
            continue
        if kind == "rgh" and t == "p":
            sc = consts["p_scale"]
        else:
            sc = np.abs(X[:, sl]).max() or 1.0
        X[:, sl] /= sc
        Xt[:, sl] /= sc
    fs = consts["f_scale"] if kind == "rgh" else (float(np.sqrt((Y**2).sum(1)).max()) or 1.0)
    return X.astype(np.float32), Xt.astype(np.float32), Y / fs, lambda Pn: Pn * fs


# ----------------------------------------------------------------------------- main


def run(frames=90, gravities=(1.0, 5.0, 15.0), epochs=6, split="time", max_train=200_000, max_test=150_000,
        seed=0, only=None, log=print):
    import torch

    numba.set_num_threads(1)
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    t_start = time.perf_counter()
    base = load_scene("resting_fluid")
    P = SPHParams.from_scene(base)
    p0 = base.stiffness()
    g0 = float(np.hypot(*base.physics.gravity))
    H = base.fluid_height()
    consts = {"p_scale": P.rho0 * g0 * H, "f_scale": P.m * g0, "p_floor": P.rho0 * g0 * P.dx, "dx": P.dx}

    lat = lattice_spread(P, p0)
    log(f"lattice done ({time.perf_counter() - t_start:.0f} s)")
    sims = simulate_all(gravities, frames)
    log(f"simulations done ({time.perf_counter() - t_start:.0f} s): "
        + ", ".join(f"x{s['gravity']:g} {s['seconds']:.1f} s" for s in sims))
    grids, mg, mf, pstats = build_grids(sims, P, p0)
    del sims
    _self_check(grids)
    log(f"grids done ({time.perf_counter() - t_start:.0f} s)")

    # samples: (frame s, rotation k, cell i, j)
    masks = {"common": _neigh3_any(grids["count"]), "thesis": _neigh3_any(grids["p_thesis"])}
    if split == "time":
        is_train = mf < int(0.7 * frames)
        is_test = mf >= int(math.ceil(0.75 * frames))
    else:
        is_train = mg != 5.0
        is_test = mg == 5.0
    sample_sets = {}
    for mname, mask in masks.items():
        s, i, j = np.nonzero(mask)
        s = np.repeat(s, 4)
        i = np.repeat(i, 4)
        j = np.repeat(j, 4)
        k = np.tile(np.arange(4), len(s) // 4)
        sets = {}
        for part, sel, cap, sd in (("train", is_train, max_train, seed + 1), ("test", is_test, max_test, seed + 2)):
            idx = np.flatnonzero(sel[s])
            total = len(idx)
            if len(idx) > cap:
                idx = np.sort(np.random.default_rng(sd).choice(idx, cap, replace=False))
            sets[part] = (Gatherer(s[idx], k[idx], i[idx], j[idx]), total)
        sample_sets[mname] = sets

    # oracle references (they know the gravity multiplier and direction, which the model does not)
    tr, _ = sample_sets["common"]["train"]
    te, _ = sample_sets["common"]["test"]
    Y, Yt = tr.vec(grids["force"]), te.vec(grids["force"])
    w_tr = grids["wsum"][tr.s, tr.i, tr.j]
    w_te = grids["wsum"][te.s, te.i, te.j]
    key_tr, key_te = mg[tr.s] * 4 + tr.k, mg[te.s] * 4 + te.k
    P_const, P_w = np.zeros_like(Yt), np.zeros_like(Yt)
    oracles = {}
    if np.isin(np.unique(key_te), key_tr).all():  # the test gravities were seen in training
        for key in np.unique(key_te):
            a, b = key_tr == key, key_te == key
            P_const[b] = Y[a].mean(0)
            P_w[b] = w_te[b, None] * (Y[a].sum(0) / w_tr[a].sum())
        for nm, pr in (("const per (gravity, rotation)", P_const), ("wsum x const per (gravity, rotation)", P_w)):
            o = {"rel_l1": rel_l1(Yt, pr)}
            for g in gravities:
                sel = mg[te.s] == g
                if sel.any():
                    o[f"x{g:g}"] = rel_l1(Yt[sel], pr[sel])
            oracles[nm] = o
        log("oracles: " + ", ".join(f"{k} {v['rel_l1']:.3f}" for k, v in oracles.items()))
    interior = {m: (sample_sets[m]["test"][0].block(grids["flags"], 2) == 1).all(1) for m in sample_sets}

    results = []
    for name, transfer, R, extras, norm, mname, note in VARIANTS:
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        tr, n_tr = sample_sets[mname]["train"]
        te, n_te = sample_sets[mname]["test"]
        feats = {}
        for part, ga in (("train", tr), ("test", te)):
            cols = [ga.block(grids[f"p_{transfer}"], R), ga.block(grids["flags"], R)]
            blocks = [("p", cols[0].shape[1]), ("flag", cols[1].shape[1])]
            for kind, r in extras:
                if kind == "offset":
                    cols.append(ga.block(grids["offset"], r, vector=True))
                elif kind == "rho":
                    cols.append(ga.block(grids[f"rho_{transfer}"], r))
                else:
                    cols.append(ga.block(grids[kind], r))
                blocks.append((kind, cols[-1].shape[1]))
            feats[part] = np.hstack(cols)
        Y = tr.vec(grids["force"])
        Yt = te.vec(grids["force"])
        Xn, Xtn, Yn, back = normalise(norm, blocks, feats["train"], feats["test"], Y, consts)
        pred_lin = back(linear_fit(Xn, Yn, Xtn))
        pred_mlp = back(train_mlp(Xn, Yn, Xtn, epochs, seed))
        seeds = {}
        if name in SEED_CHECK:
            seeds = {str(seed): rel_l1(Yt, pred_mlp)}
            for sd in (seed + 1, seed + 2):
                seeds[str(sd)] = rel_l1(Yt, back(train_mlp(Xn, Yn, Xtn, epochs, sd)))
        grad = te.grad(grids[f"p_{transfer}"])
        gte = mg[te.s]
        row = {"variant": name, "transfer": transfer, "neighbourhood": f"{2 * R + 1}x{2 * R + 1}",
               "extras": [f"{kd} {2 * r + 1}x{2 * r + 1}" for kd, r in extras], "normalisation": norm,
               "samples": mname, "note": note, "n_features": int(Xn.shape[1]),
               "n_train": int(len(Y)), "n_train_available": int(n_tr), "n_test": int(len(Yt)),
               "n_test_available": int(n_te),
               "rel_l1_zero": rel_l1(Yt, 0.0 * Yt), "rel_l1_linear": rel_l1(Yt, pred_lin),
               "rel_l1_mlp": rel_l1(Yt, pred_mlp), "corr_force_gradp": pearson(Yt, grad),
               "corr_force_gradp_interior": pearson(Yt[interior[mname]], grad[interior[mname]]),
               "n_test_interior": int(interior[mname].sum()), "mlp_seeds": seeds, "per_gravity": {}}
        for g in gravities:
            sel = gte == g
            if sel.any():
                row["per_gravity"][f"x{g:g}"] = {
                    "n_test": int(sel.sum()), "rel_l1_linear": rel_l1(Yt[sel], pred_lin[sel]),
                    "rel_l1_mlp": rel_l1(Yt[sel], pred_mlp[sel]), "corr_force_gradp": pearson(Yt[sel], grad[sel]),
                    "corr_force_gradp_interior": pearson(Yt[sel & interior[mname]], grad[sel & interior[mname]]),
                    "mean_abs_force": float(np.abs(Yt[sel]).mean())}
        row["rel_l1_mlp_mean_over_gravities"] = float(np.mean([q["rel_l1_mlp"] for q in row["per_gravity"].values()]))
        row["seconds"] = time.perf_counter() - t0
        results.append(row)
        log(f"  {name:34s} lin {row['rel_l1_linear']:.3f}  mlp {row['rel_l1_mlp']:.3f}  "
            f"corr {row['corr_force_gradp']:.3f}  ({row['seconds']:.0f} s)")

    return {
        "config": {"scene": "resting_fluid", "gravity_multipliers": list(gravities), "frames": frames, "fps": 30,
                   "rotations": [0, 90, 180, 270], "split": split,
                   "split_rule": ("time: frames < 0.7 F train, frames >= 0.75 F test, per simulation" if split == "time"
                                  else "gravity: x5 simulation held out, x1 and x15 train"),
                   "max_train": max_train, "max_test": max_test, "epochs": epochs, "batch": 512, "lr": 2e-3,
                   "mlp": "3 x 20 tanh, Xavier, fused Adam, no L2", "seed": seed, "p0": p0, "rho0": P.rho0, "m": P.m,
                   "gamma": P.gamma, "rho0_g_H": consts["p_scale"], "m_g": consts["f_scale"],
                   "rel_l1": "sum_s sum_k |f_sk - f^_sk| / sum_s sum_k |f_sk| over held-out samples",
                   "corr": "Pearson r of pooled force components vs pooled -grad p components (central differences)",
                   "interior": "test cells whose 5x5 neighbourhood has no solid cell"},
        "lattice": lat, "particle_pressure_vs_wcsph": pstats, "oracles": oracles, "variants": results,
        "seconds": time.perf_counter() - t_start,
    }


def markdown(r: dict) -> str:
    c = r["config"]
    gs = [f"x{g:g}" for g in c["gravity_multipliers"]]
    L = ["# Feature ablation (issue 7)", "",
         f"resting_fluid x gravity {{{', '.join(f'{g:g}' for g in c['gravity_multipliers'])}}}, {c['frames']} frames "
         f"at 30 fps each, rotations 0/90/180/270; split: {c['split_rule']}; train <= {c['max_train']}, "
         f"test <= {c['max_test']} samples; MLP {c['mlp']}, {c['epochs']} epochs, batch {c['batch']}, lr {c['lr']}.",
         f"rel. L1 = {c['rel_l1']} (zero prediction = 1); MLP mean(g) = mean of the per-gravity MLP values. "
         f"corr = {c['corr']}; interior: {c['interior']}.", "",
         "| variant | n_in | norm | zero | linear | MLP | " + " | ".join(f"MLP {g}" for g in gs)
         + f" | MLP mean(g) | lin {gs[0]} | corr | corr {gs[0]} | corr interior |",
         "|---|---:|---|---:|---:|---:|" + "---:|" * len(gs) + "---:|---:|---:|---:|---:|"]
    for v in r["variants"]:
        pg = v["per_gravity"]
        g1 = pg.get(gs[0])
        cells = [v["variant"], str(v["n_features"]), v["normalisation"], f"{v['rel_l1_zero']:.3f}",
                 f"{v['rel_l1_linear']:.3f}", f"{v['rel_l1_mlp']:.3f}",
                 *[f"{pg[g]['rel_l1_mlp']:.3f}" if g in pg else "-" for g in gs],
                 f"{v['rel_l1_mlp_mean_over_gravities']:.3f}",
                 f"{g1['rel_l1_linear']:.3f}" if g1 else "-", f"{v['corr_force_gradp']:.3f}",
                 f"{g1['corr_force_gradp']:.3f}" if g1 else "-", f"{v['corr_force_gradp_interior']:.3f}"]
        L.append("| " + " | ".join(cells) + " |")
    for v in r["variants"]:
        if v["mlp_seeds"]:
            L.append(f"\nMLP seed check, {v['variant']}: " + ", ".join(f"seed {k} {x:.3f}" for k, x in v["mlp_seeds"].items()))
    L += ["", "Oracle references (know the gravity multiplier and direction; rel. L1 on the common test cells): "
          + ("none (no training data at the test gravity)" if not r["oracles"] else "")
          + "; ".join(f"{k}: {v['rel_l1']:.3f} (" + ", ".join(f"{g} {v[g]:.3f}" for g in gs if g in v) + ")"
                      for k, v in r["oracles"].items())]
    lat = r["lattice"]
    L += ["", f"Perfect lattice (one particle per cell), {lat['offsets_per_axis']}^2 offsets to the cells, "
          f"interior; densities / rest density; spurious pseudo pressure p0 ((rho/rho0)^7 - 1), p0 = "
          f"{c['p0'] / 1e6:.3f} MPa (hydrostatic range rho0 g H = {c['rho0_g_H'] / 1e3:.1f} kPa at gravity x1):", "",
          "| transfer | grid density min | max | particle density min | max | pseudo p min kPa | max kPa | spread kPa |",
          "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, s in lat["cases"].items():
        L.append(f"| {name} | {s['grid_density_min']:.5f} | {s['grid_density_max']:.5f} | "
                 f"{s['particle_density_min']:.5f} | {s['particle_density_max']:.5f} | "
                 f"{s['pseudo_pressure_min_kPa']:.1f} | {s['pseudo_pressure_max_kPa']:.1f} | "
                 f"{s['pseudo_pressure_spread_kPa']:.1f} |")
    fig = lat["figure_6_1_isolated_square_m1"]
    L += ["", "Thesis Figure 6.1, isolated 4-particle square (m0 = 1), particle density centred / shifted: "
          + ", ".join(f"{k} {fig[f'{k}_centred']:.4f} / {fig[f'{k}_shifted']:.4f}" for k in ("kernel", "bspline2", "bspline3")),
          "", "Per-particle pseudo pressure vs WCSPH pressure (every 3rd frame):", "",
          "| transfer | " + " | ".join(f"RMS kPa {g} | bias kPa {g} | corr {g}" for g in gs) + " |",
          "|---|" + "---:|---:|---:|" * len(gs)]
    for t, s in r["particle_pressure_vs_wcsph"].items():
        cells = []
        for g in gs:
            q = s.get("g" + g[1:])
            cells.append(f"{q['rms_error_kPa']:.1f} | {q['bias_kPa']:.1f} | {q['corr']:.3f}" if q else "- | - | -")
        L.append(f"| {t} | " + " | ".join(cells) + " |")
    L += ["", f"Total {r['seconds']:.0f} s."]
    return "\n".join(L) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--gravities", type=float, nargs="+", default=[1.0, 5.0, 15.0])
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--split", choices=("time", "gravity"), default="time")
    ap.add_argument("--max-train", type=int, default=200_000)
    ap.add_argument("--max-test", type=int, default=150_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", help="run only these variants (names as in the table)")
    ap.add_argument("--out", default="validation/results")
    ap.add_argument("--tag", default="", help="suffix of the output file names")
    a = ap.parse_args()
    r = run(a.frames, tuple(a.gravities), a.epochs, a.split, a.max_train, a.max_test, a.seed, a.only)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    md = markdown(r)
    _atomic_write(out / f"feature_ablation{a.tag}.json", json.dumps(r, indent=1))
    _atomic_write(out / f"feature_ablation{a.tag}.md", md)
    print(md)


if __name__ == "__main__":
    main()
