"""Input channels of the whole-field models: one grid each, in the order of `CHANNELS`.

    pressure  the pseudo-pressure grid (or the actual-pressure grid of a dataset generated with
              ``pressure_source = "actual"``), exactly the per-cell model's feature grid
    flag      1 fluid/air, 0 obstacle (thesis 4.1.3)
    density   the kernel-splat density grid as rho_c / rho0 - 1 (dimensionless)
    weight    sum_j w_c(x_j), the reverse-bilinear weight sum of the particles (~1 inside the
              fluid, 0 in empty cells); the cell mass is m * weight

All from the particles of one state, without neighbour lists. `input_channels` assembles them
for both the dataset generator (`nnsph.data.frames`) and the simulation (`nnsph.pressure.unet`).
"""

from __future__ import annotations

import numpy as np

CHANNELS = ("pressure", "flag", "density", "weight")


def input_channels(p_grid: np.ndarray, flags: np.ndarray, rho_grid: np.ndarray, rho0: float,
                   weight: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The channels (C, nx, ny) of `CHANNELS` from grids (nx, ny) in physical units; written into
    ``out`` (any float dtype, C = len(CHANNELS)) when given, without allocating."""
    if out is None:
        out = np.empty((len(CHANNELS), *p_grid.shape), dtype=np.result_type(p_grid, rho_grid))
    out[0] = p_grid
    out[1] = flags
    np.divide(rho_grid, rho0, out=out[2])
    out[2] -= 1.0
    out[3] = weight
    return out
