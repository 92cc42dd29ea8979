"""A plain frame loop over `APICSolver` into a `Trajectory` of the layout `nnsph simulate`
writes (fluid particles, then the boundary particles, the same static attributes), for the
tests, the quality experiment and the benchmark until the shared frame loop drives the solver."""

from __future__ import annotations

import time

import numpy as np

import nnsph
from nnsph.apic.solver import APICOptions, APICSolver
from nnsph.io.trajectory import FrameRecorder, Trajectory
from nnsph.scene.config import Scene, scene_to_toml
from nnsph.solver import SolverError


def run_frames(scene: Scene, frames: int | None = None, options: APICOptions = APICOptions(),
               initial: tuple[np.ndarray, np.ndarray] | None = None,
               solver: APICSolver | None = None) -> tuple[Trajectory, APICSolver, float]:
    """(trajectory, solver, seconds of the frame loop) of `frames` frames (default the scene's)
    at t_k = k / fps; a `SolverError` ends the run with its message as the status."""
    frames = frames or scene.time.frames
    solver = solver or APICSolver(scene, initial, options)
    nf, nb = solver.n_fluid, len(solver.boundary)
    rho0 = scene.physics.rest_density
    rec = FrameRecorder(frames, nf + nb)
    x, v, f = np.zeros((nf + nb, 2)), np.zeros((nf + nb, 2)), np.zeros((nf + nb, 2))
    rho, p = np.full(nf + nb, rho0), np.zeros(nf + nb)
    x[nf:] = solver.boundary
    status, t0 = "ok", time.perf_counter()
    try:
        for k in range(frames):
            if k > 0:
                solver.advance(k / scene.time.fps)
            fr = solver.frame()
            x[:nf], v[:nf], f[:nf], rho[:nf], p[:nf] = fr.x, fr.v, fr.f, fr.rho, fr.p
            rec.record(k / scene.time.fps, x, v, f, rho, p)
    except SolverError as err:
        status = str(err)
    seconds = time.perf_counter() - t0
    kinds = np.concatenate([np.zeros(nf, np.int8), np.ones(nb, np.int8)])
    attrs = {"solver": solver.name, "cell_size": scene.dx, "domain_cells": list(scene.shape),
             "wall": scene.domain.wall,
             "obstacles": np.array([[*o.min, *o.max] for o in scene.obstacle], np.float64).reshape(-1, 4),
             "particle_mass": solver.params.m, "rest_density": rho0, "dt": solver.dt, "status": status,
             **{k: solver.counters()[k] for k in ("steps", "n_clipped")}}
    return rec.to_trajectory(kinds, scene_to_toml(scene), nnsph.__version__, attrs), solver, seconds
