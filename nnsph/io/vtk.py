"""A trajectory as VTK files for ParaView: one ``.vtu`` per frame and a ``.pvd`` time series.

Each frame becomes an unstructured grid of vertex cells, one per particle (fluid and boundary),
at z = 0, with point data ``velocity`` and ``pressure_force`` (3-vectors, z = 0), ``density``,
``pressure`` and ``kind`` (0 fluid, 1 boundary). The ``.pvd`` collection lists the frames with
their times [s], so ParaView opens the whole run as one time-dependent dataset.

meshio writes the files, rather than pyevtk: one maintained library both writes and reads
VTK XML, so a user (and the tests) can read an export back in Python, and it writes
zlib-compressed binary, which keeps a 300-frame export small. The ``.pvd`` file, a short XML
list that meshio does not write, is written here. Every file is written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from nnsph.io.atomic import atomic_path, write_text
from nnsph.io.trajectory import Trajectory, no_frames

SERIES_FILE = "trajectory.pvd"


def frame_file(k: int) -> str:
    return f"frame_{k:05d}.vtu"


def _vec3(a: np.ndarray) -> np.ndarray:
    return np.column_stack([a, np.zeros(a.shape[0])])


def frame_mesh(traj: Trajectory, k: int) -> meshio.Mesh:
    """Frame k of `traj` as a meshio mesh (points [N, 3], vertex cells, point data)."""
    n = traj.n_particles
    return meshio.Mesh(
        points=_vec3(traj.positions[k]),
        cells=[("vertex", np.arange(n, dtype=np.int64).reshape(n, 1))],
        point_data={
            "velocity": _vec3(traj.velocities[k]),
            "pressure_force": _vec3(traj.pressure_forces[k]),
            "density": traj.densities[k],
            "pressure": traj.pressures[k],
            "kind": traj.kinds.astype(np.int32),
        },
    )


def series_xml(entries: list[tuple[float, str]]) -> str:
    """The ``.pvd`` collection text for (time [s], file name) entries."""
    rows = "".join(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(name)}/>\n' for t, name in entries)
    return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"  <Collection>\n{rows}  </Collection>\n</VTKFile>\n")


def export_vtk(traj: Trajectory, out_dir: str | os.PathLike, every: int = 1) -> list[Path]:
    """Write frames 0, every, 2 every, ... of `traj` as OUT/frame_KKKKK.vtu and the series
    OUT/trajectory.pvd; returns the paths, the series file last. A run without frames raises
    `NoFramesError` before anything is written."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if traj.n_frames == 0:  # an empty .pvd would open in ParaView as if it were a result
        raise no_frames(traj, "export")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths, entries = [], []
    for k in range(0, traj.n_frames, every):
        path = out / frame_file(k)
        with atomic_path(path) as tmp:
            meshio.write(tmp, frame_mesh(traj, k), file_format="vtu")
        paths.append(path)
        entries.append((float(traj.times[k]), path.name))
    paths.append(write_text(out / SERIES_FILE, series_xml(entries)))
    return paths
