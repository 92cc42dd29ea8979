"""Evaluation metrics for one run and for a model run against its WCSPH reference.

All metrics look at fluid particles only (kinds == 0); boundary particles enter only as
neighbours in the density summation. Lengths are in length units, times in seconds, F frames,
N particles. Two runs are compared frame by frame over their common frames (a model run that
blew up is shorter), and their fluid particles must correspond one to one (same scene).
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
from numba import njit, prange

from nnsph.io.atomic import write_json
from nnsph.io.trajectory import Trajectory, solid_mask_from_attrs
from nnsph.sph.kernel import SUPPORT, W

MSE_HORIZON = 20  # frames, LagrangeBench's MSE20
_MAX_CELL = 1 << 30  # cell coordinates are clipped here so absurd outliers cannot overflow the keys
_RINGS = 16  # nearest-neighbour ring search gives up (and scans everything) beyond this many cells


# ---------------------------------------------------------------- spatial binning (Numba)


@njit(cache=True)
def _bin(x, cs):
    """Sort finite points into square cells of edge cs.

    Returns (ox, oy, keys, order): the grid origin, the sorted cell keys cx * 2^31 + cy and the
    point indices in that order. Non-finite points get key -1, so no neighbour search finds them.
    """
    n = x.shape[0]
    ox, oy = np.inf, np.inf
    for i in range(n):
        if np.isfinite(x[i, 0]) and np.isfinite(x[i, 1]):
            ox = min(ox, x[i, 0])
            oy = min(oy, x[i, 1])
    keys = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        if np.isfinite(x[i, 0]) and np.isfinite(x[i, 1]):
            cx = min(int((x[i, 0] - ox) / cs), _MAX_CELL)
            cy = min(int((x[i, 1] - oy) / cs), _MAX_CELL)
            keys[i] = (cx << 31) + cy
    order = np.argsort(keys, kind="mergesort")
    return ox, oy, keys[order], order


@njit(inline="always")
def _lower_bound(keys, k):
    """First index with keys[index] >= k (binary search; NumPy's searchsorted is slow per scalar)."""
    lo, hi = 0, keys.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < k:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(inline="always")
def _column_range(keys, cx, cy0, cy1):
    """Slice [lo, hi) of the sorted keys in cells (cx, cy0..cy1): one contiguous run of keys."""
    if cx < 0 or cx > _MAX_CELL or cy1 < 0 or cy0 > _MAX_CELL:
        return 0, 0
    cy0, cy1 = max(cy0, 0), min(cy1, _MAX_CELL)
    return _lower_bound(keys, (cx << 31) + cy0), _lower_bound(keys, (cx << 31) + cy1 + 1)


@njit(parallel=True, fastmath=True, cache=True)
def _density(x, m, h):
    cs = SUPPORT * h
    ox, oy, keys, order = _bin(x, cs)
    n = x.shape[0]
    rho = np.full(n, np.nan)
    for i in prange(n):
        if not (np.isfinite(x[i, 0]) and np.isfinite(x[i, 1])):
            continue
        cx = min(int((x[i, 0] - ox) / cs), _MAX_CELL)
        cy = min(int((x[i, 1] - oy) / cs), _MAX_CELL)
        s = 0.0
        for ix in range(cx - 1, cx + 2):
            lo, hi = _column_range(keys, ix, cy - 1, cy + 1)
            for k in range(lo, hi):
                j = order[k]
                dx = x[i, 0] - x[j, 0]
                dy = x[i, 1] - x[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < cs * cs:
                    s += m[j] * W(math.sqrt(r2), h)
        rho[i] = s
    return rho


@njit(inline="always")
def _scan(keys, order, p, qx, qy, cx, cy0, cy1, best):
    """min(best, distance from (qx, qy) to the points of p in cells (cx, cy0..cy1))."""
    lo, hi = _column_range(keys, cx, cy0, cy1)
    for k in range(lo, hi):
        j = order[k]
        dx = qx - p[j, 0]
        dy = qy - p[j, 1]
        best = min(best, math.sqrt(dx * dx + dy * dy))
    return best


@njit(parallel=True, fastmath=True, cache=True)
def _nearest(q, p, cs):
    """Distance from each query point q[i] to its nearest point of p, by a ring search in cells."""
    ox, oy, keys, order = _bin(p, cs)
    out = np.full(q.shape[0], np.nan)
    for i in prange(q.shape[0]):
        qx, qy = q[i, 0], q[i, 1]
        if not (np.isfinite(qx) and np.isfinite(qy)):
            continue
        fx, fy = (qx - ox) / cs, (qy - oy) / cs
        best = np.inf
        done = False
        if abs(fx) < _MAX_CELL and abs(fy) < _MAX_CELL:
            cx, cy = int(math.floor(fx)), int(math.floor(fy))
            for ring in range(_RINGS + 1):
                for ix in range(cx - ring, cx + ring + 1):
                    # Whole columns at the ring's left and right ends, only the top and bottom cells between.
                    if ix == cx - ring or ix == cx + ring:
                        best = _scan(keys, order, p, qx, qy, ix, cy - ring, cy + ring, best)
                    else:
                        best = _scan(keys, order, p, qx, qy, ix, cy - ring, cy - ring, best)
                        best = _scan(keys, order, p, qx, qy, ix, cy + ring, cy + ring, best)
                # Points in unvisited cells are at least ring * cs away.
                if best <= ring * cs:
                    done = True
                    break
        if not done:  # far outlier or sparse neighbourhood: scan all points
            for j in range(p.shape[0]):
                dx = qx - p[j, 0]
                dy = qy - p[j, 1]
                best = min(best, math.sqrt(dx * dx + dy * dy))
        out[i] = best
    return out


# ---------------------------------------------------------------- single-run metrics


def _masses(mass: float | np.ndarray, n: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(mass, dtype=np.float64), (n,)))


def sph_density(x: np.ndarray, mass: float | np.ndarray, h: float) -> np.ndarray:
    """SPH density summation rho_i = sum_j m_j W(|x_i - x_j|, h) [mass / length^2].

    x [N, 2] all particles (boundary included), mass scalar or [N]; NaN for non-finite x_i.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    return _density(x, _masses(mass, len(x)), float(h))


def density_error(traj: Trajectory, rest_density: float, h: float, mass: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame compression of the fluid, recomputed from positions: (mean [F], max [F]).

    Compression of particle i is max(rho_i / rho0 - 1, 0), with rho_i the SPH density summation
    over all particles (boundary included) at the run's own positions, `mass` scalar or [N];
    mean and max are over fluid particles.
    """
    fluid = traj.fluid
    m = _masses(mass, traj.n_particles)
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
    here (tests); the grid-EOS model's dam break: 0.032 SPH, 6.7e-4 here (WCSPH 7.0e-4, 6.8e-4).
    """
    from nnsph.grid.bspline import interp_bspline, make_scratch, splat_bspline

    fluid = traj.fluid
    m = _masses(mass, traj.n_particles)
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
    m = _masses(mass, traj.n_particles)[fluid]
    v2 = (traj.velocities[:, fluid] ** 2).sum(axis=-1)
    return 0.5 * (v2 * m).sum(axis=1)


def rest_speed(traj: Trajectory) -> float:
    """Mean fluid particle speed [length/s] over the second half of the run (frames F//2 .. F-1).

    For a scene that should come to rest this measures how calm the fluid stays.
    """
    v = traj.velocities[traj.n_frames // 2 :, traj.fluid]
    return float(np.linalg.norm(v, axis=-1).mean()) if v.size else 0.0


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


# ---------------------------------------------------------------- comparisons


def _paired_fluid(ref: Trajectory, model: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Fluid positions of both runs over their common frames: two arrays [F, Nf, 2]."""
    if ref.fluid.sum() != model.fluid.sum():
        raise ValueError(f"runs have different fluid particle counts: {ref.fluid.sum()} vs {model.fluid.sum()}")
    n = min(ref.n_frames, model.n_frames)
    return ref.positions[:n, ref.fluid], model.positions[:n, model.fluid]


def position_mse(ref: Trajectory, model: Trajectory) -> np.ndarray:
    """Per common frame [F]: mean over fluid particles and both axes of the squared position error.

    This is LagrangeBench's per-step MSE, `((pred - target) ** 2).mean()` over particles and
    dimensions, so a uniform shift (s, 0) gives s^2 / 2 and (s, s) gives s^2 [length^2].
    """
    a, b = _paired_fluid(ref, model)
    return ((b - a) ** 2).mean(axis=(1, 2)) if a.shape[1] else np.zeros(len(a))


def mse20(ref: Trajectory, model: Trajectory) -> float:
    """LagrangeBench MSE20: `position_mse` averaged over the first 20 rollout steps, frames 1..20.

    Frame 0 is the shared initial state and is left out; a shorter run uses the frames it has
    (NaN when it has none after frame 0).
    """
    err = position_mse(ref, model)[1 : MSE_HORIZON + 1]
    return float(err.mean()) if err.size else math.nan


def chamfer_distance(a: np.ndarray, b: np.ndarray, cell_size: float) -> float:
    """Symmetric Chamfer distance [length] between point sets a [Na, 2] and b [Nb, 2]:
    the average of the mean nearest-neighbour distance from a to b and from b to a.

    `cell_size` is only the binning cell of the neighbour search (about the particle spacing).
    """
    if len(a) == 0 or len(b) == 0:
        return math.nan
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    return 0.5 * float(np.nanmean(_nearest(a, b, cell_size)) + np.nanmean(_nearest(b, a, cell_size)))


def chamfer(ref: Trajectory, model: Trajectory, cell_size: float) -> np.ndarray:
    """Per common frame [F]: `chamfer_distance` between the two runs' fluid particle sets."""
    a, b = _paired_fluid(ref, model)
    return np.array([chamfer_distance(a[k], b[k], cell_size) for k in range(len(a))])


def front_deviation(front_ref: np.ndarray, front_model: np.ndarray) -> float:
    """max_t |front_model(t) - front_ref(t)| / front_ref(t) over the common frames.

    Fronts are `front_position` extents (initial column width plus distance travelled), so the
    denominator is at least the initial width and the ratio is a relative error of the extent.
    """
    n = min(len(front_ref), len(front_model))
    if n == 0:
        return math.nan
    fr, fm = np.asarray(front_ref[:n]), np.asarray(front_model[:n])
    return float(np.nanmax(np.abs(fm - fr) / fr))


# ---------------------------------------------------------------- report


def _run_metrics(traj: Trajectory, rest_density, h, mass, solid, cell_size, direction) -> tuple[dict, dict]:
    """(scalars, per-frame series) of one run."""
    err_mean, err_max = density_error(traj, rest_density, h, mass)
    vol = volume_error(traj, mass, cell_size, solid.shape)
    front = front_position(traj, cell_size, direction)
    n_solid = in_solids(traj, solid, cell_size)
    n_out = escaped(traj, solid.shape, cell_size)
    speed = np.linalg.norm(traj.velocities[:, traj.fluid], axis=-1).mean(axis=1) if traj.n_frames else np.zeros(0)
    scalars = {
        "n_frames": traj.n_frames,
        "status": str(traj.attrs.get("status", "ok")),
        "density_error_mean": float(err_mean.mean()) if traj.n_frames else math.nan,
        "density_error_max": float(err_max.mean()) if traj.n_frames else math.nan,
        "volume_error_mean": float(np.nanmean(vol)) if traj.n_frames and np.isfinite(vol).any() else math.nan,
        "rest_speed": rest_speed(traj),
        "peak_mean_speed": float(speed.max(initial=0.0)),
        "ejected_fraction": ejected_fraction(traj, cell_size),
        "impact_frame": impact_frame(traj, cell_size),
        "in_solids": int(n_solid.max(initial=0)),
        "escaped": int(n_out.max(initial=0)),
    }
    series = {
        "times": traj.times,
        "density_error_mean": err_mean,
        "density_error_max": err_max,
        "volume_error_mean": vol,
        "kinetic_energy": kinetic_energy(traj, mass),
        "mean_speed": speed,
        "front_position": front,
        "in_solids": n_solid,
        "escaped": n_out,
    }
    return scalars, series


def _jsonable(value: Any) -> Any:
    """Arrays -> lists, NumPy scalars -> Python, NaN/inf -> None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in np.asarray(value).tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def evaluate_pair(
    ref: Trajectory,
    model: Trajectory,
    rest_density: float,
    h: float,
    mass: float | np.ndarray,
    solid: np.ndarray | None = None,
    cell_size: float | None = None,
    direction: str | None = None,
    out_json: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """All metrics of a model run against its reference; optionally written to `out_json` atomically.

    rest_density [mass/length^2], h smoothing length, mass scalar or [N] (same for both runs).
    `solid` [nx, ny] defaults to `solid_mask_from_attrs(ref.attrs)`, `cell_size` to the
    reference's `cell_size` attr or h, `direction` to the reference's `flow_direction` (used for
    both runs). Returns {"reference": {...}, "model": {...}, "mse20", "chamfer_mean",
    "front_deviation", "n_frames_compared", "direction", "series": {"reference": {...},
    "model": {...}, "chamfer": [...], "position_mse": [...]}}; scalars are floats/ints, series
    lists, non-finite values None. Per run: `density_error_mean` / `_max` are the frame averages
    of the per-frame mean / max compression, `in_solids` / `escaped` the most particles in any
    frame, `volume_error_mean` the frame average of `volume_error`, plus `rest_speed`,
    `ejected_fraction`, `impact_frame`, `status`, `n_frames`.
    """
    cell_size = float(cell_size if cell_size is not None else ref.attrs.get("cell_size", h))
    solid = solid_mask_from_attrs(ref.attrs) if solid is None else np.asarray(solid, dtype=bool)
    direction = direction or flow_direction(ref)
    ref_scalars, ref_series = _run_metrics(ref, rest_density, h, mass, solid, cell_size, direction)
    model_scalars, model_series = _run_metrics(model, rest_density, h, mass, solid, cell_size, direction)
    cham = chamfer(ref, model, cell_size)
    report = {
        "reference": ref_scalars,
        "model": model_scalars,
        "n_frames_compared": len(cham),
        "direction": direction,
        "mse20": mse20(ref, model),
        "chamfer_mean": float(cham.mean()) if cham.size else math.nan,
        "front_deviation": front_deviation(ref_series["front_position"], model_series["front_position"]),
        "series": {"reference": ref_series, "model": model_series, "chamfer": cham, "position_mse": position_mse(ref, model)},
    }
    report = _jsonable(report)
    if out_json is not None:
        write_json(out_json, report)
    return report
