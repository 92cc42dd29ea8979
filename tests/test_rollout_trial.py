"""The differentiable model step of `validation/rollout_trial.py` against the package (issue 7).

The trial trains the network through a torch copy of the model simulation's step; what it
learns only carries over if that copy computes what `NeuralPressure` and the solver compute.
Each part is checked against the package's own implementation, and the gradient against a
finite difference."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from nnsph.eval.metrics import sph_density
from nnsph.neural.pressure import NeuralPressure, bundled_model_path
from nnsph.nn.modelfile import load_model
from nnsph.sph.boundary import enforce_collisions
from nnsph.sph.solver import SPHParams, make_simulation

_spec = importlib.util.spec_from_file_location("rollout_trial", Path(__file__).parents[1] / "validation" / "rollout_trial.py")
rt = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rt)


@pytest.fixture(scope="module")
def setup():
    scene = rt.training_scene(1)  # a column with a floor obstacle
    assert scene.obstacle
    lm = load_model(bundled_model_path())
    st = rt.TorchModelStep(scene, rt.double_net(lm), lm.input_divisors.numpy(), lm.force_max, lm.meta["feature_spec"]["p0"])
    (xw, vw), = rt.wcsph_windows(scene, 0.31, 3, every=300)[-1:]  # a collapsing column, t = 0.3 s
    return scene, lm, st, xw, vw


def test_pressure_force_and_viscosity_match_the_package(setup):
    scene, lm, st, xw, vw = setup
    sim = make_simulation(scene, NeuralPressure(scene, lm), x0=xw[0], v0=vw[0])
    sim.prepare()
    f_pkg = sim.unsorted(sim.f_p, np.empty_like(sim.f_p))
    a_pkg = sim.unsorted(sim.a_visc, np.empty_like(sim.a_visc))
    x, v = torch.as_tensor(xw[0]), torch.as_tensor(vw[0])
    with torch.no_grad():
        f, rho = st.pressure_force(x)
        a = st.viscosity(x, v, rho, st.pairs(x))
    assert np.abs(f_pkg).max() > 0 and np.abs(a_pkg).max() > 0
    # the package's network runs in float32: agreement to float32 precision of the outputs
    assert np.abs(f.numpy() - f_pkg).max() <= 1e-4 * np.abs(f_pkg).max()
    assert np.allclose(rho.numpy(), sim.unsorted(sim.rho, np.empty(sim.n_fluid)), rtol=1e-12)
    assert np.allclose(a.numpy(), a_pkg, rtol=1e-9, atol=1e-9 * np.abs(a_pkg).max())


def test_compression_matches_the_metric(setup):
    scene, _, st, xw, _ = setup
    P = SPHParams.from_scene(scene)
    x = xw[0]
    xb = st.xb.numpy()
    rho = sph_density(np.vstack([x, xb]), np.concatenate([np.full(len(x), P.m), np.full(len(xb), P.mb)]), P.h)[: len(x)]
    want = np.maximum(rho / P.rho0 - 1.0, 0.0).mean()
    with torch.no_grad():
        got = float(st.sph_compression(torch.as_tensor(x), st.pairs(torch.as_tensor(x))))
    # rho agrees to ~1e-8 (fastmath sums in the metric); rho / rho0 - 1 ~ 5e-4 magnifies that 2000x
    assert want > 0 and got == pytest.approx(want, rel=1e-4)


def test_collision_mask_matches_enforce_collisions(setup):
    scene, _, st, _, _ = setup
    rng = np.random.default_rng(0)
    n = 4000
    x = np.column_stack([rng.uniform(0.5, 63.5, n), rng.uniform(0.5, 12.0, n)])  # walls and the obstacle
    x = x[~scene.solid_mask()[x[:, 0].astype(int), x[:, 1].astype(int)]]
    v = rng.normal(0.0, 300.0, x.shape)  # up to ~1 cell per step: many hits
    mask = st.collision_mask(x, v)
    v_pkg = v.copy()
    enforce_collisions(x.copy(), v_pkg, st.P.dt, scene.solid_mask(), 1.0 / scene.dx, np.zeros(len(x), np.int8))
    assert (mask == 0).any() and (mask == 1).any()
    assert np.array_equal(v * mask, v_pkg)


@pytest.mark.parametrize("base", [None, "grid_eos"])
def test_rollout_gradient_matches_finite_difference(setup, base):
    """The rollout cost's gradient in a last-layer weight equals a central difference (also with
    the grid EOS under the network)."""
    scene, lm, st, xw, vw = setup
    if base:
        st = rt.TorchModelStep(scene, rt.double_net(lm), lm.input_divisors.numpy(), lm.force_max,
                               lm.meta["feature_spec"]["p0"], base=base)
    w = st.net.linears[-1].weight
    c, _, _ = st.rollout_cost(xw, vw, lam=1.0)
    c.backward()
    g = float(w.grad[0, 3])
    eps = 1e-5
    with torch.no_grad():
        w[0, 3] += eps
        cp = float(st.rollout_cost(xw, vw, lam=1.0)[0])
        w[0, 3] -= 2 * eps
        cm = float(st.rollout_cost(xw, vw, lam=1.0)[0])
        w[0, 3] += eps
    st.net.zero_grad()
    assert abs(g) > 0
    assert g == pytest.approx((cp - cm) / (2 * eps), rel=1e-4)


def test_grid_eos_base_matches_the_package(setup):
    """--base grid_eos: the torch grid-EOS force and density equal `GridEOSPressure`'s, and the
    torch composite equals the package's `GridEOSResidual` (grid EOS + network), which a model
    file with "base": "grid_eos" gets from `neural_pressure_model`."""
    from nnsph.neural.grid_pressure import GridEOSPressure, GridEOSResidual

    scene, lm, _, xw, vw = setup
    st = rt.TorchModelStep(scene, rt.double_net(lm), lm.input_divisors.numpy(), lm.force_max,
                           lm.meta["feature_spec"]["p0"], base="grid_eos")
    sim = make_simulation(scene, GridEOSPressure(scene), x0=xw[0], v0=vw[0])
    sim.prepare()
    f_geos = sim.unsorted(sim.f_p, np.empty_like(sim.f_p))
    x = torch.as_tensor(xw[0])
    with torch.no_grad():
        f_t, rho_t = st.grid_eos_force(x)
        f_sum, rho_sum = st.pressure_force(x)
        f_net, _ = st.network_force(x)
    assert np.abs(f_geos).max() > 0
    assert np.allclose(f_t.numpy(), f_geos, rtol=1e-9, atol=1e-9 * np.abs(f_geos).max())
    assert np.allclose(rho_t.numpy(), sim.unsorted(sim.rho, np.empty(sim.n_fluid)), rtol=1e-12)
    assert np.array_equal(rho_sum.numpy(), rho_t.numpy())  # the viscosity reads the grid EOS's density
    assert np.abs(f_net.numpy()).max() > 0.01 * np.abs(f_geos).max()  # both parts count here
    sim2 = make_simulation(scene, GridEOSResidual(scene, lm), x0=xw[0], v0=vw[0])
    sim2.prepare()
    f_pkg = sim2.unsorted(sim2.f_p, np.empty_like(sim2.f_p))
    assert np.abs(f_sum.numpy() - f_pkg).max() <= 1e-4 * np.abs(f_pkg).max()


def test_base_in_the_model_file_selects_the_composite(setup, tmp_path):
    from nnsph.neural.grid_pressure import GridEOSResidual
    from nnsph.neural.pressure import neural_pressure_model
    from nnsph.nn.modelfile import save_model

    scene, lm, _, _, _ = setup
    meta = {k: v for k, v in lm.meta.items() if k != "architecture"}
    save_model(tmp_path / "plain", lm.net, meta)
    save_model(tmp_path / "residual", lm.net, {**meta, "base": "grid_eos"})
    assert isinstance(neural_pressure_model(scene, tmp_path / "plain"), NeuralPressure)
    assert isinstance(neural_pressure_model(scene, tmp_path / "residual"), GridEOSResidual)
    save_model(tmp_path / "typo", lm.net, {**meta, "base": "grideos"})
    with pytest.raises(ValueError, match=r"typo.*field 'base' is 'grideos'; allowed: 'grid_eos'"):
        neural_pressure_model(scene, tmp_path / "typo")


def test_coarse_velocity_term_ignores_order_within_a_block(setup):
    """--coarse B compares block momenta: swapping two reference velocities inside one block leaves
    it unchanged, while the particle-by-particle term sees the swap."""
    _, _, st, xw, vw = setup
    x = torch.as_tensor(xw[1])
    blk = (x[:, 0] // 4).long() * 100 + (x[:, 1] // 4).long()
    same = torch.nonzero(blk == blk[0]).reshape(-1)
    i, j = int(same[0]), int(same[1])
    v = torch.as_tensor(vw[1])
    v2 = v.clone()
    v2[[i, j]] = v[[j, i]]
    assert not torch.equal(v[i], v[j])
    assert torch.allclose(st.block_sums(x, v, 4), st.block_sums(x, v2, 4), rtol=0, atol=1e-9)
    assert torch.allclose(st.block_sums(x, v, 4).sum(0), v.sum(0))  # every particle counted once
    with torch.no_grad():
        c1 = st.rollout_cost(xw, vw, 0.0, coarse=4)[1]
        c0 = st.rollout_cost(xw, vw, 0.0)[1]
    assert c1 > 0 and c0 > 0
