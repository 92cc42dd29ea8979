"""Export run trajectories as a LagrangeBench dataset (GNS / SEGNN / EGNN / PaiNN training data).

LagrangeBench (tumaer/lagrangebench) reads a folder with ``metadata.json`` and ``train.h5``,
``valid.h5``, ``test.h5``. Each HDF5 file holds one group per trajectory, named ``"00000"``,
``"00001"``, ..., with

- ``position``: (T, N, dim) float32, every stored frame (T = sequence_length + 1);
- ``particle_type``: (N,) int32, 0 = fluid, 1 = solid wall (LagrangeBench ``NodeType``).

Our particle ``kinds`` map directly: fluid 0 -> 0, boundary particle 1 -> 1 (walls and obstacles
are included as wall particles, so the network sees the geometry).

Conventions taken over from LagrangeBench (``data_gen/lagrangebench_data/gen_dataset.py`` and
``case_setup/case.py``), so that its normalisation matches the data:

- ``vel_mean/vel_std/acc_mean/acc_std`` are per-dimension statistics of *position differences*,
  not divided by dt: vel = x[t+1] - x[t] (length units per stored frame), acc = vel[t+1] - vel[t]
  (length units per frame^2). They are computed over fluid particles only; the mean is the mean of
  the per-trajectory means, the std the root of the mean per-trajectory mean square deviation from
  that mean; a std below 1e-7 becomes 1 (LagrangeBench does the same, it avoids dividing by 0).
  Statistics use every exported run once, after truncation (a repeated copy, see below, is not
  counted twice).
- ``sequence_length_train/test`` count *steps*, i.e. frames - 1 (GNS / LagrangeBench convention);
  ``num_frames_train/test`` give the frame counts themselves.
- ``dt`` is the time between stored frames and ``write_every`` is 1, so LagrangeBench's
  ``dt * write_every`` is the frame interval. The solver time step is kept as ``solver_dt``.
  The frame interval is the mean spacing (times[-1] - times[0]) / (F - 1), which equals
  times[1] - times[0] for evenly spaced frames; our recorder snaps frames to solver steps, so
  spacings can jitter by one solver step (recorded as ``frame_dt_jitter``).
- LagrangeBench takes the length of a split from its first trajectory and assumes all have the
  same length, so every trajectory of a split file is cut to the shortest one there (runs that
  stopped early are shorter); ``runs[*].frames_exported`` records what was kept.

Choices of our own: ``default_connectivity_radius`` is 2 dx, the support of our cubic-spline
kernel (LagrangeBench's own datasets use about 1.45 dx); ``bounds`` are the whole domain including
the wall cells, [[0, nx dx], [0, ny dx]] (the union when runs differ); with fewer than 3 runs and
default split sizes, all runs go to train and ``valid.h5``/``test.h5`` hold a copy of the last run
(LagrangeBench cannot open an empty split); the same copy fills any split asked to be empty.
``repeated_splits`` in the metadata names such files.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from pathlib import Path
from typing import Any, Sequence

import h5py
import numpy as np

import nnsph
from nnsph.io.atomic import atomic_path, write_text
from nnsph.io.trajectory import BOUNDARY, FLUID, TRAJECTORY_FILE, TrajectoryError, open_trajectory_file, read_trajectory

SPLITS = ("train", "valid", "test")
METADATA_FILE = "metadata.json"
SOLVER_NAME = "nnsph-wcsph"
STD_FLOOR = 1e-7  # LagrangeBench: stds below this become 1
_DT_RTOL = 1e-3  # frame intervals of different runs must agree this closely


class ExportError(ValueError):
    """The runs cannot be exported together (bad split sizes, mismatched dx or dt, too few frames)."""


def _run_file(path: str | os.PathLike) -> Path:
    path = Path(path)
    return path / TRAJECTORY_FILE if path.is_dir() else path


def _scene_info(scene_text: str) -> dict[str, Any]:
    try:
        return tomllib.loads(scene_text)
    except (tomllib.TOMLDecodeError, TypeError):
        return {}


def _peek(path: Path) -> dict[str, Any]:
    """Shapes, times and attrs of a run without loading its particle arrays.

    Any problem is re-diagnosed by `read_trajectory`, so the error message is the canonical one.
    """
    try:
        with open_trajectory_file(path) as f:  # also a run still writing, or killed while it did
            n_frames, n_particles = (int(s) for s in f["positions"].shape[:2])
            times = np.asarray(f["times"][()], dtype=np.float64)
            kinds = np.asarray(f["kinds"][()])
            attrs = {k: f.attrs[k] for k in f.attrs}
        scene = attrs.get("scene", b"")
        scene = scene.decode() if isinstance(scene, bytes) else str(scene)
        info = {"frames": n_frames, "particles": n_particles, "times": times, "kinds": kinds,
                "attrs": attrs, "scene": _scene_info(scene)}
        if times.shape != (n_frames,) or kinds.shape != (n_particles,):
            raise ValueError("inconsistent shapes")
        return info
    except Exception as exc:  # noqa: BLE001 - re-diagnosed below
        read_trajectory(path)  # raises TrajectoryError with a precise message
        raise TrajectoryError(f"{path}: cannot be read: {exc}") from exc


def _attr(info: dict, key: str, path: Path):
    if key not in info["attrs"]:
        raise TrajectoryError(f"{path}: missing attribute {key!r} (needed for the LagrangeBench metadata)")
    value = info["attrs"][key]
    return value.tolist() if isinstance(value, np.ndarray) else (value.item() if isinstance(value, np.generic) else value)


def _split_sizes(n_runs: int, n_valid: int | None, n_test: int | None) -> tuple[int, int, int]:
    if n_runs < 1:
        raise ExportError("no run directories given")
    if n_valid is None and n_test is None and n_runs < 3:
        return n_runs, 0, 0
    n_valid = 1 if n_valid is None else int(n_valid)
    n_test = 1 if n_test is None else int(n_test)
    if n_valid < 0 or n_test < 0:
        raise ExportError(f"split sizes must be >= 0, got valid={n_valid}, test={n_test}")
    if n_valid + n_test >= n_runs:
        raise ExportError(f"{n_runs} runs leave none for training with valid={n_valid}, test={n_test}; "
                          "give more runs or smaller --valid/--test")
    return n_runs - n_valid - n_test, n_valid, n_test


def _fluid_displacement_stats(pos: np.ndarray, kinds: np.ndarray) -> dict[str, np.ndarray] | None:
    """Per-trajectory mean and variance [dim] of vel = diff(pos) and acc = diff(vel), fluid only."""
    fluid = pos[:, kinds == FLUID].astype(np.float64)
    if fluid.shape[1] == 0:
        return None
    vel = fluid[1:] - fluid[:-1]
    acc = vel[1:] - vel[:-1]
    return {"vel_mean": vel.mean((0, 1)), "vel_var": vel.var((0, 1)),
            "acc_mean": acc.mean((0, 1)), "acc_var": acc.var((0, 1))}


def _combine_stats(per_traj: list[dict[str, np.ndarray]], dim: int) -> dict[str, list[float]]:
    """LagrangeBench's pooling: mean of means; std^2 = mean over trajectories of mean((x - mean)^2)."""
    out: dict[str, list[float]] = {}
    for q in ("vel", "acc"):
        if not per_traj:
            out[f"{q}_mean"], out[f"{q}_std"] = [0.0] * dim, [1.0] * dim
            continue
        means = np.stack([s[f"{q}_mean"] for s in per_traj])
        variances = np.stack([s[f"{q}_var"] for s in per_traj])
        mean = means.mean(0)
        std = np.sqrt((variances + (means - mean) ** 2).mean(0))  # mean((x-g)^2) = var_i + (m_i-g)^2
        std = np.where(std < STD_FLOOR, 1.0, std)
        out[f"{q}_mean"], out[f"{q}_std"] = mean.tolist(), std.tolist()
    return out


