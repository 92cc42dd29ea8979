"""Field views: a run's particles drawn over the grid quantity the neural model sees (thesis 5.5.1).

The thesis debugged its model with the grids drawn under the particles. For frame k of a
trajectory this module recomputes one field on the scene's grid from the frame's fluid
positions and draws it as an image, solids dark grey, particles as small dots on top:

- ``density``: the density grid rho_c = sum_j m W(|x_c - x_j|) (thesis 4.1.1), over rho0;
- ``pseudo_pressure``: the clamped equation of state splatted back (4.1.2), with the model's
  stiffness p0 when a model is given, else the scene's Tait B;
- ``flags``: the flag grid (1 fluid or air, 0 obstacle; 4.1.3);
- ``force``: the model's input pseudo pressure as the image and its predicted cell forces
  (4.1.4) as arrows, on one arrow scale for all frames shown (a high percentile of the
  forces is `ARROW_CELLS` cells long); grids finer than `ARROWS_PER_AXIS` cells show the
  arrows of every 2nd (3rd, ...) cell.

Strips (frames 0, every, 2 every, ...) and videos, with Matplotlib's Agg backend.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.figure import Figure

from nnsph.grid.features import GridWorkspace, flag_grid
from nnsph.io.atomic import atomic_path, save_figure
from nnsph.io.trajectory import Trajectory
from nnsph.pressure.base import Forces, PressureModel
from nnsph.pressure.mlp import GridModel
from nnsph.render import DPI, SOLID_COLOR, STRIP_PANEL_IN, VIDEO_PANEL_IN, domain_extent, particle_spacing, write_gif, \
    write_mp4
from nnsph.run import set_threads
from nnsph.scene.config import Scene, scene_from_dict
from nnsph.sph.params import SPHParams

FIELDS = ("density", "pseudo_pressure", "flags", "force")
LABELS = {"density": "density grid / rho0", "pseudo_pressure": "pseudo pressure grid",
          "flags": "flags (1 fluid or air, 0 obstacle)", "force": "model input: pseudo pressure grid"}
CMAPS = {"density": "viridis", "pseudo_pressure": "magma", "flags": "Greys_r", "force": "magma"}
DOTS = {"density": "white", "pseudo_pressure": "#8fd3ff", "flags": "#1f77b4", "force": "#8fd3ff"}
ARROWS = "#39ff14"
ARROW_PERCENTILE = 95.0  # arrow scale: this percentile of the nonzero cell forces is ARROW_CELLS long
ARROW_CELLS = 2.5
ARROWS_PER_AXIS = 32  # at most; on finer grids every 2nd (3rd, ...) cell gets an arrow


class FieldError(ValueError):
    """A field view cannot be drawn (unknown field, no frames, a model without cell forces, a
    frame whose positions or cell forces are not finite)."""


class FieldSource:
    """The grid field (nx, ny) and, for ``force``, the cell forces (nx, ny, 2) of each frame.

    model: a built `PressureModel` (`nnsph.pressure.factory.pressure_model`); ``force`` needs a
    grid model (a per-cell MLP or a U-Net), which computes its cell forces on its own grid.
    """

    def __init__(self, traj: Trajectory, field: str, model: PressureModel | None = None):
        if field not in FIELDS:
            raise FieldError(f"--fields must be one of {' | '.join(FIELDS)}, got {field!r}")
        if traj.n_frames == 0:
            raise FieldError("the trajectory has no frames to draw")
        if field == "force" and not isinstance(model, GridModel):
            raise FieldError(f"--fields force needs a grid model (a model folder, or 'thesis'); "
                             f"{getattr(model, 'name', None)!r} has no cell forces")
        self.traj, self.field, self.model = traj, field, model
        self.scene: Scene = scene_from_dict(tomllib.loads(traj.scene), source="the trajectory's scene")
        self.P = SPHParams.from_scene(self.scene)
        self.solid = self.scene.solid_mask()
        self.ws = GridWorkspace(self.scene.shape, self.scene.dx, self.scene.h)
        self.p0 = model.p0 if isinstance(model, GridModel) else self.P.B
        self._model_frame = -1  # the frame whose grids the model holds
        set_threads(None, int(traj.fluid.sum()))  # as a run of this size: one thread for small scenes

    def fluid(self, k: int) -> np.ndarray:
        return np.ascontiguousarray(self.traj.positions[k, self.traj.fluid])

    def _not_finite(self, k: int, what: str) -> FieldError:
        """The error of frame k, whose `what` holds NaN or inf: nothing true can be drawn from it
        (NaN cell forces would leave no arrows under a legend of a made-up scale)."""
        status = self.traj.attrs.get("status", "unknown")
        bad = next((j for j in range(self.traj.n_frames) if not np.isfinite(self.fluid(j)).all()), None)
        hint = f"; frames 0-{bad - 1} are finite" if bad else ""
        return FieldError(f"the run of scene {self.scene.name!r} (status {status!r}): frame {k} "
                          f"(t = {self.traj.times[k]:.4g} s): {what} not finite (NaN or inf), nothing to draw{hint}")

    def grid(self, k: int) -> np.ndarray:
        """The field of frame k, (nx, ny), a fresh array."""
        P, x = self.P, self.fluid(k)
        if self.field == "density":
            return self.ws.density(x, P.m) / P.rho0
        if self.field == "pseudo_pressure":
            return self.ws.pseudo_pressure_grid(x, P.m, P.rho0, self.p0, P.gamma).copy()
        if self.field == "flags":
            return flag_grid(self.solid).astype(np.float64)
        self._run_model(k)
        return self.model.ws.p_grid.copy()

    def forces(self, k: int) -> np.ndarray:
        """The model's cell forces of frame k (nx, ny, 2) [force], a fresh array; `FieldError`
        when they are not finite."""
        self._run_model(k)
        f = self.model.ws.f_grid.copy()
        if not np.isfinite(f).all():
            raise self._not_finite(k, f"the cell forces of model {self.model.name!r} are")
        return f

    def _run_model(self, k: int) -> None:
        if k != self._model_frame:
            x = self.fluid(k)
            if not np.isfinite(x).all():  # the model would splat NaN positions into its grids
                raise self._not_finite(k, "the recorded fluid positions are")
            self.model(x, np.zeros_like(x), self.P, Forces.empty(x.shape[0]))
            self._model_frame = k


def _norm(src: FieldSource, frames) -> Normalize:
    if src.field == "flags":
        return Normalize(0.0, 1.0)
    values = np.concatenate([src.grid(k).ravel() for k in frames])
    hi = float(np.percentile(values[np.isfinite(values)], 99.5)) if values.size else 1.0
    return Normalize(0.0, hi if hi > 0 else 1.0)


class _FieldPanel:
    """One axes: the field image, the solids, the fluid particles and (force) the arrows."""

    def __init__(self, ax, src: FieldSource, norm: Normalize, arrow_scale: float | None):
        self.src = src
        x0, x1, y0, y1 = extent = domain_extent(src.traj)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        nx, ny = src.scene.shape
        self.image = ax.imshow(np.zeros((ny, nx)), origin="lower", extent=extent, interpolation="nearest",
                               cmap=CMAPS[src.field], norm=norm)
        if src.field != "flags":
            ax.imshow(src.solid.T, origin="lower", extent=extent, interpolation="nearest",
                      cmap=ListedColormap([(0, 0, 0, 0), SOLID_COLOR]), vmin=0, vmax=1)
        pos, fig = ax.get_position(), ax.figure
        pts_per_unit = 72 * min(pos.width * fig.get_figwidth() / (x1 - x0), pos.height * fig.get_figheight() / (y1 - y0))
        size = (0.35 * particle_spacing(src.traj) * pts_per_unit) ** 2
        self.dots = ax.scatter(*src.fluid(0).T, s=size, c=DOTS[src.field], linewidths=0, alpha=0.8)
        self.arrows = None
        if arrow_scale is not None:
            dx = src.scene.dx
            self.stride = max(1, -(-max(nx, ny) // ARROWS_PER_AXIS))
            ci, cj = np.arange(0, nx, self.stride), np.arange(0, ny, self.stride)
            cx, cy = np.meshgrid((ci + 0.5) * dx, (cj + 0.5) * dx, indexing="ij")
            zero = np.zeros(cx.size)
            # a cell force of arrow_scale is ARROW_CELLS cells long
            self.arrows = ax.quiver(cx.ravel(), cy.ravel(), zero, zero, color=ARROWS, angles="xy", scale_units="xy",
                                    scale=arrow_scale / (ARROW_CELLS * dx), width=0.006, minlength=0.0)
        self.text = ax.text(0.03, 0.97, "", transform=ax.transAxes, va="top", ha="left", fontsize=7,
                            bbox={"facecolor": "white", "alpha": 0.7, "linewidth": 0, "pad": 1.5})

    def show(self, k: int) -> None:
        self.image.set_data(self.src.grid(k).T)
        self.dots.set_offsets(self.src.fluid(k))
        if self.arrows is not None:
            f = self.src.forces(k)[:: self.stride, :: self.stride].reshape(-1, 2)
            empty = (f == 0.0).all(axis=1)  # cells without a force get no arrow
            self.arrows.set_UVC(np.ma.masked_array(f[:, 0], empty), np.ma.masked_array(f[:, 1], empty))
        self.text.set_text(f"frame {k}\nt = {self.src.traj.times[k]:.2f} s")


def _arrow_scale(src: FieldSource, frames) -> float | None:
    """The cell force drawn one cell long: a high percentile of the nonzero forces shown (the
    largest ones, at walls and impacts, would shrink every other arrow to nothing)."""
    if src.field != "force":
        return None
    mags = np.concatenate([np.sqrt((src.forces(k) ** 2).sum(-1)).ravel() for k in frames])
    mags = mags[mags > 0]
    return float(np.percentile(mags, ARROW_PERCENTILE)) if mags.size else 1.0


def render_field_strip(src: FieldSource, path_png, every: int = 40, max_panels: int = 8) -> Path:
    """PNG with panels of frames 0, every, 2 every, ... (at most max_panels) and a colour bar."""
    if every < 1:
        raise FieldError(f"every must be >= 1, got {every}")
    frames = list(range(0, src.traj.n_frames, every))[:max_panels]
    norm, scale = _norm(src, frames), _arrow_scale(src, frames)
    gap, bar = 0.06, 0.9
    width = len(frames) * (STRIP_PANEL_IN + gap) + gap + bar
    height = STRIP_PANEL_IN + 2 * gap + 0.3
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    for c, k in enumerate(frames):
        ax = fig.add_axes(((gap + c * (STRIP_PANEL_IN + gap)) / width, gap / height, STRIP_PANEL_IN / width,
                           STRIP_PANEL_IN / height))
        _FieldPanel(ax, src, norm, scale).show(k)
    cax = fig.add_axes(((width - bar + 0.1) / width, 0.1, 0.12 / width, 0.7))
    fig.colorbar(fig.axes[0].images[0], cax=cax).set_label(LABELS[src.field], fontsize=7)
    cax.tick_params(labelsize=6)
    title = f"{src.scene.name}: {src.field}" + (f" (arrows: {src.model.name} cell forces, {ARROW_CELLS:g} cells "
                                                 f"long for |f| = {scale:.3g})" if scale else "")
    fig.text(0.5, 1 - 0.15 / height, title, ha="center", va="center", fontsize=8)
    return save_figure(fig, Path(path_png), dpi=DPI, format="png")


def render_field_video(src: FieldSource, path, fps: float = 30) -> Path:
    """MP4 or GIF of every frame with the field under the particles; returns the path."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise FieldError(f"{path}: video must be .mp4 or .gif")
    sample = np.unique(np.linspace(0, src.traj.n_frames - 1, min(src.traj.n_frames, 30)).astype(int))
    fig = Figure(figsize=(VIDEO_PANEL_IN, VIDEO_PANEL_IN), dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    panel = _FieldPanel(fig.add_axes((0.005, 0.005, 0.99, 0.99)), src, _norm(src, sample), _arrow_scale(src, sample))
    size = canvas.get_width_height()

    def frames():
        for k in range(src.traj.n_frames):
            panel.show(k)
            canvas.draw()
            yield np.asarray(canvas.buffer_rgba())

    with atomic_path(path) as tmp:
        if suffix == ".mp4":
            write_mp4(tmp, frames(), size, fps)
        else:
            write_gif(tmp, frames(), fps)
    return path
