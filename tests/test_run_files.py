"""Runs that write as they go: the incremental trajectory file, NaN/inf stops, and interrupted
`nnsph simulate` subprocesses (SIGINT, SIGTERM, SIGKILL) keeping their frames."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from nnsph.io.trajectory import RUNNING, TrajectoryWriter, read_trajectory, write_trajectory
from nnsph.pressure.wcsph import WCSPHPressure
from nnsph.run import RunInterrupted, simulate
from nnsph.scene.config import load_scene, scene_from_dict, scene_to_toml
from nnsph.simulation import SimulationError, make_simulation
from nnsph.util.timers import OFF

# 20 steps per frame (dt 1 ms, 50 fps) on a 24 x 24 box: frame k is the state after step 20 k.
TINY = {"name": "tiny_box", "domain": {"cells": [24, 24], "wall": 1}, "fluid": [{"min": [14, 1], "max": [23, 12]}],
        "physics": {"sound_speed": 120.0}, "time": {"dt": 0.001, "fps": 50.0, "frames": 12}}
ARRAYS = ("positions", "velocities", "pressure_forces", "densities", "pressures", "times", "kinds")
NNSPH = [sys.executable, "-c", "from nnsph.cli.main import app; app()"]


def tiny(**time_):
    return scene_from_dict({**TINY, "time": {**TINY["time"], **time_}})


def same_arrays(a, b, n=None):
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        if n is not None and name != "kinds":
            x, y = x[:n], y[:n]
        np.testing.assert_array_equal(x, y, err_msg=name)


def test_incremental_file_equals_the_in_memory_run_and_the_atomic_writer(tmp_path):
    scene = tiny()
    mem = simulate(scene, progress=False)
    res = simulate(scene, progress=False, out_dir=tmp_path / "run")
    assert res.path == tmp_path / "run" / "trajectory.h5" and (tmp_path / "run" / "scene.toml").is_file()
    disk = read_trajectory(res.path)
    same_arrays(disk, mem.trajectory)
    same_arrays(disk, res.trajectory)
    assert disk.attrs["status"] == "ok" and disk.attrs["steps"] == mem.steps == 220
    write_trajectory(tmp_path / "atomic.h5", mem.trajectory)
    atomic = read_trajectory(tmp_path / "atomic.h5")
    same_arrays(disk, atomic)
    for key in ("solver", "cell_size", "domain_cells", "wall", "particle_mass", "dt", "n_clipped"):
        assert disk.attrs[key] == atomic.attrs[key], key
    np.testing.assert_array_equal(disk.attrs["obstacles"], atomic.attrs["obstacles"])


def test_writer_flushes_every_few_frames_and_a_reader_sees_them_while_it_runs(tmp_path):
    n = 7
    kinds = np.array([0, 0, 0, 1, 1, 1, 1], np.int8)
    w = TrajectoryWriter(tmp_path / "t.h5", kinds, "name = 'x'", "test", {"solver": "s"}, flush_every=4,
                         flush_seconds=1e9)
    frame = lambda k: (k * 0.1, np.full((n, 2), k, float), np.full((n, 2), -k, float), np.zeros((n, 2)),  # noqa: E731
                       np.full(n, 1000.0 + k), np.full(n, float(k)))
    for k in range(6):
        w.append(*frame(k))
    live = read_trajectory(tmp_path / "t.h5")  # the writer still holds the file (SWMR)
    assert live.n_frames == 4 and live.attrs["status"] == RUNNING  # frames 4, 5 are buffered
    np.testing.assert_array_equal(live.positions[3], np.full((n, 2), 3.0))
    w.close("ok", {"steps": 12})
    done = read_trajectory(tmp_path / "t.h5")
    assert done.n_frames == 6 and done.attrs["status"] == "ok" and done.attrs["steps"] == 12
    np.testing.assert_array_equal(done.times, np.arange(6) * 0.1)
    with h5py.File(tmp_path / "t.h5", "r") as f:  # closed: a plain reader opens it again
        assert f["positions"].shape == (6, n, 2)


def test_writer_context_records_an_exception_as_the_status(tmp_path):
    with pytest.raises(ZeroDivisionError):
        with TrajectoryWriter(tmp_path / "t.h5", np.zeros(2, np.int8), "", "test") as w:
            w.append(0.0, *(np.zeros((2, 2)),) * 3, np.ones(2), np.ones(2))
            1 / 0
    t = read_trajectory(tmp_path / "t.h5")
    assert t.n_frames == 1 and t.attrs["status"].startswith("failed: ZeroDivisionError")


class Poisoned(WCSPHPressure):
    """WCSPH that writes a non-finite value into one output from call `at` on (one call per step)."""

    def __init__(self, at: int, field: str, value: float = np.nan):
        super().__init__()
        self.at, self.field, self.value, self.n = at, field, value, 0

    def __call__(self, x, v, P, out, nbrs=None, timers=OFF):
        super().__call__(x, v, P, out, nbrs, timers)
        if self.n >= self.at:
            getattr(out, self.field)[5] = self.value
        self.n += 1


@pytest.mark.parametrize("field, name, value", [("f", "pressure force", np.nan), ("p", "pressure", np.inf),
                                                ("rho", "density", -np.inf)])
def test_non_finite_forces_stop_the_run_naming_field_step_particle_and_keep_the_good_frames(tmp_path, field,
                                                                                            name, value):
    scene = tiny()
    res = simulate(scene, Poisoned(40, field, value), progress=False, out_dir=tmp_path)
    # step 40 is frame 2: its forces are checked before it is recorded, so frames 0 and 1 remain
    assert not res.ok and f"non-finite {name}" in res.status and "step 40" in res.status
    sim = make_simulation(scene)
    for _ in range(40):
        sim.step()
    sim.prepare()
    assert f"particle {int(sim.ids[5])}" in res.status  # the original index of sorted slot 5
    disk = read_trajectory(tmp_path)
    assert disk.n_frames == res.trajectory.n_frames == 2 and disk.attrs["status"] == res.status
    for a in (disk.positions, disk.velocities, disk.pressure_forces, disk.densities, disk.pressures):
        assert np.isfinite(a).all()
    same_arrays(disk, simulate(scene, frames=2, progress=False).trajectory)


def test_non_finite_velocity_is_named():
    sim = make_simulation(tiny())
    sim.prepare()
    sim.integrate()
    sim.v[3, 1] = np.inf
    with pytest.raises(SimulationError, match=f"non-finite velocity .* at particle {int(sim.ids[3])}") as err:
        sim.check()
    assert err.value.check == "nan" and err.value.step == 1


def test_nan_weights_model_is_refused_at_load_naming_the_tensor(tmp_path):
    import torch

    from nnsph.cli.main import app
    from nnsph.models.modelfile import ModelFileError, bundled_model_path, load_model, save_model
    from typer.testing import CliRunner

    m = load_model(bundled_model_path("thesis"))  # the per-cell MLP
    with torch.no_grad():
        for p in m.net.parameters():
            p.fill_(float("nan"))
    with pytest.raises(ModelFileError, match="weight tensor 'linears.0.weight'"):
        save_model(tmp_path / "nan_model", m.net, m.meta)   # nothing broken is written
    assert not (tmp_path / "nan_model").exists()
    payload = torch.load(bundled_model_path("thesis"), weights_only=True)
    payload["state_dict"]["linears.2.bias"][1] = float("inf")
    (tmp_path / "inf_model").mkdir()
    torch.save(payload, tmp_path / "inf_model" / "model.pt")
    r = CliRunner().invoke(app, ["simulate", "dam_break", "--solver", str(tmp_path / "inf_model"),
                                 "--frames", "5", "--quiet", "--out", str(tmp_path / "run")])
    assert r.exit_code == 2 and "'linears.2.bias' holds 1 non-finite" in r.output, r.output
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------- real subprocesses


def _start(out: Path, frames: int = 300) -> subprocess.Popen:
    # a shell may start background jobs with SIGINT ignored; the child gets the default back
    return subprocess.Popen([*NNSPH, "simulate", "dam_break", "--quiet", "--frames", str(frames), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_frames(proc: subprocess.Popen, path: Path, n: int, timeout: float = 120.0) -> int:
    """Poll the live file (SWMR) until it holds >= n frames; returns the count seen."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        assert proc.poll() is None, proc.communicate()[0]
        try:
            with h5py.File(path, "r", swmr=True) as f:
                seen = f["times"].shape[0]
            if seen >= n:
                return seen
        except (OSError, KeyError):
            pass  # not created yet, or not yet in SWMR mode
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"{path} never reached {n} frames")


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_simulate_keeps_its_frames_and_says_how_many(tmp_path, sig, code):
    out = tmp_path / "run"
    proc = _start(out)
    seen = _wait_for_frames(proc, out / "trajectory.h5", 20)
    proc.send_signal(sig)
    output, _ = proc.communicate(timeout=120)
    assert proc.returncode == code, output
    t = read_trajectory(out)
    assert t.attrs["status"] == "interrupted" and seen <= t.n_frames < 300
    assert f"interrupted by {signal.Signals(sig).name}: kept {t.n_frames} frame(s)" in output
    same_arrays(t, simulate(load_scene("dam_break"), frames=t.n_frames, progress=False).trajectory)


