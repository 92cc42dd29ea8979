"""One sub-step and one frame of the APIC grid fluid, on preallocated buffers (`Workspace`).

Sub-step of length dt (cell units):

1. P2G (`transfer.p2g`): face masses and momenta, the volume fraction phi; face velocities
   (`mac.normalize_faces`); cells classified (`mac.classify`);
2. viscosity (`viscosity.apply`), then gravity on every face with a velocity of its own;
3. projection (`projection`) with the volume term's divergence target (`volume`);
4. extrapolation into faces without a velocity (`mac.extrapolate`, 2 rings: the quadratic
   stencil reaches 1.5 cells);
5. G2P (`transfer.g2p`) and motion (`advection.advect`, trapezoidal);
6. volume shifts (`volume.shift_positions`, `passes` times, phi recomputed each time).

A frame is as many sub-steps as the CFL bound needs (equal lengths, each moving a particle
at most `cfl` cells, the last ending exactly at the frame's time), then the push-apart
(`clumping`) once.
"""

from __future__ import annotations

import numba
import numpy as np

from nnsph.apic import advection, clumping, mac, multigrid, projection, transfer, viscosity, volume
from nnsph.util.timers import OFF, Timers


# "auto" solver: MIC(0)-PCG below this many fluid cells, multigrid-PCG from it (benchmarks/apic.py:
# MIC(0) 5x faster at 500-1000 fluid cells, multigrid 2.5x faster at 20k; docs/apic.md)
MULTIGRID_CELLS = 6000


class Workspace:
    """All buffers of one run (cell units): particle state, the MAC grid, the solver's
    arrays; allocated once."""

    def __init__(self, solid: np.ndarray, X: np.ndarray, V: np.ndarray):
        nx, ny = solid.shape
        n = X.shape[0]
        T = max(1, numba.config.NUMBA_NUM_THREADS)
        self.shape = (nx, ny)
        self.solid = np.ascontiguousarray(solid, dtype=np.bool_)
        self.base_flags = mac.solid_flags(solid)
        self.phi_solid = mac.solid_fraction(solid)
        self.X = np.ascontiguousarray(X, dtype=np.float64)
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.C = np.zeros((n, 2, 2))
        self.Vg = np.zeros((n, 2))
        self.Vg_prev = self.V.copy()  # the grid velocity at the start of a step (first: v0)
        self.dX = np.zeros((n, 2))
        self.rho = np.zeros(n)
        self.pp = np.zeros(n)
        z = np.zeros
        self.flags = self.base_flags.copy()
        self.flags_idp = self.base_flags.copy()  # the IDP solve's cells (positions after the motion)
        self.flags_solve = self.flags
        self.u, self.um, self.up, self.u_old = (z((nx + 1, ny)) for _ in range(4))
        self.v, self.vm, self.vp, self.v_old = (z((nx, ny + 1)) for _ in range(4))
        self.u_valid, self.u_mark = z((nx + 1, ny), np.int8), z((nx + 1, ny), np.int8)
        self.v_valid, self.v_mark = z((nx, ny + 1), np.int8), z((nx, ny + 1), np.int8)
        self.u_tmp, self.v_tmp = z((nx + 1, ny)), z((nx, ny + 1))
        self.pum, self.pup = z((T, nx + 1, ny)), z((T, nx + 1, ny))
        self.pvm, self.pvp = z((T, nx, ny + 1)), z((T, nx, ny + 1))
        self.pphi = z((T, nx, ny))
        self.phi, self.phi_all, self.e, self.target, self.q_ext, self.phi_q, self.lam = (z((nx, ny)) for _ in range(7))
        self.q = z((nx, ny))  # the last projection's q on the grid
        self.index, self.cells, self.nbr = z((nx, ny), np.int64), z((nx * ny, 2), np.int64), z((nx * ny, 4), np.int64)
        self.diag, self.b, self.qc, self.precon, self.r, self.zz, self.s, self.tmp = (z(nx * ny) for _ in range(8))
        self.m = 0  # fluid cells of the last projection
        self.hierarchy = multigrid.Hierarchy(nx, ny)
        self.dt_q = 0.0  # its step (0: none yet, the next solve starts from q = 0)
        self.start = z(nx * ny + 1, np.int64)
        self.order = z(n, np.int64)
        # last sub-step's diagnostics
        self.pcg_iterations = 0
        self.pcg_residual = 0.0


