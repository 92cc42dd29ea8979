"""Trained-model file ``model.pt``: weights + plain-JSON metadata, loadable without pickled classes.

File content (``torch.save`` of a dict of tensors and JSON values)::

    {"format": "nnsph-model", "format_version": 2,
     "state_dict": {"linears.0.weight": Tensor, ...},
     "meta": {"architecture": {...}, "normalization": {...}, "feature_spec": {...},
              "training": {...}, "dataset_hash": str, "nnsph_version": str, ...}}

One contract per architecture type (``meta["architecture"]["type"]``), every key required:

- ``"mlp"`` (`nnsph.models.mlp.MLP`, the thesis's per-cell network): architecture ``{"layers":
  [F, ..., 2], "activation": "tanh"}``; normalization ``{"feature_divisors": [F floats > 0],
  "force_max": float > 0}``; feature_spec: every `SPEC_KEYS` entry, feature_order of length F.
- ``"unet"`` (`nnsph.models.unet.UNet`, the whole-field network): architecture ``{"c_in",
  "c_out", "width", "levels", "activation": "silu", "parameters"}``; normalization
  ``{"channel_divisors": [c_in floats > 0], "force_max": float > 0}``; feature_spec: every
  `SPEC_KEYS` entry (feature_order is the channel list of `nnsph.grid.channels.CHANNELS`).
- ``"gridnet"`` (`nnsph.models.gridnet.GridNet`, the learned grid simulator's network):
  architecture ``{"e_in", "o_in", "e_out", "o_out", "widths", "parameters"}``; no normalization
  (its scales are part of the spec); feature_spec: a table of every `nnsph.gridsim.spec.GridSimSpec`
  field, which its consumer validates (`GridSimSpec.from_model`: every key, type and range).

Loading refuses, with a `ModelFileError` naming the file and the key or tensor: a missing or
foreign file, another format version (format 1 files go through `migrate_v1`, which says what
it assumed, or are refused), a key missing from the architecture's contract, a value of the
wrong type or range (a string where a table belongs, a non-finite or non-positive divisor),
and any non-finite weight.
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from nnsph.io.atomic import torch_save
from nnsph.models.gridnet import GridNet
from nnsph.models.mlp import MLP
from nnsph.models.unet import UNet
from nnsph.sph.kernel import SUPPORT

BUNDLED = ("thesis", "gridsim")  # bundled models: nnsph/pretrained/<name>/model.pt
FORMAT = "nnsph-model"
FORMAT_VERSION = 2
MODEL_NAME = "model.pt"
#: Dataset-metadata keys that define what a per-cell or whole-field network's inputs mean.
SPEC_KEYS = ("cell_size", "kernel", "support", "pressure_source", "rest_density", "p0", "gamma", "feature_order")
#: gridnet feature_spec keys that format 1 files may lack, with the value such a file was trained
#: with: the keys were added later, and before each existed its behaviour was this value.
V1_GRIDNET_DEFAULTS = {
    "corrector_walls": ("density", "the only volume-corrector wall condition before the key existed"),
    "output": ("velocity", "the only network output before the key existed"),
    "gravity": ([0.0, -9.81], "the gravity of every training scene before the key existed"),
    "max_speed_cells": (40.0, "the free-fall speed over the tallest training scene (72 cells: 37.6 cells/s), "
                              "rounded up; a zero network steps a block ballistically to round-off at 40 cells/s and "
                              "falls 3% short at 60"),
}


class ModelFileError(ValueError):
    """A model file is missing, truncated, foreign or inconsistent."""


class ModelSpecError(ValueError):
    """A model's feature spec differs from what the caller needs.

    ``mismatches``: list of (key, model value, expected value).
    """

    def __init__(self, mismatches: list[tuple[str, Any, Any]]):
        self.mismatches = mismatches
        parts = [f"{key}: model has {got!r}, expected {want!r}" for key, got, want in mismatches]
        super().__init__("model feature spec differs: " + "; ".join(parts))


@dataclass(frozen=True, eq=False)
class LoadedModel:
    """A loaded network in eval mode with its metadata.

    kind: the architecture type ("mlp", "unet", "gridnet"); input_divisors float32 [F] (features
    / divisors = network input) and force_max (output x force_max = cell force) for "mlp" and
    "unet", None for "gridnet"; notes: what loading assumed (a migrated older file).
    """

    net: nn.Module
    meta: dict
    path: Path
    kind: str
    input_divisors: torch.Tensor | None = None
    force_max: float | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n_features(self) -> int:
        return self.net.sizes[0]

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Pressure forces float64 [n, 2] for features [n, F] in physical units (an "mlp" model)."""
        if self.kind != "mlp":
            raise TypeError(f"predict needs a per-cell MLP, this model is a {self.kind}")
        f = np.require(features, dtype=np.float32, requirements=["C", "W"])
        if f.ndim != 2 or f.shape[1] != self.n_features:
            raise ValueError(f"features must have shape (n, {self.n_features}), got {f.shape}")
        with torch.inference_mode():
            out = self.net(torch.from_numpy(f) / self.input_divisors)
        return out.numpy().astype(np.float64) * self.force_max


