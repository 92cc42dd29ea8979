"""Trained-model file ``model.pt``: weights + plain-JSON metadata, loadable without pickled classes.

File content (``torch.save`` of a dict of tensors and JSON values)::

    {"format": "nnsph-model", "format_version": 1,
     "state_dict": {"linears.0.weight": Tensor, ...},
     "meta": {"architecture": {"type": "mlp", "layers": [18, 20, 20, 20, 2], "activation": "tanh"},
              "normalization": {"feature_divisors": [F floats], "force_max": float, ...},
              "feature_spec": {cell_size, kernel, support, pressure_source, rest_density, p0,
                               gamma, feature_order},
              "training": {...}, "dataset_hash": str, "nnsph_version": str, ...}}

The whole-field U-Net (`nnsph.models.unet`) uses the same file with ``"architecture": {"type":
"unet", "c_in", "c_out", "width", "levels", "activation": "silu", "parameters"}`` and
``"normalization": {"channel_divisors": [C floats], "force_max": float}``; its feature_order
is the channel list of `nnsph.grid.channels.CHANNELS`. `ARCHITECTURES` maps each architecture
type to the loader that rebuilds its network.
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nnsph.io.atomic import torch_save
from nnsph.models.mlp import MLP
from nnsph.models.unet import UNet
from nnsph.sph.kernel import SUPPORT

FORMAT = "nnsph-model"
FORMAT_VERSION = 1
MODEL_NAME = "model.pt"
#: Dataset-metadata keys that define what the network's inputs mean; copied into the model.
SPEC_KEYS = ("cell_size", "kernel", "support", "pressure_source", "rest_density", "p0", "gamma", "feature_order")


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
    """A loaded model in eval mode with its metadata and normalisation bounds.

    input_divisors: float32 [F] (features / divisors = network input); force_max: network
    output x force_max = pressure force per cell.
    """

    net: MLP
    meta: dict
    path: Path
    input_divisors: torch.Tensor
    force_max: float

    @property
    def n_features(self) -> int:
        return self.net.sizes[0]

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Pressure forces float64 [n, 2] for features [n, F] in physical units."""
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


def _resolve(path, saving: bool = False) -> Path:
    """MODEL_DIR -> MODEL_DIR/model.pt; when saving, any path not ending in ``.pt`` is a folder."""
    path = Path(path)
    return path / MODEL_NAME if path.is_dir() or (saving and path.suffix != ".pt") else path


def save_model(path, model: MLP, meta: dict) -> Path:
    """Write the model atomically to ``path`` (a ``.pt`` file, else a folder that gets
    ``model.pt``); returns the file path.

    ``meta`` must be JSON-serialisable and hold ``normalization`` (``feature_divisors`` [F],
    ``force_max``) and ``feature_spec``; ``architecture`` is filled in from ``model``.
    """
    path = _resolve(path, saving=True)
    norm = meta.get("normalization", {})
    if isinstance(model, UNet):
        n_in, key, arch = model.c_in, "channel_divisors", model.spec()
    else:
        n_in, key, arch = model.sizes[0], "feature_divisors", {"type": "mlp", "layers": list(model.sizes),
                                                               "activation": "tanh"}
    if len(norm.get(key, [])) != n_in or not norm.get("force_max", 0) > 0:
        raise ValueError(f"meta['normalization'] needs {n_in} {key} and a positive force_max")
    if not isinstance(meta.get("feature_spec"), dict):
        raise ValueError("meta['feature_spec'] must be a dict")
    meta = {**meta, "architecture": arch}
    meta = json.loads(json.dumps(meta))  # plain JSON types only, so loading needs no pickled classes
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "state_dict": {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()},
        "meta": meta,
    }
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
    if payload.get("format_version") != FORMAT_VERSION:
        version = payload.get("format_version")
        raise ModelFileError(f"{path}: model format version {version!r}, this nnsph reads {FORMAT_VERSION}")
    meta, state = payload.get("meta"), payload.get("state_dict")
    if not isinstance(meta, dict) or not isinstance(state, dict):
        raise ModelFileError(f"{path}: model file lacks 'meta' or 'state_dict'")
    arch = meta.get("architecture") or {}
    loader = ARCHITECTURES.get(arch.get("type"))
    if loader is None:
        raise ModelFileError(f"{path}: unsupported architecture {arch!r}; known types: {', '.join(ARCHITECTURES)}")
    return loader(path, meta, state, arch)


def _load_mlp(path: Path, meta: dict, state: dict, arch: dict) -> LoadedModel:
    layers = arch.get("layers")
    known = (arch.get("type"), arch.get("activation")) == ("mlp", "tanh")
    if not known or not isinstance(layers, list) or len(layers) < 2:
        raise ModelFileError(f"{path}: unsupported architecture {arch!r}")
    try:
        net = MLP(layers[0], layers[1:-1], layers[-1])
        net.load_state_dict(state)
        norm = meta["normalization"]
        divisors = torch.tensor(norm["feature_divisors"], dtype=torch.float32)
        force_max = float(norm["force_max"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ModelFileError(f"{path}: inconsistent model file: {exc}") from None
    if divisors.shape != (layers[0],) or not (divisors > 0).all() or not force_max > 0:
        raise ModelFileError(f"{path}: normalization bounds do not match the {layers[0]} inputs")
    net.eval().requires_grad_(False)  # inference only: no autograd graph even outside inference_mode
    return LoadedModel(net=net, meta=meta, path=path, input_divisors=divisors, force_max=force_max)


def _load_unet(path: Path, meta: dict, state: dict, arch: dict) -> LoadedModel:
    try:
        net = UNet(arch["c_in"], arch["c_out"], arch["width"], arch["levels"])
        net.load_state_dict(state)
        divisors = torch.tensor(meta["normalization"]["channel_divisors"], dtype=torch.float32)
        force_max = float(meta["normalization"]["force_max"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ModelFileError(f"{path}: inconsistent model file: {exc}") from None
    if divisors.shape != (net.c_in,) or not (divisors > 0).all() or not force_max > 0:
        raise ModelFileError(f"{path}: normalization bounds do not match the {net.c_in} input channels")
    net.eval().requires_grad_(False)
    return LoadedModel(net=net, meta=meta, path=path, input_divisors=divisors, force_max=force_max)


def _load_gridnet(path: Path, meta: dict, state: dict, arch: dict) -> LoadedModel:
    from nnsph.models.gridnet import GridNet

    try:
        net = GridNet(arch["e_in"], arch["o_in"], arch["e_out"], arch["o_out"], tuple(arch["widths"]))
        net.load_state_dict(state)
        spec = meta["feature_spec"]
        if not isinstance(spec, dict):
            raise TypeError("feature_spec is not a dict")
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ModelFileError(f"{path}: inconsistent model file: {exc}") from None
    net.eval().requires_grad_(False)
    net.freeze()
    return LoadedModel(net=net, meta=meta, path=path, input_divisors=torch.ones(arch["e_in"] + arch["o_in"]),
                       force_max=1.0)


# architecture type -> loader; "gridnet" is the learned grid simulator's network (`nnsph.gridsim`)
ARCHITECTURES = {"mlp": _load_mlp, "unet": _load_unet, "gridnet": _load_gridnet}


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
