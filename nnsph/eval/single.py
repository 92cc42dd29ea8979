"""Metrics of one run: compression, speed, front, ejection, contact, clumping, and its health.

All metrics look at fluid particles only (kinds == 0); boundary particles enter only as
neighbours in the density summation. Lengths are in length units unless a name says cells,
times in seconds, F frames, N particles.
"""

from __future__ import annotations

import math

import numpy as np

from nnsph.eval.spatial import _density, masses, neighbour_distance
from nnsph.grid.bspline import interp_bspline, make_scratch, splat_bspline
from nnsph.io.trajectory import Trajectory

LATE_FRACTION = 0.2  # the settled part of a run: its last 20% of frames
STORED_FIELDS = ("positions", "velocities", "pressure_forces", "densities", "pressures")


def late_frames(n_frames: int) -> slice:
    """The last LATE_FRACTION of `n_frames` frames (at least one)."""
    return slice(n_frames - max(1, int(round(LATE_FRACTION * n_frames))), n_frames)


def first_nonfinite(traj: Trajectory) -> tuple[str, int] | None:
    """(field, frame) of the first frame holding a NaN or inf in a stored field, fields in
    STORED_FIELDS order within a frame; None for a finite trajectory."""
    first = None
    for name in STORED_FIELDS:
        a = getattr(traj, name)
        bad = ~np.isfinite(a.reshape(a.shape[0], int(np.prod(a.shape[1:])))).all(axis=1)
        if bad.any() and (first is None or int(np.argmax(bad)) < first[1]):
            first = (name, int(np.argmax(bad)))
    return first


def run_status(traj: Trajectory) -> str:
    """"ok" for a finished, finite run; otherwise why it cannot be rated.

    A status attribute other than "ok" (a stopped run's diagnostic, "running", "interrupted")
    is returned as it is; a finished run with a non-finite stored value is a failed run, named
    by field and first frame.
    """
    status = str(traj.attrs.get("status", "ok"))
    if status != "ok":
        return status
    bad = first_nonfinite(traj)
    if bad is None:
        return "ok"
    name, k = bad
    return f"non-finite {name} at frame {k} (t = {traj.times[k]:.4f} s)"