def _write_split(path: Path, trajectories: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """One split file, atomically: groups 00000, 00001, ... with position and particle_type."""
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for j, (pos, ptype) in enumerate(trajectories):
            g = f.create_group(f"{j:05d}")
            # one frame per chunk: LagrangeBench reads short windows of consecutive frames
            g.create_dataset("position", data=pos, dtype=np.float32,
                             chunks=(1, *(max(s, 1) for s in pos.shape[1:])), compression="gzip")
            g.create_dataset("particle_type", data=ptype.astype(np.int32))


def export_lagrangebench(run_dirs: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
                         n_valid: int | None = None, n_test: int | None = None,
                         case: str | None = None) -> dict[str, Any]:
    """Write ``out_dir/{train,valid,test}.h5`` and ``metadata.json`` from run folders; return the metadata.

    ``run_dirs`` are run folders (or their ``trajectory.h5``), in split order: the last
    ``n_test`` go to test, the ``n_valid`` before them to valid, the rest to train. Leaving both
    sizes out means 1 and 1 with >= 3 runs, else all runs in train (valid/test then repeat the
    last run). ``case`` names the dataset (default: the scene names joined by ``+``).
    Raises `TrajectoryError` for an unreadable run and `ExportError` for runs that do not fit
    together. See the module docstring for the conventions.
    """
    files = [_run_file(p) for p in run_dirs]
    n_train, n_val, n_tst = _split_sizes(len(files), n_valid, n_test)
    bounds_of = {"train": (0, n_train), "valid": (n_train, n_train + n_val),
                 "test": (n_train + n_val, n_train + n_val + n_tst)}

    # Pass 1: shapes and attributes only; check the runs fit into one dataset.
    infos = [_peek(p) for p in files]
    dx_values, frame_dts, solver_dts, jitters, lx, ly = [], [], [], [], 0.0, 0.0
    for path, info in zip(files, infos):
        if info["frames"] < 3:
            raise ExportError(f"{path}: {info['frames']} frames; at least 3 are needed for accelerations")
        bad = set(np.unique(info["kinds"]).tolist()) - {FLUID, BOUNDARY}
        if bad:
            raise ExportError(f"{path}: particle kinds {sorted(bad)} have no LagrangeBench particle type")
        cell = float(_attr(info, "cell_size", path))
        nx, ny = (int(n) for n in _attr(info, "domain_cells", path))
        dx_values.append(cell)
        lx, ly = max(lx, nx * cell), max(ly, ny * cell)
        t = info["times"]
        dt_frame = float((t[-1] - t[0]) / (len(t) - 1))
        if not (math.isfinite(dt_frame) and dt_frame > 0):
            raise ExportError(f"{path}: frame times are not increasing")
        frame_dts.append(dt_frame)
        jitters.append(float(np.abs(np.diff(t) - dt_frame).max()))
        if "dt" in info["attrs"]:
            solver_dts.append(float(_attr(info, "dt", path)))
    if not np.allclose(dx_values, dx_values[0], rtol=1e-9, atol=0.0):
        raise ExportError(f"runs have different cell sizes {sorted(set(dx_values))}; LagrangeBench needs one dx")
    if not np.allclose(frame_dts, frame_dts[0], rtol=_DT_RTOL, atol=0.0):
        raise ExportError(f"runs have different frame intervals {sorted(set(frame_dts))} s; "
                          "LagrangeBench needs one dt")
    dx = dx_values[0]
    frames_in = {s: [infos[k]["frames"] for k in range(*bounds_of[s])] for s in SPLITS}
    last = len(files) - 1
    repeated = [s for s in SPLITS if not frames_in[s]]
    keep = {s: min(frames_in[s]) if frames_in[s] else infos[last]["frames"] for s in SPLITS}

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs_meta: list[dict[str, Any]] = []
    per_traj_stats = []
    last_exported = None
    # Pass 2: read each run once, write its split file.
    for split in SPLITS:
        lo, hi = bounds_of[split]
        if lo == hi:
            continue
        group = []
        for j, k in enumerate(range(lo, hi)):
            traj = read_trajectory(files[k])
            pos = traj.positions[: keep[split]].astype(np.float32)
            group.append((pos, traj.kinds))
            stats = _fluid_displacement_stats(pos, traj.kinds)
            if stats is not None:
                per_traj_stats.append(stats)
            scene = infos[k]["scene"]
            runs_meta.append({"path": str(files[k].parent.resolve() if files[k].name == TRAJECTORY_FILE
                                          else files[k].resolve()),
                              "split": split, "group": f"{j:05d}", "scene": scene.get("name"),
                              "frames": traj.n_frames, "frames_exported": int(pos.shape[0]),
                              "particles": traj.n_particles, "fluid_particles": int(traj.fluid.sum()),
                              "status": traj.attrs.get("status"), "solver": traj.attrs.get("solver")})
            if k == last and repeated:  # kept whole: a repeated copy has its own length
                last_exported = (traj.positions.astype(np.float32), traj.kinds)
        _write_split(out_dir / f"{split}.h5", group)
        del group
    for split in repeated:  # LagrangeBench cannot open an empty split: repeat the last run
        _write_split(out_dir / f"{split}.h5", [last_exported])

    scenes = [info["scene"] for info in infos]
    names = sorted({str(s.get("name")) for s in scenes if s.get("name")}) or sorted({p.parent.name for p in files})
    physics = [s.get("physics", {}) for s in scenes]
    frames_test = min(keep["valid"], keep["test"])
    meta: dict[str, Any] = {
        "case": case or "+".join(names),
        "solver": SOLVER_NAME,
        "dim": 2,
        "dx": dx,
        "dt": frame_dts[0],
        "write_every": 1,
        "frame_dt": frame_dts[0],
        "frame_dt_jitter": max(jitters),
        "t_end": max(float(info["times"][-1]) for info in infos),
        "bounds": [[0.0, lx], [0.0, ly]],
        "periodic_boundary_conditions": [False, False],
        "default_connectivity_radius": 2.0 * dx,
        "num_particles_max": max(info["particles"] for info in infos),
        "sequence_length_train": keep["train"] - 1,
        "sequence_length_test": frames_test - 1,
        "num_frames_train": keep["train"],
        "num_frames_valid": keep["valid"],
        "num_frames_test": keep["test"],
        "num_trajs_train": n_train,
        "num_trajs_valid": n_val,
        "num_trajs_test": n_tst,
        "repeated_splits": repeated,
        **_combine_stats(per_traj_stats, 2),
        "stats_units": "vel: length per frame, acc: length per frame^2 (position differences, not divided by dt)",
        "particle_types": {"0": "fluid", "1": "wall (nnsph boundary particles: walls and obstacles)"},
        "source_runs": [r["path"] for r in runs_meta],
        "runs": runs_meta,
        "nnsph_version": nnsph.__version__,
    }
    if solver_dts and np.allclose(solver_dts, solver_dts[0], rtol=1e-9, atol=0.0):
        meta["solver_dt"] = solver_dts[0]
    for key in ("viscosity", "rest_density"):  # scene physics shared by all runs, for reference
        values = {p.get(key) for p in physics}
        if len(values) == 1 and isinstance(physics[0].get(key), (int, float)):
            meta[key] = physics[0][key]
    gravities = {tuple(p.get("gravity", ())) for p in physics}
    if len(gravities) == 1 and len(next(iter(gravities))) == 2:
        g = [float(v) for v in next(iter(gravities))]
        meta["gravity"] = g
        meta["g_ext_magnitude"] = float(math.hypot(*g))
    write_text(out_dir / METADATA_FILE, json.dumps(meta, indent=2) + "\n")
    return meta