def test_kill_9_leaves_a_readable_file_with_every_flushed_frame(tmp_path):
    out = tmp_path / "run"
    proc = _start(out)
    seen = _wait_for_frames(proc, out / "trajectory.h5", 20)
    proc.kill()
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    t = read_trajectory(out)
    assert t.attrs["status"] == RUNNING and seen <= t.n_frames < 300
    same_arrays(t, simulate(load_scene("dam_break"), frames=t.n_frames, progress=False).trajectory)


def test_run_interrupted_in_process_closes_the_file_first(tmp_path):
    """The latch in the frame loop: a SIGINT mid-run finishes the frame, closes the file, then raises."""
    scene = tiny(frames=400)
    calls = []

    def on_frame(k, sim):
        calls.append(k)
        if k == 3:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(RunInterrupted) as err:
        simulate(scene, progress=False, out_dir=tmp_path, on_frame=on_frame)
    assert err.value.signum == signal.SIGINT and err.value.result.trajectory.n_frames == 4 and calls == [0, 1, 2, 3]
    t = read_trajectory(tmp_path)
    assert t.n_frames == 4 and t.attrs["status"] == "interrupted"
    assert "kept 4 frame(s)" in str(err.value)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_scene_toml_of_a_run_loads_again(tmp_path):
    res = simulate(tiny(frames=2), progress=False, out_dir=tmp_path)
    assert scene_to_toml(load_scene(tmp_path / "scene.toml")) == (tmp_path / "scene.toml").read_text()
    assert res.ok
