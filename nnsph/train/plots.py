"""Cost curves of a training run: the per-cell cost as in thesis Figures 5.2 / 5.7 / 5.13 (train
red, test green, raw faint plus a Gaussian moving average) and the U-Net's two cost terms."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from nnsph.io.atomic import save_figure


def gaussian_smooth(y: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian-weighted moving average of y [n] with std ``sigma`` samples (window +-3 sigma).

    Weights are renormalised at the ends and over NaN entries, so the curve neither sags at
    the edges nor breaks at gaps.
    """
    y = np.asarray(y, dtype=np.float64)
    if sigma <= 0 or y.size == 0:
        return y.copy()
    half = int(np.ceil(3 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    valid = np.isfinite(y)
    num = np.convolve(np.where(valid, y, 0.0), kernel, mode="full")[half : half + y.size]
    den = np.convolve(valid.astype(np.float64), kernel, mode="full")[half : half + y.size]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def plot_cost(history: Sequence[dict], path, sigma: float | None = None) -> Path:
    """Write the train/test cost-per-epoch plot (PNG, atomic) from history rows
    (``epoch``, ``train_cost``, ``test_cost``); ``sigma`` defaults to n_epochs / 60 (>= 1)."""
    path = Path(path)
    epochs = np.array([r["epoch"] for r in history], dtype=np.float64)
    sigma = max(1.0, len(history) / 60) if sigma is None else sigma
    fig = Figure(figsize=(7, 4.2), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    positive = True
    for key, color, label in (("train_cost", "tab:red", "training"), ("test_cost", "tab:green", "test")):
        y = np.array([r[key] for r in history], dtype=np.float64)
        if not np.isfinite(y).any():
            continue
        positive &= bool((y[np.isfinite(y)] > 0).all())
        ax.plot(epochs, y, color=color, alpha=0.25, linewidth=0.8)
        ax.plot(epochs, gaussian_smooth(y, sigma), color=color, linewidth=1.8, label=f"{label} (smoothed)")
    if positive:
        ax.set_yscale("log")  # costs fall by orders of magnitude
    ax.set_xlabel("epoch")
    ax.set_ylabel("cost C0 per sample (normalised)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path, format="png")


def plot_force_and_compression(history: Sequence[dict], path) -> Path:
    """Write the U-Net's cost plot (PNG, atomic): force term C_F solid, compression term C_D
    dashed, train and test, per epoch, from history rows (``train_force``, ``test_div``, ...)."""
    fig = Figure(figsize=(6, 3.6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    epochs = [r["epoch"] for r in history]
    for key, style in (("train_force", "C0-"), ("test_force", "C3-"), ("train_div", "C0--"), ("test_div", "C3--")):
        ax.semilogy(epochs, [max(r[key], 1e-30) for r in history], style, label=key.replace("_", " "))
    ax.set_xlabel("epoch")
    ax.set_ylabel("cost per frame (C_F solid, C_D dashed)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, Path(path), format="png")
