"""Neural pressure force: oracle round trip, bias removal, collisions, fused MLP, short runs."""

import numba
import numpy as np
import pytest
import torch
from conftest import build_tiny_model, tiny_scene
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nnsph.grid.features import GridWorkspace, active_cells, cell_features_at, flag_grid
from nnsph.models.mlp_fused import FusedMLP, TorchMLP
from nnsph.models.modelfile import bundled_model_path
from nnsph.pressure.factory import pressure_model
from nnsph.pressure.mlp import NeuralPressure, active_cells_separable, debias_to_grid
from nnsph.pressure.oracle import OraclePressure
from nnsph.models.mlp import MLP, xavier_init_
from nnsph.models.modelfile import ModelFileError, ModelSpecError, load_model
from nnsph.run import simulate
from nnsph.pressure.wcsph import WCSPHPressure
from nnsph.simulation import make_simulation
from nnsph.sph.params import SPHParams

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return build_tiny_model(tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="module")
def moved_state():
    """Fluid positions and velocities after 150 WCSPH steps (the column is collapsing)."""
    sim = make_simulation(tiny_scene())
    for _ in range(150):
        sim.step()
    x, v = np.empty_like(sim.x), np.empty_like(sim.v)
    return sim.unsorted(sim.x, x), sim.unsorted(sim.v, v)


# ---------------------------------------------------------------- NumPy references


def bilinear_weights(x, dx, nx, ny):
    """Cells [n, 4] and weights [n, 4] of bilinear interpolation among cell centres (clamped)."""
    u = np.clip(x[:, 0] / dx - 0.5, 0.0, nx - 1.0)
    v = np.clip(x[:, 1] / dx - 0.5, 0.0, ny - 1.0)
    i0 = np.minimum(u.astype(int), nx - 2)
    j0 = np.minimum(v.astype(int), ny - 2)
    fx, fy = u - i0, v - j0
    cells = np.stack([i0 * ny + j0, i0 * ny + j0 + 1, (i0 + 1) * ny + j0, (i0 + 1) * ny + j0 + 1], axis=1)
    w = np.stack([(1 - fx) * (1 - fy), (1 - fx) * fy, fx * (1 - fy), fx * fy], axis=1)
    return cells, w


def splat_then_interpolate(x, f, dx, shape):
    """Thesis 4.1.4 then 4.4: F_c = sum_j w_c(x_j) f_j, then f_i = sum_c w_c(x_i) F_c."""
    cells, w = bilinear_weights(x, dx, *shape)
    F = np.zeros((shape[0] * shape[1], 2))
    np.add.at(F, cells.ravel(), (w[..., None] * f[:, None, :]).reshape(-1, 2))
    return (w[..., None] * F[cells]).sum(axis=1), F.reshape(*shape, 2)


# ---------------------------------------------------------------- oracle


def test_oracle_reproduces_splatted_and_interpolated_wcsph_forces(moved_state):
    sc = tiny_scene()
    x, v = moved_state
    wc = make_simulation(sc, WCSPHPressure(), x0=x, v0=v)
    wc.prepare()
    orc = make_simulation(sc, OraclePressure(sc), x0=x, v0=v)
    orc.prepare()
    assert np.array_equal(wc.ids, orc.ids)  # same sort, so the same particle in every slot
    f = wc.f_p
    assert np.abs(f).max() > 1e3  # a real, nonzero force field
    ref, F = splat_then_interpolate(wc.x, f, sc.dx, sc.shape)
    scale = np.abs(f).max()
    assert np.allclose(orc.f_p, ref, rtol=0, atol=1e-12 * scale)
    # ... and with the pipeline's own functions (the training targets of nnsph.data.generate)
    ws = GridWorkspace(sc.shape, sc.dx, sc.h)
    targets = ws.forces_to_grid(wc.x, f).copy()
    assert np.allclose(targets, F, atol=1e-12 * scale)
    assert np.allclose(ws.forces_to_particles(targets, wc.x), orc.f_p, atol=1e-12 * scale)
    # the round trip smooths: not the raw forces, but the same total force
    assert not np.allclose(orc.f_p, f, atol=1e-3 * scale)
    assert np.allclose(F.reshape(-1, 2).sum(0), f.sum(0), atol=1e-9 * scale)
    # density and pressure are WCSPH's (the viscosity sees the same rho as in WCSPH)
    assert np.array_equal(orc.rho, wc.rho) and np.array_equal(orc.p, wc.p)


