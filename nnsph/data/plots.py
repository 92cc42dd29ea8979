"""Dataset summaries and histograms (thesis section 5.3, Figure 5.12).

- `dataset_summary`: counts, train/test split by simulation, normalisation bounds and feature spec
  of a dataset folder (what ``nnsph dataset info`` prints).
- `plot_dataset`: ``pressure_hist.png`` (normalised pressure features, full range plus a zoom on
  [0, 0.02] where the thesis saw pseudo and actual pressure differ) and ``force_hist.png``
  (|force| / force_max and both components).
- `plot_pressure_histograms`: several datasets side by side, e.g. pseudo vs actual pressure as in
  Figure 5.12.

Only the columns needed are read from the shards, and at most ``max_rows`` rows (default 2M):
larger datasets are subsampled with a fixed stride, which keeps every simulation represented
because shards are ordered by simulation and frame. Figures are drawn with matplotlib's Agg
canvas (no display needed) and written atomically.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from nnsph.data.dataset import DatasetError, read_metadata, split_by_simulation
from nnsph.io.atomic import save_figure

PLOT_MAX_ROWS = 2_000_000
#: The thesis compares the histograms on this normalised-pressure interval (section 5.3).
ZOOM_RANGE = (0.0, 0.02)
PRESSURE_QUANTITIES = ("p", "pressure")  # feature-name prefixes of pressure columns
_SPEC_KEYS = ("cell_size", "kernel", "support", "rest_density", "p0", "gamma")


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------

def _shard_rows(path: Path) -> int:
    try:
        with h5py.File(path, "r") as f:
            name = "inputs" if isinstance(f.get("inputs"), h5py.Dataset) else "features"  # whole frames / cells
            if not isinstance(f.get(name), h5py.Dataset):
                raise DatasetError(f"{path}: missing dataset 'features'")
            return int(f[name].shape[0])
    except FileNotFoundError:
        raise DatasetError(f"{path}: shard listed in metadata.json is missing") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot be read as HDF5 (truncated or corrupt?): {exc}") from None


def _read_shard_columns(path: Path, names: tuple[str, ...], n_features: int, step: int,
                        feature_cols: list[int] | None) -> dict[str, np.ndarray]:
    """Datasets ``names`` of one shard, every ``step``-th row (features restricted to ``feature_cols``)."""
    out = {}
    try:
        with h5py.File(path, "r") as f:
            for name in names:
                ds = f.get(name)
                if not isinstance(ds, h5py.Dataset):
                    raise DatasetError(f"{path}: missing dataset {name!r}")
                if name == "features" and (ds.ndim != 2 or ds.shape[1] != n_features):
                    raise DatasetError(f"{path}: dataset 'features' has shape {ds.shape}, expected (N, {n_features})")
                if name == "targets" and (ds.ndim != 2 or ds.shape[1] != 2):
                    raise DatasetError(f"{path}: dataset 'targets' has shape {ds.shape}, expected (N, 2)")
                if name in ("sim", "frame") and ds.ndim != 1:
                    raise DatasetError(f"{path}: dataset {name!r} has shape {ds.shape}, expected (N,)")
                arr = ds[::step] if ds.shape[0] else ds[()]
                if name == "features" and feature_cols is not None:
                    arr = arr[:, feature_cols]
                out[name] = np.asarray(arr)
    except FileNotFoundError:
        raise DatasetError(f"{path}: shard listed in metadata.json is missing") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot be read as HDF5 (truncated or corrupt?): {exc}") from None
    lengths = {name: arr.shape[0] for name, arr in out.items()}
    if len(set(lengths.values())) > 1:
        raise DatasetError(f"{path}: datasets have different row counts {lengths}")
    return out


def _read_columns(dataset_dir: Path, meta: dict, names: tuple[str, ...], max_rows: int | None = None,
                  feature_cols: list[int] | None = None) -> tuple[dict[str, np.ndarray], int, int]:
    """Concatenated columns over all shards, subsampled to about ``max_rows``; also (total rows, step)."""
    shards = [dataset_dir / name for name in meta["shards"]]
    total = sum(_shard_rows(p) for p in shards)
    step = max(1, math.ceil(total / max_rows)) if max_rows else 1
    n_features = len(meta["feature_order"])
    parts = [_read_shard_columns(p, names, n_features, step, feature_cols) for p in shards]
    width = {"features": len(feature_cols) if feature_cols is not None else n_features, "targets": 2}
    out = {}
    for name in names:
        arrays = [p[name] for p in parts]
        if arrays:
            out[name] = np.concatenate(arrays)
        else:
            out[name] = np.zeros((0, width[name]) if name in width else (0,), np.float32)
    return out, total, step


def _parse_feature(name: str) -> tuple[str, tuple[int, int] | None]:
    """``"p[+0,-1]"`` -> ("p", (0, -1)); a name without a parsable offset gives (quantity, None)."""
    quantity, _, rest = name.partition("[")
    try:
        di, dj = (int(v) for v in rest.rstrip("]").split(","))
    except ValueError:
        return quantity.strip(), None
    return quantity.strip(), (di, dj)


def pressure_columns(metadata: dict, column: str = "all") -> list[int]:
    """Feature indices of the pressure columns (quantity ``p`` or ``pressure``): all nine
    (``"all"``) or only the sample's own cell, offset (0, 0) (``"centre"``)."""
    parsed = [_parse_feature(name) for name in metadata["feature_order"]]
    cols = [k for k, (q, _) in enumerate(parsed) if q in PRESSURE_QUANTITIES]
    if column in ("centre", "center"):
        cols = [k for k in cols if parsed[k][1] == (0, 0)]
    elif column != "all":
        raise ValueError(f"column must be 'all' or 'centre', got {column!r}")
    if not cols:
        what = "pressure" if column == "all" else "centre-cell pressure"
        raise DatasetError(f"dataset has no {what} feature column (feature_order: {metadata['feature_order']})")
    return cols


