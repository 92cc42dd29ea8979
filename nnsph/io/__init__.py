"""File formats: the per-run trajectory file."""

from nnsph.io.trajectory import (
    TRAJECTORY_FILE,
    FrameRecorder,
    Trajectory,
    TrajectoryError,
    read_trajectory,
    solid_mask_from_attrs,
    write_trajectory,
)

__all__ = [
    "TRAJECTORY_FILE",
    "FrameRecorder",
    "Trajectory",
    "TrajectoryError",
    "read_trajectory",
    "solid_mask_from_attrs",
    "write_trajectory",
]
