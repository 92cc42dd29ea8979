"""The per-cell neural pressure force (thesis 4.4, 4.4.1): grids -> 18 features -> MLP -> forces.

A `PressureModel` plugged into the shared step (`nnsph.simulation`), which also does the
collision enforcement of 4.4.1 and the viscosity: the grid viscosity of thesis 8.1
(`nnsph.grid.viscosity`, no neighbour search) or, with ``physics.model_viscosity = "sph"``,
WCSPH's artificial viscosity from the density filled in here.

Per step, for the fluid in the simulation's (sorted) order, without neighbour lists:

1. density grid (splat of the particle mass) -> density at the particles by bilinear
   interpolation (`rho_out`) -> pseudo pressure p_j = max(0, p0 ((rho_j / rho0)^gamma - 1))
   (`p_out`) -> pseudo-pressure grid (splat of p_j dx^2) (4.1.1, 4.1.2);
2. the 18 features of every *active* cell, one whose nine pressures are not all zero (4.1,
   4.3.1; `active_cells_separable`, a faster twin of `nnsph.grid.features.active_cells`),
   that is also one of the four bilinear nodes of some particle (`mark_read_cells`): the
   interpolation of step 4 reads no other cell, so skipping them is exact too (about a third
   of the active cells of the thesis dam break lie in the ring the 3x3 dilation adds);
3. network output minus the output for the same cell with its nine pressures set to zero
   (bias removal, 4.4.1). The second term depends only on the static flag grid, so it is
   computed once per scene for every cell. An inactive cell's features equal its zero-pressure
   features, so its force is exactly zero and skipping it is exact;
4. de-normalisation (x force_max) and bilinear interpolation of the cell forces to the
   particles (4.4).

Units of step 4 (the convention the oracle test pins down): the training targets are cell
forces F_c = sum_j w_c(x_j) f_j, the per-particle pressure forces f_j [mass length / s^2]
splatted with the reverse bilinear (area) weights w_c (4.1.4); the force on particle i is
f_i = sum_c w_c(x_i) F_c, the plain bilinear interpolation of the cell forces, with no
rescaling. A cell holds about one particle at rest density, so F_c is about one particle's
force there; `OraclePressure` (targets in place of predictions) shows what this round trip
alone does to the WCSPH forces.

The pseudo pressure uses the model's p0 (the stiffness its features were generated with,
normally the Tait B of the training scenes); a scene whose B differs gets a note in `notes`.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from nnsph.grid.features import FEATURE_ORDER, GridWorkspace, cell_features_at, flag_grid, pseudo_pressure_splat
from nnsph.grid.transfer import _bilinear, grid_to_particles, splat_weighted, splat_weights
from nnsph.models.mlp_fused import FusedMLP, _forward, make_forward
from nnsph.models.modelfile import LoadedModel, ModelSpecError, check_spec
from nnsph.pressure.base import PressureModel
from nnsph.scene.config import Scene
from nnsph.sph.kernel import SUPPORT
from nnsph.sph.params import SPHParams
from nnsph.util.timers import OFF, Timers

_QUANTITY_ALIASES = {"p": "pressure", "pressure": "pressure", "flag": "flag"}


def _parse_feature(name: str) -> tuple[str, int, int]:
    """"p[-1,+0]" or "pressure[-1,0]" -> ("pressure", -1, 0)."""
    quantity, _, rest = name.partition("[")
    di, dj = rest.rstrip("]").split(",")
    return _QUANTITY_ALIASES.get(quantity, quantity), int(di), int(dj)


def stiffness_notes(spec: dict, P: SPHParams) -> list[str]:
    """Notes on a model's pseudo-pressure stiffness p0 vs the scene's Tait B, and on its pressure source."""
    notes = []
    p0 = float(spec["p0"])
    if not np.isclose(p0, P.B, rtol=1e-6):
        notes.append(f"pseudo pressure uses the model's p0 = {p0:.6g}; this scene's Tait B is {P.B:.6g}")
    if spec.get("pressure_source", "pseudo") != "pseudo":
        notes.append(f"model trained on {spec['pressure_source']} pressures; predicting from pseudo pressures "
                     "(thesis 5.3)")
    return notes


class GridModel(PressureModel):
    """What the grid-based neural pressure models share: the loaded model, the scene's SPH
    constants and the model's pseudo-pressure stiffness p0 (thesis 4.1.2)."""

    name = "neural"

    def _setup(self, scene: Scene, P: SPHParams, model: LoadedModel, notes: list[str]) -> None:
        PressureModel.__init__(self, str(model.path), notes)
        self.model = model
        self.m, self.rho0, self.gamma = P.m, P.rho0, P.gamma
        self.p0 = float(model.meta["feature_spec"]["p0"])
        self.dx = scene.dx
        self.force_max = float(model.force_max)
        self.n_active = 0  # active cells in the last call

    def pseudo_pressure_grid(self, x, timers, rho_out, p_out) -> np.ndarray:
        """Step 1 of the neural pressure force (thesis 4.1.1, 4.1.2), timed as in Table 6.1: the
        density grid, density and pseudo pressure at the particles x [n, 2] (rho_out, p_out), and
        the pseudo-pressure grid (returned, a view of the workspace's); needs `self.ws`."""
        with timers.section("density_grid"):
            self.ws.density(x, self.m)
        with timers.section("pseudo_pressure_grid"):
            return self.ws.pressure_from_density(x, self.rho0, self.p0, self.gamma, rho_out, p_out)


