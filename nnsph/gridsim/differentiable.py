"""The learned step in torch, differentiable in the network's weights (training).

Same operations and order as `nnsph.gridsim.step.LearnedStep` (which runs them in Numba):
window and state, network, bundle of grid velocities with no-penetration, RK2 advection in
CFL-split parts, projection out of solids, PIC/FLIP velocity, volume corrector. The window,
the number of advection parts and the projection's displacement are computed from detached
values (they are piecewise constant in the positions); everything else carries gradients.
Positions in float32 unless the inputs are float64.
"""

from __future__ import annotations

import numpy as np
import torch

from nnsph.gridsim.corrector import solid_density, wall_stencil
from nnsph.gridsim.grid import PHI_EMPTY, fluid_window, window_solid
from nnsph.gridsim.particles import n_parts, project
from nnsph.gridsim.spec import GridSimSpec
from nnsph.gridsim.step import gravity_time, window_pad


def bspline(x: torch.Tensor, dx: float, shape: tuple[int, int], grad: bool = False):
    """Quadratic B-spline stencil of window-local positions x [n, 2]: flat node indices [n, 9]
    (int64), weights [n, 9] (0 for nodes outside the window) and, with grad, the weight
    gradients [n, 9, 2] [1 / length]."""
    nx, ny = shape
    u = x / dx - 0.5
    base = torch.floor(u.detach() + 0.5) - 1.0
    f = u - base
    w = torch.stack([0.5 * (1.5 - f) ** 2, 0.75 - (f - 1.0) ** 2, 0.5 * (f - 0.5) ** 2], dim=-1)  # [n, 2, 3]
    off = torch.arange(3, dtype=x.dtype)
    ii = base[:, 0:1] + off          # [n, 3]
    jj = base[:, 1:2] + off
    vi = (ii >= 0) & (ii < nx)
    vj = (jj >= 0) & (jj < ny)
    idx = (ii.clamp(0, nx - 1).long()[:, :, None] * ny + jj.clamp(0, ny - 1).long()[:, None, :]).reshape(-1, 9)
    valid = (vi[:, :, None] & vj[:, None, :]).reshape(-1, 9).to(x.dtype)
    wij = (w[:, 0, :, None] * w[:, 1, None, :]).reshape(-1, 9) * valid
    if not grad:
        return idx, wij, None
    dw = torch.stack([-(1.5 - f), -2.0 * (f - 1.0), f - 0.5], dim=-1) / dx
    gx = (dw[:, 0, :, None] * w[:, 1, None, :]).reshape(-1, 9) * valid
    gy = (w[:, 0, :, None] * dw[:, 1, None, :]).reshape(-1, 9) * valid
    return idx, wij, torch.stack([gx, gy], dim=-1)


def p2g(idx, w, q: torch.Tensor, n_cells: int) -> torch.Tensor:
    """Splat q [n, k] -> (n_cells, k)."""
    out = torch.zeros(n_cells, q.shape[1], dtype=q.dtype)
    return out.index_add(0, idx.reshape(-1), (w[:, :, None] * q[:, None, :]).reshape(-1, q.shape[1]))


def g2p(idx, w, g: torch.Tensor) -> torch.Tensor:
    """Interpolate g (n_cells, k) -> [n, k]."""
    return (w[:, :, None] * g[idx]).sum(1)


def interp(x, g, dx, shape):
    idx, w, _ = bspline(x, dx, shape)
    return g2p(idx, w, g)


def no_penetration(u: torch.Tensor, solid: torch.Tensor) -> torch.Tensor:
    """u (B, nx, ny, 2) -> the same with `nnsph.gridsim.grid.no_penetration` applied."""
    s = solid > 0.5
    open_ = (~s).to(u.dtype)
    z = torch.zeros_like(solid, dtype=torch.bool)
    right = torch.cat([s[1:], z[:1]], 0)
    left = torch.cat([z[:1], s[:-1]], 0)
    up = torch.cat([s[:, 1:], z[:, :1]], 1)
    down = torch.cat([z[:, :1], s[:, :-1]], 1)
    ux, uy = u[..., 0], u[..., 1]
    ux = torch.where(right, torch.clamp(ux, max=0.0), ux)
    ux = torch.where(left, torch.clamp(ux, min=0.0), ux)
    uy = torch.where(up, torch.clamp(uy, max=0.0), uy)
    uy = torch.where(down, torch.clamp(uy, min=0.0), uy)
    return torch.stack([ux, uy], -1) * open_[..., None]


def _project(x: torch.Tensor, x_start: torch.Tensor, solid: np.ndarray, dx: float) -> tuple[torch.Tensor, int]:
    xd = x.detach().double().numpy().copy()
    moved = np.zeros(len(xd), np.int64)
    n = project(xd, x_start.detach().double().numpy(), solid, dx, moved)
    if n == 0:
        return x, 0
    return x + torch.from_numpy(xd).to(x.dtype) - x.detach(), n