def spec_from_metadata(metadata: dict) -> dict:
    """The `SPEC_KEYS` entries of a dataset's metadata (``support`` defaults to 2 h for the
    cubic spline, h = cell_size). A missing key raises KeyError naming it."""
    spec = {}
    for key in SPEC_KEYS:
        if key in metadata:
            spec[key] = metadata[key]
        elif key == "support" and metadata.get("kernel") == "cubic_spline" and "cell_size" in metadata:
            spec[key] = SUPPORT * float(metadata["cell_size"])
        else:
            raise KeyError(f"dataset metadata has no {key!r} (needed for the model's feature spec)")
    return spec


def bundled_model_path(name: str) -> Path:
    """nnsph/pretrained/<name>/model.pt of a bundled model (the file may be absent); name in
    `BUNDLED`, else ValueError."""
    from importlib import resources

    if name not in BUNDLED:
        raise ValueError(f"no bundled model {name!r}; bundled: {', '.join(BUNDLED)}")
    return Path(str(resources.files("nnsph") / "pretrained" / name / "model.pt"))


def _resolve(path, saving: bool = False) -> Path:
    """MODEL_DIR -> MODEL_DIR/model.pt; when saving, any path not ending in ``.pt`` is a folder."""
    path = Path(path)
    return path / MODEL_NAME if path.is_dir() or (saving and path.suffix != ".pt") else path


# ---------------------------------------------------------------- the contracts


class _Contract:
    """Checks one architecture's metadata; every failure is a `ModelFileError` naming the key."""

    def __init__(self, path: Path, meta: dict):
        self.path, self.meta = path, meta

    def fail(self, where: str, problem: str):
        raise ModelFileError(f"{self.path}: {where}: {problem}")

    def table(self, key: str, parent: dict | None = None, where: str = "meta") -> dict:
        parent = self.meta if parent is None else parent
        if key not in parent:
            self.fail(f"{where}.{key}", "missing")
        value = parent[key]
        if not isinstance(value, dict):
            self.fail(f"{where}.{key}", f"expected a table, got {type(value).__name__} {value!r:.60}")
        return value

    def integer(self, table: dict, key: str, where: str, lo: int = 1, hi: int = 1 << 20) -> int:
        if key not in table:
            self.fail(f"{where}.{key}", "missing")
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            self.fail(f"{where}.{key}", f"expected an integer in [{lo}, {hi}], got {v!r:.60}")
        return v

    def positive(self, table: dict, key: str, where: str) -> float:
        if key not in table:
            self.fail(f"{where}.{key}", "missing")
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            self.fail(f"{where}.{key}", f"expected a finite number > 0, got {v!r:.60}")
        return float(v)

    def divisors(self, table: dict, key: str, where: str, n: int) -> torch.Tensor:
        if key not in table:
            self.fail(f"{where}.{key}", "missing")
        v = table[key]
        ok = isinstance(v, list) and len(v) == n and all(
            not isinstance(d, bool) and isinstance(d, (int, float)) and math.isfinite(d) and d > 0 for d in v)
        if not ok:
            self.fail(f"{where}.{key}", f"expected {n} finite numbers > 0, got {v!r:.80}")
        return torch.tensor(v, dtype=torch.float32)

    def literal(self, table: dict, key: str, where: str, allowed: tuple) -> Any:
        if key not in table:
            self.fail(f"{where}.{key}", "missing")
        if table[key] not in allowed:
            self.fail(f"{where}.{key}", f"expected one of {list(allowed)}, got {table[key]!r:.60}")
        return table[key]

    def spec_keys(self, keys, n_features: int | None = None) -> dict:
        spec = self.table("feature_spec")
        missing = [k for k in keys if k not in spec]
        if missing:
            self.fail("meta.feature_spec", f"missing key(s) {', '.join(missing)}")
        if n_features is not None:
            order = spec["feature_order"]
            if not isinstance(order, list) or len(order) != n_features:
                self.fail("meta.feature_spec.feature_order", f"expected {n_features} feature names, got {order!r:.80}")
        return spec