def check_model_for_scene(meta: dict, scene: Scene, P: SPHParams) -> list[str]:
    """Raise `ModelSpecError` unless the model's feature spec fits `scene`; returns notes.

    Must match: cell size, kernel and support, rest density, gamma, and the feature layout
    (3x3 pressures then 3x3 flags, x offset first; "p[..]" and "pressure[..]" names are the same).
    p0 is taken from the model; a different scene stiffness B is only noted. A model trained on
    actual pressures (thesis 5.3) still predicts from pseudo pressures, also noted.
    """
    check_spec(meta, {"cell_size": scene.dx, "kernel": "cubic_spline", "support": SUPPORT * scene.h,
                      "rest_density": P.rho0, "gamma": P.gamma})
    spec = meta["feature_spec"]
    order = spec.get("feature_order") or []
    try:
        same = [_parse_feature(n) for n in order] == [_parse_feature(n) for n in FEATURE_ORDER]
    except ValueError:
        same = False
    if not same:
        raise ModelSpecError([("feature_order", order, list(FEATURE_ORDER))])
    notes = stiffness_notes(spec, P)
    return notes


@njit(parallel=True, fastmath=True, cache=True)
def mark_read_cells(x, dx, read):
    """read (nx, ny) uint8 = 1 for the cells whose centre is one of the four bilinear nodes of
    some particle x [n, 2] (the only cells the interpolation of step 4 reads), else 0."""
    nx, ny = read.shape
    read[:] = 0
    for p in prange(x.shape[0]):  # concurrent stores all write the same value 1
        i0, j0, _, _ = _bilinear(x[p, 0], x[p, 1], dx, nx, ny)
        read[i0, j0] = 1
        read[i0, j0 + 1] = 1
        read[i0 + 1, j0] = 1
        read[i0 + 1, j0 + 1] = 1


@njit(parallel=True, fastmath=True, cache=True)
def active_cells_separable(p_grid, row_hit, hit, counts, cells, read):
    """Flat indices (ascending) of the cells with a nonzero pressure in their 3x3 neighbourhood,
    as `nnsph.grid.features.active_cells`, by a separable dilation: 3 reads per cell and pass
    instead of 9 with bounds tests (~8x faster on a 64 x 64 grid); only cells with read[i, j]
    set are kept (all ones: every active cell).

    p_grid (nx, ny); read uint8 (nx, ny); scratch row_hit, hit uint8 (nx, ny), counts int64
    [nx + 1]; cells int64 [>= nx * ny]. Returns the view cells[:m].
    """
    nx, ny = p_grid.shape
    for i in prange(nx):  # any nonzero among (i, j-1..j+1)
        for j in range(ny):
            h = p_grid[i, j] != 0.0
            if j > 0:
                h |= p_grid[i, j - 1] != 0.0
            if j + 1 < ny:
                h |= p_grid[i, j + 1] != 0.0
            row_hit[i, j] = h
    for i in prange(nx):  # ... among rows i-1..i+1, and the count per row
        a0 = max(i - 1, 0)
        a1 = min(i + 1, nx - 1)
        n = 0
        for j in range(ny):
            h = (row_hit[a0, j] | row_hit[i, j] | row_hit[a1, j]) & read[i, j]
            hit[i, j] = h
            n += h
        counts[i + 1] = n
    counts[0] = 0
    for i in range(nx):  # row offsets, so rows compact in parallel
        counts[i + 1] += counts[i]
    for i in prange(nx):
        m = counts[i]
        for j in range(ny):
            if hit[i, j]:
                cells[m] = i * ny + j
                m += 1
    return cells[: counts[nx]]


@njit(parallel=True, cache=True)
def zero_rows(f_flat, cells):
    """f_flat[cells[r]] = 0 for every r: clears the last step's cells instead of the whole grid."""
    for r in prange(cells.shape[0]):
        for k in range(f_flat.shape[1]):
            f_flat[cells[r], k] = 0.0