# ---------------------------------------------------------------- neural step


def test_neural_grids_match_workspace_and_step4_is_plain_bilinear(model_dir, moved_state):
    sc = tiny_scene()
    x, v = moved_state
    nm = NeuralPressure(sc, SPHParams.from_scene(sc), load_model(model_dir))
    sim = make_simulation(sc, nm, x0=x, v0=v)
    sim.prepare()
    P = SPHParams.from_scene(sc)
    ws = GridWorkspace(sc.shape, sc.dx, sc.h)
    pg = ws.pseudo_pressure_grid(sim.x, P.m, P.rho0, nm.p0, P.gamma)
    assert np.allclose(nm.ws.p_grid, pg, rtol=1e-12, atol=0)
    assert np.allclose(sim.rho, ws.rho, rtol=1e-12) and np.allclose(sim.p, ws.p, rtol=1e-12)
    cells, w = bilinear_weights(sim.x, sc.dx, *sc.shape)
    read = np.zeros(pg.size, bool)
    read[cells.ravel()] = True  # the cells the interpolation reads: the only ones evaluated
    active = active_cells(pg)
    assert nm.n_active == read[active].sum() > 0 and read[active].sum() < len(active)
    F = nm.ws.f_grid.reshape(-1, 2)
    assert not np.any(F[~read])
    assert np.allclose(sim.f_p, (w[..., None] * F[cells]).sum(axis=1), rtol=1e-12, atol=1e-9)
    # skipping the unread active cells is exact: same particle forces as evaluating them all
    F_all = nm.cell_forces(pg).reshape(-1, 2)
    assert nm.n_active == len(active) and np.any(F_all[~read])
    assert np.array_equal(F_all[read], F[read])
    assert np.array_equal((w[..., None] * F_all[cells]).sum(axis=1), (w[..., None] * F[cells]).sum(axis=1))


def test_bias_removal_gives_exactly_zero_for_zero_pressures(model_dir):
    sc = tiny_scene()
    model = load_model(model_dir)
    nm = NeuralPressure(sc, SPHParams.from_scene(sc), model)
    flags = flag_grid(sc.solid_mask())
    zero = np.zeros(sc.shape)
    cells = np.arange(zero.size)
    feats = np.empty((zero.size, 18), np.float32)
    cell_features_at(zero, flags, cells, feats)
    raw = model.predict(feats)
    assert np.abs(raw).max() > 1e-3 * model.force_max  # the network has a bias to remove ...
    # ... and removing it gives exactly zero, for any cells in any order (any block position)
    some = np.random.default_rng(0).permutation(cells)[:137]
    pred = nm.mlp.forward(np.ascontiguousarray(feats[some]), np.empty((len(some), 2), np.float32))
    f = np.zeros((zero.size, 2))
    debias_to_grid(pred, some, nm.bias, nm.force_max, f)
    assert not np.any(f)
    assert not np.any(nm.cell_forces(zero))  # no active cell: the step skips them all
    # a sparse fluid (one particle per 3 x 3 cells) has zero pseudo pressure everywhere: zero force
    g = np.arange(3.5, 20.0, 3.0)
    x = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    sim = make_simulation(sc, nm, x0=x, v0=np.zeros_like(x))
    sim.prepare()
    assert nm.n_active == 0 and not np.any(sim.f_p) and np.all(sim.rho > 0)


def test_cached_bias_equals_the_per_step_one(model_dir, moved_state):
    sc = tiny_scene()
    model = load_model(model_dir)
    nm = NeuralPressure(sc, SPHParams.from_scene(sc), model)
    sim = make_simulation(sc, nm, x0=moved_state[0], v0=moved_state[1])
    sim.prepare()
    pg = nm.ws.p_grid.copy()
    nm.cell_forces(pg)  # every active cell (the step evaluates only those the particles read)
    cells = active_cells(pg).copy()
    flags = flag_grid(sc.solid_mask())
    feats = np.empty((len(cells), 18), np.float32)
    zero_feats = np.empty_like(feats)
    cell_features_at(pg, flags, cells, feats)
    cell_features_at(np.zeros_like(pg), flags, cells, zero_feats)
    per_step_bias = model.predict(zero_feats)  # torch, thesis 4.4.1 as written: predict twice
    assert np.allclose(nm.bias[cells] * model.force_max, per_step_bias, atol=1e-5 * model.force_max)
    expected = np.zeros((pg.size, 2))
    expected[cells] = model.predict(feats) - per_step_bias
    assert np.abs(expected).max() > 1e-3 * model.force_max
    assert np.allclose(nm.ws.f_grid.reshape(-1, 2), expected, atol=1e-5 * model.force_max)