def _mlp(c: _Contract) -> tuple[nn.Module, dict]:
    arch = c.table("architecture")
    layers = arch.get("layers")
    if not (isinstance(layers, list) and len(layers) >= 2 and all(
            isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 4096 for n in layers)):
        c.fail("meta.architecture.layers", f"expected at least 2 layer sizes in [1, 4096], got {layers!r:.60}")
    c.literal(arch, "activation", "meta.architecture", ("tanh",))
    norm = c.table("normalization")
    extra = {"input_divisors": c.divisors(norm, "feature_divisors", "meta.normalization", layers[0]),
             "force_max": c.positive(norm, "force_max", "meta.normalization")}
    c.spec_keys(SPEC_KEYS, layers[0])
    return MLP(layers[0], layers[1:-1], layers[-1]), extra


def _unet(c: _Contract) -> tuple[nn.Module, dict]:
    arch, w = c.table("architecture"), "meta.architecture"
    net = UNet(c.integer(arch, "c_in", w, 1, 64), c.integer(arch, "c_out", w, 1, 64),
               c.integer(arch, "width", w, 1, 512), c.integer(arch, "levels", w, 1, 8))
    c.literal(arch, "activation", w, ("silu",))
    norm = c.table("normalization")
    extra = {"input_divisors": c.divisors(norm, "channel_divisors", "meta.normalization", net.c_in),
             "force_max": c.positive(norm, "force_max", "meta.normalization")}
    c.spec_keys(SPEC_KEYS, net.c_in)
    return net, extra


def _gridnet(c: _Contract) -> tuple[nn.Module, dict]:
    arch, w = c.table("architecture"), "meta.architecture"
    widths = arch.get("widths")
    if not (isinstance(widths, list) and 1 <= len(widths) <= 6 and all(
            isinstance(n, int) and not isinstance(n, bool) and 2 <= n <= 512 and n % 2 == 0 for n in widths)):
        c.fail("meta.architecture.widths", f"expected 1-6 even channel counts in [2, 512], got {widths!r:.60}")
    net = GridNet(c.integer(arch, "e_in", w, 0, 64), c.integer(arch, "o_in", w, 0, 64),
                  c.integer(arch, "e_out", w, 0, 64), c.integer(arch, "o_out", w, 0, 64), tuple(widths))
    c.table("feature_spec")  # its keys and values: `nnsph.gridsim.spec.GridSimSpec.from_model`
    return net, {}


# architecture type -> contract check that rebuilds its (untrained) network
ARCHITECTURES = {"mlp": _mlp, "unet": _unet, "gridnet": _gridnet}


def migrate_v1(meta: dict) -> tuple[dict, list[str]]:
    """A format 1 file's metadata as format 2, and what was assumed (one note per key filled).

    Format 1 differs only where a gridnet's feature_spec lacks keys added after it was written
    (`V1_GRIDNET_DEFAULTS`); any other missing key is refused by the contract as usual."""
    arch = meta.get("architecture")
    spec = meta.get("feature_spec")
    if not (isinstance(arch, dict) and arch.get("type") == "gridnet" and isinstance(spec, dict)):
        return meta, []
    spec, notes = dict(spec), []
    for key, (value, why) in V1_GRIDNET_DEFAULTS.items():
        if key not in spec:
            spec[key] = value
            notes.append(f"format 1 model file: feature_spec.{key} assumed {value!r} ({why})")
    return {**meta, "feature_spec": spec}, notes


def _check_weights(path: Path, state: dict) -> None:
    for name, t in state.items():
        if not isinstance(t, torch.Tensor):
            raise ModelFileError(f"{path}: state_dict entry {name!r} is not a tensor")
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise ModelFileError(f"{path}: weight tensor {name!r} holds {bad} non-finite value(s) (NaN or inf) of "
                                 f"{t.numel()}; the model file is broken")