@njit(parallel=True, fastmath=True, cache=True)
def debias_to_grid(pred, cells, bias, scale, f_flat):
    """f_flat[cells[r]] = (pred[r] - bias[cells[r]]) * scale for the active cells (4.4.1, 4.4).

    pred float32 [m, 2] network outputs of the cells `cells` [m]; bias float32 [nx * ny, 2]
    zero-pressure outputs of every cell; scale = force_max; f_flat [nx * ny, 2]. Other rows
    are left alone (the caller zeroes them).
    """
    for r in prange(cells.shape[0]):
        c = cells[r]
        f_flat[c, 0] = (np.float64(pred[r, 0]) - bias[c, 0]) * scale
        f_flat[c, 1] = (np.float64(pred[r, 1]) - bias[c, 1]) * scale


@njit(cache=True)
def neural_pressure_fused(x, dx, h, m0, rho0, p0, gamma, V0, corner, wts, q, scratch, threads, rho_grid, p_grid, flags,
                          read, row_hit, hit, counts, cells_buf, feats, W, b, sizes, pred, mlp_scratch,
                          bias, scale, written, n_written, f_grid, rho_out, p_out, f_out):
    """Steps 1-4 of the neural pressure force in one call: the same kernels, in the same order,
    as `NeuralPressure`'s per-operation path (so the same result to the bit), without the
    Python dispatch between them (about 10 calls, which dominate at the thesis's 512 particles).

    x [n, 2] fluid positions; corner, wts, q [n] splat buffers (`GridWorkspace`); scratch
    [>= threads, >= nx * ny], threads = numba.get_num_threads(); grids (nx, ny) rho_grid,
    p_grid, flags, read, row_hit, hit; counts [nx + 1], cells_buf [nx * ny]; feats, pred
    [nx * ny, 18 / 2] float32; W, b, sizes, mlp_scratch of `FusedMLP`; bias [nx * ny, 2] zero-pressure outputs, scale = force_max;
    written [nx * ny]: flat cells holding a force in f_grid (nx, ny, 2), the first n_written
    valid (cleared here, then replaced by this call's cells). Outputs rho_out, p_out [n],
    f_out [n, 2]. Returns the number of cells evaluated.
    """
    nx, ny = rho_grid.shape
    scr = scratch[:threads]
    q[:] = m0
    splat_weights(x, dx, h, nx, ny, corner, wts)  # 1. density grid, pseudo pressure, its grid
    splat_weighted(corner, wts, q, rho_grid, scr)
    pseudo_pressure_splat(rho_grid, dx, x, corner, wts, rho0, p0, gamma, V0, rho_out, p_out, p_grid, scr)
    mark_read_cells(x, dx, read)  # 2. the active cells the interpolation reads, their features
    cells = active_cells_separable(p_grid, row_hit, hit, counts, cells_buf, read)
    m = cells.shape[0]
    cell_features_at(p_grid, flags, cells, feats[:m])
    _forward(feats[:m], W, b, sizes, pred[:m], mlp_scratch)  # 3. network, bias removal
    f_flat = f_grid.reshape((nx * ny, 2))
    zero_rows(f_flat, written[:n_written])
    debias_to_grid(pred[:m], cells, bias, scale, f_flat)
    written[:m] = cells
    grid_to_particles(f_grid, dx, x, f_out)  # 4. interpolation to the particles
    return m


