"""WCSPH physics: rest density, momentum symmetry, conservation, stillness, blow-up detection."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nnsph.run import simulate
from nnsph.scene.config import load_scene, scene_from_dict
from nnsph.sph.boundary import enforce_collisions, lattice_sum, particle_mass
from nnsph.sph.forces import pressure_force, viscosity
from nnsph.sph.neighbours import CellGrid, sort_by_cell
from nnsph.simulation import make_simulation


def small_scene(**extra):
    d = {"domain": {"cells": [24, 24], "wall": 1}, "fluid": [{"min": [1, 1], "max": [9, 13]}]}
    for k, v in extra.items():
        d.setdefault(k, {}).update(v)
    return scene_from_dict(d)


def test_mass_calibration_gives_rest_density_everywhere():
    # issue 2: with m = rho0 dx^2 the lattice sums to 1.0008 rho0; the calibrated mass gives rho0
    assert lattice_sum(1.0, 1.0) == pytest.approx(1.0008, abs=2e-4)
    assert particle_mass(1000.0, 1.0, 1.0) == pytest.approx(1000.0 / lattice_sum(1.0, 1.0))
    scene = scene_from_dict({"domain": {"cells": [20, 20]}, "fluid": [{"min": [1, 1], "max": [19, 19]}],
                             "physics": {"gravity": [0.0, 0.0], "sound_speed": 100.0}})
    sim = make_simulation(scene)
    sim.prepare()
    # a box full of fluid without gravity: every particle, wall neighbours included, is at rest
    # density, so nothing pushes
    assert np.allclose(sim.rho, 1000.0, rtol=1e-9)
    assert np.abs(sim.f_p).max() < 1e-6 * sim.params.m * 9.81


def _cluster(seed, n=200):
    rng = np.random.default_rng(seed)
    x = rng.uniform(5.0, 12.0, (n, 2))
    grid = CellGrid.for_domain(20.0, 20.0, 1.0)
    cell_of, start, order = np.empty(n, np.int64), np.empty(grid.n_cells + 1, np.int64), np.empty(n, np.int64)
    sort_by_cell(x, 1.0, grid.ncx, grid.ncy, cell_of, start, order)
    xs = x[order].copy()
    empty_b = np.zeros((0, 2))
    start_b = np.zeros(grid.n_cells + 1, np.int64)
    return rng, xs, start, empty_b, start_b, grid


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000))
def test_internal_forces_conserve_momentum(seed):
    rng, xs, start, xb, start_b, grid = _cluster(seed)
    n = len(xs)
    rho = rng.uniform(900.0, 1100.0, n)
    p = rng.uniform(0.0, 1e5, n)
    f = np.empty((n, 2))
    pressure_force(xs, p / rho**2, start, xb, np.zeros(0), start_b, 1.0, grid.ncx, grid.ncy, 1.0, 1.0, 1.0, f)
    assert np.abs(f.sum(axis=0)).max() < 1e-9 * np.abs(f).sum()      # pairwise antisymmetric
    v = rng.normal(0.0, 3.0, (n, 2))
    a = np.empty((n, 2))
    viscosity(xs, v, rho, start, xb, start_b, 1.0, grid.ncx, grid.ncy, 1.0, 1.0, 1.0, 0.1, 50.0, True, a)
    assert np.abs(a.sum(axis=0)).max() < 1e-9 * np.abs(a).sum()
    # viscosity only dissipates: d/dt of kinetic energy = sum m v . a <= 0
    assert float((v * a).sum()) <= 0.0


def test_mass_and_count_conserved_and_no_particle_in_solids():
    scene = load_scene("dam_break")
    res = simulate(scene, frames=25, progress=False)
    assert res.ok, res.status
    tr = res.trajectory
    fl = tr.kinds == 0
    n0 = int(fl.sum())
    assert tr.positions.shape[1] == fl.size and n0 == 512
    # all fluid particles stay in non-solid cells and inside the domain
    solid = scene.solid_mask()
    ij = np.floor(tr.positions[:, fl]).astype(int)
    assert (ij >= 0).all() and (ij[..., 0] < 64).all() and (ij[..., 1] < 64).all()
    assert not solid[ij[..., 0], ij[..., 1]].any()
    # the column has started to collapse (gravity acts; the run is not frozen)
    assert tr.positions[-1, fl, 0].min() < tr.positions[0, fl, 0].min() - 2.0
    # particle mass is constant, so mass is the count times m; per-frame count is the array width
    assert np.isfinite(tr.positions).all()


@pytest.fixture(scope="module")
def resting_pool():
    """The thesis resting pool (1240 particles, 20 cells deep) for 10 s, as validation/hydrostatic.py."""
    scene = load_scene("resting_fluid", ["time.frames=301"])
    res = simulate(scene, progress=False, threads=1)
    assert res.ok, res.status
    return scene, res.trajectory


def test_resting_pool_stays_still(resting_pool):
    scene, tr = resting_pool
    fl = tr.kinds == 0
    x = tr.positions[:, fl]
    speed = np.linalg.norm(tr.velocities[:, fl], axis=-1).mean(axis=1)
    # measured: at most 0.21 cells/s in any frame, 0.104 over the second half, against ~14 cells/s
    # free-fall speeds in the dam break
    assert speed.max() < 0.3
    assert speed[len(speed) // 2:].mean() < 0.15
    # the pool neither sinks nor sloshes: centre of mass within 0.03 cells (measured), surface level
    com = x.mean(axis=1)
    assert np.abs(com - com[0]).max() < 0.1
    cols = np.floor(x[-1, :, 0]).astype(int)
    tops = np.array([x[-1, cols == c, 1].max() for c in np.unique(cols)])
    assert tops.max() - tops.min() < 1.0  # cells (measured 0.29)
    assert np.linalg.norm(x[-1] - x[0], axis=-1).mean() < 0.6  # slow drift only (measured 0.5)
    rho = tr.densities[-1, fl] / 1000.0
    assert abs(rho.mean() - 1.0) < 0.01


def test_resting_pool_has_the_hydrostatic_pressure_profile(resting_pool):
    """Pressure against depth, averaged over the last 3 s (sound waves), is rho0 g d: within 6%
    at every depth below 3 cells and 3% on average (measured 4.4% and 1.8%)."""
    scene, tr = resting_pool
    fl = tr.kinds == 0
    sel = tr.times >= tr.times[-1] - 3.0
    top = scene.fluid_height() + scene.domain.wall * scene.dx  # free surface at rest
    depth = (top - tr.positions[sel][:, fl, 1]).ravel()
    p = tr.pressures[sel][:, fl].ravel()
    rows = np.floor(depth).astype(int)
    deep = rows >= 3
    n = np.bincount(rows[deep])
    ok = n > 0
    p_mean = np.bincount(rows[deep], weights=p[deep])[ok] / n[ok]
    d_mean = np.bincount(rows[deep], weights=depth[deep])[ok] / n[ok]
    rel = np.abs(p_mean / (1000.0 * 9.81 * d_mean) - 1.0)
    assert len(rel) >= 15  # every row from depth 3 to the floor
    assert rel.max() < 0.06 and rel.mean() < 0.03


def test_order_of_particles_does_not_matter():
    scene = small_scene()
    from nnsph.scene.seeding import initial_fluid

    x0, v0 = initial_fluid(scene)
    perm = np.random.default_rng(3).permutation(len(x0))
    a = make_simulation(scene)
    b = make_simulation(scene, x0=x0[perm], v0=v0[perm])
    for _ in range(200):
        a.step()
        b.step()
    xa = np.empty_like(a.x)
    xb = np.empty_like(b.x)
    a.unsorted(a.x, xa)
    b.unsorted(b.x, xb)
    assert np.allclose(xa[perm], xb, atol=1e-9)


def test_blow_up_stops_with_diagnostic_and_keeps_frames():
    scene = small_scene(time={"dt": 0.05, "fps": 30.0})       # 12x the CFL limit
    res = simulate(scene, frames=50, progress=False)
    assert not res.ok
    assert "check failed at step" in res.status
    assert res.trajectory.n_frames >= 1
    assert np.isfinite(res.trajectory.positions).all()


@settings(max_examples=200, deadline=None)
@given(st.floats(1.0, 11.0), st.floats(1.0, 11.0), st.floats(-300, 300), st.floats(-300, 300))
def test_collision_enforcement_never_enters_solids(px, py, vx, vy):
    solid = np.zeros((12, 12), dtype=bool)
    solid[0, :] = solid[-1, :] = solid[:, 0] = solid[:, -1] = True
    solid[4:7, 3:6] = True
    x = np.array([[px, py]])
    if solid[int(px), int(py)]:
        return
    v = np.array([[vx, vy]])
    clipped = np.zeros(1, np.int8)
    dt = 0.01
    enforce_collisions(x, v, dt, solid, 1.0, clipped)
    nx, ny = x[0] + dt * v[0]
    assert not solid[int(np.floor(nx)), int(np.floor(ny))]


def test_fused_pressure_viscosity_pass_equals_separate_passes():
    from nnsph.pressure.wcsph import WCSPHPressure

    scene = load_scene("dam_break")
    a = make_simulation(scene, WCSPHPressure(fuse=True))
    b = make_simulation(scene, WCSPHPressure(fuse=False))
    for _ in range(300):
        a.step()
        b.step()
    a.prepare()
    b.prepare()
    assert np.allclose(a.f_p, b.f_p, rtol=1e-9, atol=1e-9 * np.abs(a.f_p).max())
    assert np.allclose(a.a_visc, b.a_visc, rtol=1e-9, atol=1e-9 * np.abs(a.a_visc).max())
    assert np.allclose(a.x, b.x, atol=1e-9)


@pytest.mark.parametrize("gamma", [1.0, 7.0, 7.5])
def test_tait_equation_of_state(gamma):
    from nnsph.sph.eos import pressure

    rho = np.linspace(950.0, 1100.0, 301)
    p, a = np.empty_like(rho), np.empty_like(rho)
    pressure(rho, 1000.0, 9e6, gamma, p, a)
    ref = np.maximum(9e6 * ((rho / 1000.0) ** gamma - 1.0), 0.0)       # clamped at 0 (thesis 4.1.2)
    assert np.allclose(p, ref, rtol=1e-12, atol=1e-6)
    assert np.allclose(a, ref / rho**2, rtol=1e-12, atol=1e-12)
    assert (p[rho < 1000.0] == 0).all()