def _build(path: Path, meta: dict, state: dict | None) -> tuple[nn.Module, dict]:
    """The architecture's network rebuilt and checked against `meta` (and loaded with `state`)."""
    c = _Contract(path, meta)
    arch = c.table("architecture")
    kind = arch.get("type")
    contract = ARCHITECTURES.get(kind) if isinstance(kind, str) else None
    if contract is None:
        c.fail("meta.architecture.type", f"unsupported architecture {kind!r:.40}; known types: "
                                         f"{', '.join(ARCHITECTURES)}")
    try:
        net, extra = contract(c)
    except ModelFileError:
        raise
    except (TypeError, ValueError) as exc:
        c.fail("meta.architecture", f"cannot build the network: {exc}")
    if state is not None:
        _check_weights(path, state)
        try:
            net.load_state_dict(state)
        except RuntimeError as exc:
            raise ModelFileError(f"{path}: inconsistent model file: the weights do not fit the architecture: "
                                 f"{str(exc)[:300]}") from None
    return net, extra


def save_model(path, model: nn.Module, meta: dict) -> Path:
    """Write the model atomically to ``path`` (a ``.pt`` file, else a folder that gets
    ``model.pt``); returns the file path.

    ``architecture`` is filled in from ``model`` (MLP, UNet or GridNet); the rest of ``meta``
    must satisfy that architecture's contract (module docstring) and be JSON-serialisable, else
    `ModelFileError` and nothing is written.
    """
    path = _resolve(path, saving=True)
    if isinstance(model, UNet):
        arch = model.spec()
    elif isinstance(model, GridNet):
        arch = model.spec()
    elif isinstance(model, MLP):
        arch = {"type": "mlp", "layers": list(model.sizes), "activation": "tanh"}
    else:
        raise TypeError(f"save_model takes an MLP, UNet or GridNet, got {type(model).__name__}")
    meta = json.loads(json.dumps({**meta, "architecture": arch}))  # plain JSON types only
    state = {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}
    _build(path, meta, state)
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, "state_dict": state, "meta": meta}
    path.parent.mkdir(parents=True, exist_ok=True)
    return torch_save(payload, path)


def load_model(path) -> LoadedModel:
    """Load a model from ``MODEL_DIR`` or ``.../model.pt``; any defect raises `ModelFileError`."""
    path = _resolve(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: model file not found")
    # torch.save writes a zip archive; checking first turns text, random bytes and truncated
    # files into one clear message instead of an unpickler traceback.
    if not zipfile.is_zipfile(path):
        raise ModelFileError(f"{path}: not an nnsph model file (not a PyTorch archive, or truncated)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types (RuntimeError, UnpicklingError, EOFError, ...)
        raise ModelFileError(
            f"{path}: unreadable model file ({type(exc).__name__}; truncated or not an nnsph model?)"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelFileError(f"{path}: not an nnsph model file (no format {FORMAT!r} marker)")
    version = payload.get("format_version")
    if version not in (1, FORMAT_VERSION):
        raise ModelFileError(f"{path}: model format version {version!r:.20}, this nnsph reads 1 and {FORMAT_VERSION}")
    meta, state = payload.get("meta"), payload.get("state_dict")
    if not isinstance(meta, dict) or not isinstance(state, dict):
        raise ModelFileError(f"{path}: model file lacks 'meta' or 'state_dict'")
    notes: list[str] = []
    if version == 1:
        meta, notes = migrate_v1(meta)
    net, extra = _build(path, meta, state)
    net.eval().requires_grad_(False)  # inference only: no autograd graph even outside inference_mode
    if isinstance(net, GridNet):
        net.freeze()
    return LoadedModel(net=net, meta=meta, path=path, kind=meta["architecture"]["type"], notes=tuple(notes), **extra)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool) and not isinstance(b, bool):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)
    return a == b


def check_spec(meta: dict, expected: dict) -> None:
    """Raise `ModelSpecError` listing every key of ``expected`` whose value differs from the
    model's ``meta["feature_spec"]`` (numbers compared to 1e-9 relative)."""
    spec = meta.get("feature_spec") or {}
    mismatches = [
        (key, spec.get(key, "<missing>"), want)
        for key, want in expected.items()
        if key not in spec or not _same(spec[key], want)
    ]
    if mismatches:
        raise ModelSpecError(mismatches)
