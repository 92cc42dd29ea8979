"""The network-free grid-EOS pressure force (`--model grid_eos`): energy consistency and use."""

import numpy as np

from nnsph.pressure.grid_eos import GridEOSPressure, grid_energy
from nnsph.pressure.factory import pressure_model
from nnsph.run import simulate
from nnsph.scene.config import scene_from_dict
from nnsph.simulation import make_simulation
from nnsph.sph.params import SPHParams

SCENE = {"name": "box", "domain": {"cells": [24, 24], "wall": 1}, "fluid": [{"min": [3, 1], "max": [11, 14]}],
         "obstacle": [{"min": [14, 1], "max": [16, 5]}], "physics": {"sound_speed": 120.0}}


def _energy(gp, x):
    rho = gp.density_grid(x).copy()
    return grid_energy(rho, gp.rho_rest, gp.P.B, gp.P.gamma, gp.rho_scale, gp.dx)


def test_force_is_minus_the_gradient_of_the_grid_energy():
    """f_i = -dE/dx_i for E = sum_c dx^2 psi(rho_c): the force is conservative, it cannot pump energy."""
    sc = scene_from_dict(SCENE)
    gp = GridEOSPressure(sc, SPHParams.from_scene(sc))
    rng = np.random.default_rng(0)
    x0 = np.mgrid[3.5:11, 1.5:14].reshape(2, -1).T * 1.0
    x0 = x0 + rng.uniform(-0.2, 0.2, x0.shape) - [0, 0.3]  # disordered and compressed onto the floor
    sim = make_simulation(sc, gp, x0=x0, v0=np.zeros_like(x0))
    sim.prepare()
    f = sim.f_p.copy()
    assert np.abs(f).max() > 1e3  # the compressed fluid pushes
    eps = 1e-5
    for i in rng.choice(len(sim.x), 12, replace=False):
        for k in range(2):
            xp, xm = sim.x.copy(), sim.x.copy()
            xp[i, k] += eps
            xm[i, k] -= eps
            fd = -(_energy(gp, xp) - _energy(gp, xm)) / (2 * eps)
            assert np.isclose(f[i, k], fd, rtol=2e-4, atol=1e-6 * np.abs(f).max()), (i, k, f[i, k], fd)


def test_rest_lattice_feels_no_force_and_presets_load():
    sc = scene_from_dict({**SCENE, "fluid": [{"min": [3, 3], "max": [11, 11]}], "obstacle": []})
    pm = pressure_model(sc, "grid_eos")
    assert isinstance(pm, GridEOSPressure)
    sim = make_simulation(sc, pm)  # a lattice away from walls: partition of unity, rho = rho_rest inside
    sim.prepare()
    assert np.allclose(pm.rho[5:9, 5:9], pm.rho_rest, rtol=1e-12)
    assert np.abs(sim.f_p).max() < 1e-6 * sim.params.m * 9.81  # no spurious lattice pressure (thesis 6.1)
    box = scene_from_dict(SCENE)
    res = simulate(box, pressure_model(box, "grid_eos"), frames=5, progress=False)
    assert res.ok and np.isfinite(res.trajectory.positions).all() and res.trajectory.pressure_forces[1:].any()
