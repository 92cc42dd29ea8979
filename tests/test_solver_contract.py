"""The solver contract (`nnsph.solver`) and the one frame loop (`nnsph.run.simulate`): every
solver is driven alike, and the loop's health checks catch what a broken solver hides."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.factory import SolverSpecError, build_solver, parse_spec
from nnsph.io.trajectory import read_trajectory
from nnsph.run import simulate
from nnsph.scene.config import load_scene, scene_from_dict
from nnsph.scene.seeding import initial_fluid
from nnsph.simulation import make_simulation
from nnsph.solver import Frame, Solver

runner = CliRunner()


class Frozen(Solver):
    """A solver that never moves its fluid (what NaN weights through nnan fastmath kernels did)."""

    name = "frozen"

    def __init__(self, scene):
        super().__init__()
        self.x, _ = initial_fluid(scene)
        self.n_fluid, self.boundary, self.dt, self.time = len(self.x), np.zeros((0, 2)), 1 / 30, 0.0
        self.zeros, self.rho = np.zeros_like(self.x), np.full(len(self.x), 1000.0)

    def frame(self):
        return Frame(self.x, self.zeros, self.zeros, self.rho, self.rho * 0)

    def advance(self, t):
        self.time = t

    def counters(self):
        return {"steps": round(self.time * 30), "n_clipped": 0}


def test_a_frozen_fluid_under_gravity_fails_with_a_diagnostic_and_keeps_frame_0(tmp_path):
    scene = load_scene("dam_break")
    res = simulate(scene, Frozen(scene), frames=10, progress=False, out_dir=tmp_path)
    assert not res.ok and res.status.startswith("frozen-fluid check failed at frame 1")
    assert res.trajectory.n_frames == 1 and read_trajectory(tmp_path).attrs["status"] == res.status


def test_a_resting_fluid_without_gravity_is_not_frozen():
    scene = load_scene("dam_break", ["physics.gravity=[0.0, 0.0]"])
    assert simulate(scene, Frozen(scene), frames=5, progress=False).ok


def test_frames_of_the_particle_solver_are_the_steps_at_the_frame_times():
    """Two ways to the same state: the solver's frame k is the plain time step's state after
    round(k / (fps dt)) steps (frame times within dt / 2)."""
    scene = load_scene("falling_fluid")
    res = simulate(scene, build_solver(scene, "wcsph"), frames=4, progress=False)
    sim = make_simulation(scene)
    fluid = res.trajectory.kinds == 0
    steps_per_frame = 1.0 / scene.time.fps / sim.params.dt
    for k in range(1, 4):
        while sim.step_count < round(k * steps_per_frame):
            sim.step()
        x = np.empty_like(sim.x)
        sim.unsorted(sim.x, x)
        np.testing.assert_array_equal(res.trajectory.positions[k][fluid], x)
    assert res.steps == sim.step_count


def test_solver_specs_parse_and_bad_ones_are_refused():
    assert parse_spec("gridsim:flip=0.5,corrector_walls=density") == ("gridsim", {"flip": 0.5,
                                                                                 "corrector_walls": "density"})
    assert parse_spec("apic:anti_clumping=false") == ("apic", {"anti_clumping": False})
    scene = load_scene("dam_break")
    for bad, match in (("wcsph:flip=1", "takes no options"), ("gridsim:flop=1", "unknown option"),
                       ("gridsim:flip=2", "flip"), ("gridsim:flip", "not key=value"), ("nosuch", "not found")):
        with pytest.raises(ValueError, match=match):
            build_solver(scene, bad)
    with pytest.raises(SolverSpecError, match="no U-Net model is bundled"):
        build_solver(scene, "unet")


def test_cli_solver_names_and_the_neural_spelling_agree(tmp_path):
    base = ["simulate", "falling_fluid", "--frames", "3", "--quiet", "--out"]
    r1 = runner.invoke(app, base + [str(tmp_path / "a"), "--solver", "grid_eos"])
    r2 = runner.invoke(app, base + [str(tmp_path / "b"), "--solver", "neural", "--model", "grid_eos"])
    assert r1.exit_code == 0 and r2.exit_code == 0, r1.output + r2.output
    a, b = read_trajectory(tmp_path / "a"), read_trajectory(tmp_path / "b")
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.attrs["solver"] == b.attrs["solver"] == "grid_eos"
    for args, match in ((["--solver", "nosuch"], "not found"), (["--solver", "gridsim:flip=7"], "flip"),
                        (["--solver", "wcsph", "--model", "thesis"], "--model only applies")):
        r = runner.invoke(app, base + [str(tmp_path / "c")] + args)
        assert r.exit_code == 2 and match in r.output and "Traceback" not in r.output, r.output
    assert not (tmp_path / "c").exists()


def test_compare_takes_solver_names_with_options(tmp_path):
    r = runner.invoke(app, ["compare", "--model", "eos=grid_eos", "--model", "gs=gridsim:corrector_iterations=0",
                            "--scenes", "falling_fluid", "--ensemble", "2", "--frames", "3", "--workers", "0",
                            "--quiet", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    runs = read_trajectory(tmp_path / "runs" / "falling_fluid" / "gs" / "0")
    assert runs.attrs["solver"] == "gridsim" and "corrector_iterations=0" in runs.attrs["notes"]


def test_zero_force_check_is_not_fooled_by_a_free_fall():
    """A block falling free (no wall within a cell) has no pressure force under WCSPH either:
    that is not a failure; the check needs the fluid at a wall."""
    scene = scene_from_dict({"name": "drop", "domain": {"cells": [40, 40]}, "time": {"frames": 4},
                             "fluid": [{"min": [15.0, 25.0], "max": [19.0, 29.0]}]})
    assert simulate(scene, build_solver(scene, "grid_eos"), progress=False).ok


def test_a_thesis_model_with_a_zero_output_layer_fails_the_run(tmp_path):
    """An MLP whose output layer is zero (what saturated weights whose constant output the bias
    removal cancels amount to) gives an exactly zero force: the dam break's column falls
    through itself and the zero-force check stops the run (it used to end "ok")."""
    import torch

    from nnsph.models.modelfile import bundled_model_path

    payload = torch.load(bundled_model_path("thesis"), weights_only=True)
    last = max(int(k.split(".")[1]) for k in payload["state_dict"])
    for k in (f"linears.{last}.weight", f"linears.{last}.bias"):
        payload["state_dict"][k].zero_()
    torch.save(payload, tmp_path / "model.pt")
    scene = load_scene("dam_break")
    res = simulate(scene, build_solver(scene, str(tmp_path)), frames=60, progress=False)
    assert res.status.startswith("zero-force check failed at frame"), res.status
    assert np.abs(res.trajectory.pressure_forces).max() == 0.0


def test_the_frame_scans_find_nan_and_inf():
    from nnsph.util.checks import all_zero, non_finite_rows, same_values

    a = np.zeros((6, 2))
    assert non_finite_rows(a) == (0, -1) and all_zero(a) and same_values(a, a.copy())
    a[4, 1], a[2, 0] = np.nan, -np.inf
    assert non_finite_rows(a) == (2, 2) and not all_zero(a)
    b = np.zeros((6, 2))
    b[5, 0] = 1e-300
    assert not all_zero(b) and not same_values(b, np.zeros((6, 2)))


def test_an_absurd_pressure_force_fails_the_run(tmp_path):
    """Thesis weights scaled by 1e30 give forces of ~1e35 that collision enforcement hides (the
    run used to end "ok" with 79% of particle-steps clamped): the force check stops it at the
    first frame that shows one; WCSPH's own forces stay far below the limit."""
    import torch

    from nnsph.models.modelfile import bundled_model_path
    from nnsph.run import FrameChecks

    payload = torch.load(bundled_model_path("thesis"), weights_only=True)
    for t in payload["state_dict"].values():
        t.mul_(1e30)
    torch.save(payload, tmp_path / "model.pt")
    scene = load_scene("dam_break")
    res = simulate(scene, build_solver(scene, str(tmp_path)), frames=30, progress=False)
    assert res.status.startswith("force check failed at frame"), res.status
    wc = simulate(scene, build_solver(scene, "wcsph"), frames=30, progress=False)
    limit = FrameChecks(scene, build_solver(scene, "wcsph")).max_force
    assert wc.ok and np.abs(wc.trajectory.pressure_forces).max() < 1e-2 * limit
