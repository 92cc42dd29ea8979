"""Partition-of-unity B-spline transfers (nnsph.grid.bspline)."""

import numpy as np
import pytest

from nnsph.grid.bspline import grad_interp_bspline, interp_bspline, make_scratch, splat_bspline
from nnsph.grid.features import GridWorkspace


def density_bspline(x, m, dx, out, scratch, order):
    """Density grid rho_c = sum_j m_j w_c(x_j) / dx^2: the splat of m_j / dx^2 (m scalar or [n])."""
    q = np.broadcast_to(np.asarray(m, dtype=np.float64) / (dx * dx), (x.shape[0],)).copy()
    splat_bspline(x, q, dx, out, scratch, order)
    return out


def _n1d(d, order):
    """Reference 1D B-spline N(d) (Jiang et al. 2016, eqs. 122-123)."""
    d = np.abs(d)
    if order == 2:
        return np.where(d < 0.5, 0.75 - d**2, np.where(d < 1.5, 0.5 * (1.5 - d) ** 2, 0.0))
    return np.where(d < 1.0, 0.5 * d**3 - d**2 + 2.0 / 3.0, np.where(d < 2.0, (2.0 - d) ** 3 / 6.0, 0.0))


def _dense_weights(x, dx, shape, order):
    """W[p, c] = N((x_c - x_p) / dx) for every cell c (flat i * ny + j), by brute force."""
    nx, ny = shape
    ci = (np.arange(nx) + 0.5) * dx
    cj = (np.arange(ny) + 0.5) * dx
    wx = _n1d((ci[None, :] - x[:, :1]) / dx, order)  # [n, nx]
    wy = _n1d((cj[None, :] - x[:, 1:]) / dx, order)  # [n, ny]
    return (wx[:, :, None] * wy[:, None, :]).reshape(len(x), -1)


def _lattice(n_side, dx, offset):
    """One particle per cell: (i + 0.5) dx + offset for i, j < n_side."""
    k = (np.arange(n_side) + 0.5) * dx
    X, Y = np.meshgrid(k, k, indexing="ij")
    return np.ascontiguousarray(np.stack([X.ravel(), Y.ravel()], 1) + np.asarray(offset) * dx)


@pytest.mark.parametrize("order", [2, 3])
def test_partition_of_unity_random_positions(order):
    rng = np.random.default_rng(1)
    shape, dx = (12, 10), 0.7
    x = np.ascontiguousarray(rng.uniform(2.5 * dx, 7.5 * dx, (200, 2)))  # >= 2 cells from the edge
    for p in range(len(x)):  # one particle at a time: its weights sum to one
        g = np.zeros(shape)
        splat_bspline(x[p : p + 1], np.ones(1), dx, g, make_scratch(shape), order)
        assert g.sum() == pytest.approx(1.0, abs=1e-13)
        assert g.min() >= 0.0
        assert np.count_nonzero(g) <= (order + 1) ** 2
    # a constant grid interpolates to the constant; a linear field is reproduced exactly
    out = np.empty(len(x))
    interp_bspline(np.full(shape, 3.25), dx, x, out, order)
    np.testing.assert_allclose(out, 3.25, rtol=0, atol=1e-12)
    ci = (np.arange(shape[0]) + 0.5) * dx
    cj = (np.arange(shape[1]) + 0.5) * dx
    lin = np.ascontiguousarray(2.0 * ci[:, None] - 0.5 * cj[None, :] + 1.0)
    interp_bspline(lin, dx, x, out, order)
    np.testing.assert_allclose(out, 2.0 * x[:, 0] - 0.5 * x[:, 1] + 1.0, rtol=0, atol=1e-11)


@pytest.mark.parametrize("order", [2, 3])
def test_matches_dense_reference_and_vector_quantities(order):
    rng = np.random.default_rng(2)
    shape, dx = (9, 11), 1.3
    x = np.ascontiguousarray(rng.uniform(0.0, 9 * dx, (150, 2)))  # also near/over the edges
    q = np.ascontiguousarray(rng.normal(size=(150, 3)))
    Wd = _dense_weights(x, dx, shape, order)
    g = np.zeros((*shape, 3))
    splat_bspline(x, q, dx, g, make_scratch(shape, 3), order)
    np.testing.assert_allclose(g.reshape(-1, 3), Wd.T @ q, atol=1e-12)
    out = np.empty((150, 3))
    interp_bspline(g, dx, x, out, order)
    np.testing.assert_allclose(out, Wd @ g.reshape(-1, 3), atol=1e-12)
    # result independent of the number of private grids (threads) beyond round-off
    for chunks in (1, 3, 7):
        g2 = np.zeros((*shape, 3))
        splat_bspline(x, q, dx, g2, np.empty((chunks, g2.size)), order)
        np.testing.assert_allclose(g2, g, atol=1e-12)


