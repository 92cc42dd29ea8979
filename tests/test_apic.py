"""The APIC grid fluid (nnsph.apic): rest, free fall, the projection, walls, hydrostatics, the dam
break against Koshizuka & Oka, APIC against PIC, MIC(0)-PCG against scipy, the NaN check.
Small scenes, one thread: the file runs in well under a minute with Numba's compile."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from nnsph.apic import mac, multigrid, projection, step
from nnsph.apic.solver import APICOptions, APICSolver
from nnsph.eval.single import escaped, in_solids, late_speed, volume_error
from nnsph.run import simulate
from nnsph.scene.config import scene_from_dict
from nnsph.scene.seeding import initial_fluid
from nnsph.solver import SolverError
from nnsph.sph.boundary import boundary_particles

_spec = importlib.util.spec_from_file_location("dam_break_validation",
                                               Path(__file__).parents[1] / "validation" / "dam_break.py")
dam_break = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dam_break)



def run_frames(scene, frames=None, options=APICOptions(), initial=None, solver=None, threads=None):
    """(trajectory, solver, seconds of the frame loop) of an APIC run through the one frame loop."""
    res = simulate(scene, solver or APICSolver(scene, initial, options), frames=frames, progress=False,
                   threads=threads)
    return res.trajectory, res.solver, res.seconds

def _pool(nx=24, ny=16, depth=10, frames=60):
    return scene_from_dict({"name": "apic_pool", "domain": {"cells": [nx, ny]},
                            "fluid": [{"min": [1, 1], "max": [nx - 1, 1 + depth], "hydrostatic": True}],
                            "time": {"frames": frames}})


def _dam(obstacle=True):
    return scene_from_dict({"name": "apic_dam", "domain": {"cells": [32, 24]},
                            "fluid": [{"min": [20, 1], "max": [31, 15]}],
                            "obstacle": [{"min": [10, 1], "max": [12, 5]}] if obstacle else [],
                            "time": {"frames": 90}})


@pytest.fixture(scope="module")
def pool_run():
    scene = _pool()
    traj, solver, _ = run_frames(scene)
    return scene, traj, solver


def test_options_are_validated():
    with pytest.raises(ValidationError):
        APICOptions(cfl=5.0)
    with pytest.raises(ValidationError):
        APICOptions(smoothing=1.0)
    with pytest.raises(ValidationError):
        APICOptions(transfer="mpm")
    assert APICOptions().transfer == "apic" and APICOptions().volume == "two_sided"


def test_contract_layout_and_counters(pool_run):
    scene, traj, solver = pool_run
    x0, _ = initial_fluid(scene)
    assert solver.n_fluid == len(x0) and solver.name == "apic" and solver.reports_force is False
    np.testing.assert_array_equal(solver.boundary, boundary_particles(scene.solid_mask(), scene.dx))
    assert traj.n_frames == scene.time.frames and traj.attrs["status"] == "ok"
    np.testing.assert_allclose(traj.times, np.arange(traj.n_frames) / scene.time.fps)
    c = solver.counters()
    assert c["steps"] >= traj.n_frames - 1 and c["n_clipped"] >= 0
    fr = solver.frame()
    assert fr.x.shape == (solver.n_fluid, 2) and fr.rho.shape == (solver.n_fluid,) and not fr.f.any()


def test_resting_pool_stays_at_rest(pool_run):
    scene, traj, solver = pool_run
    assert late_speed(traj, scene.dx) < 0.05  # cells / s
    vol = volume_error(traj, solver.params.m, scene.dx, scene.shape)
    assert vol.mean() < 0.003
    fl, half = traj.fluid, traj.n_frames // 2
    # WCSPH's hydrostatic seeding is compressed by ~0.3%: the incompressible pool relaxes it once
    # (the top rises 0.03 cells), then creeps by at most 0.05 cells in a second (measured 0.04)
    assert np.abs(traj.positions[-1, fl] - traj.positions[0, fl]).max() < 0.1 * scene.dx
    assert np.abs(traj.positions[-1, fl] - traj.positions[half, fl]).max() < 0.05 * scene.dx


def test_hydrostatic_pressure(pool_run):
    scene, traj, solver = pool_run
    fl = traj.fluid
    y, p = traj.positions[-1, fl, 1], traj.pressures[-1, fl]
    surface = y.max() + 0.5 * scene.dx
    depth = surface - y
    deep = depth > 2 * scene.dx
    expected = scene.physics.rest_density * 9.81 * depth[deep]
    assert np.abs(p[deep] - expected).mean() / expected.mean() < 0.05
    assert np.median(np.abs(p[deep] / expected - 1.0)) < 0.05


def test_free_fall_is_exact():
    scene = scene_from_dict({"name": "apic_fall", "domain": {"cells": [40, 80]},
                             "fluid": [{"min": [14, 60], "max": [26, 72], "velocity": [1.5, 2.0]}],
                             "time": {"fps": 30}})
    x0, v0 = initial_fluid(scene)
    solver = APICSolver(scene)
    g = np.array(scene.physics.gravity)
    for k in range(1, 31):  # 1 s: the block falls ~ 3 cells, no wall within reach
        t = k / 30
        solver.advance(t)
        fr = solver.frame()
        np.testing.assert_allclose(fr.x, x0 + v0 * t + 0.5 * g * t * t, rtol=0, atol=1e-10)
        np.testing.assert_allclose(fr.v, v0 + g * t, rtol=0, atol=1e-10)
    assert solver.counters()["n_clipped"] == 0


@pytest.mark.parametrize("pressure_solver", ["mic0", "mgpcg"])
def test_projection_leaves_divergence_below_tolerance(pressure_solver):
    scene = _dam()
    solver = APICSolver(scene, options=APICOptions(pressure_solver=pressure_solver))
    for k in range(1, 16):
        solver.advance(k / 30)
    ws, opt, tol = solver.ws, solver.options, 1e-8
    step.grid_velocities(ws, solver.g)
    mac.add_body_force(ws.v, ws.v_valid, -9.81 * 0.02)
    step.project(ws, 0.02, opt, tol, 2000)
    assert ws.pcg_iterations > 0
    div = np.zeros(ws.shape)
    projection.divergence(ws.flags, ws.u, ws.v, div)
    fluid = ws.flags == mac.FLUID
    bmax = np.abs(ws.b[:ws.m]).max()
    assert np.abs(div - ws.target)[fluid].max() <= tol * bmax
    assert np.abs(div - ws.target)[fluid].max() < 1e-6  # cells / s, against velocities of ~10


def test_pcg_solvers_agree_with_spsolve():
    import scipy.sparse.linalg as spla

    scene = _dam()
    solver = APICSolver(scene)
    for k in range(1, 11):
        solver.advance(k / 30)
    ws = solver.ws
    step.grid_velocities(ws, solver.g)
    ws.target.fill(0.0)
    m = projection.assemble(ws.flags, ws.phi_all, ws.u, ws.v, ws.target, ws.index, ws.cells, ws.nbr, ws.diag, ws.b)
    it, res = projection.pcg(m, ws.nbr, ws.diag, ws.b, ws.qc, ws.precon, ws.r, ws.zz, ws.s, ws.tmp, 1e-13, 5000,
                             False)
    assert it > 0 and res <= 1e-13
    A = projection.scipy_matrix(m, ws.nbr, ws.diag)
    q = spla.spsolve(A.tocsc(), ws.b[:m])
    assert np.abs(ws.qc[:m] - q).max() <= 1e-8 * np.abs(q).max()
    H = multigrid.Hierarchy(*ws.shape)  # and the multigrid-preconditioned CG (the solver from 6000 fluid cells)
    it, res = multigrid.mgpcg(ws.flags, m, ws.cells, ws.nbr, ws.diag, ws.b, ws.qc, ws.r, ws.zz, ws.s, ws.tmp, H.shape,
                              H.off, H.box, H.flags, H.diag, H.inv, H.x, H.b, H.r, 1e-13, 500, False)
    assert 0 < it < 30 and res <= 1e-13
    assert np.abs(ws.qc[:m] - q).max() <= 1e-8 * np.abs(q).max()


def test_dam_break_conserves_particles_and_stays_out_of_solids():
    scene = _dam()
    traj, solver, _ = run_frames(scene)
    assert traj.attrs["status"] == "ok" and traj.positions.shape[1] == solver.n_fluid + len(solver.boundary)
    assert np.isfinite(traj.positions).all()
    assert in_solids(traj, scene.solid_mask(), scene.dx).max() == 0
    assert escaped(traj, scene.shape, scene.dx).max() == 0
    assert solver.counters()["n_clipped"] / (solver.n_fluid * solver.counters()["steps"]) < 1e-3


def test_dam_break_front_against_koshizuka_oka():
    L, g = 16, 9.81
    t_end = 3.05 / math.sqrt(2 * g / L)
    scene = scene_from_dict({"name": "apic_dam_validation", "domain": {"cells": [4 * L + 2, int(2.5 * L) + 2]},
                             "fluid": [{"min": [1, 1], "max": [1 + L, 1 + 2 * L]}],
                             "time": {"fps": 60.0, "frames": int(math.ceil(t_end * 60)) + 1}})
    traj, _, _ = run_frames(scene)
    assert traj.attrs["status"] == "ok"
    front = traj.positions[:, traj.fluid, 0].max(axis=1) + 0.5 - 1.0
    T, Z = traj.times * math.sqrt(2 * g / L), front / L
    ref = dam_break.load_reference()
    assert dam_break.max_deviation(T, Z, ref["koshizuka_oka_1996"]) <= 0.10


def _disc_momentum(transfer: str) -> float:
    scene = scene_from_dict({"name": "apic_disc", "domain": {"cells": [48, 48]},
                             "fluid": [{"min": [20, 20], "max": [28, 28]}],
                             "physics": {"gravity": [0.0, 0.0]}, "time": {"fps": 30}})
    c, R, omega = np.array([24.0, 24.0]), 8.0, 1.5
    ij = np.stack(np.meshgrid(np.arange(48) + 0.5, np.arange(48) + 0.5, indexing="ij"), -1).reshape(-1, 2)
    x = ij[np.linalg.norm(ij - c, axis=1) < R]
    r = x - c
    v = omega * np.stack([-r[:, 1], r[:, 0]], axis=1)
    L0 = np.sum(r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0])
    solver = APICSolver(scene, (x, v), APICOptions(transfer=transfer))
    for k in range(1, 16):
        solver.advance(k / 30)
    fr = solver.frame()
    r = fr.x - fr.x.mean(axis=0)
    return float(np.sum(r[:, 0] * fr.v[:, 1] - r[:, 1] * fr.v[:, 0]) / L0)


def test_apic_keeps_angular_momentum_better_than_pic():
    apic, pic = _disc_momentum("apic"), _disc_momentum("pic")
    assert abs(1 - apic) < 0.5 * abs(1 - pic)
    assert abs(1 - apic) < 0.05 and pic < 0.9


def test_nan_raises_solver_error():
    solver = APICSolver(_pool(frames=5))
    solver.advance(1 / 30)
    solver.ws.V[3, 0] = np.nan
    with pytest.raises(SolverError) as err:
        solver.advance(2 / 30)
    assert err.value.check == "nan"
    with pytest.raises(SolverError) as err:
        APICSolver(_pool(frames=5), (np.full((4, 2), np.nan), np.zeros((4, 2))))
    assert err.value.check == "nan"


def test_idp_volume_option_holds_a_pool_at_rest():
    scene = _pool(frames=20)
    traj, solver, _ = run_frames(scene, options=APICOptions(volume="idp"))
    assert traj.attrs["status"] == "ok"
    assert late_speed(traj, scene.dx) < 0.05
    assert volume_error(traj, solver.params.m, scene.dx, scene.shape).mean() < 0.003
