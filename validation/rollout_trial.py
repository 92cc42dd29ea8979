"""Training through the rollout (issue 7, direction 4; issue 8's long-term term): back-propagate
through K steps of the model simulation itself.

Every model so far was fitted to one-step cell forces, and its rollout error (about 1.0) is
twice what the bars tolerate (`docs/ablation/error_budget.md`); better one-step fits did not
shrink it (`feature_rollout.md`, `residual.md`). This trial changes the objective, not the
features: the thesis's 18 features and 3 x 20 tanh network, run inside a differentiable copy
of the project's model step, trained on what K steps of it do to the fluid.

Differentiable step (torch, float64; the same operations as `nnsph.neural.pressure.NeuralPressure`,
checked against it on a state at start-up, the printed `agreement`):

    rho_c = sum_j m W(|x_c - x_j|, h)                     density grid (thesis 4.1.1)
    p_j   = max(0, p0 ((rho(x_j) / rho0)^gamma - 1))     bilinear rho at the particle (4.1.2)
    P_c   = sum_j p_j dx^2 W(|x_c - x_j|, h)             pseudo-pressure grid
    F_c   = force_max (net(X_c) - net(X_c with P = 0))   18 features / divisors, bias removal (4.4.1)
    f_i   = sum_c w_c(x_i) F_c                           bilinear interpolation (4.4)
    v    += dt (f_i / m + a_visc,i + g);  v *= collision mask;  x += dt v     (the solver's step)

a_visc is the solver's artificial viscosity (no-slip walls included) from the grid density
(pairs from the window's first state, radius 2h + 1 cell); the collision mask (4.4.1) is computed from the detached
state and treated as a constant, as is the solid lookup.

Cost of a window (start state s_0 from a WCSPH run, WCSPH's own continuation s_1..s_K):

    C = sum_k mean_i |v_k,i - v^ref_k,i|^2 / sum_k (mean_i |v^ref_k,i - v^ref_0,i - k dt g|^2 + (k dt |g|)^2)
        + lambda_c mean_k mean_i max(rho^SPH_k,i / rho0 - 1, 0) / e_s

The first term's scale is what the reference's velocity does beyond free fall (the pressure
and viscosity response), with gravity's own k dt |g| as a floor for free flight: a squared
relative error, about 0.5 for a model with no pressure force in a resting pool, comparable
between a pool and an impact. rho^SPH the SPH summation of `nnsph.eval.metrics.density_error`
(fluid and boundary particles; differentiable here), e_s = 1e-3 (WCSPH's own mean compression
is 0.5-2.5e-3). The first term is trajectory matching, the second the bar's own metric, made
a cost. The SPH summation is in the cost only: the trained network runs in `NeuralPressure`
unchanged (its pressure force without neighbours; the viscosity stays WCSPH's, as in every
model run). `tests/test_rollout_trial.py` checks each part against the package and the
gradient against a finite difference.

Options of the cost and the model (session 6):

- `--coarse B`: the velocity term on momenta summed over B x B-cell blocks, each run's own
  particles in a block, sum_b |sum_{i in b} v_k,i - sum_{i in b} v^ref_k,i|^2 / n (its scale
  likewise), so a long window does not chase chaotic per-particle paths;
- `--lam-e L`: adds L sum_k max(mean_i |v_k,i|^2 - mean_i |v^ref_k,i|^2, 0) to the velocity term
  (times sum_b n_b^2 / n with `--coarse`, the block term's units): kinetic energy beyond WCSPH's,
  the agitation the K = 100 run showed;
- `--base grid_eos`: the network's force is added to the grid EOS's (`GridEOSResidual`, the
  network-free baseline of `docs/ablation/grid_pressure.md`); the step's viscosity then reads
  the grid EOS's density, and the saved model file carries "base": "grid_eos", so
  `nnsph simulate/evaluate --model` run the sum. `--zero-last` starts the network's last layer
  at zero: with `--base grid_eos` training starts exactly at the grid EOS.

Data: seeded scenes of three kinds, none of them a judged scene: pools 8-26 cells deep,
columns of random size on a random side (half with a floor obstacle in their path),
and `random_falling_scene`. WCSPH runs of `--seconds` each; a window starts every `--every` steps.
`--onpolicy N` moves, each epoch, half the windows onto the current model's own path: the
model runs 1..N steps from the WCSPH state first, and WCSPH's continuation from there is the
reference (`onpolicy_window`, DAgger-style).
Seeds 0.. train, seeds 1000.. validate (the validation cost picks the saved epoch).

    python validation/rollout_trial.py [--scenes 12] [--seconds 3] [--k 20] [--every 100] [--lam 1.0]
                                       [--coarse B] [--lam-e L] [--base none|grid_eos] [--zero-last]
                                       [--onpolicy N] [--epochs 6] [--init bundled|scratch|DIR] [--out out/rollout_trial]

The runs of `docs/ablation/rollout_training.md`: `--k 25 --every 100 --lam 1 --epochs 8` (stopped
during epoch 5), `--k 25 --every 100 --lam 1 --epochs 6 --onpolicy 600`,
`--k 100 --every 300 --lam 1 --epochs 4 --onpolicy 600`, then
`--k 300 --every 600 --coarse 4 --lam-e 1 --onpolicy 600 --init out/rollout_k100/model` and
`--base grid_eos --zero-last --k 100 --every 300 --lam-e 1 --onpolicy 600`.
    python validation/model_comparison.py --model thesis_m3=bundled --model rollout=out/rollout_trial/model

Writes OUT/model/model.pt (the `nnsph` model format: `nnsph simulate/evaluate --model` run it;
rewritten after every epoch with the best so far) and OUT/history.json.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch

from nnsph.grid.transfer import window_size
from nnsph.io.atomic import write_json
from nnsph.neural.grid_pressure import GridEOSPressure, GridEOSResidual
from nnsph.neural.pressure import GRID_EOS, NeuralPressure, bundled_model_path
from nnsph.nn.model import MLP
from nnsph.nn.modelfile import load_model, save_model
from nnsph.scene.config import load_scene, scene_from_dict
from nnsph.scene.generator import random_falling_scene
from nnsph.sph.boundary import enforce_collisions
from nnsph.sph.kernel import SUPPORT
from nnsph.sph.solver import SimulationError, SPHParams, make_simulation

E_S = 1e-3  # compression scale of the cost (WCSPH's mean compression is 0.5-2.5e-3)
JUDGED = ("dam_break", "resting_fluid", "falling_fluid", "block_into_pool", "two_columns", "dam_break_wide")


# ----------------------------------------------------------------------------- scenes
def training_scene(seed: int):
    """A seeded pool, column or falling block on the 64 x 64 domain (never a judged scene)."""
    rng = np.random.default_rng(seed)
    kind = seed % 3
    if kind == 2:
        return random_falling_scene(seed)
    base = load_scene("resting_fluid" if kind == 0 else "dam_break")
    data = base.model_dump(mode="python")
    data["name"] = f"rollout_train_{seed}"
    data["obstacle"] = []
    if kind == 0:
        depth = int(rng.integers(8, 27))
        data["fluid"] = [{"min": [1.0, 1.0], "max": [63.0, 1.0 + depth], "hydrostatic": True}]
    else:
        w, hgt = int(rng.integers(10, 21)), int(rng.integers(20, 37))
        lo = 1.0 if rng.random() < 0.5 else 63.0 - w
        data["fluid"] = [{"min": [lo, 1.0], "max": [lo + w, 1.0 + hgt]}]
    if kind == 1 and rng.random() < 0.5:  # a floor obstacle in the column's path
        ow, oh = int(rng.integers(2, 7)), int(rng.integers(3, 9))
        col_lo, col_hi = data["fluid"][0]["min"][0], data["fluid"][0]["max"][0]
        ox = int(rng.integers(col_hi + 3, 58 - ow)) if col_lo == 1.0 else int(rng.integers(6, col_lo - 3 - ow))
        data["obstacle"] = [{"min": [ox, 1], "max": [ox + ow, 1 + oh]}]
    data["physics"]["sound_speed"] = "auto"
    return scene_from_dict(data, source=f"rollout_trial.training_scene({seed})")


def wcsph_windows(scene, seconds: float, k: int, every: int = 50):
    """WCSPH run of `seconds`; returns windows [(x [K+1, n, 2], v [K+1, n, 2])] in particle order,
    one starting every `every` steps."""
    sim = make_simulation(scene)
    n_steps = round(seconds / sim.params.dt)
    wins, cur = [], None
    xs, vs = np.empty((sim.n_fluid, 2)), np.empty((sim.n_fluid, 2))
    for s in range(n_steps + 1):
        if s % every == 0 and s + k <= n_steps:
            cur = ([], [])
        if cur is not None:
            cur[0].append(sim.unsorted(sim.x, xs).copy())
            cur[1].append(sim.unsorted(sim.v, vs).copy())
            if len(cur[0]) == k + 1:
                wins.append((np.stack(cur[0]), np.stack(cur[1])))
                cur = None
        if s < n_steps:
            sim.step()
    return wins


def package_model(scene, lm):
    """The package's pressure model of a `LoadedModel`: `NeuralPressure`, or `GridEOSResidual` when
    the model file's meta has "base": "grid_eos" (what `nnsph simulate --model` runs)."""
    return GridEOSResidual(scene, lm) if lm.meta.get("base") == GRID_EOS else NeuralPressure(scene, lm)


