"""Evaluation report of one run and of a run against its WCSPH reference.

The metrics live by concept: `single` (one run), `pair` (two runs), `profiles` (the fluid's
shape), `spatial` (the neighbour searches under them); their public names are importable from
here as well. A run whose status is not "ok" (stopped, interrupted, or holding a non-finite
stored value: `single.run_status`) is never rated: its scalars and every pair metric it is in
are None.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np

from nnsph.eval.pair import (
    MSE_HORIZON,
    SINKHORN_REG,
    chamfer,
    chamfer_distance,
    energy_mse,
    front_deviation,
    front_error_mean,
    lb_kinetic_energy,
    mse20,
    position_mse,
    sinkhorn,
    sinkhorn_divergence,
    sinkhorn_self,
)
from nnsph.eval.profiles import centre_of_mass, com_distance, late_profile, mass_profile, profiles
from nnsph.eval.single import (
    clamped_fraction,
    density_error,
    ejected_fraction,
    escaped,
    first_nonfinite,
    flow_direction,
    front_position,
    impact_frame,
    in_solids,
    kinetic_energy,
    late_speed,
    mean_speed,
    nn_distance_quantile,
    rest_speed,
    run_status,
    volume_error,
)
from nnsph.eval.spatial import nearest_distance, neighbour_distance, sph_density
from nnsph.io.atomic import write_json
from nnsph.io.trajectory import Trajectory, solid_mask_from_attrs

__all__ = [
    "MSE_HORIZON", "PAIR_METRICS", "RUN_METRICS", "SINKHORN_REG", "centre_of_mass", "chamfer", "chamfer_distance",
    "clamped_fraction", "com_distance", "density_error", "ejected_fraction", "energy_mse", "escaped",
    "evaluate_pair", "first_nonfinite", "flow_direction", "front_deviation", "front_error_mean", "front_position",
    "impact_frame", "in_solids", "jsonable", "kinetic_energy", "late_profile", "late_speed", "lb_kinetic_energy",
    "mass_profile", "mean_speed", "mse20", "nearest_distance", "neighbour_distance", "nn_distance_quantile",
    "pair_metrics", "position_mse", "profiles", "rest_speed", "run_metrics", "run_status", "sinkhorn",
    "sinkhorn_divergence", "sinkhorn_self", "sph_density", "volume_error",
]

# scalar metrics of one run (the "reference" and "model" blocks), numbers when the run is ok
RUN_METRICS = ("density_error_mean", "density_error_max", "volume_error_mean", "rest_speed", "late_speed",
               "peak_mean_speed", "ejected_fraction", "impact_frame", "in_solids", "escaped", "clamped_fraction",
               "nn_distance_q05")
# metrics of a run against another (top level of the report)
PAIR_METRICS = ("mse20", "chamfer_mean", "front_deviation", "front_error_mean", "mass_profile_x", "mass_profile_y",
                "late_profile_x", "late_profile_y", "com_distance", "energy_mse", "sinkhorn")


def _good_frames(traj: Trajectory) -> Trajectory:
    """The run up to (not including) its first frame with a non-finite stored value."""
    bad = first_nonfinite(traj)
    if bad is None:
        return traj
    k = bad[1]
    return dataclasses.replace(traj, **{name: getattr(traj, name)[:k] for name in
                                        ("positions", "velocities", "pressure_forces", "densities", "pressures",
                                         "times")})


def run_metrics(traj: Trajectory, rest_density: float, h: float, mass, solid: np.ndarray, cell_size: float,
                direction: str) -> tuple[dict, dict]:
    """(scalars, per-frame series) of one run.

    Scalars: "n_frames", "status" and RUN_METRICS, all None for a run that is not ok. Series
    (times, density_error_mean / _max, volume_error_mean, kinetic_energy, mean_speed,
    front_position, in_solids, escaped) cover the run's good frames, for plots.
    """
    status = run_status(traj)
    good = _good_frames(traj)
    err_mean, err_max = density_error(good, rest_density, h, mass)
    vol = volume_error(good, mass, cell_size, solid.shape)
    n_solid = in_solids(good, solid, cell_size)
    n_out = escaped(good, solid.shape, cell_size)
    speed = mean_speed(good)
    series = {
        "times": good.times,
        "density_error_mean": err_mean,
        "density_error_max": err_max,
        "volume_error_mean": vol,
        "kinetic_energy": kinetic_energy(good, mass),
        "mean_speed": speed,
        "front_position": front_position(good, cell_size, direction) if good.n_frames else np.zeros(0),
        "in_solids": n_solid,
        "escaped": n_out,
    }
    scalars: dict[str, Any] = {"n_frames": traj.n_frames, "status": status}
    if status != "ok" or traj.n_frames == 0:
        return {**scalars, **{k: None for k in RUN_METRICS}}, series
    scalars |= {
        "density_error_mean": float(err_mean.mean()),
        "density_error_max": float(err_max.mean()),
        "volume_error_mean": float(np.nanmean(vol)) if np.isfinite(vol).any() else math.nan,
        "rest_speed": rest_speed(traj),
        "late_speed": late_speed(traj, cell_size),
        "peak_mean_speed": float(speed.max(initial=0.0)),
        "ejected_fraction": ejected_fraction(traj, cell_size),
        "impact_frame": impact_frame(traj, cell_size),
        "in_solids": int(n_solid.max(initial=0)),
        "escaped": int(n_out.max(initial=0)),
        "clamped_fraction": clamped_fraction(traj),
        "nn_distance_q05": nn_distance_quantile(traj, cell_size),
    }
    return scalars, series


def pair_metrics(ref: Trajectory, model: Trajectory, cell_size: float, grid_shape: tuple[int, int], direction: str,
                 mass=1.0, self_ref: np.ndarray | None = None, self_model: np.ndarray | None = None) -> tuple[dict, dict]:
    """(scalars, series) of `model` against `ref`: PAIR_METRICS and "n_frames_compared";
    series "chamfer" and "position_mse" per common frame.

    All None (series empty) unless both runs are ok. `self_ref` / `self_model`: their
    `sinkhorn_self` terms, when already computed. Profiles use the columns / rows of the
    scene's grid `grid_shape` (cells of edge cell_size).
    """
    n = min(ref.n_frames, model.n_frames)
    if run_status(ref) != "ok" or run_status(model) != "ok" or n == 0:
        return {"n_frames_compared": n, **{k: None for k in PAIR_METRICS}}, {"chamfer": [], "position_mse": []}
    cham = chamfer(ref, model, cell_size)
    front_ref, front_model = front_position(ref, cell_size, direction), front_position(model, cell_size, direction)
    scalars = {
        "n_frames_compared": n,
        "mse20": mse20(ref, model),
        "chamfer_mean": float(cham.mean()),
        "front_deviation": front_deviation(front_ref, front_model),
        "front_error_mean": front_error_mean(front_ref, front_model),
        "mass_profile_x": mass_profile(ref, model, 0, cell_size, grid_shape[0]),
        "mass_profile_y": mass_profile(ref, model, 1, cell_size, grid_shape[1]),
        "late_profile_x": late_profile(ref, model, 0, cell_size, grid_shape[0]),
        "late_profile_y": late_profile(ref, model, 1, cell_size, grid_shape[1]),
        "com_distance": com_distance(ref, model, cell_size, mass),
        "energy_mse": energy_mse(ref, model, cell_size),
        "sinkhorn": sinkhorn(ref, model, cell_size, self_ref, self_model),
    }
    return scalars, {"chamfer": cham, "position_mse": position_mse(ref, model)}


def jsonable(value: Any) -> Any:
    """Arrays -> lists, NumPy scalars -> Python, NaN/inf -> None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [jsonable(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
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
    both runs). Returns {"reference": {...}, "model": {...}, PAIR_METRICS..., "n_frames_compared",
    "direction", "series": {"reference": {...}, "model": {...}, "chamfer": [...],
    "position_mse": [...]}}; scalars are floats/ints, series lists, non-finite values None.
    Per run (`run_metrics`): `density_error_mean` / `_max` are the frame averages of the
    per-frame mean / max compression, `in_solids` / `escaped` the most particles in any frame,
    `volume_error_mean` the frame average of `volume_error`, `late_speed` [cells/s],
    `clamped_fraction`, `nn_distance_q05` [cells], plus `rest_speed`, `peak_mean_speed`,
    `ejected_fraction`, `impact_frame`, `status`, `n_frames`.
    """
    cell_size = float(cell_size if cell_size is not None else ref.attrs.get("cell_size", h))
    solid = solid_mask_from_attrs(ref.attrs) if solid is None else np.asarray(solid, dtype=bool)
    direction = direction or flow_direction(ref)
    ref_scalars, ref_series = run_metrics(ref, rest_density, h, mass, solid, cell_size, direction)
    model_scalars, model_series = run_metrics(model, rest_density, h, mass, solid, cell_size, direction)
    pair, pair_series = pair_metrics(ref, model, cell_size, solid.shape, direction, mass)
    report = jsonable({"reference": ref_scalars, "model": model_scalars, **pair, "direction": direction,
                       "series": {"reference": ref_series, "model": model_series, **pair_series}})
    if out_json is not None:
        write_json(out_json, report)
    return report