def density_error(traj: Trajectory, rest_density: float, h: float, mass: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame compression of the fluid, recomputed from positions: (mean [F], max [F]).

    Compression of particle i is max(rho_i / rho0 - 1, 0), with rho_i the SPH density summation
    over all particles (boundary included) at the run's own positions, `mass` scalar or [N];
    mean and max are over fluid particles.
    """
    fluid = traj.fluid
    m = masses(mass, traj.n_particles)
    err = np.empty((traj.n_frames, int(fluid.sum())))
    for k in range(traj.n_frames):
        rho = _density(np.ascontiguousarray(traj.positions[k]), m, float(h))[fluid]
        err[k] = np.maximum(rho / rest_density - 1.0, 0.0)
    if err.shape[1] == 0:
        return np.zeros(traj.n_frames), np.zeros(traj.n_frames)
    return err.mean(axis=1), err.max(axis=1)


def volume_error(traj: Trajectory, mass: float | np.ndarray, cell_size: float, grid_shape: tuple[int, int]) -> np.ndarray:
    """Per-frame mean volume compression of the fluid [F], blind to the particles' arrangement.

    Compression of particle i is max(n_i - 1, 0), with n_i the cubic B-spline grid density
    of all particles (boundary included; `nnsph.grid.bspline`, cell centres of the scene's
    grid `grid_shape`) interpolated at x_i, in units of m / cell_size^2. The B-splines are a
    partition of unity, so a rest lattice reads exactly 1 at any offset to the grid, and
    particles pairing up change it less than the SPH sum: `density_error` (support 2h) also
    measures local order. Half of a lattice's columns moved 0.4 cells: 0.090 SPH, 0.022-0.031
    here (tests).
    """
    fluid = traj.fluid
    m = masses(mass, traj.n_particles)
    q = m / m[fluid].mean() if fluid.any() else m
    grid, scratch = np.zeros(grid_shape), make_scratch(grid_shape)
    n = np.empty(int(fluid.sum()))
    out = np.zeros(traj.n_frames)
    if n.size == 0:
        return out
    for k in range(traj.n_frames):
        x = np.ascontiguousarray(traj.positions[k], dtype=np.float64)
        if not np.isfinite(x).all():
            out[k] = np.nan
            continue
        splat_bspline(x, q, float(cell_size), grid, scratch, 3)
        interp_bspline(grid, float(cell_size), np.ascontiguousarray(x[fluid]), n, 3)
        out[k] = np.maximum(n - 1.0, 0.0).mean()
    return out


def kinetic_energy(traj: Trajectory, mass: float | np.ndarray) -> np.ndarray:
    """E_kin [F] = 0.5 sum_fluid m |v|^2 [mass length^2 / s^2]; `mass` scalar or [N]."""
    fluid = traj.fluid
    m = masses(mass, traj.n_particles)[fluid]
    v2 = (traj.velocities[:, fluid] ** 2).sum(axis=-1)
    return 0.5 * (v2 * m).sum(axis=1)


def mean_speed(traj: Trajectory) -> np.ndarray:
    """Mean fluid particle speed [F] [length/s]."""
    if traj.n_frames == 0 or not traj.fluid.any():
        return np.zeros(traj.n_frames)
    return np.linalg.norm(traj.velocities[:, traj.fluid], axis=-1).mean(axis=1)


def rest_speed(traj: Trajectory) -> float:
    """Mean fluid particle speed [length/s] over the second half of the run (frames F//2 .. F-1).

    For a scene that should come to rest this measures how calm the fluid stays.
    """
    v = traj.velocities[traj.n_frames // 2 :, traj.fluid]
    return float(np.linalg.norm(v, axis=-1).mean()) if v.size else 0.0


def late_speed(traj: Trajectory, cell_size: float) -> float:
    """Mean fluid particle speed [cells/s] over the last 20% of frames (`late_frames`): how
    calm the settled fluid is, whatever the scene's first 80% did."""
    v = traj.velocities[late_frames(traj.n_frames), traj.fluid]
    return float(np.linalg.norm(v, axis=-1).mean()) / cell_size if v.size else 0.0


def flow_direction(traj: Trajectory) -> str:
    """"+x" or "-x": the sign of the fluid's mean x displacement from the first to the last frame."""
    fluid = traj.fluid
    dx = np.nanmean(traj.positions[-1, fluid, 0] - traj.positions[0, fluid, 0])
    return "-x" if dx < 0 else "+x"


def front_position(traj: Trajectory, cell_size: float, direction: str | None = None) -> np.ndarray:
    """Extent [F] of the fluid along the flow direction, measured from its starting edge.

    With one particle per cell a particle stands for a cell, so edges lie half a cell beyond
    the outermost particle centres. For "+x": front(t) = max_x(t) - min_x(0) + cell_size, the
    starting edge being the fluid's trailing edge at frame 0 (the wall the column leans on);
    "-x" mirrors this. front(0) is the initial column width L0. `direction` None = `flow_direction`.
    """
    direction = direction or flow_direction(traj)
    x = traj.positions[:, traj.fluid, 0]
    if direction == "+x":
        return np.nanmax(x, axis=1) - np.nanmin(x[0]) + cell_size
    if direction == "-x":
        return np.nanmax(x[0]) - np.nanmin(x, axis=1) + cell_size
    raise ValueError(f'direction must be "+x" or "-x", got {direction!r}')


def impact_frame(traj: Trajectory, cell_size: float) -> int:
    """First frame at which the fluid's lowest particle is within one cell of the lowest it ever gets.

    The lowest point over the whole run stands for the floor (or obstacle top) the fluid lands
    on, so a block resting on the floor impacts at frame 0 and a falling block when it lands.
    """
    ymin = np.nanmin(traj.positions[:, traj.fluid, 1], axis=1)
    return int(np.argmax(ymin <= ymin.min() + cell_size))


def ejected_fraction(traj: Trajectory, cell_size: float) -> float:
    """Largest share of fluid particles more than one cell above the fluid's initial top, over
    the frames from `impact_frame` on (the burst on impact, thesis Figure 5.5).

    The one-cell margin keeps surface ripples of a resting fluid from counting.
    """
    y = traj.positions[:, traj.fluid, 1]
    if y.shape[1] == 0:
        return 0.0
    top = np.nanmax(y[0]) + cell_size
    return float((y[impact_frame(traj, cell_size) :] > top).mean(axis=1).max())


def in_solids(traj: Trajectory, solid: np.ndarray, cell_size: float) -> np.ndarray:
    """Per frame [F]: fluid particles inside a solid cell of `solid` [nx, ny] (cells of edge cell_size)."""
    x = traj.positions[:, traj.fluid]
    nx, ny = solid.shape
    with np.errstate(invalid="ignore"):
        i = np.floor(x[..., 0] / cell_size)
        j = np.floor(x[..., 1] / cell_size)
    inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)  # False for NaN
    hit = np.zeros(inside.shape, dtype=bool)
    hit[inside] = solid[i[inside].astype(int), j[inside].astype(int)]
    return hit.sum(axis=1)


def escaped(traj: Trajectory, domain_cells: tuple[int, int], cell_size: float) -> np.ndarray:
    """Per frame [F]: fluid particles outside [0, nx dx] x [0, ny dx] (or not finite)."""
    x = traj.positions[:, traj.fluid]
    width, height = domain_cells[0] * cell_size, domain_cells[1] * cell_size
    ok = (x[..., 0] >= 0) & (x[..., 0] <= width) & (x[..., 1] >= 0) & (x[..., 1] <= height)
    return (~ok).sum(axis=1)


def clamped_fraction(traj: Trajectory) -> float:
    """Collision-enforcement clamps per fluid particle-step: attrs n_clipped / (n_fluid * steps).

    Enforcement zeroes the velocity of a particle about to enter a solid, so "no particle in
    a solid" holds by construction; how often it had to act is what shows a model pushing
    fluid into walls. NaN when the run's attrs do not record the counts.
    """
    n, steps = traj.attrs.get("n_clipped"), traj.attrs.get("steps")
    n_fluid = int(traj.fluid.sum())
    if n is None or not steps or not n_fluid:
        return math.nan
    return float(n) / (n_fluid * float(steps))


def nn_distance_quantile(traj: Trajectory, cell_size: float, q: float = 0.05) -> float:
    """The q-quantile [cells] of the distance from each fluid particle to its nearest other fluid
    particle, pooled over all frames: small values mean clumped particles (a rest lattice: 1)."""
    fluid = traj.fluid
    if fluid.sum() < 2 or traj.n_frames == 0:
        return math.nan
    d = np.concatenate([neighbour_distance(traj.positions[k, fluid], cell_size) for k in range(traj.n_frames)])
    d = d[np.isfinite(d)]
    return float(np.quantile(d, q)) / cell_size if d.size else math.nan
