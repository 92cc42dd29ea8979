"""Input features of the neural model (thesis 4.1.2-4.1.4, 4.3.1, 5.2, 5.3).

Pipeline per step: density grid (splat of m0) -> bilinear density at the particles ->
pseudo pressure p_j = max(0, p0 ((rho_j / rho0)^gamma - 1)) -> pressure grid (splat of
p_j V0, V0 = dx^2; see `transfer`) -> 18 features per cell: the 3x3 neighbourhood of the
pressure grid, then the 3x3 neighbourhood of the flag grid (1 fluid/air, 0 obstacle), in
the order of `FEATURE_ORDER`. Neighbours outside the grid count as solid (p = 0, flag = 0).
Training may use the actual WCSPH pressures instead (thesis 5.3): same splat.

Rotations (augmentation, thesis 5.2): one quarter turn is counter-clockwise by 90 degrees;
for an (nx, ny) [i, j] grid this is np.rot90(g, 1, axes=(0, 1)) (new[a, b] = old[b, ny-1-a],
shape (ny, nx)); positions map as (x, y) -> (Ly - y, x) in a domain (Lx, Ly) -> (Ly, Lx),
i.e. a rotation about the domain centre when it is square; vectors as (fx, fy) -> (-fy, fx).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from nnsph.grid.transfer import (
    _add_window,
    _bilinear,
    build_cell_list,
    grid_to_particles,
    particles_to_grid,
    splat_gather,
    splat_weighted,
    sum_private,
    splat_weights,
    window_size,
)

# Feature k < 9 is pressure[i+di, j+dj], k >= 9 flag[i+di, j+dj], with k % 9 = 3 (di + 1) + (dj + 1); di along x.
FEATURE_ORDER = [f"{name}[{di:+d},{dj:+d}]" for name in ("pressure", "flag") for di in (-1, 0, 1) for dj in (-1, 0, 1)]
N_FEATURES = len(FEATURE_ORDER)


@njit(parallel=True, fastmath=True, cache=True)
def pseudo_pressure(rho, rho0, p0, gamma, out):
    """Equation of state at the particles (thesis 4.1.2), clamped at 0: rho [n] -> out [n]."""
    ig = int(gamma)
    integral = ig == gamma  # r ** int multiplies, r ** float calls pow (6x slower)
    for p in prange(rho.shape[0]):
        r = rho[p] / rho0
        out[p] = max(p0 * ((r**ig if integral else r**gamma) - 1.0), 0.0)


@njit(parallel=True, fastmath=True, cache=True)
def pseudo_pressure_splat(rho_grid, dx, x, corner, wts, rho0, p0, gamma, V0, rho_out, p_out, out, scratch):
    """Second half of the pseudo-pressure grid (thesis 4.1.2) in one pass over the particles:
    bilinear density rho_out [n] from rho_grid (nx, ny), clamped equation of state p_out [n]
    (as `pseudo_pressure`), and the splat out (nx, ny) of p_j V0 with the kernel weights
    corner, wts of `splat_weights` for x [n, 2]; scratch [nchunks, >= nx * ny]."""
    nx, ny = out.shape
    m = nx * ny
    n = x.shape[0]
    k = int(math.sqrt(wts.shape[1]) + 0.5)
    ig = int(gamma)
    integral = ig == gamma
    nchunks = scratch.shape[0]
    out_flat = out.reshape(m)
    for t in prange(nchunks):
        buf = scratch[t] if nchunks > 1 else out_flat
        for c in range(m):
            buf[c] = 0.0
        for p in range(t * n // nchunks, (t + 1) * n // nchunks):
            i0, j0, fx, fy = _bilinear(x[p, 0], x[p, 1], dx, nx, ny)
            rho = (1.0 - fx) * ((1.0 - fy) * rho_grid[i0, j0] + fy * rho_grid[i0, j0 + 1]) + fx * (
                (1.0 - fy) * rho_grid[i0 + 1, j0] + fy * rho_grid[i0 + 1, j0 + 1])
            rho_out[p] = rho
            r = rho / rho0
            pp = max(p0 * ((r**ig if integral else r**gamma) - 1.0), 0.0)
            p_out[p] = pp
            if pp != 0.0:
                _add_window(buf, nx, ny, corner[p, 0], corner[p, 1], k, wts, p, pp * V0)
    if nchunks > 1:
        sum_private(scratch, out_flat)


def flag_grid(solid: np.ndarray) -> np.ndarray:
    """Flag grid (thesis 4.1.3): 0.0 for obstacle/wall cells (solid True), 1.0 otherwise; (nx, ny) float64."""
    return np.where(solid, 0.0, 1.0)


@njit(inline="always", fastmath=True, cache=True)
def _fill_features(p_grid, flags, i, j, out, r):
    """Row r of out = the 18 features of cell (i, j), in FEATURE_ORDER."""
    nx, ny = p_grid.shape
    k = 0
    for a in range(i - 1, i + 2):
        for b in range(j - 1, j + 2):
            if 0 <= a < nx and 0 <= b < ny:
                out[r, k] = p_grid[a, b]
                out[r, 9 + k] = flags[a, b]
            else:  # outside the grid: solid
                out[r, k] = 0.0
                out[r, 9 + k] = 0.0
            k += 1


@njit(parallel=True, fastmath=True, cache=True)
def cell_features(p_grid, flags, out):
    """Feature vectors of all cells (thesis 4.1): p_grid, flags (nx, ny) -> out [nx * ny, 18]."""
    nx, ny = p_grid.shape
    for i in prange(nx):
        for j in range(ny):
            _fill_features(p_grid, flags, i, j, out, i * ny + j)


@njit(parallel=True, fastmath=True, cache=True)
def cell_features_at(p_grid, flags, cells, out):
    """Feature vectors of the flat cells `cells` [m] (c = i * ny + j) -> out [m, 18]."""
    ny = p_grid.shape[1]
    for r in prange(cells.shape[0]):
        i = cells[r] // ny
        _fill_features(p_grid, flags, i, cells[r] - i * ny, out, r)


@njit(parallel=True, fastmath=True, cache=True)
def active_cells(p_grid, cells=None):
    """Flat indices (ascending) of the cells whose nine neighbourhood pressures are not all
    zero (thesis 4.3.1 drops the others). cells: optional int64 buffer [>= nx * ny]; returns
    a view cells[:m]."""
    nx, ny = p_grid.shape
    if cells is None:
        cells = np.empty(nx * ny, dtype=np.int64)
    for i in prange(nx):  # mark: cells[c] = 1 if active
        for j in range(ny):
            hit = False
            for a in range(max(i - 1, 0), min(i + 2, nx)):
                for b in range(max(j - 1, 0), min(j + 2, ny)):
                    hit |= p_grid[a, b] != 0.0
            cells[i * ny + j] = hit
    m = 0
    for c in range(nx * ny):  # compact in place (m <= c)
        if cells[c] != 0:
            cells[m] = c
            m += 1
    return cells[:m]


def rotate_grid(g: np.ndarray, k: int) -> np.ndarray:
    """Grid (nx, ny[, ...]) turned counter-clockwise by k * 90 degrees: np.rot90(g, k, axes=(0, 1)),
    a view. For a vector grid also turn the components: rotate_vectors(rotate_grid(g, k), k)."""
    return np.rot90(g, k, axes=(0, 1))


def rotate_vectors(f: np.ndarray, k: int) -> np.ndarray:
    """Vectors f [..., 2] turned counter-clockwise by k * 90 degrees (new array)."""
    fx, fy = f[..., 0], f[..., 1]
    return np.stack([(fx, -fy, -fx, fy)[k % 4], (fy, fx, -fy, -fx)[k % 4]], axis=-1)


def rotate_points(x: np.ndarray, k: int, domain_size: tuple[float, float]) -> np.ndarray:
    """Positions x [n, 2] in the domain [0, Lx] x [0, Ly] (domain_size = (Lx, Ly) [length]) turned
    counter-clockwise by k * 90 degrees and put back at the origin: one turn maps (x, y) -> (Ly - y, x)
    into the domain (Ly, Lx). Consistent with `rotate_grid` on grids of that domain."""
    lx, ly = domain_size
    px, py = x[..., 0], x[..., 1]
    return np.stack([(px, ly - py, lx - px, py)[k % 4], (py, px, ly - py, lx - px)[k % 4]], axis=-1)


class GridWorkspace:
    """Preallocated buffers for the grid quantities of one scene; methods allocate nothing
    (per-particle buffers only grow when n grows) and return views of the buffers.

    shape (nx, ny) cells; cell_size dx and h [length] (h defaults to dx); method "scatter"
    (distribution with private grids, the faster on CPU; the kernel weights of a step's
    positions are evaluated once, by `density` or `_bin`, and reused by the pressure splat) or
    "gather" (cell list + gathering);
    n particles to reserve buffers for; feature_dtype of the feature matrix.
    """

    def __init__(self, shape, cell_size, h=None, method="scatter", n=0, feature_dtype=np.float32):
        if method not in ("gather", "scatter"):
            raise ValueError(f"method must be 'gather' or 'scatter', not {method!r}")
        self.nx, self.ny = shape
        self.dx = float(cell_size)
        self.h = self.dx if h is None else float(h)
        self.V0 = self.dx * self.dx  # particle volume of the pressure splat
        self.method = method
        m = self.nx * self.ny
        self.rho_grid = np.zeros(shape)  # density grid (thesis 4.1.1)
        self.p_grid = np.zeros(shape)  # pseudo or actual pressure grid (4.1.2, 5.3)
        self.f_grid = np.zeros((*shape, 2))  # pressure forces on the grid (4.1.4)
        self.features = np.zeros((m, N_FEATURES), dtype=feature_dtype)
        self.cells = np.empty(m, dtype=np.int64)
        self.cell_start = np.empty(m + 1, dtype=np.int64)
        self._scratch = np.empty((numba.config.NUMBA_NUM_THREADS, 2 * m))  # rows: one per thread
        self.K = window_size(self.h, self.dx)  # splat window, cells per axis
        self.order = np.empty(0, dtype=np.int64)  # cell list permutation [n]
        self.n = 0
        self._reserve(n)

    def _reserve(self, n):
        """Set the particle count, growing the per-particle buffers if needed."""
        if n > self.order.shape[0]:
            self.order = np.empty(n, dtype=np.int64)
            self._rho = np.empty(n)
            self._p = np.empty(n)
            self._q = np.empty(n)
            self._f = np.empty((n, 2))
            self._corner = np.empty((n, 2), dtype=np.int64)  # splat windows (scatter)
            self._wts = np.empty((n, self.K * self.K))
        self.n = n

    def splat_buffers(self, n: int):
        """(corner [n, 2], weights [n, K*K], q [n], scratch) for n particles: the scatter-splat
        buffers, for a caller that fuses the splats into its own compiled step."""
        self._reserve(n)
        return self._corner[:n], self._wts[:n], self._q[:n], self._scratch

    @property
    def scratch(self):
        """Private-grid scratch, one row per thread of the current Numba thread count."""
        return self._scratch[: numba.get_num_threads()]

    @property
    def rho(self):
        """Bilinear grid density at the particles [n] (after `pseudo_pressure_grid`)."""
        return self._rho[: self.n]

    @property
    def p(self):
        """Pseudo pressure at the particles [n] (after `pseudo_pressure_grid`)."""
        return self._p[: self.n]

    def _splat(self, x, q, out):
        """out = sum_j q_j W(|x_c - x_j|); `_bin(x)` must be current (cell list or weights)."""
        if self.method == "gather":
            splat_gather(x, q, self.dx, self.h, self.cell_start, self.order[: self.n], out)
        else:
            splat_weighted(self._corner[: self.n], self._wts[: self.n], q, out, self.scratch)

    def _bin(self, x):
        """Per-position splat data: the cell list (gather) or the kernel weights (scatter)."""
        self._reserve(x.shape[0])
        if self.method == "gather":
            build_cell_list(x, self.dx, self.nx, self.ny, self.cell_start, self.order[: self.n])
        else:
            splat_weights(x, self.dx, self.h, self.nx, self.ny, self._corner[: self.n], self._wts[: self.n])

    def density(self, x, m0):
        """Density grid rho_c = sum_j m0 W(|x_c - x_j|) (thesis 4.1.1): x [n, 2] -> (nx, ny)."""
        self._bin(x)
        q = self._q[: self.n]
        q.fill(m0)
        self._splat(x, q, self.rho_grid)
        return self.rho_grid

    def pseudo_pressure_grid(self, x, m0, rho0, p0, gamma):
        """Pseudo-pressure grid (thesis 4.1.2): density grid, bilinear density at the particles
        (`rho`), clamped equation of state (`p`), splat of p_j V0. x [n, 2] -> (nx, ny)."""
        self.density(x, m0)
        return self.pressure_from_density(x, rho0, p0, gamma, self.rho, self.p)

    def pressure_from_density(self, x, rho0, p0, gamma, rho_out, p_out):
        """The rest of `pseudo_pressure_grid` after `density(x, m0)`: the bilinear density rho_out
        and pseudo pressure p_out [n] at x [n, 2] (any buffers) and the pseudo-pressure grid."""
        if self.method == "scatter":
            pseudo_pressure_splat(self.rho_grid, self.dx, x, self._corner[: self.n], self._wts[: self.n], rho0, p0,
                                  gamma, self.V0, rho_out, p_out, self.p_grid, self.scratch)
            return self.p_grid
        grid_to_particles(self.rho_grid, self.dx, x, rho_out)
        pseudo_pressure(rho_out, rho0, p0, gamma, p_out)
        np.multiply(p_out, self.V0, out=self._q[: self.n])
        self._splat(x, self._q[: self.n], self.p_grid)  # x unchanged: cell list still valid
        return self.p_grid

    def pressure_grid(self, x, p, binned=False):
        """Pressure grid: splat of per-particle pressures p [n] times V0 (thesis 5.3 with actual
        pressures). binned: x is the position array of the last `density` call, so its splat data
        are reused."""
        if not binned or x.shape[0] != self.n:
            self._bin(x)
        np.multiply(p, self.V0, out=self._q[: self.n])
        self._splat(x, self._q[: self.n], self.p_grid)
        return self.p_grid

    def forces_to_grid(self, x, f):
        """Ground truth (thesis 4.1.4): forces f [n, 2] -> (nx, ny, 2) by reverse bilinear weights."""
        particles_to_grid(x, f, self.dx, self.f_grid, self.scratch)
        return self.f_grid

    def forces_to_particles(self, f_grid, x):
        """Cell forces f_grid (nx, ny, 2) bilinearly interpolated to x [n, 2] -> [n, 2] (thesis 4.4)."""
        self._reserve(x.shape[0])
        out = self._f[: self.n]
        grid_to_particles(f_grid, self.dx, x, out)
        return out

    def active_cells(self, p_grid):
        """Flat indices of the cells with a nonzero pressure in their 3x3 neighbourhood [m]."""
        return active_cells(p_grid, self.cells)

    def cell_features(self, p_grid, flags, cells=None):
        """Feature matrix [nx * ny, 18], or [len(cells), 18] for the flat cells `cells`."""
        if cells is None:
            cell_features(p_grid, flags, self.features)
            return self.features
        out = self.features[: cells.shape[0]]
        cell_features_at(p_grid, flags, cells, out)
        return out
