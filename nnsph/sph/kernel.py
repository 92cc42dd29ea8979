"""Cubic spline smoothing kernel in 2D (Monaghan 2005; thesis Figure 3.2).

Support radius 2h; with h = cell_size, W(0) = 10 / (7 pi h^2) = 0.455 for h = 1.
The scalar functions are Numba-inlined into the particle and grid kernels; the
NumPy versions (`W_np`, `grad_W_np`) serve tests and plotting.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SUPPORT = 2.0  # kernel support radius in units of h


@njit(inline="always", fastmath=True, cache=True)
def sigma2d(h):
    """Normalisation 10 / (7 pi h^2) of the 2D cubic spline."""
    return 10.0 / (7.0 * math.pi * h * h)


@njit(inline="always", fastmath=True, cache=True)
def W(r, h):
    """Kernel value W(r, h) [1/length^2] for a distance r >= 0."""
    q = r * (1.0 / h)  # 1/h and sigma are loop invariants: hoisted out of the pair loops
    if q < 1.0:
        return sigma2d(h) * (1.0 - 1.5 * q * q + 0.75 * q * q * q)
    if q < 2.0:
        t = 2.0 - q
        return sigma2d(h) * 0.25 * t * t * t
    return 0.0


@njit(inline="always", fastmath=True, cache=True)
def W_branchless(r, h):
    """W(r, h) as sigma ((2 - q)_+^3 / 4 - (1 - q)_+^3), q = r / h: equal to `W`, without
    branches, so loops over fixed windows of points vectorise."""
    q = r * (1.0 / h)
    a = max(2.0 - q, 0.0)
    b = max(1.0 - q, 0.0)
    return sigma2d(h) * (0.25 * a * a * a - b * b * b)


@njit(inline="always", fastmath=True, cache=True)
def dW_over_r(r, h):
    """(dW/dr) / r, so that grad_W(x_ij) = dW_over_r(|x_ij|) * x_ij [1/length^4].

    Finite at r = 0 (the limit is -3 sigma / h^2) and zero beyond 2h.
    """
    inv_h = 1.0 / h
    q = r * inv_h
    if q < 1.0:
        # dW/dr = sigma / h * (-3 q + 2.25 q^2)
        return sigma2d(h) * inv_h * inv_h * (-3.0 + 2.25 * q)
    if q < 2.0:
        t = 2.0 - q
        return -sigma2d(h) * 0.75 * inv_h * t * t / r
    return 0.0


def W_np(r: np.ndarray, h: float) -> np.ndarray:
    """Vectorised W for NumPy arrays of distances."""
    q = np.asarray(r, dtype=np.float64) / h
    s = 10.0 / (7.0 * np.pi * h * h)
    inner = 1.0 - 1.5 * q**2 + 0.75 * q**3
    outer = 0.25 * np.clip(2.0 - q, 0.0, None) ** 3
    return s * np.where(q < 1.0, inner, outer)


def grad_W_np(dx: np.ndarray, h: float) -> np.ndarray:
    """Vectorised grad W for displacement vectors dx = x_i - x_j, shape [..., 2]."""
    dx = np.asarray(dx, dtype=np.float64)
    r = np.linalg.norm(dx, axis=-1)
    q = r / h
    s = 10.0 / (7.0 * np.pi * h * h)
    with np.errstate(divide="ignore", invalid="ignore"):
        inner = s / (h * h) * (-3.0 + 2.25 * q)
        outer = np.where(r > 0, -s * 0.75 * np.clip(2.0 - q, 0.0, None) ** 2 / (h * np.where(r > 0, r, 1.0)), 0.0)
    f = np.where(q < 1.0, inner, outer)
    return f[..., None] * dx
