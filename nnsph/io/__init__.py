"""File formats: the per-run trajectory file, VTK export (`nnsph.io.vtk`), atomic writes and text inputs."""

from nnsph.io.trajectory import (
    RUNNING,
    TRAJECTORY_FILE,
    FrameRecorder,
    Trajectory,
    TrajectoryError,
    TrajectoryWriter,
    open_trajectory_file,
    read_trajectory,
    solid_mask_from_attrs,
    write_trajectory,
)

__all__ = [
    "RUNNING",
    "TRAJECTORY_FILE",
    "FrameRecorder",
    "Trajectory",
    "TrajectoryError",
    "TrajectoryWriter",
    "open_trajectory_file",
    "read_trajectory",
    "solid_mask_from_attrs",
    "write_trajectory",
]
