"""Evaluation of runs: metrics of one run and of a model run against its WCSPH reference."""

from nnsph.eval.metrics import (
    chamfer,
    chamfer_distance,
    density_error,
    ejected_fraction,
    escaped,
    evaluate_pair,
    flow_direction,
    front_deviation,
    front_position,
    impact_frame,
    in_solids,
    kinetic_energy,
    mse20,
    position_mse,
    rest_speed,
    sph_density,
)

__all__ = [
    "chamfer",
    "chamfer_distance",
    "density_error",
    "ejected_fraction",
    "escaped",
    "evaluate_pair",
    "flow_direction",
    "front_deviation",
    "front_position",
    "impact_frame",
    "in_solids",
    "kinetic_energy",
    "mse20",
    "position_mse",
    "rest_speed",
    "sph_density",
]
