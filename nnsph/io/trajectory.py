"""The trajectory file `DIR/trajectory.h5`: every recorded frame of one simulation run.

Layout (F frames, N particles, positions in length units, lower-left domain corner at (0, 0)):

- datasets `positions`, `velocities`, `pressure_forces` (F, N, 2) float64,
  `densities`, `pressures` (F, N) float64, `times` (F,) float64 [s],
  `kinds` (N,) int8 with 0 = fluid, 1 = boundary particle;
- attributes `scene` (the resolved scene TOML text) and `nnsph_version`;
- optional extras from `Trajectory.attrs`: scalars, strings and 1-D sequences become HDF5
  attributes (e.g. `solver`, `status`, `cell_size`, `domain_cells`, `wall`); arrays with two or
  more dimensions become root datasets of the same name (e.g. `obstacles` (K, 4) as
  [xmin, ymin, xmax, ymax] in cells).

Per-particle datasets are chunked one frame per chunk, so reading a single frame touches one
chunk. Attribute `status`: "ok" for a finished run, "running" while a run writes (or after it
was killed), "interrupted" after SIGINT/SIGTERM, anything else the diagnostic that stopped it.

Two writers make this layout:

- `write_trajectory` writes a whole trajectory atomically (temporary sibling, then rename),
  lzf-compressed;
- `TrajectoryWriter` appends frames as a run makes them, with the file in HDF5's
  single-writer/multiple-reader (SWMR) mode, flushed every few frames: attribute `status` is
  "running" until `close` writes the final one, so a run killed with SIGKILL leaves a readable
  file holding every flushed frame and status "running", and a file with any other status is
  complete: the status is written after the last frame is on disk. Until `close`, a reader opens the
  file with ``swmr=True`` (`read_trajectory` does so by itself). Its per-particle datasets
  are not compressed: lzf would cost as much as all the rest of the writing, for a file about
  40 % smaller (the cost of writing as the run goes is measured in docs/benchmarks.md).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from nnsph.io.atomic import atomic_path

TRAJECTORY_FILE = "trajectory.h5"
FLUID, BOUNDARY = 0, 1
RUNNING = "running"  # status of a run still writing its frames (or killed while it did)

_VECTOR_DATASETS = ("positions", "velocities", "pressure_forces")
_SCALAR_DATASETS = ("densities", "pressures")
_CORE_DATASETS = (*_VECTOR_DATASETS, *_SCALAR_DATASETS, "times", "kinds")
_CORE_ATTRS = ("scene", "nnsph_version")


class TrajectoryError(ValueError):
    """A trajectory file is missing, unreadable or malformed; the message names file and item.
    Every `nnsph` command exits 2 with its message (`nnsph.cli.common.App`)."""


class NoFramesError(TrajectoryError):
    """A trajectory holds no frames, so there is nothing to render or export (a run stopped or
    killed before its first frame was on disk)."""


def no_frames(traj: "Trajectory", what: str) -> NoFramesError:
    """The `NoFramesError` of a 0-frame `traj`, naming its scene and status and what it cannot give."""
    status = traj.attrs.get("status", "unknown")
    return NoFramesError(f"the run of scene {_scene_name(traj)!r} (status {status!r}) holds no frames: nothing to "
                         f"{what}")


def _scene_name(traj: "Trajectory") -> str:
    import tomllib

    try:
        return str(tomllib.loads(traj.scene).get("name", "?"))
    except tomllib.TOMLDecodeError:
        return "?"


def _shape_problem(arrays: dict[str, np.ndarray]) -> str | None:
    """Describe the first shape inconsistency among the core arrays, or None if all agree."""
    pos = arrays["positions"]
    if pos.ndim != 3 or pos.shape[2] != 2:
        return f"dataset 'positions' has shape {pos.shape}, expected (F, N, 2)"
    n_frames, n_particles = pos.shape[:2]
    expected = {name: (n_frames, n_particles, 2) for name in _VECTOR_DATASETS}
    expected |= {name: (n_frames, n_particles) for name in _SCALAR_DATASETS}
    expected |= {"times": (n_frames,), "kinds": (n_particles,)}
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            return f"dataset '{name}' has shape {arrays[name].shape}, expected {shape} (F={n_frames}, N={n_particles})"
    return None


@dataclass(frozen=True)
class Trajectory:
    """One run: arrays as in the module docstring, plus the scene text, version and extra attrs.

    Arrays are coerced to float64 (kinds to int8) on construction; inconsistent shapes raise
    ValueError.
    """

    positions: np.ndarray
    velocities: np.ndarray
    pressure_forces: np.ndarray
    densities: np.ndarray
    pressures: np.ndarray
    times: np.ndarray
    kinds: np.ndarray
    scene: str
    nnsph_version: str
    attrs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in _CORE_DATASETS:
            dtype = np.int8 if name == "kinds" else np.float64
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=dtype))
        problem = _shape_problem({name: getattr(self, name) for name in _CORE_DATASETS})
        if problem:
            raise ValueError(problem)

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def n_particles(self) -> int:
        return self.positions.shape[1]

    @property
    def fluid(self) -> np.ndarray:
        """Boolean mask [N] of fluid particles (kinds == 0)."""
        return self.kinds == FLUID


def solid_mask_from_attrs(attrs: dict[str, Any]) -> np.ndarray:
    """Boolean [nx, ny] solid cells (walls and obstacles) from the attrs `domain_cells`, `wall`, `obstacles`.

    Obstacle rows [xmin, ymin, xmax, ymax] (cells) cover cells xmin <= i < xmax, ymin <= j < ymax,
    as the scene's own solid mask does.
    """
    nx, ny = (int(n) for n in attrs["domain_cells"])
    w = int(attrs.get("wall", 0))
    solid = np.zeros((nx, ny), dtype=bool)
    if w > 0:
        solid[:w, :] = solid[-w:, :] = True
        solid[:, :w] = solid[:, -w:] = True
    for x0, y0, x1, y1 in np.asarray(attrs.get("obstacles", np.zeros((0, 4))), dtype=np.float64).reshape(-1, 4):
        solid[max(int(x0), 0) : min(int(x1), nx), max(int(y0), 0) : min(int(y1), ny)] = True
    return solid


def _resolve(path: str | os.PathLike) -> Path:
    """A run directory stands for its `trajectory.h5`."""
    path = Path(path)
    return path / TRAJECTORY_FILE if path.is_dir() else path


def _write_extra(f: h5py.File, key: str, value: Any) -> None:
    if key in _CORE_DATASETS or key in _CORE_ATTRS:
        raise ValueError(f"extra attribute '{key}' clashes with a core trajectory field")
    if value is None:
        return  # None means "not given"
    if isinstance(value, str):
        f.attrs[key] = value
        return
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"extra attribute '{key}' has unsupported type {type(value).__name__}")
    if arr.ndim >= 2:
        f.create_dataset(key, data=arr)
    else:
        f.attrs[key] = arr


def _particle_dataset(f: h5py.File, name: str, data: np.ndarray, compress: bool = True) -> h5py.Dataset:
    # Unlimited maxshape allows one-frame chunks even for 0 frames or 0 particles, and appending.
    return f.create_dataset(name, data=data, chunks=(1, *(max(s, 1) for s in data.shape[1:])),
                            maxshape=(None,) * data.ndim, **(dict(compression="lzf", shuffle=True) if compress else {}))


def write_trajectory(path: str | os.PathLike, traj: Trajectory) -> Path:
    """Write `traj` to `path` (a file, or a run directory meaning DIR/trajectory.h5) atomically.

    The data goes to a temporary file in the same folder first and replaces `path` only once
    complete, so readers never see a half-written file and an old file survives a failed write.
    Returns the final path.
    """
    path = _resolve(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for name in (*_VECTOR_DATASETS, *_SCALAR_DATASETS):
                _particle_dataset(f, name, getattr(traj, name))
            f.create_dataset("times", data=traj.times)
            f.create_dataset("kinds", data=traj.kinds)
            f.attrs["scene"] = traj.scene
            f.attrs["nnsph_version"] = traj.nnsph_version
            for key, value in traj.attrs.items():
                _write_extra(f, key, value)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
    return path


def open_trajectory_file(path: str | os.PathLike) -> h5py.File:
    """Open a trajectory file read-only, also one a `TrajectoryWriter` still writes or was killed
    while writing (HDF5 refuses those to a plain reader: they need SWMR read mode)."""
    try:
        return h5py.File(path, "r")
    except OSError:
        return h5py.File(path, "r", swmr=True)


def _plain(value: Any) -> Any:
    """HDF5 attribute value -> str / Python scalar / list."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_trajectory(path: str | os.PathLike) -> Trajectory:
    """Read a trajectory file (or DIR/trajectory.h5); raise TrajectoryError if it is unusable.

    Extra 1-D attributes come back as lists, extra datasets (e.g. `obstacles`) as arrays.
    """
    path = _resolve(path)
    if not path.is_file():
        raise TrajectoryError(f"{path}: trajectory file not found")
    if not h5py.is_hdf5(path):
        raise TrajectoryError(f"{path}: not an HDF5 file")
    try:
        with open_trajectory_file(path) as f:
            arrays = {}
            for name in _CORE_DATASETS:
                if not isinstance(f.get(name), h5py.Dataset):
                    raise TrajectoryError(f"{path}: missing dataset '{name}'")
                if f[name].dtype.kind not in "biuf":
                    raise TrajectoryError(f"{path}: dataset '{name}' has non-numeric dtype {f[name].dtype}")
                arrays[name] = f[name][()]
            problem = _shape_problem(arrays)
            if problem:
                raise TrajectoryError(f"{path}: {problem}")
            core_attrs = {}
            for name in _CORE_ATTRS:
                if name not in f.attrs:
                    raise TrajectoryError(f"{path}: missing attribute '{name}'")
                core_attrs[name] = _plain(f.attrs[name])
                if not isinstance(core_attrs[name], str):
                    raise TrajectoryError(f"{path}: attribute '{name}' is not a string")
            extras = {k: _plain(v) for k, v in f.attrs.items() if k not in _CORE_ATTRS}
            extras |= {k: f[k][()] for k in f if k not in _CORE_DATASETS and isinstance(f[k], h5py.Dataset)}
    except OSError as exc:  # h5py reports truncated or corrupt files as OSError
        raise TrajectoryError(f"{path}: unreadable HDF5 file (truncated or corrupt?): {exc}") from exc
    return Trajectory(**arrays, **core_attrs, attrs=extras)


