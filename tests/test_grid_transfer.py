"""Particle <-> grid transfers: splats (thesis 4.1.1), bilinear interpolation (4.1.2, 4.1.4)
and the worked example of thesis section 6.1."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nnsph.grid.features import GridWorkspace
from nnsph.grid.transfer import (
    build_cell_list,
    grid_to_particles,
    particles_to_grid,
    splat_gather,
    splat_scatter,
    splat_weighted,
    splat_weights,
    window_size,
)
from nnsph.sph.kernel import W_np


def centres(nx, ny, dx):
    """Cell centres (nx, ny, 2)."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    return np.stack([(i + 0.5) * dx, (j + 0.5) * dx], axis=-1)


def splat_reference(x, q, nx, ny, dx, h):
    """Brute force over all cell-particle pairs."""
    r = np.linalg.norm(centres(nx, ny, dx)[:, :, None, :] - x[None, None], axis=-1)
    return (W_np(r, h) * q).sum(axis=-1)


def both_splats(x, q, nx, ny, dx, h, nchunks=2):
    a = np.empty((nx, ny))
    splat_scatter(x, q, dx, h, a, np.empty((nchunks, nx * ny)))
    cell_start = np.empty(nx * ny + 1, dtype=np.int64)
    order = np.empty(len(x), dtype=np.int64)
    build_cell_list(x, dx, nx, ny, cell_start, order)
    b = np.empty((nx, ny))
    splat_gather(x, q, dx, h, cell_start, order, b)
    return a, b


def stored_weight_splat(x, q, nx, ny, dx, h, nchunks=2):
    """The distribution split in two: kernel weights once, then a splat from them."""
    k = window_size(h, dx)
    corner, wts = np.empty((len(x), 2), np.int64), np.empty((len(x), k * k))
    splat_weights(x, dx, h, nx, ny, corner, wts)
    out = np.full((nx, ny), np.nan)
    splat_weighted(corner, wts, q, out, np.full((nchunks, nx * ny), np.nan))
    return out


particle_sets = st.tuples(
    st.integers(2, 12),  # nx
    st.integers(2, 12),  # ny
    st.sampled_from([0.5, 1.0, 1.7]),  # dx
    st.sampled_from([1.0, 0.6, 1.4]),  # h / dx
    st.integers(0, 150),  # n
    st.integers(1, 4),  # nchunks
    st.integers(0, 2**31),  # seed
)


@settings(max_examples=60, deadline=None)
@given(particle_sets)
def test_scatter_equals_gather_equals_brute_force(case):
    nx, ny, dx, h_rel, n, nchunks, seed = case
    rng = np.random.default_rng(seed)
    # positions reach 1.5 cells beyond the grid on every side; some sit exactly on cell faces
    x = rng.uniform(-1.5 * dx, [(nx + 1.5) * dx, (ny + 1.5) * dx], size=(n, 2))
    x[: n // 4] = np.round(x[: n // 4] / dx) * dx
    q = rng.uniform(-1.0, 2.0, n)
    a, b = both_splats(x, q, nx, ny, dx, h_rel * dx, nchunks)
    ref = splat_reference(x, q, nx, ny, dx, h_rel * dx)
    tol = 1e-12 * (1.0 + np.abs(q).sum() / dx**2)
    np.testing.assert_allclose(a, b, rtol=0, atol=tol)
    np.testing.assert_allclose(a, ref, rtol=0, atol=tol)
    # the stored-weight form (one thread writes straight into the grid, more use private grids)
    np.testing.assert_allclose(stored_weight_splat(x, q, nx, ny, dx, h_rel * dx, nchunks), ref, rtol=0, atol=tol)


def test_cell_list_is_a_counting_sort():
    rng = np.random.default_rng(1)
    nx, ny, dx = 7, 5, 0.5
    x = rng.uniform(-1, 4, size=(200, 2))
    cell_start = np.empty(nx * ny + 1, dtype=np.int64)
    order = np.empty(200, dtype=np.int64)
    build_cell_list(x, dx, nx, ny, cell_start, order)
    assert sorted(order) == list(range(200))
    i = np.clip(np.floor(x[:, 0] / dx).astype(int), 0, nx - 1)
    j = np.clip(np.floor(x[:, 1] / dx).astype(int), 0, ny - 1)
    c = i * ny + j
    np.testing.assert_array_equal(np.diff(cell_start), np.bincount(c, minlength=nx * ny))
    for cell in range(nx * ny):
        assert set(order[cell_start[cell] : cell_start[cell + 1]]) == set(np.flatnonzero(c == cell))


@pytest.mark.parametrize("h", [1.0, 1.5])
def test_density_grid_conserves_mass(h):
    # sum_c rho_c dx^2 = sum_j m_j * (lattice sum of W), which lies in [0.996, 1.004] for h >= dx
    rng = np.random.default_rng(2)
    nx, ny, dx = 30, 20, 0.8
    x = rng.uniform(4 * dx, [(nx - 4) * dx, (ny - 4) * dx], size=(500, 2))
    m = rng.uniform(0.5, 1.5, 500)
    a, b = both_splats(x, m, nx, ny, dx, h * dx)
    assert a.sum() * dx**2 == pytest.approx(m.sum(), rel=5e-3)
    assert b.sum() * dx**2 == pytest.approx(m.sum(), rel=5e-3)


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 9), st.integers(2, 9), st.integers(1, 60), st.integers(0, 2**31))
def test_bilinear_weights_partition_of_unity(nx, ny, n, seed):
    rng = np.random.default_rng(seed)
    dx = 0.7
    x = rng.uniform(-dx, [(nx + 1) * dx, (ny + 1) * dx], size=(n, 2))  # incl. clamped points
    out = np.empty(n)
    grid_to_particles(np.ones((nx, ny)), dx, x, out)
    np.testing.assert_allclose(out, 1.0, rtol=0, atol=1e-14)
    # reverse: with f = identity [n, n], channel p of the grid holds the weights of particle p
    w = np.empty((nx, ny, n))
    particles_to_grid(x, np.eye(n), dx, w, np.empty((3, nx * ny * n)))
    assert w.min() >= 0.0 and (np.count_nonzero(w, axis=(0, 1)) <= 4).all()
    np.testing.assert_allclose(w.sum(axis=(0, 1)), 1.0, rtol=0, atol=1e-14)


