"""Whole-frame samples for fully convolutional models (thesis 8.2).

Instead of one row per active cell (`nnsph.data.generate`, thesis 4.3.1), every recorded frame
of every variation becomes one sample of whole grids, from the same generation pipeline and
configs (``samples = "frames"`` in the config, or ``nnsph generate --samples frames``).

Shard layout (``shard-NNNN.h5``, F frames of an (nx, ny) grid, rotations included)::

    inputs    (F, C, nx, ny) float32   channels `nnsph.grid.channels.CHANNELS`, physical units
    targets   (F, 2, nx, ny) float32   cell pressure force (x, y) [mass length / s^2], thesis 4.1.4
    velocity  (F, 2, nx, ny) float32   mean particle velocity per cell [length / s] (0 where empty)
    gravity   (F, 2)         float32   gravity of the frame's variation (rotated) [length / s^2]
    sim, frame (F,)          int64
    positions (F, n, 2)      float32   fluid positions [length], original particle order (only
    velocities (F, n, 2)     float32   with ``particles = true``; the shard's ``scene`` attribute
                                       then holds the scene TOML) [length / s]

Metadata (``metadata.json``) is the cell dataset's, plus ``"layout": "frames"``,
``"channels"`` (= ``feature_order``), ``"grid_shape"``, ``"particle_mass"``, ``"dt"``;
``counts.samples`` counts frames. Rotations use `rotate_grid` / `rotate_vectors` like the cell
samples, so a rotated variation equals simulating the rotated scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from nnsph.data.dataset import DatasetError, choose_test_sims, read_metadata
from nnsph.grid.channels import CHANNELS, input_channels
from nnsph.grid.features import GridWorkspace, flag_grid, rotate_grid, rotate_vectors
from nnsph.grid.transfer import particles_to_grid
from nnsph.io.atomic import atomic_path
from nnsph.sph.params import SPHParams

__all__ = ["CHANNELS", "LAYOUT", "FrameDataset", "FrameGrids", "load_frames", "write_frame_shard"]
LAYOUT = "frames"


class FrameGrids:
    """Per-frame callback of a WCSPH run: the input channels, target force grid, velocity grid
    and gravity of every rotation of the current state."""

    def __init__(self, scene, task, n: int):
        self.P = SPHParams.from_scene(scene)
        self.ws = GridWorkspace(scene.shape, scene.dx, scene.h, n=n)
        self.flags = flag_grid(scene.solid_mask())
        self.task = task
        self.ones = np.ones(n)
        self.weight = np.zeros(scene.shape)
        self.momentum = np.zeros((*scene.shape, 2))
        keys = ("inputs", "targets", "velocity", "gravity", "sim", "frame")
        self.particles = bool(getattr(task, "particles", False))
        self.parts: dict[str, list] = {k: [] for k in keys + (("positions", "velocities") if self.particles else ())}
        self.p_max = 0.0
        self.f_max = 0.0

    def grids(self, sim) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(inputs (C, nx, ny), force grid (nx, ny, 2), velocity grid (nx, ny, 2)), unrotated."""
        P, ws = self.P, self.ws
        if self.task.pressure_source == "pseudo":
            p_grid = ws.pseudo_pressure_grid(sim.x, P.m, P.rho0, self.task.p0, P.gamma)
        else:
            ws.density(sim.x, P.m)
            p_grid = ws.pressure_grid(sim.x, sim.p, binned=True)
        if self.ones.shape[0] != sim.x.shape[0]:
            self.ones = np.ones(sim.x.shape[0])
        particles_to_grid(sim.x, self.ones, P.dx, self.weight, ws.scratch)
        particles_to_grid(sim.x, sim.v, P.dx, self.momentum, ws.scratch)
        vel = self.momentum / np.maximum(self.weight, 1e-12)[..., None]
        vel[self.weight <= 1e-12] = 0.0
        inputs = input_channels(p_grid, self.flags, ws.rho_grid, P.rho0, self.weight)
        return inputs, ws.forces_to_grid(sim.x, sim.f_p).copy(), vel

    def __call__(self, frame: int, sim) -> None:
        inputs, f_grid, vel = self.grids(sim)
        g = np.asarray(self.P.gravity, dtype=np.float64)
        for r, sid in zip(self.task.rotations, self.task.sim_ids):
            x = np.stack([rotate_grid(c, r) for c in inputs])
            f = rotate_vectors(rotate_grid(f_grid, r), r)
            v = rotate_vectors(rotate_grid(vel, r), r)
            self.parts["inputs"].append(x.astype(np.float32))
            self.parts["targets"].append(np.moveaxis(f, -1, 0).astype(np.float32))
            self.parts["velocity"].append(np.moveaxis(v, -1, 0).astype(np.float32))
            self.parts["gravity"].append(rotate_vectors(g, r).astype(np.float32))
            self.parts["sim"].append(sid)
            self.parts["frame"].append(frame)
        if self.particles:
            for key, arr in (("positions", sim.x), ("velocities", sim.v)):
                out = np.empty(arr.shape, np.float32)
                out[sim.ids] = arr
                self.parts[key].append(out)
        self.p_max = max(self.p_max, float(np.abs(inputs[0]).max()))
        self.f_max = max(self.f_max, float(np.sqrt((f_grid ** 2).sum(-1)).max()))

    def arrays(self) -> dict[str, np.ndarray]:
        if not self.parts["sim"]:
            raise DatasetError("the simulation recorded no frame")
        return {k: np.stack(v) if k not in ("sim", "frame") else np.asarray(v, np.int64)
                for k, v in self.parts.items()}

    @property
    def n_samples(self) -> int:
        return len(self.parts["sim"])