class FrameRecorder:
    """Preallocated frame buffer for a running simulation.

    `to_trajectory` returns only the frames recorded so far, so a run that blows up keeps its
    last good frames.
    """

    def __init__(self, n_frames_max: int, n_particles: int):
        shape = (n_frames_max, n_particles)
        self.positions = np.zeros((*shape, 2))
        self.velocities = np.zeros((*shape, 2))
        self.pressure_forces = np.zeros((*shape, 2))
        self.densities = np.zeros(shape)
        self.pressures = np.zeros(shape)
        self.times = np.zeros(n_frames_max)
        self.n_recorded = 0

    def __len__(self) -> int:
        return self.n_recorded

    @property
    def full(self) -> bool:
        return self.n_recorded == self.times.shape[0]

    def record(self, t: float, x: np.ndarray, v: np.ndarray, f_p: np.ndarray, rho: np.ndarray, p: np.ndarray) -> None:
        """Copy one frame in: time t [s], x, v, f_p [N, 2], rho, p [N]. IndexError when full."""
        if self.full:
            raise IndexError(f"FrameRecorder is full ({self.n_recorded} frames)")
        i = self.n_recorded
        self.times[i] = t
        self.positions[i] = x
        self.velocities[i] = v
        self.pressure_forces[i] = f_p
        self.densities[i] = rho
        self.pressures[i] = p
        self.n_recorded = i + 1

    def to_trajectory(self, kinds: np.ndarray, scene: str, version: str, attrs: dict[str, Any] | None = None) -> Trajectory:
        """A Trajectory with copies of the frames recorded so far."""
        n = self.n_recorded
        return Trajectory(
            positions=self.positions[:n].copy(),
            velocities=self.velocities[:n].copy(),
            pressure_forces=self.pressure_forces[:n].copy(),
            densities=self.densities[:n].copy(),
            pressures=self.pressures[:n].copy(),
            times=self.times[:n].copy(),
            kinds=np.array(kinds, dtype=np.int8),
            scene=scene,
            nnsph_version=version,
            attrs=dict(attrs or {}),
        )


