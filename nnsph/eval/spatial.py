"""Spatial search for the metrics (Numba): SPH density summation and nearest-neighbour distances.

Points are sorted into square cells; a query scans the cells around it. Non-finite points are
left out of every search, and absurd outliers cannot overflow the cell keys.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from nnsph.sph.kernel import SUPPORT, W

_MAX_CELL = 1 << 30  # cell coordinates are clipped here so absurd outliers cannot overflow the keys
_RINGS = 16  # nearest-neighbour ring search gives up (and scans everything) beyond this many cells


@njit(cache=True)
def _bin(x, cs):
    """Sort finite points into square cells of edge cs.

    Returns (ox, oy, keys, order): the grid origin, the sorted cell keys cx * 2^31 + cy and the
    point indices in that order. Non-finite points get key -1, so no neighbour search finds them.
    """
    n = x.shape[0]
    ox, oy = np.inf, np.inf
    for i in range(n):
        if np.isfinite(x[i, 0]) and np.isfinite(x[i, 1]):
            ox = min(ox, x[i, 0])
            oy = min(oy, x[i, 1])
    keys = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        if np.isfinite(x[i, 0]) and np.isfinite(x[i, 1]):
            cx = min(int((x[i, 0] - ox) / cs), _MAX_CELL)
            cy = min(int((x[i, 1] - oy) / cs), _MAX_CELL)
            keys[i] = (cx << 31) + cy
    order = np.argsort(keys, kind="mergesort")
    return ox, oy, keys[order], order


@njit(inline="always")
def _lower_bound(keys, k):
    """First index with keys[index] >= k (binary search; NumPy's searchsorted is slow per scalar)."""
    lo, hi = 0, keys.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < k:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(inline="always")
def _column_range(keys, cx, cy0, cy1):
    """Slice [lo, hi) of the sorted keys in cells (cx, cy0..cy1): one contiguous run of keys."""
    if cx < 0 or cx > _MAX_CELL or cy1 < 0 or cy0 > _MAX_CELL:
        return 0, 0
    cy0, cy1 = max(cy0, 0), min(cy1, _MAX_CELL)
    return _lower_bound(keys, (cx << 31) + cy0), _lower_bound(keys, (cx << 31) + cy1 + 1)


@njit(parallel=True, fastmath=True, cache=True)
def _density(x, m, h):
    cs = SUPPORT * h
    ox, oy, keys, order = _bin(x, cs)
    n = x.shape[0]
    rho = np.full(n, np.nan)
    for i in prange(n):
        if not (np.isfinite(x[i, 0]) and np.isfinite(x[i, 1])):
            continue
        cx = min(int((x[i, 0] - ox) / cs), _MAX_CELL)
        cy = min(int((x[i, 1] - oy) / cs), _MAX_CELL)
        s = 0.0
        for ix in range(cx - 1, cx + 2):
            lo, hi = _column_range(keys, ix, cy - 1, cy + 1)
            for k in range(lo, hi):
                j = order[k]
                dx = x[i, 0] - x[j, 0]
                dy = x[i, 1] - x[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < cs * cs:
                    s += m[j] * W(math.sqrt(r2), h)
        rho[i] = s
    return rho


@njit(inline="always")
def _scan(keys, order, p, qx, qy, cx, cy0, cy1, best, skip):
    """min(best, distance from (qx, qy) to the points of p in cells (cx, cy0..cy1)), point `skip` left out."""
    lo, hi = _column_range(keys, cx, cy0, cy1)
    for k in range(lo, hi):
        j = order[k]
        if j == skip:
            continue
        dx = qx - p[j, 0]
        dy = qy - p[j, 1]
        best = min(best, math.sqrt(dx * dx + dy * dy))
    return best


@njit(parallel=True, fastmath=True, cache=True)
def _nearest(q, p, cs, same):
    """Distance from each query point q[i] to its nearest point of p, by a ring search in cells.

    same: q is p, and a point's own index is left out (its nearest other point).
    """
    ox, oy, keys, order = _bin(p, cs)
    out = np.full(q.shape[0], np.nan)
    for i in prange(q.shape[0]):
        qx, qy = q[i, 0], q[i, 1]
        if not (np.isfinite(qx) and np.isfinite(qy)):
            continue
        skip = i if same else -1
        fx, fy = (qx - ox) / cs, (qy - oy) / cs
        best = np.inf
        done = False
        if abs(fx) < _MAX_CELL and abs(fy) < _MAX_CELL:
            cx, cy = int(math.floor(fx)), int(math.floor(fy))
            for ring in range(_RINGS + 1):
                for ix in range(cx - ring, cx + ring + 1):
                    # Whole columns at the ring's left and right ends, only the top and bottom cells between.
                    if ix == cx - ring or ix == cx + ring:
                        best = _scan(keys, order, p, qx, qy, ix, cy - ring, cy + ring, best, skip)
                    else:
                        best = _scan(keys, order, p, qx, qy, ix, cy - ring, cy - ring, best, skip)
                        best = _scan(keys, order, p, qx, qy, ix, cy + ring, cy + ring, best, skip)
                # Points in unvisited cells are at least ring * cs away.
                if best <= ring * cs:
                    done = True
                    break
        if not done:  # far outlier or sparse neighbourhood: scan all points
            for j in range(p.shape[0]):
                if j == skip:
                    continue
                dx = qx - p[j, 0]
                dy = qy - p[j, 1]
                best = min(best, math.sqrt(dx * dx + dy * dy))
        out[i] = best
    return out


def masses(mass: float | np.ndarray, n: int) -> np.ndarray:
    """Particle masses [n] from a scalar or an [n] array (contiguous float64)."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(mass, dtype=np.float64), (n,)))


def sph_density(x: np.ndarray, mass: float | np.ndarray, h: float) -> np.ndarray:
    """SPH density summation rho_i = sum_j m_j W(|x_i - x_j|, h) [mass / length^2].

    x [N, 2] all particles (boundary included), mass scalar or [N]; NaN for non-finite x_i.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    return _density(x, masses(mass, len(x)), float(h))


def nearest_distance(q: np.ndarray, p: np.ndarray, cell_size: float) -> np.ndarray:
    """[Nq] distance [length] from each point of q [Nq, 2] to its nearest point of p [Np, 2].

    NaN for non-finite query points; `cell_size` is only the search's binning cell (about the
    point spacing).
    """
    q = np.ascontiguousarray(q, dtype=np.float64)
    p = np.ascontiguousarray(p, dtype=np.float64)
    return _nearest(q, p, float(cell_size), False)


def neighbour_distance(x: np.ndarray, cell_size: float) -> np.ndarray:
    """[N] distance [length] from each point of x [N, 2] to its nearest other point of x.

    inf for a lone point, NaN for a non-finite one.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    return _nearest(x, x, float(cell_size), True)