@pytest.mark.parametrize("order", [2, 3])
def test_splat_and_interpolation_are_adjoint(order):
    rng = np.random.default_rng(3)
    shape, dx = (16, 13), 0.5
    x = np.ascontiguousarray(rng.uniform(0.0, 6.5, (300, 2)))
    q = rng.normal(size=300)
    g = np.ascontiguousarray(rng.normal(size=shape))
    Sq = np.zeros(shape)
    splat_bspline(x, q, dx, Sq, make_scratch(shape), order)
    Ig = np.empty(300)
    interp_bspline(g, dx, x, Ig, order)
    assert np.sum(Sq * g) == pytest.approx(np.dot(q, Ig), rel=1e-12)


@pytest.mark.parametrize("order", [2, 3])
def test_mass_conservation_exact(order):
    rng = np.random.default_rng(4)
    shape, dx = (20, 20), 0.25
    x = np.ascontiguousarray(rng.uniform(2.0 * dx, 18.0 * dx, (500, 2)))  # away from the edge
    m = rng.uniform(0.5, 2.0, 500)
    rho = np.zeros(shape)
    density_bspline(x, m, dx, rho, make_scratch(shape), order)
    assert rho.sum() * dx * dx == pytest.approx(m.sum(), rel=1e-13)
    rho_s = np.zeros(shape)
    density_bspline(x, 1.5, dx, rho_s, make_scratch(shape), order)
    assert rho_s.sum() * dx * dx == pytest.approx(1.5 * 500, rel=1e-13)


@pytest.mark.parametrize("order", [2, 3])
@pytest.mark.parametrize("dx", [1.0, 0.4])
def test_uniform_lattice_any_offset_gives_rest_density(order, dx):
    """One particle of mass rho0 dx^2 per cell: grid density rho0 in the interior and particle
    density rho0 after interpolating back, whatever the lattice's offset to the cells."""
    rho0, n_side, shape = 1000.0, 16, (18, 18)
    m = rho0 * dx * dx
    rng = np.random.default_rng(5)
    offsets = [(0.0, 0.0), (0.5, 0.5), (0.25, -0.4), *rng.uniform(-0.5, 0.5, (8, 2))]
    for off in offsets:
        x = _lattice(n_side, dx, off)
        rho = np.zeros(shape)
        density_bspline(x, m, dx, rho, make_scratch(shape), order)
        inner = rho[4:12, 4:12]  # >= 2 cells inside the lattice
        np.testing.assert_allclose(inner, rho0, rtol=1e-12)
        rho_p = np.empty(len(x))
        interp_bspline(rho, dx, x, rho_p, order)
        deep = np.all((x > 5 * dx) & (x < 11 * dx), axis=1)
        np.testing.assert_allclose(rho_p[deep], rho0, rtol=1e-12)


def test_figure_6_1_same_particle_density_in_a_full_lattice():
    """Thesis Figure 6.1: the 2x2 square at cell centres vs shifted by half a cell. Embedded in
    a full lattice, the B-spline particle density of the four is the same in both setups (and
    the rest density m / dx^2); the thesis kernel splat gives different values."""
    shape, dx, m = (16, 16), 1.0, 1.0
    dens = {}
    for name, off in (("centred", (0.0, 0.0)), ("shifted", (0.5, 0.5))):
        x = _lattice(14, dx, off)
        lo = 6.5 + off[0]  # lower-left particle of the square
        square = np.flatnonzero(np.all((x > lo - 0.1) & (x < lo + 1.1), axis=1))  # the 4 particles
        assert len(square) == 4
        for order in (2, 3):
            rho_grid = density_bspline(x, m, dx, np.zeros(shape), make_scratch(shape), order)
            rho_p = np.empty(len(x))
            interp_bspline(rho_grid, dx, x, rho_p, order)
            dens[name, order] = rho_p[square]
        ws = GridWorkspace(shape, dx, n=len(x))
        ws.pseudo_pressure_grid(x, m, 1.0, 5.0e6, 7.0)
        dens[name, "kernel"] = ws.rho[square].copy()
    for order in (2, 3):
        np.testing.assert_allclose(dens["centred", order], 1.0, rtol=1e-13)
        np.testing.assert_allclose(dens["shifted", order], dens["centred", order], rtol=1e-13)
    assert abs(dens["centred", "kernel"][0] - dens["shifted", "kernel"][0]) > 1e-3


