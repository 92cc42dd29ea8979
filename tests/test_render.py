"""Rendering writes images and videos of the expected size and frame count."""

from __future__ import annotations

import imageio_ffmpeg
import numpy as np
import pytest
from PIL import Image

from nnsph import render
from nnsph.io import Trajectory


def tiny_traj(n_frames: int = 6, with_attrs: bool = True) -> Trajectory:
    """A 6x4 fluid block drifting right in a 16x12-cell box (boundary particles on the floor)."""
    i, j = np.meshgrid(np.arange(6), np.arange(4), indexing="ij")
    fluid = np.stack([i.ravel() + 1.5, j.ravel() + 1.5], axis=1)
    floor = np.stack([np.arange(16) + 0.5, np.full(16, 0.5)], axis=1)
    x0 = np.concatenate([fluid, floor])
    kinds = np.r_[np.zeros(len(fluid)), np.ones(len(floor))].astype(np.int8)
    drift = np.where(kinds == 0, 0.5, 0.0)[:, None] * [1.0, 0.0]
    pos = x0[None] + np.arange(n_frames)[:, None, None] * drift[None]
    n = len(x0)
    attrs = {"domain_cells": [16, 12], "cell_size": 1.0, "wall": 1, "obstacles": np.array([[10.0, 1.0, 12.0, 4.0]])}
    return Trajectory(
        positions=pos,
        velocities=np.zeros_like(pos),
        pressure_forces=np.zeros_like(pos),
        densities=np.full((n_frames, n), 1000.0),
        pressures=np.linspace(0, 500, n_frames * n).reshape(n_frames, n),
        times=np.arange(n_frames) / 30.0,
        kinds=kinds,
        scene="",
        nnsph_version="test",
        attrs=attrs if with_attrs else {},
    )


def png_size(path) -> tuple[int, int]:
    with Image.open(path) as im:
        assert im.format == "PNG"
        return im.size


def expected_strip_px(n_panels: int, n_rows: int, labelled: bool = False) -> tuple[float, float]:
    w = (render.LABEL_IN if labelled else 0) + n_panels * (render.STRIP_PANEL_IN + render.GAP_IN) + render.COLORBAR_IN
    h = n_rows * (render.STRIP_PANEL_IN + render.GAP_IN) + render.GAP_IN
    return w * render.DPI, h * render.DPI


@pytest.mark.parametrize("with_attrs", [True, False])
def test_strip_png_size(tmp_path, with_attrs):
    path = render.render_strip(tiny_traj(with_attrs=with_attrs), tmp_path / "strip.png", every=2)
    w, h = png_size(path)
    ew, eh = expected_strip_px(3, 1)  # frames 0, 2, 4
    assert abs(w - ew) <= 1 and abs(h - eh) <= 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["strip.png"]


def test_strip_max_panels_and_title(tmp_path):
    path = render.render_strip(tiny_traj(), tmp_path / "s.png", every=1, max_panels=4, title="falling fluid")
    w, h = png_size(path)
    ew, eh = expected_strip_px(4, 1)
    assert abs(w - ew) <= 1 and abs(h - (eh + render.TITLE_IN * render.DPI)) <= 1


def test_strip_pair_with_shorter_model(tmp_path):
    path = render.render_strip_pair(tiny_traj(6), tiny_traj(3), tmp_path / "pair.png", every=2)
    w, h = png_size(path)
    ew, eh = expected_strip_px(3, 2, labelled=True)
    assert abs(w - ew) <= 1 and abs(h - eh) <= 1


def test_strip_shows_particles(tmp_path):
    """The rendered strip is not blank: solids are dark grey and the fluid is coloured."""
    path = render.render_strip(tiny_traj(), tmp_path / "s.png", every=10)
    rgb = np.asarray(Image.open(path).convert("RGB")).astype(int)
    grey = np.all(np.abs(rgb - 64) <= 3, axis=-1)
    coloured = (rgb.max(axis=-1) - rgb.min(axis=-1)) > 60
    assert grey.sum() > 200 and coloured.sum() > 100


def test_gif_size_and_frames(tmp_path):
    path = render.render_video(tiny_traj(5), tmp_path / "run.gif", fps=10, progress=False)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.size == (480, 480) and im.n_frames == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.gif"]


def test_mp4_size_and_frames(tmp_path):
    path = render.render_video(tiny_traj(7), tmp_path / "run.mp4", progress=False)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert meta["size"] == (480, 480) and meta["fps"] == 30
    assert "yuv420p" in meta["pix_fmt"] and meta["codec"] == "h264"
    assert sum(1 for _ in reader) == 7


def test_side_by_side_runs_for_the_longer_run(tmp_path):
    path = render.render_side_by_side(tiny_traj(6), tiny_traj(2), tmp_path / "cmp.mp4", progress=False)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert meta["size"] == (960, 480)
    assert sum(1 for _ in reader) == 6


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="mp4 or .gif"):
        render.render_video(tiny_traj(), tmp_path / "run.avi", progress=False)
    with pytest.raises(ValueError, match="no frames"):
        render.render_strip(tiny_traj(0), tmp_path / "s.png")
    assert list(tmp_path.iterdir()) == []