def write_frame_shard(path, arrays: dict[str, np.ndarray], attrs: dict | None = None) -> None:
    """Write one whole-frame shard atomically (a temporary file, then rename), one frame per chunk."""
    with atomic_path(Path(path)) as tmp, h5py.File(tmp, "w") as f:
        for name, arr in arrays.items():
            chunks = (1,) + arr.shape[1:] if arr.ndim > 1 else None
            f.create_dataset(name, data=arr, chunks=chunks, compression="lzf" if arr.ndim > 1 else None)
        for key, value in (attrs or {}).items():
            f.attrs[key] = value


@dataclass(frozen=True, eq=False)
class FrameDataset:
    """All frames of a whole-frame dataset folder, in shard order (see the module docstring)."""

    inputs: np.ndarray    # (F, C, nx, ny) float32
    targets: np.ndarray   # (F, 2, nx, ny) float32
    velocity: np.ndarray  # (F, 2, nx, ny) float32
    gravity: np.ndarray   # (F, 2) float32
    sim: np.ndarray       # (F,) int64
    frame: np.ndarray     # (F,) int64
    metadata: dict

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    def split(self) -> tuple[np.ndarray, np.ndarray]:
        """Boolean masks (train, test) over frames; whole variations go to one side
        (`nnsph.data.dataset.choose_test_sims`)."""
        test = np.isin(self.sim, np.asarray(choose_test_sims(self.sim, self.metadata), dtype=np.int64))
        return ~test, test


def load_frames(dataset_dir) -> FrameDataset:
    """Load a whole-frame dataset folder; a per-cell dataset or a bad shard raises `DatasetError`."""
    dataset_dir = Path(dataset_dir)
    meta = read_metadata(dataset_dir)
    if meta.get("layout") != LAYOUT:
        raise DatasetError(f"{dataset_dir}: a per-cell dataset (one row per cell); the CNN needs whole-frame "
                           f"samples: generate with `nnsph generate CONFIG --samples frames`")
    keys = ("inputs", "targets", "velocity", "gravity", "sim", "frame")
    parts = []
    for name in meta["shards"]:
        path = dataset_dir / name
        try:
            with h5py.File(path, "r") as f:
                parts.append({k: f[k][...] for k in keys})
        except (OSError, KeyError) as exc:
            raise DatasetError(f"{path}: unreadable whole-frame shard ({exc})") from None
    if not parts:
        raise DatasetError(f"{dataset_dir}: the dataset lists no shards")
    shapes = {p["inputs"].shape[1:] for p in parts}
    if len(shapes) != 1:
        raise DatasetError(f"{dataset_dir}: shards hold different grid shapes {sorted(shapes)}; one dataset, one grid")
    cat = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    if len(cat["sim"]) != meta["counts"]["samples"]:
        raise DatasetError(f"{dataset_dir}: counts.samples is {meta['counts']['samples']} but the shards hold "
                           f"{len(cat['sim'])} frames")
    return FrameDataset(metadata=meta, **cat)