@given(seed=st.integers(0, 2**32 - 1), cells_per_step=st.floats(0.01, 3.0), steps=st.integers(1, 3))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_collision_enforcement_keeps_particles_out_of_solids(model_dir, moved_state, seed, cells_per_step, steps):
    sc = tiny_scene()
    nm = NeuralPressure(sc, SPHParams.from_scene(sc), load_model(model_dir))
    sim = make_simulation(sc, nm, x0=moved_state[0], v0=moved_state[1])
    rng = np.random.default_rng(seed)
    solid = sc.solid_mask()
    for _ in range(steps):
        # random velocities up to `cells_per_step` cells per step, also fast enough to tunnel
        sim.v[:] = rng.uniform(-1, 1, sim.v.shape) * cells_per_step * sc.dx / sim.params.dt
        sim.prepare()
        sim.integrate()
        i, j = np.floor(sim.x / sc.dx).astype(int).T
        assert ((i >= 0) & (i < sc.shape[0]) & (j >= 0) & (j < sc.shape[1])).all()
        assert not solid[i, j].any()


def test_fused_step_equals_the_per_operation_path(model_dir, moved_state):
    """Normal runs take the one-call path; timing any operation takes the staged one: same bits."""
    from nnsph.util.timers import Timers

    sc = tiny_scene()
    x, v = moved_state
    runs = {}
    for label, timers in (("fused", None), ("staged", Timers(enabled=True, only={"prediction"}))):
        nm = NeuralPressure(sc, SPHParams.from_scene(sc), load_model(model_dir))
        assert nm.fusable
        sim = make_simulation(sc, nm, x0=x, v0=v, timers=timers)
        for _ in range(15):
            sim.step()
        runs[label] = (sim, nm)
    (a, na), (b, nb) = runs["fused"], runs["staged"]
    assert "prediction" in b.timers.total and not a.timers.total  # the staged run did time its operations
    assert na.calls == nb.calls == 15 and na.n_active_total == nb.n_active_total > 0
    for name in ("x", "v", "rho", "p", "f_p"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(na.ws.f_grid, nb.ws.f_grid) and np.array_equal(na.ws.p_grid, nb.ws.p_grid)


def test_short_neural_run_stays_finite(model_dir):
    res = simulate(tiny_scene(), pressure_model(tiny_scene(), model_dir), frames=20, progress=False)
    assert res.ok, res.status
    tr = res.trajectory
    assert tr.n_frames == 20 and np.isfinite(tr.positions).all() and np.isfinite(tr.velocities).all()
    fluid = tr.kinds == 0
    assert np.abs(tr.pressure_forces[1:, fluid]).max() > 0  # the network does push


@given(arrays(np.float64, st.tuples(st.integers(2, 12), st.integers(2, 12)),
              elements=st.sampled_from([0.0, 0.0, 0.0, 1.0, -2.5, 1e-300])))
@settings(max_examples=60, deadline=None)
def test_separable_active_cells_equal_the_feature_module(pg):
    nx, ny = pg.shape
    cells = np.empty(nx * ny, np.int64)
    scratch = (np.zeros((nx, ny), np.uint8), np.zeros((nx, ny), np.uint8), np.zeros(nx + 1, np.int64), cells)
    got = active_cells_separable(pg, *scratch, np.ones((nx, ny), np.uint8))
    assert np.array_equal(got, active_cells(pg))
    read = (np.arange(nx * ny).reshape(nx, ny) % 3 != 1).astype(np.uint8)  # a mask of wanted cells
    got = active_cells_separable(pg, *scratch, read)
    assert np.array_equal(got, [c for c in active_cells(pg) if read.flat[c]])


# ---------------------------------------------------------------- fused MLP


@pytest.mark.parametrize("hidden", [(20, 20, 20), (7, 13), (3,)])
@pytest.mark.parametrize("m", [0, 1, 129, 1000])
def test_fused_mlp_equals_torch(hidden, m):
    net = MLP(18, hidden, 2)
    xavier_init_(net, torch.Generator().manual_seed(m + len(hidden)))
    with torch.no_grad():
        for lin in net.linears:
            lin.bias.uniform_(-0.5, 0.5)
    div = np.concatenate([np.full(9, 5e4), np.ones(9)])
    rng = np.random.default_rng(m)
    x = np.concatenate([rng.uniform(0, 6e4, (m, 9)), rng.integers(0, 2, (m, 9))], axis=1).astype(np.float32)
    with torch.inference_mode():
        ref = net(torch.from_numpy(x) / torch.from_numpy(div.astype(np.float32))).numpy()
    for cls in (FusedMLP, TorchMLP):
        out = np.full((m, 2), np.nan, np.float32)
        cls(net, div).forward(x, out)
        assert np.allclose(out, ref, rtol=0, atol=1e-5), cls.__name__
    # thread count does not change the result
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        out2 = np.empty((m, 2), np.float32)
        FusedMLP(net, div).forward(x, out2)
        numba.set_num_threads(1)
        out1 = np.empty((m, 2), np.float32)
        FusedMLP(net, div).forward(x, out1)
    finally:
        numba.set_num_threads(old)
    assert np.array_equal(out1, out2)
    # a row's result does not depend on where it sits in its block of rows (or on the batch size)
    if m:
        f = FusedMLP(net, div)
        for r in {0, m // 2, m - 1}:
            one = np.empty((1, 2), np.float32)
            f.forward(x[r : r + 1].copy(), one)
            assert np.array_equal(one[0], out1[r])


# ---------------------------------------------------------------- model checks


def test_model_that_does_not_fit_the_scene_is_refused(model_dir):
    with pytest.raises(ModelSpecError, match="rest_density"):
        pressure_model(tiny_scene(rest_density=500.0), model_dir)
    with pytest.raises(ModelFileError, match="not found"):
        pressure_model(tiny_scene(), model_dir / "missing")
    nm = pressure_model(tiny_scene(sound_speed=60.0), model_dir)  # other stiffness B: a note only
    assert nm.notes and "p0" in nm.notes[0]
    assert isinstance(pressure_model(tiny_scene(), "oracle"), OraclePressure)


def test_no_bundled_model_is_a_clear_error(tmp_path, monkeypatch):
    import nnsph.pressure.factory as neural_pressure
    from nnsph.factory import build_solver

    monkeypatch.setattr(neural_pressure, "bundled_model_path", lambda name: tmp_path / "none" / "model.pt")
    for spec in (None, "thesis"):
        with pytest.raises(ModelFileError, match="no bundled model"):
            pressure_model(tiny_scene(), spec)
    for spec in ("thesis", "gridsim"):
        with pytest.raises(ModelFileError, match="no bundled model"):
            build_solver(tiny_scene(), spec)


def test_bundled_models_load_and_fit_every_bundled_scene():
    """The default pressure model (--solver neural without --model) is thesis model 3;
    "gridsim" is the bundled learned grid simulator, a solver of its own."""
    from nnsph.factory import build_solver
    from nnsph.gridsim.solver import GridSimSolver
    from nnsph.pressure.mlp import NeuralPressure
    from nnsph.scene.config import bundled_scenes, load_scene

    assert bundled_model_path("thesis").is_file() and bundled_model_path("gridsim").is_file()
    for name in ("dam_break", "resting_fluid", "falling_fluid", "block_into_pool", "two_columns", "dam_break_wide"):
        assert name in bundled_scenes()
        scene = load_scene(name)
        assert isinstance(pressure_model(scene, None), NeuralPressure)
        assert isinstance(build_solver(scene, "gridsim"), GridSimSolver)
        assert isinstance(build_solver(scene, "thesis").pressure_model, NeuralPressure)
    with pytest.raises(ModelFileError, match="learned grid simulator is a solver"):
        pressure_model(load_scene("dam_break"), "gridsim")
    with pytest.raises(ValueError, match="bundled: thesis, gridsim"):
        bundled_model_path("model3")


@pytest.mark.parametrize("name", ["thesis", "gridsim"])
def test_bundled_model_matches_its_metadata(name):
    """Each bundled model ships with metadata.json (source, command, training) whose sha256 is
    the model file's: replacing one without the other fails here."""
    import hashlib
    import json

    path = bundled_model_path(name)
    meta = json.loads((path.parent / "metadata.json").read_text())
    assert meta["model"] == path.name
    assert {"source", "command", "training", "quality"} <= set(meta)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == meta["sha256"]
