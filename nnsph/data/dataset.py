"""Dataset folder: `metadata.json` plus HDF5 shards of per-cell samples (thesis 4.1, 4.3.1).

Layout of DATASET_DIR::

    metadata.json    JSON object, keys below
    shard-0000.h5    features (N, F) float32, targets (N, 2) float32, sim (N,) int64, frame (N,) int64
    shard-0001.h5    ...

Required metadata keys (`read_metadata` checks them):

- ``feature_order``: list of F column names ``"<quantity>[di,dj]"`` for the cell at offset
  (di, dj) from the sample's cell, e.g. `nnsph.grid.features.FEATURE_ORDER` (9 ``pressure``, 9 ``flag``).
- ``normalization``: ``{"pressure_max": float, "force_max": float}``, upper bounds of |pressure|
  and of |force| over the dataset (physical units); see `feature_divisors` for the columns.
- ``counts``: ``{"samples": total rows over all shards, ...}`` (other entries free, e.g. ``sims``).
- ``shards``: list of shard file names relative to DATASET_DIR.

Further keys the training copies into the model file: ``cell_size``, ``kernel``
(``"cubic_spline"``), ``support`` (optional, default 2 h), ``pressure_source`` (``"pseudo"`` or
``"actual"``), ``rest_density``, ``p0``, ``gamma``; plus ``nnsph_version``. Optional ``split``
chooses the test simulations (see `choose_test_sims`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

import nnsph
from nnsph.io.atomic import atomic_path, write_bytes

FEATURE_COUNT = 18  # thesis: 3x3 pressures + 3x3 flags; readers take F from feature_order
METADATA_NAME = "metadata.json"
REQUIRED_KEYS = ("feature_order", "normalization", "counts", "shards")
DEFAULT_TEST_FRACTION = 0.15
_CHUNK_ROWS = 16384  # ~1 MiB feature chunks: good lzf ratio, cheap partial reads


class DatasetError(ValueError):
    """A dataset folder, its metadata or one of its shards is missing or malformed."""


@dataclass(frozen=True, eq=False)
class Dataset:
    """All samples of a dataset folder, in shard order.

    features: float32 [n, F] physical units (pressure, flags 0/1); targets: float32 [n, 2]
    pressure force per cell; sim, frame: int64 [n] simulation id and frame of each sample.
    """

    features: np.ndarray
    targets: np.ndarray
    sim: np.ndarray
    frame: np.ndarray
    metadata: dict[str, Any]

    def __len__(self) -> int:
        return int(self.features.shape[0])


def _check_sample_arrays(features, targets, sim, frame):
    """Validate and convert to the on-disk dtypes; raises ValueError."""
    features = np.asarray(features, dtype=np.float32)
    targets = np.asarray(targets, dtype=np.float32)
    sim, frame = np.asarray(sim), np.asarray(frame)
    if features.ndim != 2 or features.shape[1] < 1:
        raise ValueError(f"features must have shape (N, F), got {features.shape}")
    n = features.shape[0]
    if targets.shape != (n, 2):
        raise ValueError(f"targets must have shape ({n}, 2), got {targets.shape}")
    for name, arr in (("sim", sim), ("frame", frame)):
        if arr.shape != (n,) or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"{name} must be an integer array of shape ({n},), got {arr.dtype} {arr.shape}")
    # A single NaN would poison every weight during training, so refuse it at write time.
    if not (np.isfinite(features).all() and np.isfinite(targets).all()):
        raise ValueError("features and targets must be finite")
    return features, targets, sim.astype(np.int64), frame.astype(np.int64)


def write_shard(path, features, targets, sim, frame, attrs: dict | None = None) -> None:
    """Write one shard atomically (a temporary file, then rename), chunked and lzf-compressed.

    features [N, F] (F = FEATURE_COUNT for thesis data), targets [N, 2], sim and frame [N]
    integers; ``attrs`` (str/number values) go to the file's root attributes.
    """
    path = Path(path)
    features, targets, sim, frame = _check_sample_arrays(features, targets, sim, frame)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for name, arr in (("features", features), ("targets", targets), ("sim", sim), ("frame", frame)):
            # maxshape=None lets an empty shard still use a non-empty chunk shape.
            f.create_dataset(
                name,
                data=arr,
                chunks=(_CHUNK_ROWS,) + arr.shape[1:],
                maxshape=(None,) + arr.shape[1:],
                compression="lzf",
                shuffle=True,
            )
        for key, value in (attrs or {}).items():
            f.attrs[key] = value


def _check_metadata(meta: Any, where: str) -> None:
    if not isinstance(meta, dict):
        raise DatasetError(f"{where}: expected a JSON object, got {type(meta).__name__}")
    for key in REQUIRED_KEYS:
        if key not in meta:
            raise DatasetError(f"{where}: missing required key {key!r}")
    order = meta["feature_order"]
    if not (isinstance(order, list) and order and all(isinstance(s, str) for s in order)):
        raise DatasetError(f"{where}: 'feature_order' must be a non-empty list of names")
    shards = meta["shards"]
    if not (isinstance(shards, list) and all(isinstance(s, str) for s in shards)):
        raise DatasetError(f"{where}: 'shards' must be a list of file names")
    counts = meta["counts"]
    if not isinstance(counts, dict) or not isinstance(counts.get("samples"), int):
        raise DatasetError(f"{where}: 'counts' must be an object with an integer 'samples'")
    norm = meta["normalization"]
    if not isinstance(norm, dict):
        raise DatasetError(f"{where}: 'normalization' must be an object")
    for key in ("pressure_max", "force_max"):
        value = norm.get(key)
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise DatasetError(f"{where}: normalization {key!r} must be a positive number, got {value!r}")


def write_metadata(dataset_dir, meta: dict) -> None:
    """Write ``DATASET_DIR/metadata.json`` atomically; the required keys must be present."""
    path = Path(dataset_dir) / METADATA_NAME
    _check_metadata(meta, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes(path, (json.dumps(meta, indent=2, sort_keys=True) + "\n").encode())


def read_metadata(dataset_dir) -> dict:
    """Read and validate ``DATASET_DIR/metadata.json``; errors are `DatasetError`."""
    path = Path(dataset_dir) / METADATA_NAME
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetError(f"{path}: not found (is {dataset_dir} a dataset folder?)") from None
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: is not UTF-8 text; expected the dataset's JSON metadata") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot be read ({exc.strerror})") from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    _check_metadata(meta, str(path))
    return meta


def dataset_hash(dataset_dir) -> str:
    """SHA-256 hex digest of the bytes of ``metadata.json`` (identifies the dataset in model files)."""
    path = Path(dataset_dir) / METADATA_NAME
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except FileNotFoundError:
        raise DatasetError(f"{path}: not found") from None


def _bound_key(feature_name: str) -> str | None:
    """Normalisation key of a feature column: None for flags, ``pressure_max`` for ``p`` and
    ``pressure``, ``"<quantity>_max"`` for any other quantity."""
    quantity = feature_name.split("[", 1)[0]
    if quantity == "flag":
        return None
    return "pressure_max" if quantity in ("p", "pressure") else f"{quantity}_max"


def feature_divisors(metadata: dict) -> np.ndarray:
    """Per-column divisors [F] that normalise features (thesis 4.3.1): flags stay 0/1
    (divisor 1), pressures are divided by ``normalization["pressure_max"]``."""
    norm = metadata["normalization"]
    out = []
    for name in metadata["feature_order"]:
        key = _bound_key(name)
        if key is not None and key not in norm:
            raise DatasetError(f"metadata normalization has no {key!r} for feature {name!r}")
        out.append(1.0 if key is None else float(norm[key]))
    return np.asarray(out, dtype=np.float64)


def normalization_bounds(features, targets, feature_order) -> dict:
    """``{"pressure_max", "force_max"}``: max |pressure column| and max |force| of the samples.

    For data generation: combine shards with ``max`` per key. Zero bounds (all-zero data)
    become 1.0 so they stay valid divisors.
    """
    features = np.asarray(features)
    cols = [k for k, name in enumerate(feature_order) if _bound_key(name) == "pressure_max"]
    p = float(np.abs(features[:, cols]).max()) if features.size and cols else 0.0
    f = float(np.sqrt((np.asarray(targets, dtype=np.float64) ** 2).sum(axis=1)).max()) if len(targets) else 0.0
    return {"pressure_max": p or 1.0, "force_max": f or 1.0}


def write_dataset(dataset_dir, features, targets, sim, frame, spec: dict, shard_rows: int = 1_000_000) -> dict:
    """Write a whole in-memory dataset: shards of at most ``shard_rows`` rows plus metadata.

    ``spec`` holds ``feature_order`` and the grid/kernel/pressure keys (optionally
    ``normalization``, ``split``); counts, shard list and missing bounds are filled in.
    Returns the metadata written.
    """
    dataset_dir = Path(dataset_dir)
    dataset_dir.mkdir(parents=True, exist_ok=True)
    features, targets, sim, frame = _check_sample_arrays(features, targets, sim, frame)
    order = list(spec["feature_order"])
    if len(order) != features.shape[1]:
        raise ValueError(f"feature_order has {len(order)} names but features have {features.shape[1]} columns")
    shards = []
    for k, start in enumerate(range(0, max(len(features), 1), shard_rows)):
        name = f"shard-{k:04d}.h5"
        sl = slice(start, start + shard_rows)
        write_shard(dataset_dir / name, features[sl], targets[sl], sim[sl], frame[sl])
        shards.append(name)
    meta = {
        "format": "nnsph-dataset",
        "format_version": 1,
        "nnsph_version": nnsph.__version__,
        **spec,
        "feature_order": order,
        "normalization": spec.get("normalization") or normalization_bounds(features, targets, order),
        "counts": {"samples": int(len(features)), "sims": int(len(np.unique(sim)))},
        "shards": shards,
    }
    write_metadata(dataset_dir, meta)
    return meta


def _read_shard(path: Path, n_features: int):
    """Read and validate one shard; any defect is a DatasetError naming the file."""
    try:
        with h5py.File(path, "r") as f:
            arrays = {}
            for name, tail, kind in (
                ("features", (n_features,), "f"),
                ("targets", (2,), "f"),
                ("sim", (), "i"),
                ("frame", (), "i"),
            ):
                if name not in f:
                    raise DatasetError(f"{path}: missing dataset {name!r}")
                ds = f[name]
                if not isinstance(ds, h5py.Dataset):
                    raise DatasetError(f"{path}: {name!r} is not a dataset")
                if ds.ndim != 1 + len(tail) or ds.shape[1:] != tail:
                    expected = f"(N, {tail[0]})" if tail else "(N,)"
                    raise DatasetError(f"{path}: dataset {name!r} has shape {ds.shape}, expected {expected}")
                if kind == "f" and ds.dtype != np.float32:
                    raise DatasetError(f"{path}: dataset {name!r} has dtype {ds.dtype}, expected float32")
                if kind == "i" and ds.dtype.kind not in "iu":
                    raise DatasetError(f"{path}: dataset {name!r} has dtype {ds.dtype}, expected an integer type")
                arrays[name] = ds[()]
    except FileNotFoundError:
        raise DatasetError(f"{path}: shard listed in metadata.json is missing") from None
    except OSError as exc:
        # h5py reports truncated or non-HDF5 files (and failed chunk reads) as OSError.
        raise DatasetError(f"{path}: cannot be read as HDF5 (truncated or corrupt?): {exc}") from None
    n = arrays["features"].shape[0]
    for name in ("targets", "sim", "frame"):
        if arrays[name].shape[0] != n:
            raise DatasetError(f"{path}: dataset {name!r} has {arrays[name].shape[0]} rows, 'features' has {n}")
    if not (np.isfinite(arrays["features"]).all() and np.isfinite(arrays["targets"]).all()):
        raise DatasetError(f"{path}: features or targets contain NaN or infinity")
    return arrays


def load_dataset(dataset_dir) -> Dataset:
    """Load and concatenate every shard listed in the metadata (raises `DatasetError`)."""
    dataset_dir = Path(dataset_dir)
    meta = read_metadata(dataset_dir)
    if meta.get("layout") == "frames":
        raise DatasetError(f"{dataset_dir}: a whole-frame dataset (grids per frame, for `nnsph train --arch unet`), "
                           "not per-cell rows")
    n_features = len(meta["feature_order"])
    parts = [_read_shard(dataset_dir / name, n_features) for name in meta["shards"]]
    total = sum(p["features"].shape[0] for p in parts)
    if total != meta["counts"]["samples"]:
        raise DatasetError(
            f"{dataset_dir / METADATA_NAME}: counts.samples is {meta['counts']['samples']} "
            f"but the shards hold {total} samples"
        )
    if parts:
        cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    else:
        cat = {"features": np.zeros((0, n_features), np.float32), "targets": np.zeros((0, 2), np.float32),
               "sim": np.zeros(0, np.int64), "frame": np.zeros(0, np.int64)}
    return Dataset(
        features=cat["features"],
        targets=cat["targets"],
        sim=cat["sim"].astype(np.int64),
        frame=cat["frame"].astype(np.int64),
        metadata=meta,
    )


def choose_test_sims(sim_ids, metadata: dict) -> list[int]:
    """Ids of the test simulations, by this deterministic rule.

    If ``metadata["split"]["test_sims"]`` lists ids, those are the test sims. Otherwise, with
    m distinct ids sorted ascending and f = ``metadata["split"]["test_fraction"]`` (default
    0.15), k = clamp(round(f m), 1, m - 1) ids are taken evenly spaced: positions
    floor((i + 0.5) m / k) for i < k. One simulation alone gives no test set.
    """
    unique = sorted(int(s) for s in np.unique(np.asarray(sim_ids)))
    split = metadata.get("split") or {}
    if split.get("test_sims") is not None:
        chosen = sorted({int(s) for s in split["test_sims"]})
        unknown = sorted(set(chosen) - set(unique))
        if unknown:
            raise DatasetError(f"metadata split.test_sims names simulations not in the data: {unknown}")
        if len(chosen) == len(unique) and unique:
            raise DatasetError("metadata split.test_sims leaves no simulation for training")
        return chosen
    m = len(unique)
    if m < 2:
        return []
    k = min(max(round(float(split.get("test_fraction", DEFAULT_TEST_FRACTION)) * m), 1), m - 1)
    return [unique[int((i + 0.5) * m / k)] for i in range(k)]


def split_by_simulation(sim, metadata: dict) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (train, test) [n] over samples; whole simulations go to one side only."""
    sim = np.asarray(sim)
    test = np.isin(sim, np.asarray(choose_test_sims(sim, metadata), dtype=np.int64))
    return ~test, test