def onpolicy_window(scene, model, x0: np.ndarray, v0: np.ndarray, L: int, k: int):
    """The window's start moved onto the model's own path: `model` (a `LoadedModel`) runs L steps
    from (x0, v0) in the package (`package_model`), then WCSPH continues k steps from that state
    (the expert's answer there, as in DAgger). Returns (x [k+1, n, 2], v [k+1, n, 2]), or None
    when either run stops on a check (NaN, CFL, escaped)."""
    try:
        sim = make_simulation(scene, package_model(scene, model), x0=x0, v0=v0)
        for _ in range(L):
            sim.step()
        x1, v1 = sim.unsorted(sim.x, np.empty_like(x0)), sim.unsorted(sim.v, np.empty_like(v0))
        wc = make_simulation(scene, x0=x1, v0=v1)
        xs, vs = [x1], [v1]
        for _ in range(k):
            wc.step()
            xs.append(wc.unsorted(wc.x, np.empty_like(x0)))
            vs.append(wc.unsorted(wc.v, np.empty_like(v0)))
    except SimulationError:
        return None
    return np.stack(xs), np.stack(vs)


# ----------------------------------------------------------------------------- differentiable step
def double_net(lm) -> MLP:
    """A float64 copy of a `LoadedModel`'s network (the trial trains in float64)."""
    net = MLP(lm.net.sizes[0], lm.net.sizes[1:-1], lm.net.sizes[-1]).double()
    net.load_state_dict({k: v.double() for k, v in lm.net.state_dict().items()})
    return net


