"""One learned step at run time: grid state -> network -> bundle of grid velocities -> particles.

For particles at x [n, 2] with step-average velocity V and previous one V' (`nnsph.gridsim.grid`):

1. window and state phi, U, U', s on it;
2. network input z = (phi, U_y / v_s, U'_y / v_s, s | U_x / v_s, U'_x / v_s) (mirror-even |
   mirror-odd channels, `nnsph.models.gridnet`), output r_b, b = 1..B (or pressures p_b and
   r_b = -grad p_b, `output = "pressure"`);
3. u*_b = U + g ((b - 1/2) delta + c step / 2) + A delta r_b (gravity explicit, delta = step / B;
   U is the velocity of the middle of the previous step, so the gravity term is exact for a free
   fall; c = 0 on a run's first step, where V is the instantaneous initial velocity, else 1),
   then no-penetration;
4. for b = 1..B: RK2 advection over delta with u*_b (CFL-split), projection out of solids;
5. V_new = (x_new - x) / step (PIC) blended with V + (mean_b u*_b - U)(x) by `flip` (FLIP);
6. volume corrector (`nnsph.gridsim.corrector`), projection again; V' <- V, V <- V_new.

The network runs in torch (float32, inference mode) or, with ``engine="onnx"``, through ONNX
Runtime on the exported graph (`nnsph.models.inference`; the same float32 network, faster per
call at these window sizes); everything else in Numba (float64).
"""

from __future__ import annotations

import numpy as np
import torch

from nnsph.gridsim.corrector import correct_volume, solid_density, wall_stencil
from nnsph.gridsim.grid import StateBuffers, fluid_window, grid_state, no_penetration, window_solid
from nnsph.gridsim.particles import advect_rk2, interp_velocity, max_speed, n_parts, project
from nnsph.gridsim.spec import EVEN_INPUTS, ODD_INPUTS, GridSimSpec
from nnsph.models.gridnet import GridNet
from nnsph.models.inference import onnx_forward
from nnsph.solver import SolverError
from nnsph.util.timers import OFF, Timers


def window_pad(spec: GridSimSpec, speed: float, gravity) -> int:
    """Cells of window around the fluid for a step whose fastest particle moves at `speed`
    [length / s]: at least `spec.pad`, and 2 cells (the B-spline stencil) beyond the step's
    largest ballistic displacement speed T + |g| T^2 / 2 (T = step_seconds), so that no particle
    leaves the window, where the velocity reads 0, within the step."""
    T = spec.step_seconds
    reach = (speed * T + 0.5 * float(np.hypot(*gravity)) * T * T) / spec.cell_size
    return max(spec.pad, int(np.ceil(reach)) + 2)


ENGINES = ("torch", "onnx")  # how the network's forward pass runs


def network_input(phi, u, u_prev, solid_w, v_scale: float) -> np.ndarray:
    """z (1, 6, nx, ny) float32 of the module docstring (even channels first)."""
    inv = 1.0 / v_scale
    z = np.empty((1, 6) + phi.shape, np.float32)
    z[0, 0] = phi
    z[0, 1] = u[..., 1] * inv
    z[0, 2] = u_prev[..., 1] * inv
    z[0, 3] = solid_w
    z[0, 4] = u[..., 0] * inv
    z[0, 5] = u_prev[..., 0] * inv
    return z


def gravity_time(b: int, spec: GridSimSpec, first: bool) -> float:
    """Time [s] from the velocity U's instant to the middle of sub-step b (0-based)."""
    return (b + 0.5) * spec.delta + (0.0 if first else 0.5 * spec.step_seconds)


def pressure_to_accel(p: np.ndarray) -> np.ndarray:
    """r (2B, nx, ny) = (-dp_b/dy for b = 1..B, then -dp_b/dx) of pressures p (B, nx, ny), central
    differences in cells (one-sided at the window's edges)."""
    dpx, dpy = np.gradient(p, axis=(1, 2))
    return -np.concatenate([dpy, dpx])


def bundle_velocities(u, r, g, spec: GridSimSpec, first: bool, out) -> None:
    """out (B, nx, ny, 2) = U + g tau_b + A delta r_b (tau_b: `gravity_time`); r (2B, nx, ny):
    r_y of b = 1..B, then r_x."""
    B, d, A = spec.substeps, spec.delta, spec.accel_scale
    for b in range(B):
        tau = gravity_time(b, spec, first)
        out[b, ..., 0] = u[..., 0] + tau * g[0] + A * d * r[B + b]
        out[b, ..., 1] = u[..., 1] + tau * g[1] + A * d * r[b]


