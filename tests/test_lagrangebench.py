"""LagrangeBench export: layout, dtypes, splits, statistics and errors on tiny hand-made runs."""

import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.data.lagrangebench import ExportError, export_lagrangebench
from nnsph.io.trajectory import Trajectory, TrajectoryError, write_trajectory

FRAME_DT = 0.125  # s between stored frames; with per-frame steps of 1/8 every position is exact in float32
KINDS = np.array([1, 0, 0, 1, 0, 0, 1], dtype=np.int8)  # fluid and walls interleaved on purpose


def make_run(path, n_frames=10, vel=(0.25, -0.125), acc=(0.0, 0.0), cell_size=0.5, frame_dt=FRAME_DT,
             name="box", kinds=KINDS):
    """A run whose fluid particles move with x = x0 + vel k + acc k^2 / 2 (per frame), walls at rest."""
    n = len(kinds)
    k = np.arange(n_frames, dtype=np.float64)[:, None, None]
    x0 = np.stack([np.arange(n) * 0.5 + 1.0, np.full(n, 2.0)], axis=1)[None]
    moving = (kinds == 0)[None, :, None]
    pos = x0 + moving * (np.asarray(vel) * k + 0.5 * np.asarray(acc) * k**2)
    traj = Trajectory(
        positions=pos, velocities=np.zeros_like(pos), pressure_forces=np.zeros_like(pos),
        densities=np.ones(pos.shape[:2]), pressures=np.zeros(pos.shape[:2]),
        times=np.arange(n_frames) * frame_dt, kinds=kinds,
        scene=f'name = "{name}"\n\n[physics]\ngravity = [0.0, -9.81]\nviscosity = 0.08\n',
        nnsph_version="test",
        attrs={"cell_size": cell_size, "domain_cells": [16, 12], "wall": 1, "dt": frame_dt / 10, "status": "ok"},
    )
    path.mkdir(parents=True, exist_ok=True)
    write_trajectory(path, traj)
    return path, pos


def read_split(path):
    with h5py.File(path, "r") as f:
        return {key: (f[key]["position"][()], f[key]["particle_type"][()]) for key in f}


def test_round_trip_layout_splits_and_metadata(tmp_path):
    vels = [(0.25, -0.125), (0.5, 0.0), (0.125, 0.25), (0.0, 0.5)]
    frames = [10, 12, 11, 9]
    runs = [make_run(tmp_path / f"run{i}", n, v) for i, (n, v) in enumerate(zip(frames, vels))]
    out = tmp_path / "lb"
    meta = export_lagrangebench([r for r, _ in runs], out)

    assert sorted(p.name for p in out.iterdir()) == ["metadata.json", "test.h5", "train.h5", "valid.h5"]
    assert json.loads((out / "metadata.json").read_text()) == meta
    train, valid, test = (read_split(out / f"{s}.h5") for s in ("train", "valid", "test"))
    # defaults with 4 runs: last one to test, the one before to valid, rest to train
    assert list(train) == ["00000", "00001"] and list(valid) == ["00000"] and list(test) == ["00000"]
    for (pos, ptype), (_, full) in zip([train["00000"], train["00001"], valid["00000"], test["00000"]], runs):
        assert pos.dtype == np.float32 and pos.ndim == 3 and pos.shape[1:] == (len(KINDS), 2)
        assert np.issubdtype(ptype.dtype, np.integer) and ptype.shape == (len(KINDS),)
        np.testing.assert_array_equal(ptype, KINDS)  # 0 fluid, 1 wall: direct mapping
        np.testing.assert_array_equal(pos, full[: pos.shape[0]].astype(np.float32))
    # train is cut to its shortest run (LagrangeBench assumes one length per split)
    assert train["00000"][0].shape[0] == train["00001"][0].shape[0] == 10
    assert valid["00000"][0].shape[0] == 11 and test["00000"][0].shape[0] == 9

    assert meta["dim"] == 2 and meta["dx"] == 0.5 and meta["dt"] == FRAME_DT and meta["write_every"] == 1
    assert meta["solver_dt"] == pytest.approx(FRAME_DT / 10)
    assert meta["bounds"] == [[0.0, 8.0], [0.0, 6.0]]
    assert meta["periodic_boundary_conditions"] == [False, False]
    assert meta["default_connectivity_radius"] == 1.0
    assert meta["num_particles_max"] == len(KINDS)
    assert meta["sequence_length_train"] == 9 and meta["num_frames_train"] == 10  # steps = frames - 1
    assert meta["sequence_length_test"] == 8  # min over valid (11) and test (9) frames, minus 1
    assert (meta["num_trajs_train"], meta["num_trajs_valid"], meta["num_trajs_test"]) == (2, 1, 1)
    assert meta["case"] == "box" and meta["solver"] == "nnsph-wcsph" and meta["repeated_splits"] == []
    assert meta["source_runs"] == [str((tmp_path / f"run{i}").resolve()) for i in range(4)]
    assert meta["gravity"] == [0.0, -9.81]

    # LagrangeBench statistics: per-frame position differences of fluid particles only. Every run has
    # the same number of fluid samples per trajectory here, so the pooled values equal plain ones.
    fluid_vels = np.concatenate([np.tile(v, (4 * (n - 1), 1)) for v, n in zip(vels, [10, 10, 11, 9])])
    weights = np.concatenate([np.full(4 * (n - 1), 1.0 / (4 * (n - 1))) for n in [10, 10, 11, 9]])
    mean = (fluid_vels * weights[:, None]).sum(0) / 4
    std = np.sqrt((((fluid_vels - mean) ** 2) * weights[:, None]).sum(0) / 4)
    np.testing.assert_allclose(meta["vel_mean"], mean, rtol=1e-12)
    np.testing.assert_allclose(meta["vel_std"], std, rtol=1e-12)
    assert meta["vel_mean"] == pytest.approx([0.21875, 0.15625])  # walls (at rest) excluded
    assert meta["acc_mean"] == [0.0, 0.0]
    assert meta["acc_std"] == [1.0, 1.0]  # zero std becomes 1, as in LagrangeBench
    assert not list(out.glob("*.tmp"))


