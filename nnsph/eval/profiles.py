"""Shape of the fluid: its mass along x and along y, and its centre of mass.

A profile is the number of fluid particles per grid column (axis 0, along x) or per grid row
(axis 1, along y) of the scene's grid, one per frame. Two runs of the same scene have the same
particle count N, so half the L1 distance of their profiles divided by N is the fraction of
the fluid's mass that sits in the wrong columns (rows): 0 for the same shape, 1 for disjoint.
"""

from __future__ import annotations

import math

import numpy as np

from nnsph.eval.single import late_frames
from nnsph.io.trajectory import Trajectory


def profiles(traj: Trajectory, axis: int, cell_size: float, n_bins: int) -> np.ndarray:
    """[F, n_bins] fluid particle counts per column (axis 0) or row (axis 1) of cells of edge
    cell_size from the domain origin; particles beyond the grid count in its edge bins,
    non-finite ones in none."""
    x = traj.positions[:, traj.fluid, axis]
    out = np.zeros((traj.n_frames, n_bins))
    with np.errstate(invalid="ignore"):
        idx = np.floor(x / cell_size)
    ok = np.isfinite(idx)
    bins = np.clip(np.where(ok, idx, 0), 0, n_bins - 1).astype(np.int64)
    frame = np.broadcast_to(np.arange(traj.n_frames)[:, None], bins.shape)
    np.add.at(out, (frame[ok], bins[ok]), 1.0)
    return out


def profile_distance(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray | float:
    """0.5 * L1(a - b) / n over the last axis: the misplaced fraction of n particles."""
    return 0.5 * np.abs(np.asarray(a) - np.asarray(b)).sum(axis=-1) / max(n, 1)


def mass_profile(ref: Trajectory, model: Trajectory, axis: int, cell_size: float, n_bins: int) -> float:
    """Time mean over the common frames of the misplaced mass fraction along x (axis 0) or y (1).

    Both runs are compared frame by frame, so a flow that sloshes out of phase counts too.
    """
    n = min(ref.n_frames, model.n_frames)
    if n == 0:
        return math.nan
    pa = profiles(ref, axis, cell_size, n_bins)[:n]
    pb = profiles(model, axis, cell_size, n_bins)[:n]
    return float(profile_distance(pa, pb, int(ref.fluid.sum())).mean())


def late_profile(ref: Trajectory, model: Trajectory, axis: int, cell_size: float, n_bins: int) -> float:
    """The settled shape: misplaced mass fraction between the *mean* profiles of the last 20%
    of the common frames (`late_frames`).

    Averaging over the window first removes the phase of late sloshing, so two runs that
    settle to the same shape read close to 0 however chaotic their motion; a fluid face left
    standing where the reference has a level pool reads high.
    """
    n = min(ref.n_frames, model.n_frames)
    if n == 0:
        return math.nan
    window = late_frames(n)
    pa = profiles(ref, axis, cell_size, n_bins)[window].mean(axis=0)
    pb = profiles(model, axis, cell_size, n_bins)[window].mean(axis=0)
    return float(profile_distance(pa, pb, int(ref.fluid.sum())))


def centre_of_mass(traj: Trajectory, mass: float | np.ndarray = 1.0) -> np.ndarray:
    """[F, 2] mass-weighted mean position of the fluid [length]; `mass` scalar or [N]."""
    fluid = traj.fluid
    m = np.broadcast_to(np.asarray(mass, dtype=np.float64), (traj.n_particles,))[fluid]
    x = traj.positions[:, fluid]
    return (x * m[None, :, None]).sum(axis=1) / max(m.sum(), 1e-300)


def com_distance(ref: Trajectory, model: Trajectory, cell_size: float, mass: float | np.ndarray = 1.0) -> float:
    """Time mean over the common frames of the distance between the fluid centres of mass [cells]."""
    n = min(ref.n_frames, model.n_frames)
    if n == 0:
        return math.nan
    d = np.linalg.norm(centre_of_mass(ref, mass)[:n] - centre_of_mass(model, mass)[:n], axis=1)
    return float(d.mean()) / cell_size
