"""Uniform-grid cell list for fixed-radius neighbour search (support radius 2h).

The fluid arrays are kept sorted by cell (counting sort each step, cells numbered row by
row), so a particle's neighbours lie in the 5 x 5 cells of edge h around it, and each of the
5 rows is one contiguous index range. No neighbour lists are stored: the density and force
kernels walk those 5 ranges directly (5 loops, ~25 candidates per particle at rest density).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange


@dataclass(frozen=True)
class CellGrid:
    """Geometry of the search grid: `ncx` x `ncy` cells of edge `size` covering the domain."""

    ncx: int
    ncy: int
    size: float

    @staticmethod
    def for_domain(width: float, height: float, h: float) -> "CellGrid":
        """Cells of edge h (half the kernel support) covering [0, width] x [0, height]."""
        return CellGrid(int(np.ceil(width / h)), int(np.ceil(height / h)), h)

    @property
    def n_cells(self) -> int:
        return self.ncx * self.ncy


@njit(inline="always", cache=True)
def cell_index(px, py, inv, ncx, ncy):
    """Flat cell index of a point, clamped to the grid (escapees are caught by the step checks)."""
    cx = int(px * inv)
    cy = int(py * inv)
    cx = min(max(cx, 0), ncx - 1)
    cy = min(max(cy, 0), ncy - 1)
    return cy * ncx + cx


@njit(cache=True)
def sort_by_cell(x, inv, ncx, ncy, cell_of, cell_start, order):
    """Counting sort of points x[n, 2] into cells (serial).

    Writes cell_of[n] (cell of each point), cell_start[n_cells + 1] (points of cell c are
    order[cell_start[c]:cell_start[c + 1]]) and order[n] (a stable permutation).
    """
    n = x.shape[0]
    m = ncx * ncy
    cell_start[:] = 0
    for i in range(n):
        c = cell_index(x[i, 0], x[i, 1], inv, ncx, ncy)
        cell_of[i] = c
        cell_start[c + 1] += 1
    for c in range(m):
        cell_start[c + 1] += cell_start[c]
    for i in range(n):  # cell_start[c] is the cursor of cell c ...
        c = cell_of[i]
        order[cell_start[c]] = i
        cell_start[c] += 1  # ... and ends as the start of cell c + 1
    for c in range(m, 0, -1):
        cell_start[c] = cell_start[c - 1]
    cell_start[0] = 0


@njit(parallel=True, cache=True)
def gather_rows(src, order, dst):
    """dst[k] = src[order[k]] for 2D arrays [n, d]."""
    for k in prange(order.shape[0]):
        for d in range(src.shape[1]):
            dst[k, d] = src[order[k], d]


@njit(parallel=True, cache=True)
def gather_int(src, order, dst):
    """dst[k] = src[order[k]] for 1D integer arrays."""
    for k in prange(order.shape[0]):
        dst[k] = src[order[k]]


@njit(parallel=True, fastmath=True, cache=True)
def count_neighbours(x, cell_start, inv, ncx, ncy, radius, out):
    """Number of points within `radius` <= 2 cells (self included) of each point, sorted by cell."""
    r2 = radius * radius
    for i in prange(x.shape[0]):
        cx = min(max(int(x[i, 0] * inv), 0), ncx - 1)
        cy = min(max(int(x[i, 1] * inv), 0), ncy - 1)
        k = 0
        x0 = max(cx - 2, 0)
        x1 = min(cx + 2, ncx - 1) + 1
        for gy in range(max(cy - 2, 0), min(cy + 3, ncy)):
            row = gy * ncx
            for j in range(cell_start[row + x0], cell_start[row + x1]):
                dx = x[i, 0] - x[j, 0]
                dy = x[i, 1] - x[j, 1]
                if dx * dx + dy * dy < r2:
                    k += 1
        out[i] = k


def brute_force_counts(x: np.ndarray, radius: float) -> np.ndarray:
    """Reference O(n^2) search: number of points within `radius` of each point (self included)."""
    d2 = np.sum((x[:, None, :] - x[None, :, :]) ** 2, axis=-1)
    return (d2 < radius * radius).sum(axis=1)