class TrajectoryWriter:
    """Appends the frames of a running simulation to a trajectory file (module docstring).

    The file is created at once with 0 frames, the static attributes (scene, version, `attrs`)
    and status "running", then switched to SWMR mode. `append` copies a frame into a block
    buffer of `flush_every` frames; a full block, or one older than `flush_seconds`, goes to
    the file in one write per dataset and is flushed to disk. `close(status, attrs)` writes the
    rest, the final status and attributes and closes; as a context manager, an exception
    closes the file with status "interrupted" (KeyboardInterrupt) or "failed: <exception>".
    Nothing is allocated per frame.
    """

    def __init__(self, path: str | os.PathLike, kinds: np.ndarray, scene: str, version: str,
                 attrs: dict[str, Any] | None = None, flush_every: int = 10, flush_seconds: float = 2.0):
        self.path = _resolve(path)
        self.flush_every, self.flush_seconds = max(int(flush_every), 1), float(flush_seconds)
        kinds = np.asarray(kinds, dtype=np.int8)
        n = kinds.shape[0]
        b = self.flush_every
        self.block = {name: np.zeros((b, n, 2)) for name in _VECTOR_DATASETS}
        self.block |= {name: np.zeros((b, n)) for name in _SCALAR_DATASETS}
        self.block["times"] = np.zeros(b)
        self.n_frames = 0   # appended
        self.n_written = 0  # in the file (flushed)
        self._last_flush = time.monotonic()
        self.f = h5py.File(self.path, "w", libver="latest")  # SWMR needs the latest file format
        try:
            # uncompressed: lzf would triple the cost of writing as the run goes (module docstring)
            self.sets = {name: _particle_dataset(self.f, name, self.block[name][:0], compress=False)
                         for name in (*_VECTOR_DATASETS, *_SCALAR_DATASETS)}
            self.sets["times"] = self.f.create_dataset("times", shape=(0,), dtype=np.float64, chunks=(1024,),
                                                       maxshape=(None,))
            self.f.create_dataset("kinds", data=kinds)
            self.f.attrs["scene"] = scene
            self.f.attrs["nnsph_version"] = version
            for key, value in {**(attrs or {}), "status": RUNNING}.items():
                _write_extra(self.f, key, value)
            self.f.swmr_mode = True  # from here on no new objects or attributes, only appends
        except BaseException:
            self.f.close()
            self.path.unlink(missing_ok=True)
            raise

    def append(self, t: float, x: np.ndarray, v: np.ndarray, f_p: np.ndarray, rho: np.ndarray, p: np.ndarray) -> None:
        """Add the next frame: time t [s], x, v, f_p [N, 2], rho, p [N] in file particle order."""
        i = self.n_frames - self.n_written
        blk = self.block
        blk["times"][i] = t
        blk["positions"][i] = x
        blk["velocities"][i] = v
        blk["pressure_forces"][i] = f_p
        blk["densities"][i] = rho
        blk["pressures"][i] = p
        self.n_frames += 1
        if i + 1 == self.flush_every or time.monotonic() - self._last_flush > self.flush_seconds:
            self.flush()

    def flush(self) -> None:
        """Write the buffered frames and put them on disk (a reader, or a file left by SIGKILL,
        then has them)."""
        m = self.n_frames - self.n_written
        if m:
            k = self.n_written
            for name, ds in self.sets.items():
                ds.resize(k + m, axis=0)
                ds[k : k + m] = self.block[name][:m]
            self.n_written = self.n_frames
        self.f.flush()
        self._last_flush = time.monotonic()

    def close(self, status: str, attrs: dict[str, Any] | None = None) -> Path:
        """Write the rest, close, then write `status` and the final `attrs` (reopened out of SWMR
        mode, which forbids attribute writes) and fsync; returns the path."""
        if self.f is None:
            return self.path
        self.flush()
        self.f.close()
        self.f = None
        with h5py.File(self.path, "r+") as f:
            for key, value in (attrs or {}).items():
                if key in f.attrs:
                    del f.attrs[key]
                if key in f and key not in _CORE_DATASETS:
                    del f[key]
                _write_extra(f, key, value)
            f.attrs["status"] = status
        with open(self.path, "rb+") as fh:
            os.fsync(fh.fileno())
        return self.path

    def __enter__(self) -> "TrajectoryWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self.f is not None:
            status = (RUNNING if exc is None else "interrupted" if isinstance(exc, KeyboardInterrupt)
                      else f"failed: {type(exc).__name__}: {exc}")
            self.close(status)
        return False
