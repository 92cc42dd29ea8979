"""Trajectory file: round trip, atomic replace, clear errors, partial recording."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from nnsph.io import TRAJECTORY_FILE, FrameRecorder, Trajectory, TrajectoryError, read_trajectory, write_trajectory

SCENE = '[scene]\nname = "dam"\n'


def make_traj(n_frames: int = 4, n_particles: int = 6, seed: int = 0, attrs: dict | None = None) -> Trajectory:
    rng = np.random.default_rng(seed)
    kinds = np.zeros(n_particles, dtype=np.int8)
    kinds[-2:] = 1
    return Trajectory(
        positions=rng.random((n_frames, n_particles, 2)) * 10,
        velocities=rng.normal(size=(n_frames, n_particles, 2)),
        pressure_forces=rng.normal(size=(n_frames, n_particles, 2)),
        densities=1000 + rng.random((n_frames, n_particles)),
        pressures=rng.random((n_frames, n_particles)),
        times=np.arange(n_frames) * 0.01,
        kinds=kinds,
        scene=SCENE,
        nnsph_version="0.1.0",
        attrs=attrs or {},
    )


def assert_same(a: Trajectory, b: Trajectory) -> None:
    for name in ("positions", "velocities", "pressure_forces", "densities", "pressures", "times", "kinds"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.scene == b.scene and a.nnsph_version == b.nnsph_version


def test_round_trip_all_fields_and_attrs(tmp_path):
    obstacles = np.array([[10.0, 0.0, 14.0, 6.0], [20.0, 2.0, 22.0, 8.0]])
    traj = make_traj(
        attrs={"solver": "neural", "status": "ok", "cell_size": 0.5, "domain_cells": [64, 32], "wall": 2, "obstacles": obstacles}
    )
    path = write_trajectory(tmp_path / TRAJECTORY_FILE, traj)
    back = read_trajectory(path)
    assert_same(traj, back)
    assert back.kinds.dtype == np.int8 and back.positions.dtype == np.float64
    assert back.attrs["solver"] == "neural" and back.attrs["status"] == "ok"
    assert back.attrs["cell_size"] == 0.5 and back.attrs["wall"] == 2
    assert back.attrs["domain_cells"] == [64, 32]
    np.testing.assert_array_equal(back.attrs["obstacles"], obstacles)
    assert back.n_frames == 4 and back.n_particles == 6
    np.testing.assert_array_equal(back.fluid, [True] * 4 + [False] * 2)
    # A run directory stands for its trajectory.h5.
    assert_same(read_trajectory(tmp_path), traj)


def test_file_layout_is_chunked_per_frame_and_compressed(tmp_path):
    path = write_trajectory(tmp_path / TRAJECTORY_FILE, make_traj())
    with h5py.File(path) as f:
        assert f["positions"].chunks == (1, 6, 2)
        assert f["densities"].chunks == (1, 6)
        assert f["positions"].compression == "lzf"
        assert f["kinds"].dtype == np.int8


def test_zero_frames_round_trip(tmp_path):
    traj = make_traj(n_frames=0)
    back = read_trajectory(write_trajectory(tmp_path / "t.h5", traj))
    assert back.n_frames == 0 and back.n_particles == 6


def test_atomic_write_replaces_only_on_success(tmp_path):
    path = tmp_path / TRAJECTORY_FILE
    write_trajectory(path, make_traj(seed=1))
    assert sorted(p.name for p in tmp_path.iterdir()) == [TRAJECTORY_FILE]  # no temp file left

    bad = make_traj(seed=2, attrs={"bad": {"not": "storable"}})
    with pytest.raises(TypeError):
        write_trajectory(path, bad)
    assert sorted(p.name for p in tmp_path.iterdir()) == [TRAJECTORY_FILE]
    assert_same(read_trajectory(path), make_traj(seed=1))  # old file intact

    write_trajectory(path, make_traj(seed=3))
    assert_same(read_trajectory(path), make_traj(seed=3))


def test_missing_file(tmp_path):
    with pytest.raises(TrajectoryError, match="not found"):
        read_trajectory(tmp_path / "nope.h5")


def test_not_hdf5(tmp_path):
    path = tmp_path / TRAJECTORY_FILE
    path.write_text("positions,velocities\n1,2\n")
    with pytest.raises(TrajectoryError, match=r"trajectory\.h5: not an HDF5 file"):
        read_trajectory(path)


def test_truncated_file(tmp_path):
    path = write_trajectory(tmp_path / TRAJECTORY_FILE, make_traj(n_frames=50, n_particles=200))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(TrajectoryError, match="truncated"):
        read_trajectory(path)


def test_missing_dataset_named(tmp_path):
    path = write_trajectory(tmp_path / TRAJECTORY_FILE, make_traj())
    with h5py.File(path, "a") as f:
        del f["pressures"]
    with pytest.raises(TrajectoryError, match=r"trajectory\.h5: missing dataset 'pressures'"):
        read_trajectory(path)


def test_missing_attribute_named(tmp_path):
    path = write_trajectory(tmp_path / TRAJECTORY_FILE, make_traj())
    with h5py.File(path, "a") as f:
        del f.attrs["scene"]
    with pytest.raises(TrajectoryError, match="missing attribute 'scene'"):
        read_trajectory(path)


def test_wrong_shape_named(tmp_path):
    path = write_trajectory(tmp_path / TRAJECTORY_FILE, make_traj())
    with h5py.File(path, "a") as f:
        del f["densities"]
        f["densities"] = np.zeros((4, 5))
    with pytest.raises(TrajectoryError, match=r"'densities' has shape \(4, 5\), expected \(4, 6\)"):
        read_trajectory(path)


def test_inconsistent_in_memory_trajectory_rejected():
    traj = make_traj()
    with pytest.raises(ValueError, match="'times'"):
        Trajectory(**{**traj.__dict__, "times": np.zeros(3)})


def test_frame_recorder_keeps_partial_run():
    n = 5
    rec = FrameRecorder(n_frames_max=10, n_particles=n)
    x = np.zeros((n, 2))
    for k in range(3):
        x = x + 1.0
        rec.record(0.1 * k, x, x * 2, x * 3, np.full(n, 1000.0 + k), np.full(n, float(k)))
    x[:] = 99.0  # later changes to the caller's arrays must not leak into recorded frames
    traj = rec.to_trajectory(np.zeros(n, dtype=np.int8), SCENE, "0.1.0", {"status": "blow-up at step 7"})
    assert traj.n_frames == 3 and len(rec) == 3
    np.testing.assert_allclose(traj.times, [0.0, 0.1, 0.2])
    np.testing.assert_array_equal(traj.positions[:, 0, 0], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(traj.pressure_forces[2], np.full((n, 2), 9.0))
    np.testing.assert_array_equal(traj.pressures[:, 0], [0.0, 1.0, 2.0])
    assert traj.attrs["status"] == "blow-up at step 7"
    # The trajectory holds copies: recording on does not change it.
    rec.record(0.3, x, x, x, np.zeros(n), np.zeros(n))
    assert traj.n_frames == 3 and traj.positions[-1, 0, 0] == 3.0


def test_frame_recorder_full_raises():
    rec = FrameRecorder(1, 2)
    z = np.zeros((2, 2))
    rec.record(0.0, z, z, z, np.zeros(2), np.zeros(2))
    assert rec.full
    with pytest.raises(IndexError):
        rec.record(0.1, z, z, z, np.zeros(2), np.zeros(2))
