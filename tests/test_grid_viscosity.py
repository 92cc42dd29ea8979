"""Grid viscosity (nnsph.grid.viscosity): momentum conservation, dissipation, the analytic decay
of a channel shear flow, and its transfer identities."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nnsph.grid.viscosity import SUBCELL_RATE, grid_viscosity, monaghan_kinematic_viscosity, shear_decay_rate


def _run(x, v, solid, k, no_slip, m=1.0, dx=1.0, relax=0.0):
    nx, ny = solid.shape
    mp, u, acc = np.zeros((nx, ny, 3)), np.zeros((nx, ny, 2)), np.zeros((nx, ny, 2))
    a = np.zeros_like(x)
    grid_viscosity(x, v, m, dx, k, relax, solid, no_slip, mp, u, acc, np.zeros((1, 3 * nx * ny)), np.zeros((1, 4), np.int64),
                   np.zeros(4, np.int64), a)
    return a, mp, acc


def _cloud(seed, n, nx, ny, dx=1.0):
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(0.5 * dx, (nx - 0.5) * dx, n), rng.uniform(0.5 * dx, (ny - 0.5) * dx, n)])
    return x, rng.normal(size=(n, 2))


@pytest.mark.parametrize("no_slip", [False, True])
@pytest.mark.parametrize("relax", [0.0, 5.6])
def test_total_momentum_change_is_zero_without_walls(no_slip, relax):
    x, v = _cloud(0, 800, 24, 20)
    a, mp, _ = _run(x, v, np.zeros((24, 20), bool), 0.7, no_slip, m=1.3, relax=relax)
    scale = np.abs(a).sum()
    assert scale > 1.0  # a real force field, not zeros
    np.testing.assert_allclose(1.3 * a.sum(axis=0), 0.0, atol=1e-12 * scale)


def test_particle_momentum_change_equals_the_grid_force_and_mass_is_conserved():
    x, v = _cloud(1, 500, 16, 16)
    solid = np.zeros((16, 16), bool)
    solid[:2], solid[6:9, 4:7] = True, True
    a, mp, acc = _run(x, v, solid, 0.4, True, m=0.9)
    assert mp[..., 0].sum() == pytest.approx(0.9 * len(x), rel=1e-12)  # the weights sum to one
    np.testing.assert_allclose(mp[..., 1:].sum(axis=(0, 1)), 0.9 * v.sum(axis=0), rtol=1e-11, atol=1e-10)
    np.testing.assert_allclose(0.9 * a.sum(axis=0), (mp[..., :1] * acc).sum(axis=(0, 1)), rtol=1e-10, atol=1e-10)


def test_uniform_motion_feels_no_viscosity_away_from_walls():
    x, _ = _cloud(2, 600, 20, 20)
    v = np.tile([0.3, -1.1], (len(x), 1))
    a, _, _ = _run(x, v, np.zeros((20, 20), bool), 1.0, True)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 400), no_slip=st.booleans(),
       walls=st.booleans(), k=st.floats(1e-3, 10.0), subcell=st.sampled_from([0.0, 8.0]))
def test_kinetic_energy_never_increases_from_viscosity(seed, n, no_slip, walls, k, subcell):
    """dKE/dt = sum_i m v_i . a_i <= 0 for any cloud, flag grid, nu and sub-cell damping."""
    nx, ny = 14, 12
    x, v = _cloud(seed, n, nx, ny)
    solid = np.zeros((nx, ny), bool)
    if walls:
        rng = np.random.default_rng(seed + 1)
        solid |= rng.random((nx, ny)) < 0.2
    a, _, _ = _run(x, v, solid, k, no_slip, relax=subcell * k)
    power = float((v * a).sum())
    assert power <= 1e-12 * k * float((v * v).sum())


@pytest.mark.parametrize("offset", [0.0, 0.5])
def test_channel_shear_flow_decays_at_the_analytic_rate(offset):
    """u_x = U sin(pi y / L) between no-slip walls decays as exp(-nu (pi / L)^2 t); the ghost
    cells at rest put the walls at the centres of the first solid cells, so L = (N + 1) dx for N
    fluid rows. offset: the particle lattice shifted by half a cell along x (two cells share each)."""
    N, nx, dx, nu = 30, 8, 1.0, 0.5
    solid = np.zeros((nx, N + 2), bool)
    solid[:, 0] = solid[:, -1] = True
    i, j = np.meshgrid(np.arange(nx - (offset > 0)), np.arange(1, N + 1), indexing="ij")
    x = np.stack([(i + 0.5 + offset) * dx, (j + 0.5) * dx], axis=-1).reshape(-1, 2)
    L = (N + 1) * dx
    v = np.zeros_like(x)
    v[:, 0] = np.sin(math.pi * (x[:, 1] - 0.5 * dx) / L)
    dt, T = 0.05, 20.0
    for _ in range(int(round(T / dt))):
        a, _, _ = _run(x, v, solid, nu / dx**2, True, relax=SUBCELL_RATE * nu / dx**2)  # no sub-cell spread here
        v += dt * a
    expected = math.exp(-shear_decay_rate(nu, L) * T)
    assert expected < 0.95  # a real decay
    np.testing.assert_allclose(v[:, 0] / np.sin(math.pi * (x[:, 1] - 0.5 * dx) / L), expected, rtol=2e-3)
    np.testing.assert_allclose(v[:, 1], 0.0, atol=1e-12)


def test_free_slip_walls_do_not_damp_the_channel_flow_mode_by_themselves():
    """Without no-slip a uniform stream along the walls feels nothing (no ghost at rest)."""
    solid = np.zeros((8, 12), bool)
    solid[:, 0] = solid[:, -1] = True
    i, j = np.meshgrid(np.arange(8), np.arange(1, 11), indexing="ij")
    x = np.stack([i + 0.5, j + 0.5], axis=-1).reshape(-1, 2).astype(float)
    v = np.tile([1.0, 0.0], (len(x), 1))
    a_free, _, _ = _run(x, v, solid, 1.0, False)
    a_no_slip, _, _ = _run(x, v, solid, 1.0, True)
    np.testing.assert_allclose(a_free, 0.0, atol=1e-12)
    assert (a_no_slip[:, 0] < -0.1).sum() == 2 * 8  # the rows beside both walls are braked


def test_subcell_damping_relaxes_particles_sharing_a_cell_to_their_mean():
    """Two particles at one point of an otherwise empty grid: no flux (one cell each way has the
    same velocity), and each relaxes towards the mass-weighted mean at the sub-cell rate."""
    x = np.array([[5.3, 4.6], [5.3, 4.6]])
    v = np.array([[1.0, -2.0], [-3.0, 0.5]])
    a, _, _ = _run(x, v, np.zeros((10, 10), bool), 0.0, False, relax=4.0)
    np.testing.assert_allclose(a, -4.0 * (v - v.mean(axis=0)), atol=1e-12)
    np.testing.assert_allclose(a.sum(axis=0), 0.0, atol=1e-12)


def test_monaghan_viscosity_value():
    assert monaghan_kinematic_viscosity(0.08, 1.0, 40.0) == pytest.approx(0.4)
