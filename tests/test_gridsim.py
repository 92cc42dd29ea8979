"""The learned grid simulator (nnsph.gridsim): transfers, step physics, corrector, network
symmetry, torch/Numba agreement, model file spec, training and CLI."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.gridsim.corrector import apply_walls, correct_volume, solid_density, wall_stencil
from nnsph.gridsim.differentiable import learned_step
from nnsph.gridsim.grid import StateBuffers, Window, fluid_window, grid_state, window_solid
from nnsph.gridsim.spec import GridSimSpec
from nnsph.gridsim.step import LearnedStep
from nnsph.grid.bspline import make_scratch
from nnsph.models.gridnet import GridNet
from nnsph.factory import build_solver
from nnsph.models.modelfile import ModelFileError, ModelSpecError, save_model
from nnsph.run import simulate
from nnsph.scene.config import load_scene, scene_from_dict
from nnsph.scene.seeding import initial_fluid

SPEC = GridSimSpec()


def _net(seed: int = 0, scale: float = 1.0, zero: bool = False) -> GridNet:
    torch.manual_seed(seed)
    net = GridNet(4, 2, SPEC.substeps, SPEC.substeps, SPEC.widths)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(0.0 if zero else scale)
    return net.eval()


def _model_dir(tmp_path, net: GridNet, spec: GridSimSpec = SPEC):
    save_model(tmp_path / "m", net, {"feature_spec": spec.to_json()})
    return tmp_path / "m"


def _box(fluid, cells=(64, 64), obstacles=()):
    return scene_from_dict({"name": "box", "domain": {"cells": list(cells)}, "fluid": fluid,
                            "obstacle": list(obstacles)})


def _mirror(z: torch.Tensor, n_even: int) -> torch.Tensor:
    z = z.flip(2)
    return torch.cat([z[:, :n_even], -z[:, n_even:]], 1)


def test_p2g_partition_of_unity_and_uniform_velocity():
    rng = np.random.default_rng(1)
    x = rng.uniform(3.0, 29.0, (400, 2))
    w = fluid_window(x, 1.0, (40, 40), 4, 4)
    assert w.nx % 4 == 0 and w.ny % 4 == 0
    buf = StateBuffers(w.nx * w.ny, len(x), 4)
    V = np.tile([1.5, -2.0], (len(x), 1))
    phi, u, u_prev = grid_state(x - [w.i0, w.j0], V, 0.5 * V, 1.0, w, buf)
    assert phi.sum() == pytest.approx(len(x), rel=1e-12)        # mass conservation
    full = phi > 1e-9
    np.testing.assert_allclose(u[full], np.broadcast_to([1.5, -2.0], u[full].shape), atol=1e-12)
    np.testing.assert_allclose(u_prev[full], np.broadcast_to([0.75, -1.0], u[full].shape), atol=1e-12)


def test_window_reaching_beyond_the_domain_is_solid():
    solid = np.zeros((10, 10), bool)
    s = window_solid(solid, Window(-2, 3, 8, 4))
    assert s[:2].all() and not s[2:].any()


def test_zero_network_fluid_falls_ballistically(tmp_path):
    scene = _box([{"min": [20.0, 34.0], "max": [40.0, 44.0]}])
    model = build_solver(scene, f"{_model_dir(tmp_path, _net(zero=True))}:corrector_iterations=0")
    x0, _ = initial_fluid(scene)
    res = simulate(scene, model, frames=31, progress=False)       # 1 s: a 4.9-cell fall, 33 cells above the floor
    assert res.ok and res.n_clipped == 0
    for k in (1, 10, 30):
        t = res.trajectory.times[k]
        x = res.trajectory.positions[k][res.trajectory.kinds == 0]
        np.testing.assert_allclose(x[:, 0], x0[:, 0], atol=1e-9)
        np.testing.assert_allclose(x[:, 1], x0[:, 1] - 0.5 * 9.81 * t * t, atol=1e-9)


def test_no_particle_ends_inside_a_solid(tmp_path):
    scene = load_scene("dam_break")
    # an untrained network (scale 1: larger weights blow up, which the blow-up check stops) pushes
    # particles into the walls: the projection must act, and leave none inside
    model = build_solver(scene, _model_dir(tmp_path, _net(seed=3, scale=1.0)))
    res = simulate(scene, model, frames=40, progress=False)
    assert res.ok and res.n_clipped > 0
    solid = scene.solid_mask()
    for x in res.trajectory.positions[:, res.trajectory.kinds == 0]:
        ij = np.floor(x).astype(int)
        assert not solid[ij[:, 0], ij[:, 1]].any()


def _corrector(x, solid_w, iterations=2, walls="neumann"):
    scratch = make_scratch(solid_w.shape)
    rho_s = solid_density(solid_w, 1.0, scratch)
    n = len(x)
    correct_volume(x, rho_s, 1.0, iterations, 0.4, np.ones(n), np.zeros(solid_w.shape), np.zeros(solid_w.shape),
                   np.zeros((n, 2)), scratch, wall_stencil(solid_w, walls))


def test_wall_stencil_mirrors_the_open_neighbours_into_solid_cells():
    solid = np.zeros((4, 3))
    solid[0, :] = solid[:, 0] = 1.0            # a wall at i = 0 and a floor at j = 0
    p = np.arange(12, dtype=float) ** 2
    out = np.empty(12)
    apply_walls(p, *wall_stencil(solid, "neumann"), out)
    P, O = p.reshape(4, 3), out.reshape(4, 3)
    np.testing.assert_array_equal(O[1:, 1:], P[1:, 1:])                  # open cells keep their value
    assert O[0, 2] == P[1, 2] and O[2, 0] == P[2, 1] and O[3, 0] == P[3, 1]  # one open neighbour: its value
    assert O[0, 1] == P[1, 1] and O[1, 0] == P[1, 1] and O[0, 0] == 0.0    # the corner has no open neighbour
    apply_walls(p, *wall_stencil(solid, "density"), out)
    np.testing.assert_array_equal(out, p)


def test_corrector_spreads_a_compressed_layer_along_the_floor_not_into_it():
    """A layer squeezed to 0.6 cells between particles on a one-cell floor: with the Neumann wall
    condition no shift ends in the floor; a solid cell's own (lower) compression pushes into it."""
    solid = np.zeros((24, 16))
    solid[0, :] = solid[-1, :] = solid[:, 0] = 1.0
    i, j = np.meshgrid(np.arange(6, 18) + 0.5, 1.05 + 0.6 * np.arange(6), indexing="ij")
    layer = np.stack([i.ravel(), j.ravel()], 1)
    into = {}
    for walls in ("neumann", "density"):
        x = layer.copy()
        _corrector(x, solid, iterations=4, walls=walls)
        ij = np.floor(x).astype(int)
        into[walls] = int(solid[ij[:, 0], ij[:, 1]].sum())
        assert x[:, 1].mean() > layer[:, 1].mean() + 0.05  # the layer expands upwards either way
    assert into["neumann"] == 0 and into["density"] > 0, into


