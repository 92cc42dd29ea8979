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


@dataclass(frozen=True, eq=False)
class Neighbours:
    """Neighbour data of one run: the fluid's cell list (refilled every step by `sort_by_cell`)
    and the static boundary particles, sorted once by the same grid.

    cell_start [n_cells + 1], cell_of [n], order [n]: the fluid's counting sort; xb [nb, 2]
    boundary particle positions [length] in cell order, cell_start_b [n_cells + 1] their cells.
    """

    grid: CellGrid
    inv: float
    cell_start: np.ndarray
    cell_of: np.ndarray
    order: np.ndarray
    xb: np.ndarray
    cell_start_b: np.ndarray

    @staticmethod
    def build(xb: np.ndarray, width: float, height: float, h: float, n_fluid: int) -> "Neighbours":
        """Workspace for n_fluid particles on [0, width] x [0, height], boundary particles xb [nb, 2]."""
        grid = CellGrid.for_domain(width, height, h)
        inv = 1.0 / grid.size
        nb = len(xb)
        cell_of_b, order_b = np.empty(nb, np.int64), np.empty(nb, np.int64)
        cell_start_b = np.zeros(grid.n_cells + 1, np.int64)
        sort_by_cell(xb, inv, grid.ncx, grid.ncy, cell_of_b, cell_start_b, order_b)
        return Neighbours(grid=grid, inv=inv, cell_start=np.zeros(grid.n_cells + 1, np.int64),
                          cell_of=np.empty(n_fluid, np.int64), order=np.empty(n_fluid, np.int64),
                          xb=np.ascontiguousarray(xb[order_b]), cell_start_b=cell_start_b)

    def sort(self, x: np.ndarray) -> None:
        """Counting-sort the fluid x [n, 2] into cells: fills cell_of, cell_start, order."""
        sort_by_cell(x, self.inv, self.grid.ncx, self.grid.ncy, self.cell_of, self.cell_start, self.order)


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