def float_net(net: MLP, state: dict | None = None) -> MLP:
    """A float32 copy of `net` (or of `net` with weights `state`), as model files store it."""
    out = MLP(net.sizes[0], net.sizes[1:-1], net.sizes[-1])
    out.load_state_dict({k: v.float() for k, v in (state or net.state_dict()).items()})
    return out


def W_t(r: torch.Tensor, h: float) -> torch.Tensor:
    """Cubic spline W(r, h) (`nnsph.sph.kernel.W_branchless`)."""
    q = r / h
    return 10.0 / (7.0 * math.pi * h * h) * (0.25 * torch.clamp(2.0 - q, min=0) ** 3 - torch.clamp(1.0 - q, min=0) ** 3)


def dW_over_r_t(r: torch.Tensor, h: float) -> torch.Tensor:
    """(dW/dr) / r (`nnsph.sph.kernel.dW_over_r`), finite at r = 0."""
    s = 10.0 / (7.0 * math.pi * h * h)
    q = r / h
    inner = s / (h * h) * (-3.0 + 2.25 * q)
    outer = -s * 0.75 * torch.clamp(2.0 - q, min=0) ** 2 / (h * torch.clamp(r, min=1e-12))
    return torch.where(q < 1.0, inner, outer)


class TorchModelStep:
    """The model simulation's step for one scene, differentiable in the network's weights."""

    def __init__(self, scene, net: MLP, divisors: np.ndarray, force_max: float, p0: float, base: str | None = None):
        self.scene, self.net, self.base = scene, net, base
        self.P = P = SPHParams.from_scene(scene)
        self.nx, self.ny = scene.shape
        self.dx, self.h = scene.dx, scene.h
        self.div = torch.as_tensor(divisors, dtype=torch.float64)
        self.force_max, self.p0 = float(force_max), float(p0)
        self.solid = scene.solid_mask()
        flags = torch.as_tensor(~self.solid, dtype=torch.float64)
        self.flag_feats = self._stencil(flags)  # [nx * ny, 9]
        self.g = torch.tensor(P.gravity, dtype=torch.float64)
        self.xb = torch.as_tensor(make_simulation(scene).xb, dtype=torch.float64)
        self.K = window_size(self.h, self.dx)  # cells per axis of a particle's splat window
        self._a = torch.arange(self.K, dtype=torch.float64)
        if base == GRID_EOS:  # the grid EOS's constants and its static boundary density
            geos = GridEOSPressure(scene)
            self.rho_rest, self.rho_scale = geos.rho_rest, geos.rho_scale
            self.rho_b = torch.as_tensor(geos._boundary(self.xb.numpy()), dtype=torch.float64).reshape(-1)
        elif base is not None:
            raise ValueError(f"base must be None or {GRID_EOS!r}, got {base!r}")

    def _stencil(self, g: torch.Tensor) -> torch.Tensor:
        """[nx * ny, 9] 3x3 neighbourhoods (zero outside), k = 3 (di + 1) + (dj + 1)."""
        gp = torch.nn.functional.pad(g, (1, 1, 1, 1))
        return torch.stack([gp[1 + di:1 + di + self.nx, 1 + dj:1 + dj + self.ny].reshape(-1)
                            for di in (-1, 0, 1) for dj in (-1, 0, 1)], dim=1)

    def _splat_idx(self, x: torch.Tensor):
        """Flat cell index [n, K^2] and kernel weight [n, K^2] of each particle's K x K window
        (`nnsph.grid.transfer.splat_weights`)."""
        s = SUPPORT * self.h / self.dx
        i0 = torch.floor(x[:, 0].detach() / self.dx - 0.5 - s) + 1
        j0 = torch.floor(x[:, 1].detach() / self.dx - 0.5 - s) + 1
        K = self.K
        ci = (i0[:, None] + self._a[None, :])[:, :, None].expand(-1, K, K)
        cj = (j0[:, None] + self._a[None, :])[:, None, :].expand(-1, K, K)
        rx = (ci + 0.5) * self.dx - x[:, 0, None, None]
        ry = (cj + 0.5) * self.dx - x[:, 1, None, None]
        w = W_t(torch.sqrt(rx * rx + ry * ry + 1e-30), self.h)
        inside = (ci >= 0) & (ci < self.nx) & (cj >= 0) & (cj < self.ny)
        w = torch.where(inside, w, torch.zeros_like(w)).reshape(len(x), K * K)
        idx = (ci.clamp(0, self.nx - 1) * self.ny + cj.clamp(0, self.ny - 1)).long().reshape(len(x), K * K)
        return idx, w

    def _splat(self, idx, w, q):
        out = torch.zeros(self.nx * self.ny, dtype=torch.float64)
        return out.index_add(0, idx.reshape(-1), (w * q[:, None]).reshape(-1))

    def _bilinear(self, x: torch.Tensor):
        u = torch.clamp(x[:, 0] / self.dx - 0.5, 0.0, self.nx - 1.0)
        v = torch.clamp(x[:, 1] / self.dx - 0.5, 0.0, self.ny - 1.0)
        i0 = torch.clamp(torch.floor(u.detach()), 0, self.nx - 2)
        j0 = torch.clamp(torch.floor(v.detach()), 0, self.ny - 2)
        fx, fy = u - i0, v - j0
        i0, j0 = i0.long(), j0.long()
        c00 = i0 * self.ny + j0
        idx = torch.stack([c00, c00 + 1, c00 + self.ny, c00 + self.ny + 1], 1)
        wts = torch.stack([(1 - fx) * (1 - fy), (1 - fx) * fy, fx * (1 - fy), fx * fy], 1)
        return idx, wts

    def _bspline(self, x: torch.Tensor):
        """Flat node index [n, 16], cubic B-spline weight w_c(x) [n, 16] and its gradient [n, 16, 2]
        [1 / length] of each particle's 4 x 4 nodes (`nnsph.grid.bspline`; nodes off the grid: 0)."""
        a = torch.arange(4, dtype=torch.float64)

        def axis(u):
            base = torch.floor(u.detach()) - 1.0
            node = base[:, None] + a[None, :]
            d = u[:, None] - node  # signed distance in nodes
            ad = d.abs()
            N = torch.where(ad < 1.0, 0.5 * ad ** 3 - ad ** 2 + 2.0 / 3.0, torch.clamp(2.0 - ad, min=0.0) ** 3 / 6.0)
            dN = torch.where(ad < 1.0, 1.5 * d * ad - 2.0 * d, -0.5 * torch.clamp(2.0 - ad, min=0.0) ** 2 * torch.sign(d))
            return node, N, dN

        ni, Nx, dNx = axis(x[:, 0] / self.dx - 0.5)
        nj, Ny, dNy = axis(x[:, 1] / self.dx - 0.5)
        inside = (((ni >= 0) & (ni < self.nx))[:, :, None] & ((nj >= 0) & (nj < self.ny))[:, None, :]).to(torch.float64)
        w = (Nx[:, :, None] * Ny[:, None, :] * inside).reshape(len(x), 16)
        gx = (dNx[:, :, None] * Ny[:, None, :] * inside).reshape(len(x), 16) / self.dx
        gy = (Nx[:, :, None] * dNy[:, None, :] * inside).reshape(len(x), 16) / self.dx
        idx = (ni.clamp(0, self.nx - 1)[:, :, None] * self.ny + nj.clamp(0, self.ny - 1)[:, None, :]).long()
        return idx.reshape(len(x), 16), w, torch.stack([gx, gy], 2)

    def grid_eos_force(self, x: torch.Tensor):
        """`nnsph.neural.grid_pressure.GridEOSPressure`: (f [n, 2] = -m sum_c phi_c grad w_c(x),
        rho [n] the interpolated grid density in rho0 units) at fluid positions x [n, 2]."""
        P = self.P
        idx, w, gw = self._bspline(x)
        rho = torch.zeros(self.nx * self.ny, dtype=torch.float64).index_add(
            0, idx.reshape(-1), (w * (P.m / self.dx ** 2)).reshape(-1)) + self.rho_b
        p = torch.clamp(P.B * ((rho / self.rho_rest) ** P.gamma - 1.0), min=0.0)
        # clamped denominator: keeps the branch where() discards finite in empty cells (0 / 0)
        phi = torch.where(p > 0, p / (torch.clamp(rho, min=1e-12) * self.rho_scale), torch.zeros_like(p))
        f = -P.m * (phi[idx][:, :, None] * gw).sum(1)
        return f, (rho[idx] * w).sum(1) * self.rho_scale

    def pressure_force(self, x: torch.Tensor):
        """(f [n, 2] pressure force, rho [n] the density the step's viscosity reads) at fluid
        positions x [n, 2]: the network's force and its bilinear grid density, or with base
        "grid_eos" the grid EOS's force plus the network's and the grid EOS's density
        (`GridEOSResidual`)."""
        f, rho = self.network_force(x)
        if self.base == GRID_EOS:
            f_b, rho = self.grid_eos_force(x)
            f = f + f_b
        return f, rho

    def network_force(self, x: torch.Tensor):
        """(f [n, 2] the network's pressure force, rho [n] bilinear grid density) at fluid positions x [n, 2]."""
        P = self.P
        idx, w = self._splat_idx(x)
        rho_grid = self._splat(idx, w, torch.full((len(x),), P.m, dtype=torch.float64))
        bi, bw = self._bilinear(x)
        rho = (rho_grid[bi] * bw).sum(1)
        p = torch.clamp(self.p0 * ((rho / P.rho0) ** P.gamma - 1.0), min=0.0)
        p_grid = self._splat(idx, w, p * self.dx * self.dx)
        pf = self._stencil(p_grid.reshape(self.nx, self.ny))
        X = torch.cat([pf, self.flag_feats], 1) / self.div
        X0 = torch.cat([torch.zeros_like(pf), self.flag_feats], 1) / self.div
        F = (self.net(X) - self.net(X0)) * self.force_max  # [nx * ny, 2]
        f = (F[bi] * bw[:, :, None]).sum(1)
        return f, rho

    def pairs(self, x: torch.Tensor, skin: float = 1.0):
        """Fluid-fluid (i, j, i != j) and fluid-boundary (i, b) index pairs within 2h + skin of x."""
        r = SUPPORT * self.h + skin
        d = torch.cdist(x, x)
        i, j = torch.nonzero((d < r) & ~torch.eye(len(x), dtype=torch.bool), as_tuple=True)
        db = torch.cdist(x, self.xb)
        ib, b = torch.nonzero(db < r, as_tuple=True)
        return i, j, ib, b

    def viscosity(self, x, v, rho, pairs):
        """Artificial viscosity acceleration [n, 2] (`nnsph.sph.forces.viscosity`; no-slip walls:
        boundary particles with the mirrored ghost velocity -v_i)."""
        P = self.P
        i, j, ib, b = pairs
        k = 2.0 * P.alpha * P.h * P.c0

        def term(d, vdx, rho_sum, mass):
            r2 = (d * d).sum(1)
            pi = torch.where((vdx < 0) & (r2 < 4.0 * P.h * P.h), k * vdx / (rho_sum * (r2 + 0.01 * P.h * P.h)),
                             torch.zeros_like(vdx))
            return (mass * pi * dW_over_r_t(torch.sqrt(r2 + 1e-30), P.h))[:, None] * d

        d = x[i] - x[j]
        a = torch.zeros_like(x).index_add(0, i, term(d, ((v[i] - v[j]) * d).sum(1), rho[i] + rho[j], P.m))
        if P.no_slip:
            db = x[ib] - self.xb[b]
            a = a.index_add(0, ib, term(db, 2.0 * (v[ib] * db).sum(1), 2.0 * rho[ib], P.mb))
        return a

    def sph_compression(self, x, pairs):
        """mean_i max(rho^SPH_i / rho0 - 1, 0) over the fluid (`nnsph.eval.metrics.density_error`)."""
        P = self.P
        i, j, ib, b = pairs
        rf = torch.sqrt(((x[i] - x[j]) ** 2).sum(1) + 1e-30)
        rb = torch.sqrt(((x[ib] - self.xb[b]) ** 2).sum(1) + 1e-30)
        rho = torch.full((len(x),), P.m * W_t(torch.zeros(()), P.h).item(), dtype=torch.float64)
        rho = rho.index_add(0, i, P.m * W_t(rf, P.h)).index_add(0, ib, P.mb * W_t(rb, P.h))
        return torch.clamp(rho / P.rho0 - 1.0, min=0.0).mean()

    def collision_mask(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """[n, 2] 0/1 factors that `nnsph.sph.boundary.enforce_collisions` applies to velocity v at x
        (1 where it leaves a component unchanged: v * mask is its result)."""
        v_out = v.copy()
        enforce_collisions(x, v_out, self.P.dt, self.solid, 1.0 / self.dx, np.zeros(len(x), np.int8))
        return (v_out == v).astype(np.float64)

    def block_sums(self, x: torch.Tensor, q: torch.Tensor, B: int) -> torch.Tensor:
        """[nblocks, 2] sums of q [n, 2] over B x B-cell blocks of the domain, by the (detached)
        block each x [n, 2] lies in."""
        nbx, nby = -(-self.nx // B), -(-self.ny // B)
        bi = torch.clamp((x[:, 0].detach() / (B * self.dx)).long(), 0, nbx - 1)
        bj = torch.clamp((x[:, 1].detach() / (B * self.dx)).long(), 0, nby - 1)
        return torch.zeros(nbx * nby, 2, dtype=torch.float64).index_add(0, bi * nby + bj, q)

    def rollout_cost(self, xw: np.ndarray, vw: np.ndarray, lam: float, coarse: int = 0,
                     lam_e: float = 0.0, truncate: int = 0) -> tuple[torch.Tensor, float, float]:
        """Cost of one window (module doc): (C, velocity term, compression term); with `coarse` B > 0
        the velocity term compares momenta summed over B x B-cell blocks (each run's own particles
        in a block) instead of particle by particle, and `lam_e` adds the kinetic-energy excess
        lam_e sum_k max(mean_i |v_k,i|^2 - mean_i |v^ref_k,i|^2, 0) in the velocity term's scale;
        `truncate` T > 0 detaches the state every T steps (truncated back-propagation: the cost still
        covers the whole window, the gradient of each term reaches back at most T steps)."""
        P = self.P
        x = torch.as_tensor(xw[0])
        v = torch.as_tensor(vw[0])
        pairs = self.pairs(x)
        gv = torch.as_tensor(P.gravity, dtype=torch.float64)
        K = len(xw) - 1
        n = len(x)
        # scale: squared velocity change of the reference not explained by gravity alone, plus
        # gravity's own k dt g as a floor (a zero-pressure model scores about 1/2 in a pool)
        ref_x, ref_v = torch.as_tensor(xw), torch.as_tensor(vw)
        free = ref_v[0][None] + gv * P.dt * torch.arange(K + 1, dtype=torch.float64)[:, None, None]
        gk2 = (float(np.hypot(*P.gravity)) * P.dt * torch.arange(1, K + 1, dtype=torch.float64)) ** 2
        if coarse:  # nb2[k] = sum_b n_b^2 / n of the reference's particles at step k (coherent block motion)
            ones = torch.ones(n, 2, dtype=torch.float64)
            nb2 = [0.0] + [float((self.block_sums(ref_x[k], ones, coarse)[:, 0] ** 2).sum()) / n for k in range(1, K + 1)]
            scale = sum(float((self.block_sums(ref_x[k], ref_v[k] - free[k], coarse) ** 2).sum()) / n
                        + float(gk2[k - 1]) * nb2[k] for k in range(1, K + 1))
        else:
            scale = float((((ref_v[1:] - free[1:]) ** 2).sum(2).mean(1) + gk2).sum())
        cv, cc, ce = 0.0, 0.0, 0.0
        for k in range(1, K + 1):
            if truncate and k > 1 and (k - 1) % truncate == 0:
                x, v = x.detach(), v.detach()
            f, rho = self.pressure_force(x)
            v = v + P.dt * (f / P.m + self.viscosity(x, v, rho.detach(), pairs) + self.g)
            v = v * torch.as_tensor(self.collision_mask(x.detach().numpy(), v.detach().numpy()))
            x = x + P.dt * v
            if not bool(torch.isfinite(x.detach()).all()):  # blown up: the caller skips a non-finite cost
                nan = float("nan")
                return torch.tensor(nan, dtype=torch.float64), nan, nan
            if coarse:
                d = self.block_sums(x, v, coarse) - self.block_sums(ref_x[k], ref_v[k], coarse)
                cv = cv + (d * d).sum() / n
            else:
                cv = cv + ((v - ref_v[k]) ** 2).sum(1).mean()
            if lam_e:  # in the velocity term's units: x nb2[k] when coarse
                ce = ce + (nb2[k] if coarse else 1.0) * torch.clamp((v * v).sum(1).mean() - float((ref_v[k] ** 2).sum(1).mean()), min=0.0)
            if lam:
                cc = cc + self.sph_compression(x, pairs) / E_S
        cv, cc = (cv + lam_e * ce) / scale, cc / K
        c = cv + lam * cc
        return c, float(cv.detach()), float(cc.detach()) if lam else 0.0


def agreement(scene, model_path, x: np.ndarray, base: str | None = None) -> float:
    """Max |f_torch - f_package| / max |f_package| of the pressure force at state x [n, 2]
    (with `base` "grid_eos": the grid EOS plus the network, `GridEOSResidual`)."""
    lm = load_model(model_path)
    ref = GridEOSResidual(scene, lm) if base == GRID_EOS else NeuralPressure(scene, lm)
    sim = make_simulation(scene, ref, x0=x, v0=np.zeros_like(x))
    sim.prepare()
    f_pkg = sim.unsorted(sim.f_p, np.empty_like(sim.f_p))
    st = TorchModelStep(scene, double_net(lm), lm.input_divisors.numpy(), lm.force_max, lm.meta["feature_spec"]["p0"],
                        base)
    with torch.no_grad():
        f_t, _ = st.pressure_force(torch.as_tensor(x))
    return float(np.abs(f_t.numpy() - f_pkg).max() / max(np.abs(f_pkg).max(), 1e-30))


# ----------------------------------------------------------------------------- training
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=12, help="training scenes (seeds 0..N-1); validation: N // 3")
    ap.add_argument("--seconds", type=float, default=3.0, help="WCSPH seconds per scene")
    ap.add_argument("--k", type=int, default=20, help="steps per window (1 = one-step cost, the control)")
    ap.add_argument("--every", type=int, default=100, help="a window starts every EVERY steps of the WCSPH runs")
    ap.add_argument("--lam", type=float, default=1.0, help="weight of the compression term")
    ap.add_argument("--onpolicy", type=int, default=0,
                    help="each epoch, start half the windows after 0..N steps of the current model (DAgger-style)")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--batch", type=int, default=4, help="windows per optimiser step")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--clip", type=float, default=10.0, help="gradient-norm clip (a guard against blow-ups)")
    ap.add_argument("--coarse", type=int, default=0,
                    help="velocity term on momenta summed over B x B-cell blocks (0: particle by particle)")
    ap.add_argument("--lam-e", type=float, default=0.0, help="weight of the kinetic-energy-excess term")
    ap.add_argument("--truncate", type=int, default=0,
                    help="back-propagate at most T steps (detach the state every T steps; 0: the whole window)")
    ap.add_argument("--init", default="bundled", help="bundled, scratch, or a model folder to start from")
    ap.add_argument("--base", default="none", choices=["none", GRID_EOS],
                    help="grid_eos: train the network as a force on top of the grid EOS (GridEOSResidual)")
    ap.add_argument("--zero-last", action="store_true",
                    help="start with the network's last layer zero (with --base grid_eos: start at the grid EOS)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="out/rollout_trial")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    out = Path(a.out)
    lm = load_model(bundled_model_path())
    net = double_net(lm if a.init in ("bundled", "scratch") else load_model(a.init))
    if a.init == "scratch":
        net = MLP(net.sizes[0], net.sizes[1:-1], net.sizes[-1]).double()
    if a.zero_last:
        with torch.no_grad():
            net.linears[-1].weight.zero_()
            net.linears[-1].bias.zero_()
    base = None if a.base == "none" else a.base
    meta0 = {k: v for k, v in lm.meta.items() if k not in ("architecture", "training", "base")}
    if base:
        meta0["base"] = base
    div, fmax, p0 = lm.input_divisors.numpy(), lm.force_max, lm.meta["feature_spec"]["p0"]

    t0 = time.perf_counter()
    data = {"train": [], "val": []}
    seeds = {"train": range(a.scenes), "val": range(1000, 1000 + max(a.scenes // 3, 1))}
    for part, ss in seeds.items():
        for s in ss:
            sc = training_scene(s)
            assert sc.name not in JUDGED
            st = TorchModelStep(sc, net, div, fmax, p0, base)
            data[part] += [(st, xw, vw) for xw, vw in wcsph_windows(sc, a.seconds, a.k, a.every)]
    n_tr, n_va = len(data["train"]), len(data["val"])
    st0, xw0, _ = data["train"][len(data["train"]) // 2]
    agree = agreement(st0.scene, bundled_model_path(), xw0[0], base)
    print(f"data: {n_tr} training / {n_va} validation windows of {a.k} steps ({time.perf_counter() - t0:.0f} s); "
          f"torch step vs the package: max rel. force difference {agree:.2e}", flush=True)

    wcsph_rows = {part: list(rows) for part, rows in data.items()}  # the WCSPH-state windows

    def refresh(part: str, seed: int) -> None:
        """--onpolicy: move half of `part`'s windows onto the current model's path (`onpolicy_window`)."""
        if not a.onpolicy:
            return
        cur = out / "current"
        save_model(cur, float_net(net), meta0)
        model = load_model(cur)
        r = np.random.default_rng(seed)
        rows, moved, failed = [], 0, 0
        for st, xw, vw in wcsph_rows[part]:
            L = int(r.integers(1, a.onpolicy + 1)) if r.random() < 0.5 else 0
            w = onpolicy_window(st.scene, model, xw[0], vw[0], L, a.k) if L else None
            moved += w is not None
            failed += bool(L) and w is None
            rows.append((st, *(w if w is not None else (xw, vw))))
        data[part] = rows
        print(f"  {part}: {moved} windows start on the model's path, {failed} runs stopped on a check", flush=True)

    def evaluate_val() -> tuple[float, float, float]:
        refresh("val", 12345)  # the same draws every epoch
        tot = np.zeros(3)
        with torch.no_grad():
            for st, xw, vw in data["val"]:
                c, cv, cc = st.rollout_cost(xw, vw, a.lam, a.coarse, a.lam_e)
                tot += (float(c), cv, cc)  # a blown-up window makes the epoch's cost NaN: never the best
        return tuple(tot / n_va)

    def save(best, hist) -> None:
        meta = dict(meta0)
        meta["training"] = {"kind": "rollout", "truncate": a.truncate, "base": a.base, "zero_last": a.zero_last, "k": a.k, "lam": a.lam, "coarse": a.coarse, "lam_e": a.lam_e, "onpolicy": a.onpolicy, "epochs": len(hist) - 1, "best_epoch": best[2],
                            "init": a.init, "scenes": a.scenes, "seconds": a.seconds, "every": a.every, "lr": a.lr,
                            "batch": a.batch, "windows_train": n_tr, "windows_val": n_va,
                            "command": "python validation/rollout_trial.py " + " ".join(
                                f"--{k.replace('_', '-')} {v}" for k, v in vars(a).items())}
        save_model(out / "model", float_net(net, best[1]), meta)
        write_json(out / "history.json", {"args": vars(a), "agreement": agree, "history": hist})

    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    rng = np.random.default_rng(a.seed)
    hist = [{"epoch": 0, **dict(zip(("val_cost", "val_velocity", "val_compression"), evaluate_val()))}]
    print(f"epoch 0: validation cost {hist[0]['val_cost']:.4g} (velocity {hist[0]['val_velocity']:.4g}, "
          f"compression {hist[0]['val_compression']:.4g})", flush=True)
    best = (hist[0]["val_cost"], {k: v.clone() for k, v in net.state_dict().items()}, 0)
    for ep in range(1, a.epochs + 1):
        t1 = time.perf_counter()
        refresh("train", ep)
        order = rng.permutation(n_tr)
        tc, skipped = [], 0
        for b0 in range(0, n_tr, a.batch):
            opt.zero_grad()
            loss = 0.0
            for w in order[b0:b0 + a.batch]:
                st, xw, vw = data["train"][w]
                c, _, _ = st.rollout_cost(xw, vw, a.lam, a.coarse, a.lam_e, a.truncate)
                loss = loss + c / a.batch
            if not torch.isfinite(loss):
                skipped += 1
                continue
            loss.backward()
            if not all(bool(torch.isfinite(q.grad).all()) for q in net.parameters()):
                opt.zero_grad()  # a non-finite gradient would poison the weights: skip the step
                skipped += 1
                continue
            torch.nn.utils.clip_grad_norm_(net.parameters(), a.clip)
            opt.step()
            tc.append(float(loss.detach()))
            done = min(b0 + a.batch, n_tr)
            if done % (25 * a.batch) == 0:
                el = time.perf_counter() - t1
                print(f"  epoch {ep}: {done}/{n_tr} windows, {done / el:.2f}/s, ETA {(n_tr - done) * el / done:.0f} s, "
                      f"cost {np.mean(tc[-25:]):.4g}", flush=True)
        vc = evaluate_val()
        hist.append({"epoch": ep, "train_cost": float(np.mean(tc)) if tc else float("nan"), "val_cost": vc[0],
                     "val_velocity": vc[1], "val_compression": vc[2], "skipped_steps": skipped,
                     "seconds": time.perf_counter() - t1})
        print(f"epoch {ep}: train {hist[-1]['train_cost']:.4g}  validation {vc[0]:.4g} (velocity {vc[1]:.4g}, "
              f"compression {vc[2]:.4g})  {skipped} non-finite steps skipped  {hist[-1]['seconds']:.0f} s", flush=True)
        if vc[0] < best[0]:
            best = (vc[0], {k: v.clone() for k, v in net.state_dict().items()}, ep)
        save(best, hist)  # after every epoch: an interrupted run keeps its best model so far
    print(f"saved {out / 'model' / 'model.pt'} (epoch {best[2]}, validation cost {best[0]:.4g}); "
          f"{time.perf_counter() - t0:.0f} s in all")


if __name__ == "__main__":
    main()