def test_corrector_leaves_a_rest_lattice_and_expands_a_compressed_patch():
    solid = np.zeros((24, 24))
    solid[0, :] = solid[-1, :] = solid[:, 0] = 1.0
    i, j = np.meshgrid(np.arange(1, 23) + 0.5, np.arange(1, 10) + 0.5, indexing="ij")
    lattice = np.stack([i.ravel(), j.ravel()], 1)                  # one per cell, against floor and walls
    x = lattice.copy()
    _corrector(x, solid)
    np.testing.assert_allclose(x, lattice, atol=1e-12)
    c = np.array([12.0, 15.0])
    a, b = np.meshgrid(np.arange(-3, 4), np.arange(-3, 4), indexing="ij")
    patch = c + 0.6 * np.stack([a.ravel(), b.ravel()], 1)         # 1 / 0.36 = 2.8x the rest density
    x = patch.copy()
    _corrector(x, solid, iterations=4)
    r0 = np.linalg.norm(patch - c, axis=1).mean()
    assert np.linalg.norm(x - x.mean(0), axis=1).mean() > 1.1 * r0


def test_network_is_mirror_equivariant():
    net = _net(seed=5)
    z = torch.randn(2, 6, 24, 16, dtype=torch.float32)
    with torch.no_grad():
        a, b = net(_mirror(z, 4)), _mirror(net(z), SPEC.substeps)
    assert b.abs().max() > 1e-2
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)