def test_acceleration_statistics(tmp_path):
    r1, _ = make_run(tmp_path / "a", 8, vel=(0.0, 0.0), acc=(0.0, -0.25))
    r2, _ = make_run(tmp_path / "b", 8, vel=(0.0, 0.0), acc=(0.25, -0.75))
    meta = export_lagrangebench([r1, r2], tmp_path / "lb")
    np.testing.assert_allclose(meta["acc_mean"], [0.125, -0.5], rtol=1e-12)
    np.testing.assert_allclose(meta["acc_std"], [0.125, 0.25], rtol=1e-12)
    # vel = diff(pos): the mean over k = 0..6 of (k + 1/2) acc
    np.testing.assert_allclose(meta["vel_mean"], 3.5 * np.array([0.125, -0.5]), rtol=1e-12)


def test_fewer_than_three_runs_repeat_the_last_in_valid_and_test(tmp_path):
    r1, _ = make_run(tmp_path / "a", 8)
    r2, full2 = make_run(tmp_path / "b", 9, vel=(0.5, 0.0))
    meta = export_lagrangebench([r1, r2], tmp_path / "lb")
    assert list(read_split(tmp_path / "lb" / "train.h5")) == ["00000", "00001"]
    assert meta["repeated_splits"] == ["valid", "test"]
    assert (meta["num_trajs_train"], meta["num_trajs_valid"], meta["num_trajs_test"]) == (2, 0, 0)
    for split in ("valid", "test"):
        groups = read_split(tmp_path / "lb" / f"{split}.h5")
        assert list(groups) == ["00000"]
        np.testing.assert_array_equal(groups["00000"][0], full2.astype(np.float32))
    assert meta["sequence_length_test"] == 8
    # statistics count each run once (vel x: 0.25 and 0.5 -> mean 0.375)
    assert meta["vel_mean"][0] == pytest.approx(0.375)


def test_explicit_split_sizes(tmp_path):
    runs = [make_run(tmp_path / f"r{i}", 8)[0] for i in range(5)]
    meta = export_lagrangebench(runs, tmp_path / "lb", n_valid=2, n_test=0)
    assert (meta["num_trajs_train"], meta["num_trajs_valid"], meta["num_trajs_test"]) == (3, 2, 0)
    assert [r["split"] for r in meta["runs"]] == ["train"] * 3 + ["valid"] * 2
    assert meta["repeated_splits"] == ["test"]
    assert list(read_split(tmp_path / "lb" / "test.h5")) == ["00000"]


def test_errors(tmp_path):
    a, _ = make_run(tmp_path / "a", 8)
    b, _ = make_run(tmp_path / "b", 8)
    with pytest.raises(ExportError, match="none for training"):
        export_lagrangebench([a, b], tmp_path / "lb", n_valid=1, n_test=1)
    c, _ = make_run(tmp_path / "c", 8, cell_size=1.0)
    with pytest.raises(ExportError, match="cell sizes"):
        export_lagrangebench([a, c], tmp_path / "lb")
    d, _ = make_run(tmp_path / "d", 8, frame_dt=0.25)
    with pytest.raises(ExportError, match="frame intervals"):
        export_lagrangebench([a, d], tmp_path / "lb")
    e, _ = make_run(tmp_path / "e", 2)
    with pytest.raises(ExportError, match="at least 3"):
        export_lagrangebench([e], tmp_path / "lb")
    with pytest.raises(TrajectoryError, match="not found"):
        export_lagrangebench([a, tmp_path / "missing"], tmp_path / "lb")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "trajectory.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(TrajectoryError, match="not an HDF5 file"):
        export_lagrangebench([a, bad], tmp_path / "lb")
    assert not (tmp_path / "lb" / "metadata.json").exists()


def test_cli_export(tmp_path):
    runs = [str(make_run(tmp_path / f"r{i}", 8)[0]) for i in range(3)]
    out = tmp_path / "lb"
    runner = CliRunner()
    r = runner.invoke(app, ["export-lagrangebench", *runs, "--out", str(out)], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    meta = json.loads((out / "metadata.json").read_text())
    assert [x["split"] for x in meta["runs"]] == ["train", "valid", "test"]
    assert "metadata.json" in r.output
    r = runner.invoke(app, ["export-lagrangebench", runs[0], str(tmp_path / "nope"), "--out", str(out)])
    assert r.exit_code == 2 and "not found" in r.output
    r = runner.invoke(app, ["export-lagrangebench", *runs, "--out", str(out), "--valid", "2", "--test", "1"])
    assert r.exit_code == 2 and "none for training" in r.output
