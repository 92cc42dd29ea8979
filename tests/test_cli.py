"""One-step smoke runs of every command, through the real CLI entry point."""

import numpy as np
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.io.trajectory import read_trajectory

runner = CliRunner()


def test_scenes_lists_bundled():
    r = runner.invoke(app, ["scenes"])
    assert r.exit_code == 0, r.output
    for name in ("dam_break", "resting_fluid", "falling_fluid"):
        assert name in r.output


def test_simulate_and_render(tmp_path):
    out = tmp_path / "run"
    r = runner.invoke(app, ["simulate", "dam_break", "--out", str(out), "--frames", "2", "--quiet",
                            "--set", "physics.viscosity=0.1"])
    assert r.exit_code == 0, r.output
    assert (out / "scene.toml").exists()
    tr = read_trajectory(out / "trajectory.h5")
    assert tr.positions.shape[0] == 2 and tr.kinds.shape[0] == tr.positions.shape[1]
    assert set(np.unique(tr.kinds)) == {0, 1}
    assert "viscosity = 0.1" in tr.scene and tr.nnsph_version
    assert tr.pressure_forces.shape == tr.positions.shape and tr.densities.shape == tr.pressures.shape
    r = runner.invoke(app, ["render", str(out), "--strip", "every=1", "--video", str(out / "v.gif")])
    assert r.exit_code == 0, r.output
    assert (out / "strip_every1.png").stat().st_size > 0 and (out / "v.gif").stat().st_size > 0


def test_simulate_bad_input_is_a_clear_error(tmp_path):
    r = runner.invoke(app, ["simulate", "no_such_scene"])
    assert r.exit_code == 2 and "bundled" in r.output
    r = runner.invoke(app, ["simulate", "dam_break", "--set", "physics.gamma=99", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "physics.gamma" in r.output
    r = runner.invoke(app, ["render", str(tmp_path / "missing")])
    assert r.exit_code == 2


def test_simulate_blow_up_exit_code_and_frames_kept(tmp_path):
    r = runner.invoke(app, ["simulate", "dam_break", "--out", str(tmp_path), "--frames", "30", "--quiet",
                            "--set", "time.dt=0.02"])
    assert r.exit_code == 1 and "check failed" in r.output
    assert read_trajectory(tmp_path / "trajectory.h5").n_frames >= 1


def test_simulate_neural_with_a_bad_model_is_a_clear_error(tmp_path):
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"\x00garbage")
    r = runner.invoke(app, ["simulate", "dam_break", "--solver", "neural", "--model", str(bad), "--frames", "2"])
    assert r.exit_code == 2 and str(bad) in r.output
    r = runner.invoke(app, ["simulate", "dam_break", "--model", str(bad)])
    assert r.exit_code == 2 and "--solver neural" in r.output