@pytest.mark.parametrize("output", ["velocity", "pressure"])
def test_torch_training_step_agrees_with_the_runtime_step(output):
    scene = load_scene("dam_break")
    x0, _ = initial_fluid(scene)
    spec = GridSimSpec(output=output)
    torch.manual_seed(2)
    net = GridNet(4, 2, *spec.net_outputs, spec.widths).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(0.5)
    rng = np.random.default_rng(0)
    x = x0 + rng.normal(0, 0.05, x0.shape)
    V = rng.normal(0, 2.0, x0.shape)
    Vp = 0.5 * V
    step = LearnedStep(spec, net, scene.solid_mask(), scene.g, len(x))
    xt, Vt, Vpt = (torch.from_numpy(a.copy()) for a in (x, V, Vp))
    for k in range(3):
        step(x, V, Vp)
        xn, Vn, _, _ = learned_step(net, spec, scene.solid_mask(), scene.g, xt, Vt, Vpt, first=k == 0)
        Vpt, xt, Vt = Vt, xn, Vn
        np.testing.assert_allclose(x, xt.detach().numpy(), atol=1e-9)
        np.testing.assert_allclose(V, Vt.detach().numpy(), atol=1e-7)
    assert np.abs(x - x0).max() > 0.1


def test_spec_mismatch_is_refused_with_the_keys(tmp_path):
    d = _model_dir(tmp_path, _net())
    with pytest.raises(ModelSpecError, match="cell_size"):
        build_solver(load_scene("dam_break", ["domain.cell_size=0.5"]), d)
    r = CliRunner().invoke(app, ["simulate", "dam_break", "--solver", "neural", "--model", str(d),
                                 "--set", "time.fps=25", "--out", str(tmp_path / "run")])
    assert r.exit_code == 2 and "step_seconds" in r.output