def normalized_pressures(dataset_dir, column: str = "all", max_rows: int | None = PLOT_MAX_ROWS) -> np.ndarray:
    """Pressure feature values / ``normalization.pressure_max`` (thesis 4.3.1) as a flat float64 array."""
    dataset_dir = Path(dataset_dir)
    meta = read_metadata(dataset_dir)
    cols = pressure_columns(meta, column)
    data, _, _ = _read_columns(dataset_dir, meta, ("features",), max_rows, cols)
    return data["features"].astype(np.float64).ravel() / float(meta["normalization"]["pressure_max"])


def normalized_forces(dataset_dir, max_rows: int | None = PLOT_MAX_ROWS) -> np.ndarray:
    """Targets / ``normalization.force_max`` as float64 [n, 2]."""
    dataset_dir = Path(dataset_dir)
    meta = read_metadata(dataset_dir)
    data, _, _ = _read_columns(dataset_dir, meta, ("targets",), max_rows)
    return data["targets"].astype(np.float64) / float(meta["normalization"]["force_max"])


# ---------------------------------------------------------------------------------------------
# summary
# ---------------------------------------------------------------------------------------------

def dataset_summary(dataset_dir) -> dict[str, Any]:
    """What ``nnsph dataset info`` shows: counts, split sizes, bounds, spec and shard info.

    Reads only ``metadata.json`` and the ``sim`` column of the shards. Raises `DatasetError` for a
    missing or malformed folder; a mismatch between ``counts.samples`` and the shards is reported
    in ``problems`` instead, so the summary still helps diagnose it.
    """
    dataset_dir = Path(dataset_dir)
    meta = read_metadata(dataset_dir)
    data, total, _ = _read_columns(dataset_dir, meta, ("sim",))
    sim = data["sim"].astype(np.int64)
    train, test = split_by_simulation(sim, meta)
    problems = []
    if total != meta["counts"]["samples"]:
        problems.append(f"counts.samples is {meta['counts']['samples']} but the shards hold {total} samples")
    return {
        "path": str(dataset_dir),
        "format": meta.get("format"),
        "format_version": meta.get("format_version"),
        "nnsph_version": meta.get("nnsph_version"),
        "counts": dict(meta["counts"]),
        "samples": total,
        "sims": int(len(np.unique(sim))),
        "train_samples": int(train.sum()),
        "test_samples": int(test.sum()),
        "train_sims": sorted(int(s) for s in np.unique(sim[train])),
        "test_sims": sorted(int(s) for s in np.unique(sim[test])),
        "split": meta.get("split"),
        "normalization": dict(meta["normalization"]),
        "pressure_source": meta.get("pressure_source"),
        "spec": {k: meta[k] for k in _SPEC_KEYS if k in meta},
        "n_features": len(meta["feature_order"]),
        "feature_order": list(meta["feature_order"]),
        "shards": list(meta["shards"]),
        "shards_info": meta.get("shards_info"),
        "problems": problems,
    }


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------

