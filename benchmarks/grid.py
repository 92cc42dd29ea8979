"""Timings of the grid operations (thesis Table 6.1: density grid 0.56 ms, pseudo-pressure
grid 1.01 ms for the dam break, ~700 particles on 64x64 cells).

Scenes: a block of n particles on a jittered lattice of one particle per cell (rest density)
in the lower-left corner of a square domain with 1-cell walls. Prints the best time per call
in ms (the minimum is the robust statistic on a shared machine). Run:
.venv/bin/python benchmarks/grid.py   (NUMBA_NUM_THREADS=1 for one thread)
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np

from nnsph.grid.features import (
    GridWorkspace,
    active_cells,
    cell_features,
    cell_features_at,
    flag_grid,
    pseudo_pressure,
)
from nnsph.grid.transfer import (
    build_cell_list,
    grid_to_particles,
    particles_to_grid,
    splat_gather,
    splat_scatter,
    splat_weighted,
    splat_weights,
)

CASES = [(500, 40), (700, 64), (20_000, 256), (100_000, 580)]  # (particles, cells per side)
RHO0, P0, GAMMA = 1000.0, 1000.0, 7.0


def best_ms(fn, budget_s=0.3):
    """Best wall time of fn() in ms, after one warm-up call."""
    fn()
    times = []
    start = time.perf_counter()
    while len(times) < 5 or (time.perf_counter() - start < budget_s and len(times) < 2000):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times)


def scene(n, L, rng):
    side = math.ceil(math.sqrt(n))
    i, j = np.divmod(np.arange(n), side)
    x = np.stack([i, j], axis=-1) + 1.5 + rng.uniform(-0.1, 0.1, (n, 2))  # dx = 1
    solid = np.zeros((L, L), dtype=bool)
    solid[0, :] = solid[-1, :] = solid[:, 0] = solid[:, -1] = True
    return x, solid


def run_case(n, L, rng):
    x, solid = scene(n, L, rng)
    dx = h = 1.0
    m0 = RHO0 * dx * dx
    q = np.full(n, m0)
    f = rng.normal(size=(n, 2))
    g = np.empty((L, L))
    fg = np.empty((L, L, 2))
    scratch = np.empty((numba.get_num_threads(), 2 * L * L))
    cell_start = np.empty(L * L + 1, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    rho = np.empty(n)
    p = np.empty(n)
    fp = np.empty((n, 2))
    feats = np.empty((L * L, 18), dtype=np.float32)
    idx = np.empty(L * L, dtype=np.int64)
    flags = flag_grid(solid)
    ws_g = GridWorkspace((L, L), dx, method="gather", n=n)
    ws_s = GridWorkspace((L, L), dx, method="scatter", n=n)

    build_cell_list(x, dx, L, L, cell_start, order)
    splat_scatter(x, q, dx, h, g, scratch)
    grid_to_particles(g, dx, x, rho)
    pseudo_pressure(rho, RHO0, P0, GAMMA, p)
    pg = ws_g.pseudo_pressure_grid(x, m0, RHO0, P0, GAMMA).copy()
    act = active_cells(pg, idx).copy()

    rows = {
        "cell list (counting sort)": lambda: build_cell_list(x, dx, L, L, cell_start, order),
        "density: splat_gather": lambda: splat_gather(x, q, dx, h, cell_start, order, g),
        "density: splat_scatter": lambda: splat_scatter(x, q, dx, h, g, scratch),
        "kernel weights (splat_weights)": lambda: splat_weights(x, dx, h, L, L, ws_s._corner[:n], ws_s._wts[:n]),
        "splat from weights (splat_weighted)": lambda: splat_weighted(ws_s._corner[:n], ws_s._wts[:n], q, g,
                                                                       ws_s.scratch),
        "density grid (ws, gather incl. list)": lambda: ws_g.density(x, m0),
        "density grid (ws, scatter)": lambda: ws_s.density(x, m0),
        "grid -> particles, scalar": lambda: grid_to_particles(g, dx, x, rho),
        "pseudo pressure (EOS)": lambda: pseudo_pressure(rho, RHO0, P0, GAMMA, p),
        "pseudo-pressure grid (ws, gather)": lambda: ws_g.pseudo_pressure_grid(x, m0, RHO0, P0, GAMMA),
        "pseudo-pressure grid (ws, scatter)": lambda: ws_s.pseudo_pressure_grid(x, m0, RHO0, P0, GAMMA),
        "forces particles -> grid": lambda: particles_to_grid(x, f, dx, fg, scratch),
        "forces grid -> particles": lambda: grid_to_particles(fg, dx, x, fp),
        "active cells": lambda: active_cells(pg, idx),
        "features, all cells": lambda: cell_features(pg, flags, feats),
        "features, active cells": lambda: cell_features_at(pg, flags, act, feats[: len(act)]),
    }
    return {name: best_ms(fn) for name, fn in rows.items()}, len(act)


def main():
    rng = np.random.default_rng(0)
    results = [run_case(n, L, rng) for n, L in CASES]
    print(f"numba threads: {numba.get_num_threads()}; best time per call in ms")
    header = "".join(f"{f'n={n} {L}x{L}':>17}" for n, L in CASES)
    print(f"{'operation':<40}{header}")
    for name in results[0][0]:
        print(f"{name:<40}" + "".join(f"{r[name]:>17.4f}" for r, _ in results))
    print(f"{'(active cells)':<40}" + "".join(f"{a:>17d}" for _, a in results))


if __name__ == "__main__":
    main()
