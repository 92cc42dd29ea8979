"""Pictures of trajectories: frame strips (thesis Figures 5.3-5.5) and videos.

Fluid particles are dots coloured by pressure on a shared, outlier-robust colour scale; solids
are dark grey (the wall and obstacle cells from the trajectory attrs, else the boundary
particles as squares). Everything is drawn with Matplotlib's Agg backend into figures built
once: videos update the dots of a fixed figure and blit them onto a cached background.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.ticker import ScalarFormatter
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeRemainingColumn
from rich.text import Text

from nnsph.io.atomic import atomic_path, save_figure
from nnsph.io.trajectory import BOUNDARY, Trajectory, no_frames, solid_mask_from_attrs

DPI = 100
STRIP_PANEL_IN = 2.0  # strip panel edge [inch]
VIDEO_PANEL_IN = 4.8  # video panel edge [inch]: 480 px, even as yuv420p needs
GAP_IN = 0.06  # between strip panels
COLORBAR_IN = 0.75  # colour bar and its labels, right of a strip
LABEL_IN = 0.3  # row labels, left of a strip pair
TITLE_IN = 0.3
SOLID_COLOR = "0.25"
PERCENTILES = (2.0, 98.0)  # colour scale limits, robust to pressure spikes
_SCALE_SAMPLE_FRAMES = 60  # frames sampled for the colour scale of a video


# ---------------------------------------------------------------- helpers


def domain_extent(traj: Trajectory) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax): the domain from attrs, else the finite data bounds plus 2 %."""
    if "domain_cells" in traj.attrs and "cell_size" in traj.attrs:
        nx, ny = traj.attrs["domain_cells"]
        dx = float(traj.attrs["cell_size"])
        return 0.0, nx * dx, 0.0, ny * dx
    x = traj.positions[np.isfinite(traj.positions).all(axis=-1)]
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = 0.02 * max(float((hi - lo).max()), 1e-9)
    return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad


def particle_spacing(traj: Trajectory) -> float:
    """Particle spacing [length]: one particle per cell, else sqrt(area / count) of the initial fluid."""
    if "cell_size" in traj.attrs:
        return float(traj.attrs["cell_size"])
    x = traj.positions[0, traj.fluid]
    if len(x) < 2:
        xmin, xmax, _, _ = domain_extent(traj)
        return (xmax - xmin) / 50
    area = np.prod(np.ptp(x, axis=0) + 1e-12)
    return float(np.sqrt(area / len(x)))


def color_quantity(trajs: Sequence[Trajectory]) -> str:
    """"pressure" when every run records fluid pressures, else "speed" (a frame model such as the
    learned grid simulator has no particle pressure: all runs of one figure are then coloured by
    speed, so no panel stands out by its colour alone)."""
    return "pressure" if all(np.any(t.pressures[:, t.fluid] != 0.0) for t in trajs) else "speed"


def _values(traj: Trajectory, k, quantity: str) -> np.ndarray:
    """Fluid pressures [pressure] or speeds [length / s] of frame(s) k."""
    if quantity == "pressure":
        return traj.pressures[k][..., traj.fluid]
    return np.linalg.norm(traj.velocities[k][..., traj.fluid, :], axis=-1)


def _pressure_norm(traj: Trajectory, frames: Sequence[int], quantity: str = "pressure") -> Normalize:
    """Shared colour scale: the PERCENTILES of the fluid pressures (or speeds) in `frames`."""
    p = _values(traj, np.asarray(frames), quantity)
    p = p[np.isfinite(p)]
    lo, hi = np.percentile(p, PERCENTILES) if p.size else (0.0, 1.0)
    return Normalize(float(lo), float(hi) if hi > lo else float(lo) + 1.0)


def _sample_frames(n_frames: int) -> np.ndarray:
    return np.unique(np.linspace(0, n_frames - 1, min(n_frames, _SCALE_SAMPLE_FRAMES)).astype(int))


def _check(traj: Trajectory) -> None:
    if traj.n_frames == 0:
        raise no_frames(traj, "render")


