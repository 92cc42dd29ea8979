"""Pseudo pressure, flags, 18-value feature vectors, active cells, rotations, GridWorkspace
(thesis 4.1.2-4.1.4, 4.3.1, 5.2)."""

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nnsph.grid.features import (
    FEATURE_ORDER,
    N_FEATURES,
    GridWorkspace,
    active_cells,
    cell_features,
    cell_features_at,
    flag_grid,
    pseudo_pressure,
    rotate_grid,
    rotate_points,
    rotate_vectors,
)
from nnsph.grid.transfer import grid_to_particles, splat_scatter


def test_pseudo_pressure_is_the_clamped_equation_of_state():
    rho = np.array([0.5, 1.0, 1.1, 2.0])
    out = np.empty(4)
    pseudo_pressure(rho, 1.0, 3.0, 7.0, out)
    np.testing.assert_allclose(out, [0.0, 0.0, 3.0 * (1.1**7 - 1.0), 3.0 * 127.0])
    pseudo_pressure(rho, 1.0, 3.0, 7.5, out)  # non-integral exponent
    np.testing.assert_allclose(out, [0.0, 0.0, 3.0 * (1.1**7.5 - 1.0), 3.0 * (2.0**7.5 - 1.0)])


def test_flag_grid():
    solid = np.zeros((4, 3), dtype=bool)
    solid[0, :] = solid[:, 0] = True
    flags = flag_grid(solid)
    assert flags.dtype == np.float64 and flags.shape == (4, 3)
    np.testing.assert_array_equal(flags, np.where(solid, 0.0, 1.0))


def test_feature_order_matches_cell_features():
    assert len(FEATURE_ORDER) == N_FEATURES == 18 and len(set(FEATURE_ORDER)) == 18
    nx, ny = 5, 4
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    p = 100.0 * (i + 1) + (j + 1)  # encodes the cell
    flags = 1000.0 + p
    out = np.empty((nx * ny, 18))
    cell_features(p, flags, out)
    for c in range(nx * ny):
        ci, cj = divmod(c, ny)
        for k, name in enumerate(FEATURE_ORDER):
            kind, off = name.rstrip("]").split("[")
            di, dj = (int(o) for o in off.split(","))
            a, b = ci + di, cj + dj
            inside = 0 <= a < nx and 0 <= b < ny
            expect = (p if kind == "pressure" else flags)[a, b] if inside else 0.0  # outside counts as solid
            assert out[c, k] == expect, (c, name)


def test_cell_features_at_selects_rows_and_casts():
    rng = np.random.default_rng(0)
    p, flags = rng.random((6, 7)), rng.integers(0, 2, (6, 7)).astype(float)
    full = np.empty((42, 18))
    cell_features(p, flags, full)
    cells = np.array([41, 0, 17, 6], dtype=np.int64)
    some = np.empty((4, 18), dtype=np.float32)
    cell_features_at(p, flags, cells, some)
    np.testing.assert_array_equal(some, full[cells].astype(np.float32))


def test_active_cells_single_nonzero_neighbour():
    p = np.zeros((6, 5))
    assert active_cells(p).size == 0  # all-zero neighbourhoods are dropped
    p[0, 2] = 1e-9
    act = active_cells(p)
    expect = [a * 5 + b for a in (0, 1) for b in (1, 2, 3)]
    np.testing.assert_array_equal(act, expect)
    assert 2 * 5 + 2 not in act  # two cells away: not active


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 9), st.integers(1, 9), st.floats(0.0, 1.0), st.integers(0, 2**31))
def test_active_cells_matches_brute_force(nx, ny, fill, seed):
    rng = np.random.default_rng(seed)
    p = np.where(rng.random((nx, ny)) < fill * 0.3, rng.random((nx, ny)), 0.0)
    padded = np.pad(p, 1)
    nonzero = np.array([[np.any(padded[a : a + 3, b : b + 3] != 0) for b in range(ny)] for a in range(nx)])
    np.testing.assert_array_equal(active_cells(p), np.flatnonzero(nonzero))
    buf = np.empty(nx * ny + 3, dtype=np.int64)
    np.testing.assert_array_equal(active_cells(p, buf), np.flatnonzero(nonzero))


def test_rotation_helpers_turn_counter_clockwise():
    np.testing.assert_allclose(rotate_vectors(np.array([[1.0, 0.0]]), 1), [[0.0, 1.0]])
    np.testing.assert_allclose(rotate_vectors(np.array([[1.0, 2.0]]), 3), [[2.0, -1.0]])
    # a point near the lower-right corner of a square domain goes to the upper right
    np.testing.assert_allclose(rotate_points(np.array([[9.0, 1.0]]), 1, (10.0, 10.0)), [[9.0, 9.0]])
    g = np.arange(6.0).reshape(3, 2)  # [i, j], i along x
    assert rotate_grid(g, 1)[1, 0] == g[0, 0]  # lower-left cell -> lower-right cell
    x = np.random.default_rng(1).random((5, 2)) * [3.0, 2.0]
    y, domain = x, (3.0, 2.0)
    for k in range(1, 9):  # k quarter turns == k single turns, domain sides swapping each time
        y, domain = rotate_points(y, 1, domain), domain[::-1]
        np.testing.assert_allclose(rotate_points(x, k, (3.0, 2.0)), y, atol=1e-15)
        np.testing.assert_allclose(rotate_points(x, k - 8, (3.0, 2.0)), y, atol=1e-15)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_rotate_points_matches_rotate_grid_on_a_rectangle(k):
    rng = np.random.default_rng(k)
    nx, ny, dx = 7, 4, 0.5
    g = rng.random((nx, ny))
    x = rng.uniform(0, [nx * dx, ny * dx], size=(40, 2))
    a, b = np.empty(40), np.empty(40)
    grid_to_particles(g, dx, x, a)
    grid_to_particles(np.ascontiguousarray(rotate_grid(g, k)), dx, rotate_points(x, k, (nx * dx, ny * dx)), b)
    np.testing.assert_allclose(a, b, atol=1e-12)