def test_train_gridsim_cli_then_simulate(tmp_path):
    cfg = tmp_path / "g.toml"
    cfg.write_text('name = "g"\nsamples = "frames"\nparticles = true\nframes = 6\n'
                   '[[source]]\nrandom_scenes = 3\nseed = 7\n')
    runner = CliRunner()
    r = runner.invoke(app, ["generate", str(cfg), "--out", str(tmp_path / "data"), "--workers", "0"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["train", str(tmp_path / "data"), "--arch", "gridsim", "--out", str(tmp_path / "model"),
                            "--epochs", "1", "--set", "steps_per_epoch=2", "--set", "test_samples=1",
                            "--set", "unroll=2", "--no-progress"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["simulate", "dam_break", "--solver", "neural", "--model", str(tmp_path / "model"),
                            "--frames", "3", "--quiet", "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    from nnsph.io.trajectory import read_trajectory

    traj = read_trajectory(tmp_path / "run" / "trajectory.h5")
    np.testing.assert_allclose(traj.times, np.arange(3) / 30.0)
    assert traj.attrs["status"] == "ok" and traj.attrs["solver"] == "gridsim"


def test_bench_of_a_frame_model_times_whole_runs(tmp_path):
    from nnsph.eval.bench import bench

    r = bench(load_scene("falling_fluid"), str(_model_dir(tmp_path, _net(zero=True))), steps=4, threads=1)
    assert r["kind"] == "frames" and r["model"]["frames"] == 4 and r["wcsph"]["frames"] == 4
    assert r["wcsph"]["status"] == "ok" and r["model"]["status"] == "ok"
    assert r["model"]["steps"] == 3 and r["wcsph"]["steps"] == 100   # 3 frame intervals: 3 learned, 100 WCSPH steps
    ratio = r["model"]["sim_seconds_per_wall_second"] / r["wcsph"]["sim_seconds_per_wall_second"]
    assert r["speedup"] == pytest.approx(ratio, rel=1e-12)


def test_a_blown_up_run_stops_with_a_diagnostic_and_keeps_its_good_frames(tmp_path, monkeypatch):
    """A learned step that doubles every velocity passes 5x the free-fall speed within a few
    frames: the run stops there, says so, and its stored frames are the good ones."""
    import nnsph.gridsim.solver as gs

    class Doubling(gs.LearnedStep):
        def __call__(self, x, V, V_prev, timers):
            V *= 2.0
            return 0

    monkeypatch.setattr(gs, "LearnedStep", Doubling)
    scene = _box([{"min": [20.0, 4.0], "max": [40.0, 14.0]}], cells=(64, 64))
    v0 = np.full((1, 2), 1.0)
    limit = gs.speed_limit(scene, v0)
    assert limit == pytest.approx(5.0 * np.sqrt(2 * 9.81 * 64))   # the free fall dominates 1 cell/s
    x0, _ = initial_fluid(scene)
    model = build_solver(scene, _model_dir(tmp_path, _net(zero=True)), initial=(x0, np.full_like(x0, 1.0)))
    res = simulate(scene, model, frames=20, progress=False, out_dir=tmp_path / "run")
    # speed sqrt(2) * 2^k cells/s passes 177 cells/s at k = 7 (181): frames 0-6 are kept
    assert res.status.startswith("blow-up check failed at learned step 7") and "exceeds 177 cells/s" in res.status
    assert res.trajectory.n_frames == 7 and np.isfinite(res.trajectory.positions).all()
    from nnsph.io.trajectory import read_trajectory
    assert read_trajectory(tmp_path / "run").n_frames == 7


def _bundled_with(tmp_path, change) -> str:
    """A copy of the bundled gridsim model file with `change(payload)` applied."""
    from nnsph.models.modelfile import bundled_model_path

    payload = torch.load(bundled_model_path("gridsim"), weights_only=True)
    change(payload)
    (tmp_path / "bad").mkdir()
    torch.save(payload, tmp_path / "bad" / "model.pt")
    return str(tmp_path / "bad")


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_gridsim_weights_are_refused_naming_the_tensor(tmp_path, value):
    def poison(p):
        for t in p["state_dict"].values():
            t.fill_(value)

    d = _bundled_with(tmp_path, poison)
    with pytest.raises(ModelFileError, match="weight tensor .* non-finite"):
        build_solver(load_scene("dam_break"), d)
    r = CliRunner().invoke(app, ["simulate", "dam_break", "--solver", "neural", "--model", d, "--frames", "3",
                                 "--quiet", "--out", str(tmp_path / "run")])
    assert r.exit_code == 2 and "non-finite" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "run").exists()  # refused before any file


@pytest.mark.parametrize("key", ["cfl", "corrector_walls", "multiple", "gravity"])
def test_gridsim_file_missing_a_spec_key_is_refused_naming_it(tmp_path, key):
    def drop(p):
        p["meta"]["feature_spec"].pop(key)

    d = _bundled_with(tmp_path, drop)
    with pytest.raises(ModelFileError, match=f"missing key.*{key}"):
        build_solver(load_scene("dam_break"), d)


@pytest.mark.parametrize("change, field", [({"cfl": -1}, "cfl"), ({"cfl": 0}, "cfl"), ({"multiple": 0}, "multiple"),
                                           ({"step_seconds": 0}, "step_seconds"),
                                           ({"velocity_scale": 0}, "velocity_scale"),
                                           ({"corrector_walls": "mirror"}, "corrector_walls"),
                                           ({"accel_scale": "big"}, "accel_scale"),
                                           ({"output": "pressure"}, "output"), ({"kernel": "cubic"}, "kernel")])
def test_a_bad_gridsim_spec_is_refused_at_load(tmp_path, change, field):
    def edit(p):
        p["meta"]["feature_spec"].update(change)

    d = _bundled_with(tmp_path, edit)
    with pytest.raises(ModelFileError, match=field):
        build_solver(load_scene("dam_break"), d)
    r = CliRunner().invoke(app, ["evaluate", "dam_break", "--model", d, "--frames", "3", "--quiet",
                                 "--out", str(tmp_path / "ev")])
    assert r.exit_code == 2 and "Traceback" not in r.output and not (tmp_path / "ev").exists()


def test_a_nan_network_output_stops_the_run(tmp_path, monkeypatch):
    """The weights are finite, the network's output is not: the step's output check stops the
    run at the first learned step and keeps frame 0, where a fastmath kernel used to read the
    NaN as a zero velocity and freeze the fluid with status ok."""
    net = _net(seed=1)
    scene = load_scene("dam_break")
    model = build_solver(scene, f"{_model_dir(tmp_path, net)}:engine=torch")
    monkeypatch.setattr(model.step.net, "forward", lambda z: torch.full((1, 8) + z.shape[2:], float("nan")))
    res = simulate(scene, model, frames=5, progress=False)
    assert not res.ok and "network output check failed at learned step 1" in res.status
    assert res.trajectory.n_frames == 1


def test_nan_reaches_the_health_check_through_the_kernels():
    """The kernels a health check reads keep a NaN a NaN (no nnan fastmath): max_speed of a
    NaN velocity is NaN, interpolating at a NaN position gives NaN, and projecting a NaN
    position out of solids leaves it NaN (it used to return to the step's start)."""
    from nnsph.gridsim.particles import interp_velocity, max_speed, project

    g = np.zeros((8, 8, 2))
    assert max_speed(g) == 0.0
    g[3, 4, 1] = np.nan
    assert np.isnan(max_speed(g))
    out = np.zeros((2, 2))
    interp_velocity(np.ones((8, 8, 2)), 1.0, np.array([[4.0, 4.0], [np.nan, 2.0]]), out)
    np.testing.assert_allclose(out[0], 1.0)
    assert np.isnan(out[1]).all()
    x = np.array([[np.nan, 3.0]])
    assert project(x, np.array([[2.5, 2.5]]), np.zeros((8, 8), bool), 1.0, np.zeros(1, np.int64)) == 0
    assert np.isnan(x[0, 0])


def test_the_window_covers_the_steps_displacement():
    """The window's pad grows with the fastest particle: 2 cells beyond speed T + |g| T^2 / 2."""
    from nnsph.gridsim.step import window_pad

    assert window_pad(SPEC, 0.0, (0.0, -9.81)) == SPEC.pad
    assert window_pad(SPEC, 200.0, (0.0, 0.0)) == 9             # 200 / 30 = 6.7 cells -> 7 + 2
    assert window_pad(SPEC, 200.0, (0.0, -9.81)) == 9           # + 0.005 cells of gravity


def test_a_block_at_the_fastest_trained_speed_moves_ballistically(tmp_path):
    """Zero gravity (run by option), zero network, a block at max_speed_cells = 40 cells/s: it
    moves 40 cells in 1 s to round-off; 200 cells/s (the fluid would outrun the grid state) is
    refused before the run, naming the key."""
    scene = scene_from_dict({"name": "channel", "domain": {"cells": [512, 64]}, "physics": {"gravity": [0.0, 0.0]},
                             "fluid": [{"min": [10.0, 20.0], "max": [30.0, 40.0]}], "time": {"frames": 31}})
    x0, _ = initial_fluid(scene)
    d = _model_dir(tmp_path, _net(zero=True))
    spec = f"{d}:other_gravity=true,corrector_iterations=0"
    model = build_solver(scene, spec, initial=(x0, np.tile([40.0, 0.0], (len(x0), 1))))
    assert any("gravity" in n for n in model.notes)
    res = simulate(scene, model, frames=31, progress=False)
    assert res.ok, res.status
    x = res.trajectory.positions[30][res.trajectory.kinds == 0]
    np.testing.assert_allclose(x[:, 0], x0[:, 0] + 40.0, atol=1e-9)
    np.testing.assert_allclose(x[:, 1], x0[:, 1], atol=1e-9)
    with pytest.raises(ModelSpecError, match="max_speed_cells.*200 cells/s"):
        build_solver(scene, spec, initial=(x0, np.tile([200.0, 0.0], (len(x0), 1))))


def test_gravity_and_initial_speed_are_checked_against_training(tmp_path):
    d = _model_dir(tmp_path, _net(zero=True))
    zero_g = load_scene("dam_break", ["physics.gravity=[0.0, 0.0]"])
    with pytest.raises(ModelSpecError, match="gravity"):
        build_solver(zero_g, d)
    assert "gravity" in " ".join(build_solver(zero_g, f"{d}:other_gravity=true").notes)
    scene = load_scene("dam_break")
    x0, _ = initial_fluid(scene)
    with pytest.raises(ModelSpecError, match="max_speed_cells"):
        build_solver(scene, d, initial=(x0, np.full_like(x0, 100.0)))


def test_v1_gridsim_file_migrates_with_notes_and_bundled_runs_with_density_walls(tmp_path):
    """The bundled model records the wall condition it was trained with ("density"); a format 1
    file without the key loads through the one migration, which says what it assumed."""
    from nnsph.models.modelfile import load_model

    scene = load_scene("dam_break")
    assert build_solver(scene, "gridsim").spec.corrector_walls == "density"

    def v1(p):
        p["format_version"] = 1
        for k in ("corrector_walls", "output", "gravity", "max_speed_cells"):
            p["meta"]["feature_spec"].pop(k)

    loaded = load_model(_bundled_with(tmp_path, v1))
    assert loaded.meta["feature_spec"]["corrector_walls"] == "density"
    assert len(loaded.notes) == 4 and all("format 1" in n and "assumed" in n for n in loaded.notes)


def test_pressure_output_is_minus_the_gradient_and_curl_free():
    """output = "pressure": r = -grad p by central differences; for p = 3x + 2y^2 (cells) the
    interior r is (-3, -4y) exactly, and its discrete curl vanishes."""
    from nnsph.gridsim.step import pressure_to_accel

    i, j = np.meshgrid(np.arange(12.0), np.arange(9.0), indexing="ij")
    p = np.stack([3 * i + 2 * j**2, -i * j])            # B = 2
    r = pressure_to_accel(p)                             # (r_y b1, r_y b2, r_x b1, r_x b2)
    np.testing.assert_allclose(r[2, 1:-1, 1:-1], -3.0)
    np.testing.assert_allclose(r[0, 1:-1, 1:-1], -4 * j[1:-1, 1:-1])
    np.testing.assert_allclose(r[3], j)                  # -d(-ij)/dx = j
    # curl of -grad p with the same central differences: d r_y / dx - d r_x / dy = 0 inside
    curl = np.gradient(r[1], axis=0) - np.gradient(r[3], axis=1)
    np.testing.assert_allclose(curl[2:-2, 2:-2], 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="output"):
        GridSimSpec(output="force")


@pytest.mark.parametrize("damage, match", [
    ("truncate", "not an nnsph model file|unreadable"),
    ("foreign", "no format 'nnsph-model' marker"),
    ("arch_string", "meta.architecture: expected a table"),
    ("spec_string", "meta.feature_spec: expected a table"),
    ("widths", "meta.architecture.widths"),
    ("tensor_shape", "inconsistent model file"),
])
def test_corrupt_foreign_and_poisoned_gridnet_files_are_refused(tmp_path, damage, match):
    from nnsph.models.modelfile import bundled_model_path

    src = bundled_model_path("gridsim")
    (tmp_path / "bad").mkdir()
    path = tmp_path / "bad" / "model.pt"
    if damage == "truncate":
        path.write_bytes(src.read_bytes()[:5000])
    else:
        payload = torch.load(src, weights_only=True)
        if damage == "foreign":
            payload = {"state_dict": payload["state_dict"]}
        elif damage == "arch_string":
            payload["meta"]["architecture"] = "gridnet"
        elif damage == "spec_string":
            payload["meta"]["feature_spec"] = "fast"
        elif damage == "widths":
            payload["meta"]["architecture"]["widths"] = [8, 16, "32"]
        else:
            key = next(iter(payload["state_dict"]))
            payload["state_dict"][key] = torch.zeros(3)
        torch.save(payload, path)
    with pytest.raises(ModelFileError, match=match):
        build_solver(load_scene("dam_break"), str(tmp_path / "bad"))
    r = CliRunner().invoke(app, ["simulate", "dam_break", "--solver", str(tmp_path / "bad"), "--quiet",
                                 "--out", str(tmp_path / "run")])
    assert r.exit_code == 2 and "Traceback" not in r.output


def test_the_onnx_engine_agrees_with_torch():
    """ONNX Runtime runs the same float32 network: one forward pass agrees with torch to 1e-6 of
    the output's scale, and a 10-frame dam break to 1e-5 cells (float32 rounding, amplified
    by the flow)."""
    from nnsph.models.inference import onnx_forward

    pytest.importorskip("onnxruntime")
    net = _net(seed=4)
    net.freeze()
    z = torch.randn(1, 6, 40, 24)
    with torch.no_grad():
        ref = net(z).numpy()
    out = onnx_forward(net, 6)(z.numpy())
    assert np.abs(out - ref).max() <= 1e-6 * np.abs(ref).max()
    scene = load_scene("dam_break")
    a = simulate(scene, build_solver(scene, "gridsim:engine=torch"), frames=10, progress=False).trajectory
    b = simulate(scene, build_solver(scene, "gridsim:engine=onnx"), frames=10, progress=False).trajectory
    assert 0 < np.abs(a.positions - b.positions).max() < 1e-5
    with pytest.raises(ValueError, match="engine"):
        build_solver(scene, "gridsim:engine=tpu")