class _Panel:
    """One axes showing one frame of a trajectory at a time."""

    def __init__(self, ax, traj: Trajectory, norm: Normalize, cmap: str, label: str | None = None,
                 fontsize: float = 7, fast: bool = False, quantity: str = "pressure"):
        """`fast` (videos): hexagon dots, which look like discs at video sizes but draw faster,
        and labels without a backing box; quantity: the dots' colour, "pressure" or "speed"."""
        self.traj, self.quantity = traj, quantity
        self.fluid = traj.fluid
        x0, x1, y0, y1 = extent = domain_extent(traj)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        # Marker sizes in points from the axes' size, so dots are about one particle spacing wide.
        pos, fig = ax.get_position(), ax.figure
        pts_per_unit = 72 * min(pos.width * fig.get_figwidth() / (x1 - x0), pos.height * fig.get_figheight() / (y1 - y0))
        diameter = particle_spacing(traj) * pts_per_unit
        if "domain_cells" in traj.attrs:
            solid = solid_mask_from_attrs(traj.attrs)
            ax.imshow(
                solid.T, origin="lower", extent=extent, interpolation="nearest",
                cmap=ListedColormap([(0, 0, 0, 0), SOLID_COLOR]), vmin=0, vmax=1,
            )
        else:
            xb = traj.positions[0, traj.kinds == BOUNDARY]  # boundary particles do not move
            ax.scatter(xb[:, 0], xb[:, 1], s=diameter**2, marker="s", c=SOLID_COLOR, linewidths=0)
        first = traj.positions[0, self.fluid]
        self.dots = ax.scatter(
            first[:, 0], first[:, 1], c=_values(traj, 0, quantity), s=(0.9 * diameter) ** 2,
            marker="h" if fast else "o", cmap=cmap, norm=norm, linewidths=0,
        )
        box = None if fast else {"facecolor": "white", "alpha": 0.7, "linewidth": 0, "pad": 1.5}
        self.text = ax.text(0.03, 0.97, "", transform=ax.transAxes, va="top", ha="left", fontsize=fontsize, bbox=box)
        if label:
            ax.text(0.97, 0.97, label, transform=ax.transAxes, va="top", ha="right", fontsize=fontsize + 1,
                    weight="bold", bbox=box)

    @property
    def artists(self):
        """Artists that change from frame to frame."""
        return self.dots, self.text

    def show(self, k: int) -> None:
        """Show frame k; beyond the run's end (a blow-up) the panel is empty and says so."""
        if k >= self.traj.n_frames:
            self.dots.set_visible(False)
            self.text.set_text(f"run ended at frame {self.traj.n_frames - 1}")
            return
        self.dots.set_visible(True)
        self.dots.set_offsets(self.traj.positions[k, self.fluid])
        self.dots.set_array(_values(self.traj, k, self.quantity))
        self.text.set_text(f"frame {k}\nt = {self.traj.times[k]:.2f} s")


# ---------------------------------------------------------------- strips


def _strip(rows: Sequence[tuple[Trajectory, str | None]], path_png, every: int, max_panels: int, cmap: str, title: str | None) -> Path:
    """Rows of square panels of frames 0, every, 2 every, ... of the first row's run."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    ref = rows[0][0]
    for traj, _ in rows:
        _check(traj)
    frames = list(range(0, ref.n_frames, every))[:max_panels]
    quantity = color_quantity([traj for traj, _ in rows])
    norm = _pressure_norm(ref, frames, quantity)
    labelled = any(label for _, label in rows)
    left = LABEL_IN if labelled else 0.0
    top = TITLE_IN if title else 0.0
    width = left + len(frames) * (STRIP_PANEL_IN + GAP_IN) + COLORBAR_IN
    height = top + len(rows) * (STRIP_PANEL_IN + GAP_IN) + GAP_IN
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    for r, (traj, label) in enumerate(rows):
        bottom = height - top - (r + 1) * (STRIP_PANEL_IN + GAP_IN)
        for c, k in enumerate(frames):
            x = left + c * (STRIP_PANEL_IN + GAP_IN) + GAP_IN
            ax = fig.add_axes((x / width, bottom / height, STRIP_PANEL_IN / width, STRIP_PANEL_IN / height))
            _Panel(ax, traj, norm, cmap, quantity=quantity).show(k)
        if label:
            fig.text(0.5 * LABEL_IN / width, (bottom + 0.5 * STRIP_PANEL_IN) / height, label,
                     rotation=90, ha="center", va="center", fontsize=9, weight="bold")
    cax_x = left + len(frames) * (STRIP_PANEL_IN + GAP_IN) + GAP_IN
    cax = fig.add_axes((cax_x / width, 0.08, 0.12 / width, 0.78 - top / height))
    ticks = ScalarFormatter(useMathText=True)
    ticks.set_powerlimits((-2, 3))  # pressures reach 1e5 and more: keep the labels narrow
    fig.colorbar(ScalarMappable(norm, cmap), cax=cax, format=ticks).set_label(
        "pressure" if quantity == "pressure" else "speed [length/s]", fontsize=8)
    cax.tick_params(labelsize=7)
    cax.yaxis.get_offset_text().set(fontsize=7, horizontalalignment="left")
    if title:
        fig.text(0.5, 1 - 0.5 * TITLE_IN / height, title, ha="center", va="center", fontsize=10)
    return save_figure(fig, Path(path_png), dpi=DPI, format="png")


def render_strip(traj: Trajectory, path_png, every: int = 40, max_panels: int = 8, cmap: str = "viridis",
                 title: str | None = None) -> Path:
    """PNG with a row of panels of frames 0, every, 2 every, ... (at most max_panels).

    Each panel is STRIP_PANEL_IN inches square at DPI, plus a colour bar (and a title line).
    """
    return _strip([(traj, None)], path_png, every, max_panels, cmap, title)


def render_strip_pair(traj_a: Trajectory, traj_b: Trajectory, path_png, every: int = 40,
                      labels: tuple[str, str] = ("WCSPH", "neural"), max_panels: int = 8,
                      cmap: str = "viridis", title: str | None = None) -> Path:
    """PNG with two rows of the same frames: reference traj_a above, model traj_b below.

    Both rows share traj_a's colour scale; frames past the end of a shorter run are empty.
    """
    return _strip([(traj_a, labels[0]), (traj_b, labels[1])], path_png, every, max_panels, cmap, title)


def render_strip_rows(rows: Sequence[tuple[Trajectory, str | None]], path_png, every: int = 40,
                      max_panels: int = 8, cmap: str = "viridis", title: str | None = None) -> Path:
    """PNG with one row per (run, label), the same frames in every row, on the first run's colour scale."""
    return _strip(list(rows), path_png, every, max_panels, cmap, title)