class NeuralPressure(GridModel):
    """Neural `PressureModel` (thesis 4.4): grids -> features -> network -> particle forces.

    backend: "numba" (fused MLP, default) or "torch" (see `nnsph.models.mlp_fused`); method: grid
    splat method of `GridWorkspace`. All buffers are sized once for the grid (nx * ny rows);
    per-particle buffers on the first call. Timer sections: density_grid, pseudo_pressure_grid,
    feature_vector, prediction (network + bias removal), interpolation. When none of them is
    timed (normal runs) and the backend is numba with the scatter splat, the step runs as one
    compiled call (`neural_pressure_fused`), with the same result.
    """

    SECTIONS = ("density_grid", "pseudo_pressure_grid", "feature_vector", "prediction", "interpolation")

    def __init__(self, scene: Scene, P: SPHParams, model: LoadedModel, backend: str = "numba",
                 method: str = "scatter"):
        sizes = model.net.sizes
        if (sizes[0], sizes[-1]) != (len(FEATURE_ORDER), 2):
            raise ModelSpecError([("architecture", list(sizes), f"{len(FEATURE_ORDER)} inputs, 2 outputs")])
        self._setup(scene, P, model, check_model_for_scene(model.meta, scene, P))
        nx, ny = scene.shape
        self.ws = GridWorkspace(scene.shape, scene.dx, scene.h, method)
        self.flags = flag_grid(scene.solid_mask())
        self.mlp = make_forward(model.net, model.input_divisors.numpy(), backend, nx * ny)
        self.fusable = isinstance(self.mlp, FusedMLP) and method == "scatter"
        self.pred = np.zeros((nx * ny, 2), dtype=np.float32)
        self._row_hit = np.zeros((nx, ny), dtype=np.uint8)
        self._hit = np.zeros((nx, ny), dtype=np.uint8)
        self._counts = np.zeros(nx + 1, dtype=np.int64)
        self._read = np.zeros((nx, ny), dtype=np.uint8)  # cells the step's interpolation reads
        self._all = np.ones((nx, ny), dtype=np.uint8)
        self.bias = self._zero_pressure_outputs()
        self._written = np.zeros(nx * ny, dtype=np.int64)  # cells holding a force in ws.f_grid
        self._n_written = 0
        self.ws.f_grid.fill(0.0)

    BIAS_BLOCK = 1 << 16  # cells per block of the zero-pressure pass: the feature rows it touches

    def _zero_pressure_outputs(self) -> np.ndarray:
        """Network outputs float32 [nx * ny, 2] of every cell with all nine pressures zero (4.4.1),
        in blocks of cells, so that a large grid touches only a block's rows of the feature buffer."""
        m = self.ws.nx * self.ws.ny
        zero = np.zeros_like(self.ws.p_grid)
        bias = np.empty((m, 2), dtype=np.float32)
        for start in range(0, m, self.BIAS_BLOCK):
            cells = np.arange(start, min(start + self.BIAS_BLOCK, m), dtype=np.int64)
            self.mlp.forward(self.ws.cell_features(zero, self.flags, cells), bias[start:start + len(cells)])
        return bias

    def cell_forces(self, p_grid: np.ndarray, timers: Timers = OFF, read: np.ndarray | None = None) -> np.ndarray:
        """Bias-free predicted cell forces (nx, ny, 2) [force] for a pressure grid (nx, ny); a view
        of the workspace's force grid, overwritten by the next call. read: uint8 (nx, ny) mask of
        the cells wanted (default all); the others get zero."""
        ws = self.ws
        with timers.section("feature_vector"):
            cells = active_cells_separable(p_grid, self._row_hit, self._hit, self._counts, ws.cells,
                                           self._all if read is None else read)
            feats = ws.cell_features(p_grid, self.flags, cells)
        with timers.section("prediction"):
            pred = self.mlp.forward(feats, self.pred[: cells.shape[0]])
            f_flat = ws.f_grid.reshape(-1, 2)
            zero_rows(f_flat, self._written[: self._n_written])  # the rest of the grid is zero already
            debias_to_grid(pred, cells, self.bias, self.force_max, f_flat)
            self._written[: cells.shape[0]] = cells
        self._record(int(cells.shape[0]))
        return ws.f_grid

    def _record(self, m: int) -> None:
        """Book-keeping of a call that evaluated (and wrote the forces of) m cells."""
        self._n_written = self.n_active = m
        self.n_active_total += m
        self.calls += 1

    def _fused(self, x, rho_out, p_out, f_out) -> None:
        """The whole step in one call (`neural_pressure_fused`)."""
        ws, mlp = self.ws, self.mlp
        corner, wts, q, scratch = ws.splat_buffers(x.shape[0])
        m = neural_pressure_fused(
            x, ws.dx, ws.h, self.m, self.rho0, self.p0, self.gamma, ws.V0, corner, wts, q,
            scratch, numba.get_num_threads(), ws.rho_grid, ws.p_grid, self.flags, self._read, self._row_hit,
            self._hit, self._counts, ws.cells, ws.features, mlp.W, mlp.b, mlp.sizes, self.pred, mlp.scratch,
            self.bias, self.force_max, self._written, self._n_written, ws.f_grid, rho_out, p_out, f_out)
        self._record(m)

    def __call__(self, x, v, P, out, nbrs=None, timers=OFF):
        if self.fusable and not any(timers.wants(name) for name in self.SECTIONS):
            self._fused(x, out.rho, out.p, out.f)
            return
        p_grid = self.pseudo_pressure_grid(x, timers, out.rho, out.p)
        with timers.section("feature_vector"):
            mark_read_cells(x, self.dx, self._read)
        f_grid = self.cell_forces(p_grid, timers, self._read)
        with timers.section("interpolation"):
            grid_to_particles(f_grid, self.dx, x, out.f)