def test_figure_6_1_isolated_square_thesis_numbers_and_bspline_residual():
    """The bare 4-particle square (no lattice around it). Kernel splat: the thesis's 0.7 and
    0.52125 (m0 = 1; exact kernel values give 0.705 and 0.540, the thesis rounds W).
    Quadratic B-spline: (25/32)^2 = 0.6104 vs (3/4)^2 = 0.5625 -- partition of unity fixes
    lattices, not isolated clusters (documented limit)."""
    shape, dx = (8, 8), 1.0
    centred = np.array([[3.5, 3.5], [4.5, 3.5], [3.5, 4.5], [4.5, 4.5]])
    shifted = centred + 0.5
    ws = GridWorkspace(shape, dx, n=4)
    got = {}
    for name, x in (("centred", centred), ("shifted", shifted)):
        ws.pseudo_pressure_grid(np.ascontiguousarray(x), 1.0, 1.0, 1.0, 7.0)
        got[name, "kernel"] = ws.rho.mean()
        rho = np.zeros(shape)
        density_bspline(np.ascontiguousarray(x), 1.0, dx, rho, make_scratch(shape), 2)
        rp = np.empty(4)
        interp_bspline(rho, dx, np.ascontiguousarray(x), rp, 2)
        np.testing.assert_allclose(rp, rp[0], rtol=1e-13)
        got[name, "bspline2"] = rp[0]
    assert got["centred", "kernel"] == pytest.approx(0.7, abs=0.01)  # the thesis rounds W
    assert got["shifted", "kernel"] == pytest.approx(0.52125, abs=0.02)
    assert got["centred", "bspline2"] == pytest.approx((25 / 32) ** 2, rel=1e-13)
    assert got["shifted", "bspline2"] == pytest.approx(0.75**2, rel=1e-13)


def test_nan_and_far_positions_are_dropped():
    """A NaN or far-away particle adds nothing to the grid and reads 0; the finite particle's
    splat is untouched (the same grid as alone, summing to its weight)."""
    shape = (6, 6)
    x = np.array([[np.nan, 1.0], [1e9, -1e9], [2.0, 2.0]])
    g = np.zeros(shape)
    splat_bspline(x, np.ones(3), 1.0, g, make_scratch(shape), 2)
    alone = np.zeros(shape)
    splat_bspline(x[2:], np.ones(1), 1.0, alone, make_scratch(shape), 2)
    assert np.isfinite(g).all()
    np.testing.assert_array_equal(g, alone)
    assert g.sum() == pytest.approx(1.0, abs=1e-12)
    out = np.empty(3)
    interp_bspline(np.ones(shape), 1.0, x, out, 2)
    np.testing.assert_array_equal(out[:2], 0.0)
    assert out[2] == pytest.approx(1.0)


@pytest.mark.parametrize("order", [2, 3])
def test_gradient_of_the_interpolant_matches_finite_differences_and_linear_fields(order):
    rng = np.random.default_rng(order)
    shape, dx = (12, 10), 0.7
    g = rng.normal(size=shape)
    x = rng.uniform(2.5 * dx, [(shape[0] - 2.5) * dx, (shape[1] - 2.5) * dx], (200, 2))
    grad = np.empty((200, 2))
    grad_interp_bspline(g, dx, x, grad, order)
    eps = 1e-6
    fd = np.empty((200, 2))
    for k in range(2):
        xp, xm = x.copy(), x.copy()
        xp[:, k] += eps
        xm[:, k] -= eps
        a, b = np.empty(200), np.empty(200)
        interp_bspline(g, dx, xp, a, order)
        interp_bspline(g, dx, xm, b, order)
        fd[:, k] = (a - b) / (2 * eps)
    assert np.allclose(grad, fd, atol=1e-6)
    # a linear field has its exact gradient everywhere inside
    i, j = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    lin = np.ascontiguousarray(3.0 * (i + 0.5) * dx - 2.0 * (j + 0.5) * dx)
    grad_interp_bspline(lin, dx, x, grad, order)
    assert np.allclose(grad, [3.0, -2.0], atol=1e-9)
