"""Metrics of a run against another run of the same scene (a model against WCSPH, or two WCSPH
members against each other for the noise floor).

Both runs are compared over their common frames and their fluid particles must correspond one
to one (same scene, same count). Lengths in length units unless a name says cells.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import ot

from nnsph.eval.spatial import nearest_distance
from nnsph.io.trajectory import Trajectory

MSE_HORIZON = 20  # frames, LagrangeBench's MSE20
LB_STRIDE = 10  # frames: LagrangeBench's metrics stride for Sinkhorn and E_kin
LB_SPACING = 0.02  # LagrangeBench's 2D particle spacing, in its length units
SINKHORN_REG = 0.1 / LB_SPACING**2  # its POT regularisation 0.1, in cells^2 (same blur in particles)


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
    return 0.5 * float(np.nanmean(nearest_distance(a, b, cell_size)) + np.nanmean(nearest_distance(b, a, cell_size)))


def chamfer(ref: Trajectory, model: Trajectory, cell_size: float) -> np.ndarray:
    """Per common frame [F]: `chamfer_distance` between the two runs' fluid particle sets."""
    a, b = _paired_fluid(ref, model)
    return np.array([chamfer_distance(a[k], b[k], cell_size) for k in range(len(a))])


def front_deviation(front_ref: np.ndarray, front_model: np.ndarray) -> float:
    """max_t |front_model(t) - front_ref(t)| / front_ref(t) over the common frames.

    Fronts are `front_position` extents (initial column width plus distance travelled), so the
    denominator is at least the initial width and the ratio is a relative error of the extent.
    The maximum is taken where runs have diverged most, so it moves with any nudge of a chaotic
    flow; `front_error_mean` is its steadier companion.
    """
    n = min(len(front_ref), len(front_model))
    if n == 0:
        return math.nan
    fr, fm = np.asarray(front_ref[:n]), np.asarray(front_model[:n])
    return float(np.nanmax(np.abs(fm - fr) / fr))


def front_error_mean(front_ref: np.ndarray, front_model: np.ndarray) -> float:
    """Time mean over the common frames of |front_model(t) - front_ref(t)| / L0, with L0 =
    front_ref(0) the reference's initial column width (`front_position` extents)."""
    n = min(len(front_ref), len(front_model))
    if n == 0:
        return math.nan
    fr, fm = np.asarray(front_ref[:n]), np.asarray(front_model[:n])
    return float(np.nanmean(np.abs(fm - fr)) / fr[0])


def lb_kinetic_energy(traj: Trajectory, cell_size: float, stride: int = LB_STRIDE) -> np.ndarray:
    """LagrangeBench's E_kin curve [cells^4 / s^2]: at frames 0, stride, 2 stride, ... (each with
    a next frame), sum over fluid particles of |v|^2 dx^2, v the one-frame displacement over
    the frame interval, lengths in cells (dx = 1 cell)."""
    x = traj.positions[:, traj.fluid] / cell_size
    if traj.n_frames < 2:
        return np.zeros(0)
    dt = float(traj.times[1] - traj.times[0])
    v = (x[1::stride] - x[0:-1:stride]) / dt
    return (v**2).sum(axis=(1, 2))


def energy_mse(ref: Trajectory, model: Trajectory, cell_size: float) -> float:
    """LagrangeBench's E_kin metric: MSE of the `lb_kinetic_energy` curves over their common
    frames [cells^8 / s^4]."""
    a, b = lb_kinetic_energy(ref, cell_size), lb_kinetic_energy(model, cell_size)
    n = min(len(a), len(b))
    return float(((a[:n] - b[:n]) ** 2).mean()) if n else math.nan


def _sinkhorn_cost(a: np.ndarray, b: np.ndarray, reg: float) -> float:
    """Entropic OT cost <P, M> between uniform clouds a [Na, 2], b [Nb, 2] (POT `sinkhorn2` on
    squared distances, LagrangeBench's 500 iterations and stopping threshold 1e-5)."""
    wa, wb = np.full(len(a), 1.0 / len(a)), np.full(len(b), 1.0 / len(b))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "did not converge": LagrangeBench's fixed budget, as there
        return float(ot.sinkhorn2(wa, wb, ot.dist(a, b), reg=reg, numItermax=500, stopThr=1e-5))


def sinkhorn_divergence(a: np.ndarray, b: np.ndarray, reg: float = SINKHORN_REG,
                        self_a: float | None = None, self_b: float | None = None) -> float:
    """LagrangeBench's Sinkhorn divergence max(S(a, b) - (S(a, a) + S(b, b)) / 2, 0) between
    point clouds a, b [N, 2] in cells [cells^2]; `self_a`, `self_b`: S(a, a), S(b, b) if known."""
    if len(a) == 0 or len(b) == 0 or not (np.isfinite(a).all() and np.isfinite(b).all()):
        return math.nan
    sa = _sinkhorn_cost(a, a, reg) if self_a is None else self_a
    sb = _sinkhorn_cost(b, b, reg) if self_b is None else self_b
    return max(_sinkhorn_cost(a, b, reg) - 0.5 * (sa + sb), 0.0)


def sinkhorn_frames(n_frames: int, stride: int = LB_STRIDE) -> np.ndarray:
    """LagrangeBench's Sinkhorn frames of a rollout of n_frames: 0, stride, ... below n_frames - 1."""
    return np.arange(0, max(n_frames - 1, 1), stride)


def sinkhorn_self(traj: Trajectory, cell_size: float, n_frames: int | None = None) -> np.ndarray:
    """S(x, x) of the run's fluid cloud at `sinkhorn_frames(n_frames)` (default: all its frames);
    reused by every pair the run is in."""
    frames = sinkhorn_frames(traj.n_frames if n_frames is None else n_frames)
    x = traj.positions[:, traj.fluid] / cell_size
    return np.array([_sinkhorn_cost(x[k], x[k], SINKHORN_REG) if np.isfinite(x[k]).all() else math.nan
                     for k in frames])


def sinkhorn(ref: Trajectory, model: Trajectory, cell_size: float,
             self_ref: np.ndarray | None = None, self_model: np.ndarray | None = None) -> float:
    """Time mean of `sinkhorn_divergence` [cells^2] at LagrangeBench's frames of the common
    rollout; `self_ref` / `self_model`: `sinkhorn_self` of a run over at least those frames."""
    a, b = _paired_fluid(ref, model)
    frames = sinkhorn_frames(len(a))
    if not len(a):
        return math.nan
    a, b = a / cell_size, b / cell_size
    vals = [sinkhorn_divergence(a[k], b[k], SINKHORN_REG,
                                None if self_ref is None else float(self_ref[i]),
                                None if self_model is None else float(self_model[i]))
            for i, k in enumerate(frames)]
    return float(np.mean(vals))