def test_bilinear_reproduces_linear_fields_and_clamps():
    nx, ny, dx = 6, 4, 0.5
    c = centres(nx, ny, dx)
    g = np.empty((nx, ny, 2))
    g[..., 0] = 1.0 + 2.0 * c[..., 0] - 3.0 * c[..., 1]
    g[..., 1] = c[..., 0] * 0.5
    rng = np.random.default_rng(3)
    x = rng.uniform(0.5 * dx, [(nx - 0.5) * dx, (ny - 0.5) * dx], size=(50, 2))  # inside the centres
    out = np.empty((50, 2))
    grid_to_particles(g, dx, x, out)
    np.testing.assert_allclose(out[:, 0], 1.0 + 2.0 * x[:, 0] - 3.0 * x[:, 1], atol=1e-12)
    np.testing.assert_allclose(out[:, 1], 0.5 * x[:, 0], atol=1e-12)
    # beyond the outermost centres the value of the edge is kept
    edge = np.array([[-3.0, 0.25], [0.1, 0.1], [10.0, 10.0]])
    out = np.empty(3)
    grid_to_particles(g[..., 1].copy(), dx, edge, out)
    np.testing.assert_allclose(out, [g[0, 0, 1], g[0, 0, 1], g[-1, -1, 1]])


@pytest.mark.parametrize("margin", [0.5, -1.0])  # all inside the centres / many clamped
def test_reverse_bilinear_conserves_total_force(margin):
    rng = np.random.default_rng(4)
    nx, ny, dx = 9, 7, 1.3
    x = rng.uniform(margin * dx, [(nx - margin) * dx, (ny - margin) * dx], size=(400, 2))
    f = rng.normal(size=(400, 2))
    g = np.empty((nx, ny, 2))
    particles_to_grid(x, f, dx, g, np.empty((2, 2 * nx * ny)))
    np.testing.assert_allclose(g.sum(axis=(0, 1)), f.sum(axis=0), atol=1e-12)


def test_reverse_bilinear_is_the_adjoint_of_interpolation():
    # <particles_to_grid(f), g> == <f, grid_to_particles(g)>: the same weights both ways
    rng = np.random.default_rng(5)
    nx, ny, dx = 8, 5, 1.0
    x = rng.uniform(-0.5, [nx + 0.5, ny + 0.5], size=(100, 2))
    f = rng.normal(size=(100, 2))
    g = rng.normal(size=(nx, ny, 2))
    fg = np.empty((nx, ny, 2))
    particles_to_grid(x, f, dx, fg, np.empty((2, 2 * nx * ny)))
    gx = np.empty((100, 2))
    grid_to_particles(g, dx, x, gx)
    assert (fg * g).sum() == pytest.approx((f * gx).sum(), rel=1e-12)


# Thesis section 6.1 (Figures 6.1, 6.2): four particles of mass 1 on a unit square, h = dx = 1.
W0, W1, WS2, WH, WH10 = W_np(np.array([0.0, 1.0, np.sqrt(2.0), np.sqrt(0.5), np.sqrt(2.5)]), 1.0)
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])


@pytest.mark.parametrize("method", ["gather", "scatter"])
def test_worked_example_section_6_1(method):
    ws = GridWorkspace((8, 8), 1.0, method=method)
    # setup A: particles at the centres of cells (3..4, 3..4); setup B: at the corners of cell (3, 3)
    density = {}
    for setup, offset in (("A", 3.5), ("B", 3.0)):
        x = SQUARE + offset
        ws.pseudo_pressure_grid(x, 1.0, 1.0, 1.0, 7.0)
        density[setup] = ws.rho.copy()
        assert np.ptp(density[setup]) < 1e-12  # symmetric: the four particles agree
        if setup == "B":  # Figure 6.2 right: 0.9 in the middle cell, 0.47 beside it, 0.245 diagonal
            np.testing.assert_allclose(ws.rho_grid[2:5, 2:5], [
                [WH + 2 * WH10, 2 * WH + 2 * WH10, WH + 2 * WH10],
                [2 * WH + 2 * WH10, 4 * WH, 2 * WH + 2 * WH10],
                [WH + 2 * WH10, 2 * WH + 2 * WH10, WH + 2 * WH10],
            ], atol=1e-12)
    exact_a = W0 + 2 * W1 + WS2  # a particle sits on a cell centre: it reads that cell's value
    exact_b = (4 * WH + 2 * (2 * WH + 2 * WH10) + (WH + 2 * WH10)) / 4  # mean of its 4 cells
    assert exact_a == pytest.approx(0.705, abs=1e-3)
    assert exact_b == pytest.approx(0.540, abs=1e-3)
    np.testing.assert_allclose(density["A"], exact_a, atol=1e-12)
    np.testing.assert_allclose(density["B"], exact_b, atol=1e-12)
    # the thesis's rounded kernel values give 0.7 and 0.52125
    np.testing.assert_allclose(density["A"], 0.7, atol=0.03)
    np.testing.assert_allclose(density["B"], 0.52125, atol=0.03)