def _figure(width: float, height: float, top: float = 0.83, **adjust):
    """A Figure on matplotlib's Agg canvas (no pyplot state), with fixed margins: constrained
    layout costs seconds per figure on a busy machine."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    fig.subplots_adjust(**{"left": 0.6 / width + 0.02, "right": 0.97, "bottom": 0.55 / height, "top": top,
                           "wspace": 0.22, "hspace": 0.35, **adjust})
    return fig


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, format="png")
    return path


def _column_label(column: str) -> str:
    return "all 9 pressure columns" if column == "all" else "centre-cell column p[0,0]"


def _hist(ax, values: np.ndarray, lo: float, hi: float, bins: int, log: bool, color: str = "C0") -> None:
    counts, edges = np.histogram(values, bins=bins, range=(lo, hi))
    ax.stairs(counts, edges, fill=True, color=color, alpha=0.8)
    if log and counts.any():
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.8)
    ax.set_xlim(lo, hi)
    ax.grid(alpha=0.3)


def _pressure_panels(ax_full, ax_zoom, p: np.ndarray, log: bool, bins: int, zoom_bins: int, color: str) -> None:
    lo = min(0.0, float(p.min())) if p.size else 0.0
    _hist(ax_full, p, lo, 1.0, bins, log, color)
    _hist(ax_zoom, p, *ZOOM_RANGE, zoom_bins, log, color)
    from matplotlib.ticker import MaxNLocator

    ax_zoom.xaxis.set_major_locator(MaxNLocator(5))
    n = max(p.size, 1)
    zero = float((p == 0).sum()) / n
    low = float(((p > ZOOM_RANGE[0]) & (p <= ZOOM_RANGE[1])).sum()) / n
    ax_zoom.text(0.98, 0.97, f"n = {p.size:,}\nexactly 0: {zero:.1%}\nin (0, {ZOOM_RANGE[1]:g}]: {low:.1%}",
                 transform=ax_zoom.transAxes, ha="right", va="top", fontsize=8,
                 bbox={"boxstyle": "round", "fc": "white", "alpha": 0.8})
    ax_full.set_xlabel("pressure / pressure_max")
    ax_zoom.set_xlabel(f"pressure / pressure_max (zoom on [{ZOOM_RANGE[0]:g}, {ZOOM_RANGE[1]:g}])")


def plot_pressure_histograms(datasets: Mapping[str, str | os.PathLike], path: str | os.PathLike,
                             column: str = "all", log: bool = True, bins: int = 50, zoom_bins: int = 40,
                             max_rows: int | None = PLOT_MAX_ROWS) -> Path:
    """Normalised-pressure histograms of several datasets side by side (thesis Figure 5.12).

    ``datasets`` maps a label (e.g. "pseudo", "actual") to a dataset folder. Each dataset gets a
    column: full range [0, 1] on top, the zoom [0, 0.02] below; rows share their y axis so the
    counts compare directly. ``column`` is "all" (the nine pressure features) or "centre".
    Returns the PNG path.
    """
    if not datasets:
        raise ValueError("plot_pressure_histograms needs at least one dataset")
    values = {label: normalized_pressures(d, column, max_rows) for label, d in datasets.items()}
    k = len(values)
    fig = _figure(4.2 * k, 6.6, top=0.9, bottom=0.09)
    axes = fig.subplots(2, k, squeeze=False, sharey="row")
    for j, (label, p) in enumerate(values.items()):
        source = read_metadata(datasets[label]).get("pressure_source", "?")
        _pressure_panels(axes[0, j], axes[1, j], p, log, bins, zoom_bins, f"C{j}")
        axes[0, j].set_title(f"{label} (pressure_source: {source})")
    axes[0, 0].set_ylabel("count" + (" (log)" if log else ""))
    axes[1, 0].set_ylabel("count" + (" (log)" if log else ""))
    fig.suptitle(f"Normalised pressure features, {_column_label(column)}")
    return _save(fig, Path(path))


def plot_dataset(dataset_dir, out_dir=None, column: str = "all", log: bool = True, bins: int = 50,
                 zoom_bins: int = 40, max_rows: int | None = PLOT_MAX_ROWS) -> list[Path]:
    """Write ``pressure_hist.png`` and ``force_hist.png`` for one dataset; return their paths.

    ``out_dir`` defaults to ``DATASET_DIR/plots``.
    """
    dataset_dir = Path(dataset_dir)
    out_dir = Path(out_dir) if out_dir is not None else dataset_dir / "plots"
    meta = read_metadata(dataset_dir)
    cols = pressure_columns(meta, column)
    data, total, step = _read_columns(dataset_dir, meta, ("features", "targets"), max_rows, cols)
    sub = f"{data['features'].shape[0]:,} of {total:,} samples" + (f" (every {step}th)" if step > 1 else "")
    name = dataset_dir.resolve().name
    ylabel = "count" + (" (log)" if log else "")

    p = data["features"].astype(np.float64).ravel() / float(meta["normalization"]["pressure_max"])
    fig = _figure(10.0, 4.0)
    ax_full, ax_zoom = fig.subplots(1, 2)
    _pressure_panels(ax_full, ax_zoom, p, log, bins, zoom_bins, "C0")
    ax_full.set_ylabel(ylabel)
    fig.suptitle(f"{name}: normalised {meta.get('pressure_source', '?')} pressure, {_column_label(column)}\n{sub}")
    pressure_png = _save(fig, out_dir / "pressure_hist.png")

    f = data["targets"].astype(np.float64) / float(meta["normalization"]["force_max"])
    mag = np.hypot(f[:, 0], f[:, 1]) if f.size else np.zeros(0)
    fig = _figure(13.0, 4.0)
    axes = fig.subplots(1, 3)
    _hist(axes[0], mag, 0.0, 1.0, bins, log)
    axes[0].set_xlabel("|force| / force_max")
    for ax, comp, label in ((axes[1], 0, "x"), (axes[2], 1, "y")):
        _hist(ax, f[:, comp], -1.0, 1.0, 2 * bins, log, f"C{comp + 1}")
        ax.set_xlabel(f"force_{label} / force_max")
    axes[0].set_ylabel(ylabel)
    fig.suptitle(f"{name}: pressure-force targets (force_max = {meta['normalization']['force_max']:.4g})\n{sub}")
    force_png = _save(fig, out_dir / "force_hist.png")
    return [pressure_png, force_png]


__all__ = [
    "PLOT_MAX_ROWS",
    "ZOOM_RANGE",
    "dataset_summary",
    "normalized_forces",
    "normalized_pressures",
    "plot_dataset",
    "plot_pressure_histograms",
    "pressure_columns",
]
