"""The public Python API, used as a notebook would: `import nnsph` and nothing else."""

from __future__ import annotations

import numpy as np
import pytest

import nnsph
from nnsph.factory import SOLVERS

BUNDLED_SOLVERS = [s for s in SOLVERS if s != "unet"]  # unet has no bundled model file


@pytest.mark.parametrize("solver", BUNDLED_SOLVERS)
def test_every_bundled_solver_runs_three_frames_from_a_notebook(solver):
    scene = nnsph.load_scene("dam_break")
    traj = nnsph.simulate(scene, solver=solver, frames=3)
    n = int(traj.fluid.sum())
    assert n == 512
    assert traj.positions.shape == traj.velocities.shape == (3, traj.kinds.size, 2)
    np.testing.assert_allclose(traj.times, np.arange(3) / 30.0)
    x = traj.positions[:, traj.fluid]
    assert np.isfinite(x).all() and np.abs(x[2] - x[0]).max() > 1e-3   # the fluid moved under gravity
    assert traj.attrs["status"] == "ok"


def test_load_scene_overrides_and_a_bad_key_is_a_value_error():
    sc = nnsph.load_scene("dam_break", ["time.frames=7"])
    assert sc.time.frames == 7
    with pytest.raises(ValueError, match="time.framez|framez"):
        nnsph.load_scene("dam_break", ["time.framez=7"])
    with pytest.raises(ValueError, match="neither a solver"):
        nnsph.simulate(sc, solver="no_such_solver")


def test_a_failed_run_raises_with_its_good_frames():
    """A block thrown at 3000 cells/s breaks WCSPH's CFL check in its first frame: the error
    says so and carries frame 0."""
    from nnsph.scene.config import scene_from_dict

    sc = scene_from_dict({"name": "thrown", "domain": {"cells": [32, 32]}, "time": {"frames": 3},
                          "fluid": [{"min": [4.0, 4.0], "max": [12.0, 12.0], "velocity": [3000.0, 0.0]}]})
    with pytest.raises(nnsph.SimulationFailed, match="CFL check failed") as err:
        nnsph.simulate(sc, solver="wcsph", frames=3)
    assert err.value.trajectory.n_frames == 1


def test_evaluate_and_compare_return_the_reports(tmp_path):
    rep = nnsph.evaluate("falling_fluid", solver="grid_eos", out=tmp_path / "ev", frames=4)
    assert rep["run"]["solver"] == "grid_eos" and "bars" in rep
    assert (tmp_path / "ev" / "metrics.json").is_file()
    cmp = nnsph.compare({"eos": "grid_eos"}, ["falling_fluid"], out=tmp_path / "cmp", ensemble=2, frames=4,
                        workers=0)
    entry = cmp["results"]["falling_fluid"]["models"]["eos"]
    assert set(entry["bars"]) and (tmp_path / "cmp" / "comparison.json").is_file()


def test_unknown_attribute_is_an_attribute_error():
    with pytest.raises(AttributeError):
        nnsph.no_such_function  # noqa: B018
