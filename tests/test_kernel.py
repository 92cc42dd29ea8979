"""Cubic spline kernel: thesis values, normalisation and moments (PySPH-style checks)."""

import numpy as np
import pytest
from numba import njit

from nnsph.sph.kernel import W, W_branchless, W_np, dW_over_r, grad_W_np


@njit
def _W_many(r, h):
    out = np.empty_like(r)
    for i in range(r.size):
        out[i] = W(r[i], h)
    return out


@njit
def _W_branchless_many(r, h):
    out = np.empty_like(r)
    for i in range(r.size):
        out[i] = W_branchless(r[i], h)
    return out


@njit
def _dW_many(r, h):
    out = np.empty_like(r)
    for i in range(r.size):
        out[i] = dW_over_r(r[i], h)
    return out


def test_thesis_values():
    # thesis 6.1 / Figure 3.2 (h = 1, support 2): W(0) ~ 0.455, W(1) ~ 0.11, W(sqrt2) ~ 0.025,
    # W(sqrt2/2) ~ 0.225, W(sqrt10/2) ~ 0.01
    r = np.array([0.0, 1.0, np.sqrt(2), np.sqrt(2) / 2, np.sqrt(10) / 2, 2.0, 2.5])
    w = W_np(r, 1.0)
    assert w[0] == pytest.approx(10 / (7 * np.pi))
    assert w[:5] == pytest.approx([0.455, 0.11, 0.025, 0.225, 0.01], abs=0.012)
    assert w[5] == 0.0 and w[6] == 0.0


@pytest.mark.parametrize("h", [0.5, 1.0, 1.7])
def test_numba_matches_numpy(h):
    r = np.linspace(0.0, 2.5 * h, 1001)
    assert np.allclose(_W_many(r, h), W_np(r, h), rtol=1e-12, atol=1e-14)
    assert np.allclose(_W_branchless_many(r, h), W_np(r, h), rtol=1e-12, atol=1e-14)
    # dW/dr from a central difference
    rr = r[1:-1]
    fd = (W_np(rr + 1e-6, h) - W_np(rr - 1e-6, h)) / 2e-6
    assert np.allclose(_dW_many(rr, h) * rr, fd, atol=1e-6 / h**3)


def _quadrature(h, n=801):
    s = np.linspace(-2.2 * h, 2.2 * h, n)
    X, Y = np.meshgrid(s, s, indexing="ij")
    return np.stack([X, Y], axis=-1), (s[1] - s[0]) ** 2


@pytest.mark.parametrize("h", [0.6, 1.0, 2.0])
def test_moments(h):
    x, dA = _quadrature(h)
    w = W_np(np.linalg.norm(x, axis=-1), h)
    assert w.sum() * dA == pytest.approx(1.0, abs=2e-4)                   # integral of W = 1
    g = grad_W_np(x, h)                                                 # grad W evaluated at x (x_ij = x)
    assert np.abs(g.sum(axis=(0, 1)) * dA).max() < 1e-9                 # integral of grad W = 0
    # integral of x (x) grad W(x) = -I: with grad_W of x_i - x_j and x_j - x_i = -x, the moment of
    # the interpolant sum_j (x_j - x_i) grad_W(x_i - x_j) V_j -> identity; written with +x it is -I
    M = np.einsum("abi,abj->ij", x, g) * dA
    assert M == pytest.approx(-np.eye(2), abs=2e-3)