def scene(rng, L=14, n=220):
    """Square domain with 1-cell walls, a random obstacle and random fluid particles."""
    solid = np.zeros((L, L), dtype=bool)
    solid[0, :] = solid[-1, :] = solid[:, 0] = solid[:, -1] = True
    solid[3:5, 8:12] = True
    x = rng.uniform(1.0, L - 1.0, size=(n, 2))
    return solid, x


@pytest.mark.parametrize("method", ["gather", "scatter"])
@pytest.mark.parametrize("k", [1, 2, 3])
def test_features_of_rotated_scene_are_rotated_features(k, method):
    rng = np.random.default_rng(10 + k)
    L = 14
    solid, x = scene(rng, L)
    f = rng.normal(size=(len(x), 2))
    ws = GridWorkspace((L, L), 1.0, method=method, feature_dtype=np.float64)
    wr = GridWorkspace((L, L), 1.0, method=method, feature_dtype=np.float64)
    args = (1.0, 1.0, 2.0, 7.0)  # m0, rho0, p0, gamma: dense enough for nonzero pressures
    p = ws.pseudo_pressure_grid(x, *args)
    assert np.count_nonzero(p) > 20
    F = ws.cell_features(p, flag_grid(solid)).reshape(L, L, 2, 3, 3)
    xr = rotate_points(x, k, (L, L))
    pr = wr.pseudo_pressure_grid(xr, *args)
    Fr = wr.cell_features(pr, flag_grid(rotate_grid(solid, k))).reshape(L, L, 2, 3, 3)
    # the grid turns and so does each 3x3 neighbourhood
    expect = np.rot90(rotate_grid(F, k), k, axes=(3, 4))
    np.testing.assert_allclose(Fr, expect, rtol=1e-10, atol=1e-10 * np.abs(p).max())
    act = np.zeros(L * L, dtype=bool)
    act[ws.active_cells(p)] = True
    act_r = np.zeros(L * L, dtype=bool)
    act_r[wr.active_cells(pr)] = True
    np.testing.assert_array_equal(act_r.reshape(L, L), rotate_grid(act.reshape(L, L), k))
    # ground-truth forces turn with the scene
    G = ws.forces_to_grid(x, f)
    Gr = wr.forces_to_grid(xr, rotate_vectors(f, k))
    np.testing.assert_allclose(Gr, rotate_vectors(rotate_grid(G, k), k), atol=1e-12)


@pytest.mark.parametrize("method", ["gather", "scatter"])
def test_workspace_pipeline(method):
    rng = np.random.default_rng(7)
    nx, ny, dx = 20, 16, 0.5
    # a lattice of one particle per cell at rest (m0 = rho0 dx^2), jittered: small pressures
    i, j = np.meshgrid(np.arange(4, 16), np.arange(3, 10), indexing="ij")
    x = (np.stack([i, j], -1).reshape(-1, 2) + 0.5 + rng.uniform(-0.2, 0.2, (i.size, 2))) * dx
    rho0, p0, gamma = 1000.0, 50.0, 7.0
    m0 = rho0 * dx * dx
    ws = GridWorkspace((nx, ny), dx, method=method)
    pg = ws.pseudo_pressure_grid(x, m0, rho0, p0, gamma)
    rho_ref = np.empty((nx, ny))
    splat_scatter(x, np.full(len(x), m0), dx, dx, rho_ref, np.empty((1, nx * ny)))
    np.testing.assert_allclose(ws.rho_grid, rho_ref, rtol=1e-12)
    rho_p = np.empty(len(x))
    grid_to_particles(rho_ref, dx, x, rho_p)
    np.testing.assert_allclose(ws.rho, rho_p, rtol=1e-12)
    assert np.median(ws.rho) == pytest.approx(rho0, rel=0.05)
    p_ref = np.maximum(p0 * ((rho_p / rho0) ** gamma - 1.0), 0.0)
    np.testing.assert_allclose(ws.p, p_ref, rtol=1e-10, atol=1e-12)
    pg_ref = np.empty((nx, ny))
    splat_scatter(x, p_ref * dx * dx, dx, dx, pg_ref, np.empty((1, nx * ny)))
    np.testing.assert_allclose(pg, pg_ref, rtol=1e-10, atol=1e-12)
    # the actual-pressure grid is the same splat of given pressures
    np.testing.assert_allclose(ws.pressure_grid(x, p_ref), pg_ref, rtol=1e-10, atol=1e-12)


def test_workspace_steps_do_not_allocate():
    rng = np.random.default_rng(8)
    L, n = 120, 4000
    solid, x = scene(rng, L, n)
    flags = flag_grid(solid)
    f = rng.normal(size=(n, 2))
    ws = GridWorkspace((L, L), 1.0, n=n)

    def step():
        p = ws.pseudo_pressure_grid(x, 1.0, 1.0, 1.0, 7.0)
        cells = ws.active_cells(p)
        ws.cell_features(p, flags, cells)
        ws.cell_features(p, flags)
        ws.forces_to_grid(x, f)
        ws.forces_to_particles(ws.f_grid, x)
        ws.pressure_grid(x, ws.p)
        return p

    p = step()  # compile
    tracemalloc.start()
    for _ in range(3):
        assert step() is p
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 16_000  # a [n] float64 array alone would be 32 kB