class LearnedStep:
    """The step of the module docstring for one scene; buffers sized once."""

    def __init__(self, spec: GridSimSpec, net: GridNet, solid: np.ndarray, gravity, n: int, engine: str = "torch"):
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
        self.spec, self.net = spec, net
        self.onnx = onnx_forward(net, len(EVEN_INPUTS) + len(ODD_INPUTS)) if engine == "onnx" else None
        if engine == "onnx" and self.onnx is None:
            raise ValueError("engine 'onnx' needs the onnx and onnxruntime packages; use engine=torch")
        self.solid = np.ascontiguousarray(solid, dtype=np.bool_)
        self.g = np.asarray(gravity, dtype=np.float64)
        nx, ny = solid.shape
        m = spec.multiple
        max_cells = (-(-nx // m) * m + m) * (-(-ny // m) * m + m)
        self.buf = StateBuffers(max_cells, n, spec.substeps)
        self.x_local = np.zeros((n, 2))
        self.x_start = np.zeros((n, 2))
        self.mid = np.zeros((n, 2))
        self.vel = np.zeros((n, 2))
        self.grad = np.zeros((n, 2))
        self.ones = np.ones(n)
        self.clamped = np.zeros(n, np.int64)
        self.windows: dict = {}
        self.cells = 0  # window cells, summed over steps
        self.steps = 0
        self.first = True  # the next step is the run's first (V is the initial velocity)

    def _window_arrays(self, w):
        key = (w.i0, w.j0, w.nx, w.ny)
        if key not in self.windows:
            sw = window_solid(self.solid, w)
            self.windows[key] = (sw, solid_density(sw, self.spec.cell_size, self.buf.scratch),
                                 np.zeros(w.shape), np.zeros(w.shape), wall_stencil(sw, self.spec.corrector_walls))
        return self.windows[key]

    def __call__(self, x: np.ndarray, V: np.ndarray, V_prev: np.ndarray, timers: Timers = OFF) -> int:
        """Advance x, V, V_prev [n, 2] (scene coordinates [length], [length / s]) in place by one
        learned step; returns the particles projected out of solids."""
        spec, dx = self.spec, self.spec.cell_size
        with timers.section("grid_state"):
            pad = window_pad(spec, max_speed(V.reshape(-1, 1, 2)), self.g)
            w = fluid_window(x, dx, self.solid.shape, pad, spec.multiple)
            origin = np.array([w.i0 * dx, w.j0 * dx])
            solid_w, rho_solid, rho, p, stencil = self._window_arrays(w)
            np.subtract(x, origin, out=self.x_local)
            phi, u, u_prev = grid_state(self.x_local, V, V_prev, dx, w, self.buf)
            ustar = self.buf.views(w)[4]
        with timers.section("network"):
            z = network_input(phi, u, u_prev, solid_w, spec.velocity_scale)
            if self.onnx is not None:
                r = self.onnx(z)[0].astype(np.float64)
            else:
                with torch.inference_mode():
                    r = self.net(torch.from_numpy(z))[0].numpy().astype(np.float64)
            if not np.isfinite(r).all():
                bad = int((~np.isfinite(r)).sum())
                raise SolverError(f"network output check failed at learned step {self.steps + 1}: {bad} non-finite "
                                  f"value(s) of {r.size} in the network's output", self.steps + 1, "nan")
            if spec.output == "pressure":
                r = pressure_to_accel(r)
        with timers.section("advection"):
            bundle_velocities(u, r, self.g, spec, self.first, ustar)
            no_penetration(ustar, solid_w)
            self.x_start[:] = x
            for b in range(spec.substeps):
                gb = ustar[b]
                advect_rk2(self.x_local, gb, dx, spec.delta, n_parts(max_speed(gb), spec.delta, spec.cfl, dx),
                           self.mid, self.vel)
            np.add(self.x_local, origin, out=x)
            clamps = project(x, self.x_start, self.solid, dx, self.clamped)
            V_new = (x - self.x_start) / spec.step_seconds
            if spec.flip > 0.0:
                np.subtract(self.x_start, origin, out=self.mid)
                interp_velocity(np.ascontiguousarray(ustar.mean(axis=0) - u), dx, self.mid, self.vel)
                V_new = (1.0 - spec.flip) * V_new + spec.flip * (V + self.vel)
        with timers.section("corrector"):
            if spec.corrector_iterations > 0:
                np.subtract(x, origin, out=self.x_local)
                correct_volume(self.x_local, rho_solid, dx, spec.corrector_iterations, spec.corrector_beta,
                               self.ones, rho, p, self.grad, self.buf.scratch, stencil)
                np.add(self.x_local, origin, out=x)
                clamps += project(x, self.x_start, self.solid, dx, self.clamped)
        V_prev[:] = V
        V[:] = V_new
        self.cells += w.nx * w.ny
        self.steps += 1
        self.first = False
        return clamps