def grid_velocities(ws: Workspace, g: np.ndarray) -> None:
    """Step 1: P2G, face velocities, cell flags, phi with the solids' share."""
    transfer.p2g(ws.X, ws.V, ws.C, ws.um, ws.up, ws.vm, ws.vp, ws.phi, ws.pum, ws.pup, ws.pvm, ws.pvp, ws.pphi,
                 numba.get_num_threads())
    ws.flags[...] = ws.base_flags
    mac.classify(ws.phi, ws.flags, mac.FLUID_FRACTION)
    mac.normalize_faces(ws.up, ws.um, ws.flags, 0, g[0], ws.u, ws.u_valid)
    mac.normalize_faces(ws.vp, ws.vm, ws.flags, 1, g[1], ws.v, ws.v_valid)
    np.add(ws.phi, ws.phi_solid, out=ws.phi_all)


def project(ws: Workspace, dt: float, opt, tol: float, max_iter: int) -> None:
    """Step 3: divergence target, assembly, MIC(0)-PCG, velocity update."""
    if opt.volume in ("off", "idp"):
        ws.target.fill(0.0)
    else:
        volume.divergence_target(ws.phi_all, ws.flags, opt.kappa, dt, opt.volume == "two_sided", opt.under,
                                 ws.target)
    ws.phi_q[...] = ws.phi_all  # the fractions of this projection (the ghost fluid's, for frame())
    ws.m = projection.assemble(ws.flags, ws.phi_q, ws.u, ws.v, ws.target, ws.index, ws.cells, ws.nbr, ws.diag, ws.b)
    warm = ws.dt_q > 0.0
    if warm:
        projection.from_grid(ws.m, ws.cells, ws.q, dt / ws.dt_q, ws.qc)
    ws.flags_solve = ws.flags
    ws.pcg_iterations, ws.pcg_residual = _solve(ws, opt, tol, max_iter, warm)
    ws.dt_q = dt
    projection.to_grid(ws.m, ws.cells, ws.qc, ws.q)
    projection.subtract_gradient(ws.flags, ws.phi_q, ws.q, ws.u, ws.v)


def substep(ws: Workspace, dt: float, g: np.ndarray, nu: float, no_slip: bool, opt, mode: int, tol: float = 1e-8,
            max_iter: int = 2000, timers: Timers = OFF) -> int:
    """Advance the workspace's particles by dt (cell units); returns the particles moved out
    of solids."""
    with timers.section("p2g"):
        grid_velocities(ws, g)
        ws.u_old[...] = ws.u
        ws.v_old[...] = ws.v
    with timers.section("forces"):
        # viscosity first, on the transferred velocity: after gravity a pool at rest moves at
        # g dt until the projection, and no-slip walls would damp that into a circulation
        viscosity.apply(ws.u, ws.u_valid, ws.phi, 0, nu, dt, no_slip, ws.u_tmp)
        viscosity.apply(ws.v, ws.v_valid, ws.phi, 1, nu, dt, no_slip, ws.v_tmp)
        if g[0] != 0.0:
            mac.add_body_force(ws.u, ws.u_valid, g[0] * dt)
            mac.add_body_force_solid(ws.u, ws.u_valid, ws.flags, 0, g[0] * dt)
        if g[1] != 0.0:
            mac.add_body_force(ws.v, ws.v_valid, g[1] * dt)
            mac.add_body_force_solid(ws.v, ws.v_valid, ws.flags, 1, g[1] * dt)
    with timers.section("projection"):
        project(ws, dt, opt, tol, max_iter)
    with timers.section("g2p"):
        mac.extrapolate(ws.u, ws.u_old, ws.u_valid, ws.u_mark, 2)
        mac.extrapolate(ws.v, ws.v_old, ws.v_valid, ws.v_mark, 2)
        transfer.g2p(ws.X, ws.V, ws.C, ws.Vg, ws.u, ws.v, ws.u_old, ws.v_old, mode, opt.flip_ratio)
    with timers.section("advection"):
        n = advection.advect(ws.X, ws.V, ws.Vg_prev, ws.Vg, dt, ws.solid)
    if opt.volume == "idp":
        with timers.section("volume"):
            idp(ws, opt, tol, max_iter)
            n += advection.keep_out(ws.X, ws.V, ws.solid)
    elif opt.volume != "off":
        with timers.section("volume"):
            for _ in range(opt.shift_passes):
                transfer.splat_weights(ws.X, ws.phi, ws.pphi, numba.get_num_threads())
                np.add(ws.phi, ws.phi_solid, out=ws.phi_all)
                volume.over_density(ws.phi_all, ws.flags, opt.volume == "two_sided", opt.under, ws.e)
                volume.shift_positions(ws.X, ws.e, opt.shift)
            n += advection.keep_out(ws.X, ws.V, ws.solid)
    return n