def extrapolate(phi: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """`nnsph.gridsim.grid.extrapolate` of u (nx, ny, k) given phi (nx, ny)."""
    m = (phi > PHI_EMPTY).to(u.dtype)
    ones = torch.ones(1, 1, 3, 3, dtype=u.dtype)
    cnt = torch.nn.functional.conv2d(m[None, None], ones, padding=1)[0, 0]
    k = u.shape[-1]
    s = torch.nn.functional.conv2d((u * m[..., None]).permute(2, 0, 1)[:, None], ones, padding=1)[:, 0]
    ext = (s / cnt.clamp(min=1.0)).permute(1, 2, 0)
    fill = ((m < 0.5) & (cnt > 0.5))[..., None].expand(-1, -1, k)
    return torch.where(fill, ext, u)


def learned_step(net, spec: GridSimSpec, solid: np.ndarray, gravity, x, V, V_prev, first: bool = False):
    """One learned step: (x_new, V_new, clamps, window) for x, V, V_prev [n, 2] tensors in
    scene coordinates; solid (nx, ny) bool of the scene; first: the run's first step."""
    dx = spec.cell_size
    speed = float(V.detach().norm(dim=1).max()) if len(V) else 0.0
    w = fluid_window(x.detach().numpy(), dx, solid.shape, window_pad(spec, speed, gravity), spec.multiple)
    shape = w.shape
    ncell = w.nx * w.ny
    solid_w = window_solid(solid, w)
    origin = torch.tensor([w.i0 * dx, w.j0 * dx], dtype=x.dtype)
    xl = x - origin
    idx, wt, _ = bspline(xl, dx, shape)
    acc = p2g(idx, wt, torch.cat([torch.ones_like(x[:, :1]), V, V_prev], 1), ncell)
    phi = acc[:, 0]
    inv = torch.where(phi > PHI_EMPTY, 1.0 / phi.clamp(min=PHI_EMPTY), torch.zeros_like(phi))
    uu = extrapolate(phi.reshape(shape), (acc[:, 1:5] * inv[:, None]).reshape(shape + (4,))).reshape(ncell, 4)
    u, up = uu[:, 0:2], uu[:, 2:4]
    s = torch.from_numpy(solid_w).to(x.dtype)
    vs = 1.0 / spec.velocity_scale
    grid = lambda a: a.reshape(shape)  # noqa: E731
    z = torch.stack([grid(phi), grid(u[:, 1]) * vs, grid(up[:, 1]) * vs, s, grid(u[:, 0]) * vs,
                     grid(up[:, 0]) * vs])[None].to(torch.float32)
    r = net(z)[0].to(x.dtype)                                   # (2B, nx, ny), or (B, nx, ny) pressures
    if spec.output == "pressure":  # r = -grad p, as nnsph.gridsim.step.pressure_to_accel
        dpx, dpy = torch.gradient(r, dim=(1, 2))
        r = -torch.cat([dpy, dpx])
    B, d, A = spec.substeps, spec.delta, spec.accel_scale
    g = torch.as_tensor(np.asarray(gravity, dtype=np.float64), dtype=x.dtype)
    ug = u.reshape(shape + (2,))
    tau = torch.tensor([gravity_time(b, spec, first) for b in range(B)], dtype=x.dtype)[:, None, None, None]
    rb = torch.stack([r[B:], r[:B]], -1)                        # (B, nx, ny, 2): (r_x, r_y)
    ustar = no_penetration(ug[None] + tau * g + A * d * rb, s)
    xs = xl
    for k in range(B):
        gk = ustar[k].reshape(ncell, 2)
        parts = n_parts(float(gk.detach().norm(dim=1).max()), d, spec.cfl, dx)
        h = d / parts
        for _ in range(parts):
            mid = xs + 0.5 * h * interp(xs, gk, dx, shape)
            xs = xs + h * interp(mid, gk, dx, shape)
    x_new, clamps = _project(xs + origin, x, solid, dx)
    V_new = (x_new - x) / spec.step_seconds
    if spec.flip > 0.0:
        du = (ustar.mean(0) - ug).reshape(ncell, 2)
        V_new = (1.0 - spec.flip) * V_new + spec.flip * (V + interp(xl, du, dx, shape))
    if spec.corrector_iterations > 0:
        from nnsph.grid.bspline import make_scratch
        rho_solid = torch.from_numpy(solid_density(solid_w, dx, make_scratch(shape))).to(x.dtype).reshape(-1)
        nbr, wall_wt = (torch.from_numpy(a) for a in wall_stencil(solid_w, spec.corrector_walls))
        wall_wt = wall_wt.to(x.dtype)
        xl2 = x_new - origin
        for _ in range(spec.corrector_iterations):
            idx, wt, gw = bspline(xl2, dx, shape, grad=True)
            rho = p2g(idx, wt, torch.ones_like(xl2[:, :1]), ncell)[:, 0]
            p = (wall_wt * torch.clamp(rho + rho_solid - 1.0, min=0.0)[nbr]).sum(1)  # walls: dp/dn = 0
            grad = (gw * p[idx][:, :, None]).sum(1)
            xl2 = xl2 - spec.corrector_beta * grad
        x_new, more = _project(xl2 + origin, x, solid, dx)
        clamps += more
    return x_new, V_new, clamps, w


def volume_fraction(x: torch.Tensor, dx: float, w) -> torch.Tensor:
    """phi (nx * ny,) of positions x [n, 2] (scene coordinates) on window w."""
    origin = torch.tensor([w.i0 * dx, w.j0 * dx], dtype=x.dtype)
    idx, wt, _ = bspline(x - origin, dx, w.shape)
    return p2g(idx, wt, torch.ones_like(x[:, :1]), w.nx * w.ny)[:, 0]