# ---------------------------------------------------------------- videos


class _RateColumn(ProgressColumn):
    def render(self, task) -> Text:
        return Text(f"{task.speed:.1f} frames/s" if task.speed else "", style="progress.data.speed")


def _progress(enabled: bool) -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), _RateColumn(), TimeRemainingColumn(),
        disable=not enabled, transient=True,
    )


def _video(trajs: Sequence[Trajectory], labels: Sequence[str | None], path, fps: float, cmap: str, progress: bool) -> Path:
    """Panels side by side, one video frame per trajectory frame (the longest run's count)."""
    for traj in trajs:
        _check(traj)
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"{path}: video must be .mp4 or .gif")
    quantity = color_quantity(trajs)
    norm = _pressure_norm(trajs[0], _sample_frames(trajs[0].n_frames), quantity)
    n = len(trajs)
    fig = Figure(figsize=(n * VIDEO_PANEL_IN, VIDEO_PANEL_IN), dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    panels = []
    for i, (traj, label) in enumerate(zip(trajs, labels)):
        ax = fig.add_axes((i / n + 0.005, 0.005, 1 / n - 0.01, 0.99))
        panels.append(_Panel(ax, traj, norm, cmap, label=label, fontsize=10, fast=True, quantity=quantity))
    width, height = canvas.get_width_height()
    # Blitting: draw the static parts once, then only the dots and labels per frame.
    for panel in panels:
        for artist in panel.artists:
            artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    n_frames = max(traj.n_frames for traj in trajs)

    def frames():
        with _progress(progress) as bar:
            task = bar.add_task(f"render {path.name}", total=n_frames)
            for k in range(n_frames):
                canvas.restore_region(background)
                for panel in panels:
                    panel.show(k)
                    for artist in panel.artists:
                        fig.draw_artist(artist)
                yield np.asarray(canvas.buffer_rgba())
                bar.advance(task)

    with atomic_path(path) as tmp:
        if suffix == ".mp4":
            write_mp4(tmp, frames(), (width, height), fps)
        else:
            write_gif(tmp, frames(), fps)
    return path


def write_mp4(path: Path, frames, size: tuple[int, int], fps: float) -> None:
    import imageio_ffmpeg

    # Frame sizes are even by construction (VIDEO_PANEL_IN * DPI), so no rescaling: block size 1.
    writer = imageio_ffmpeg.write_frames(
        str(path), size, fps=fps, codec="libx264", pix_fmt_in="rgba", pix_fmt_out="yuv420p",
        macro_block_size=1, ffmpeg_log_level="error", output_params=["-preset", "veryfast"],
    )
    writer.send(None)
    try:
        for frame in frames:
            writer.send(frame)
    finally:
        writer.close()


def write_gif(path: Path, frames, fps: float) -> None:
    from PIL import Image

    # Palette images keep memory at one byte per pixel until the GIF is written at the end.
    images = [Image.fromarray(frame[..., :3]).quantize(colors=255, method=Image.Quantize.FASTOCTREE) for frame in frames]
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=1000.0 / fps, loop=0)


def render_video(traj: Trajectory, path, fps: float = 30, cmap: str = "viridis", progress: bool = True) -> Path:
    """MP4 (H.264, yuv420p, 480 x 480 px) or GIF of every frame of `traj` at `fps`; returns the path."""
    return _video([traj], [None], path, fps, cmap, progress)


def render_videos(trajs: Sequence[Trajectory], labels: Sequence[str | None], path, fps: float = 30,
                  cmap: str = "viridis", progress: bool = True) -> Path:
    """MP4 or GIF (480 px per run wide, 480 px high) of runs side by side on the first run's colour scale."""
    return _video(list(trajs), list(labels), path, fps, cmap, progress)


def render_side_by_side(traj_a: Trajectory, traj_b: Trajectory, path, labels: tuple[str, str] = ("WCSPH", "neural"),
                        fps: float = 30, cmap: str = "viridis", progress: bool = True) -> Path:
    """MP4 or GIF (960 x 480 px) of two runs side by side on traj_a's colour scale.

    Runs for the longer run's frame count; the shorter run's panel is empty after its end.
    """
    return _video([traj_a, traj_b], labels, path, fps, cmap, progress)