def _solve(ws, opt, tol, max_iter, warm):
    """The pressure solve of `ws`'s assembled system into ws.qc (MIC(0) or multigrid, `project`'s choice)."""
    if opt.pressure_solver == "mgpcg" or (opt.pressure_solver == "auto" and ws.m >= MULTIGRID_CELLS):
        H = ws.hierarchy
        return multigrid.mgpcg(ws.flags_solve, ws.m, ws.cells, ws.nbr, ws.diag, ws.b, ws.qc, ws.r, ws.zz, ws.s, ws.tmp,
                               H.shape, H.off, H.box, H.flags, H.diag, H.inv, H.x, H.b, H.r, tol, max_iter, warm)
    return projection.pcg(ws.m, ws.nbr, ws.diag, ws.b, ws.qc, ws.precon, ws.r, ws.zz, ws.s, ws.tmp, tol, max_iter,
                          warm)


def idp(ws: Workspace, opt, tol: float, max_iter: int) -> None:
    """`volume = "idp"`: the density solve on the new positions, positions only (`volume`)."""
    transfer.splat_weights(ws.X, ws.phi, ws.pphi, numba.get_num_threads())
    np.add(ws.phi, ws.phi_solid, out=ws.phi_all)
    ws.flags_idp[...] = ws.base_flags
    mac.classify(ws.phi, ws.flags_idp, mac.FLUID_FRACTION)
    volume.over_density(ws.phi_all, ws.flags_idp, True, opt.under, ws.e)
    volume.idp_rhs(ws.e, ws.flags_idp, ws.target)
    ws.u_tmp.fill(0.0)
    ws.v_tmp.fill(0.0)
    ws.m = projection.assemble(ws.flags_idp, ws.phi_all, ws.u_tmp, ws.v_tmp, ws.target, ws.index, ws.cells, ws.nbr,
                               ws.diag, ws.b)
    ws.flags_solve = ws.flags_idp
    it, _ = _solve(ws, opt, tol, max_iter, False)
    projection.to_grid(ws.m, ws.cells, ws.qc, ws.lam)
    projection.subtract_gradient(ws.flags_idp, ws.phi_all, ws.lam, ws.u_tmp, ws.v_tmp)
    volume.displace(ws.X, ws.u_tmp, ws.v_tmp, 2 * volume.MAX_SHIFT)


def anti_clump(ws: Workspace, timers: Timers = OFF) -> tuple[int, int]:
    """The frame's push-apart; returns (close pairs, particles moved out of solids)."""
    with timers.section("clumping"):
        nx, ny = ws.shape
        clumping.cell_sort(ws.X, nx, ny, ws.start, ws.order)
        pairs = clumping.push_apart(ws.X, nx, ny, ws.start, ws.order, clumping.R0, clumping.STRENGTH, ws.dX)
        clumping.add_rows(ws.X, ws.dX)
        return pairs, advection.keep_out(ws.X, ws.V, ws.solid)
