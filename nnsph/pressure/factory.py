"""Pressure models by name: the presets and model files that WCSPH's step can run
(`nnsph.factory.build_solver` wraps them as solvers, beside the solvers of their own)."""

from __future__ import annotations

from pathlib import Path

from nnsph.models.modelfile import BUNDLED, LoadedModel, ModelFileError, bundled_model_path, load_model
from nnsph.pressure.base import PressureModel
from nnsph.pressure.grid_eos import GRID_EOS, GridEOSPressure
from nnsph.pressure.mlp import NeuralPressure
from nnsph.pressure.oracle import ORACLE, OraclePressure
from nnsph.pressure.unet import UNetPressure
from nnsph.pressure.wcsph import WCSPHPressure
from nnsph.scene.config import Scene
from nnsph.sph.params import SPHParams

WCSPH = "wcsph"      # the reference solver
THESIS = "thesis"    # the bundled thesis-faithful per-cell pressure-force MLP (thesis model 3)
DEFAULT = THESIS     # the pressure model `--solver neural` means without --model
PRESETS = (WCSPH, ORACLE, GRID_EOS, THESIS)


def model_file(name: str) -> Path:
    """The model file a name stands for: a bundled model's (BUNDLED), or the path (a folder ->
    its model.pt); ModelFileError for a bundled model that is not installed."""
    path = bundled_model_path(name) if name in BUNDLED else Path(name)
    if name in BUNDLED and not path.is_file():
        raise ModelFileError(f"no bundled model {name!r} (nnsph/pretrained/{name}/ holds no model.pt); pass a "
                             "trained model folder instead")
    return path / "model.pt" if path.is_dir() else path


def pressure_model(scene: Scene, model: str | Path | None = None, backend: str = "numba",
                   params: SPHParams | None = None, loaded: LoadedModel | None = None) -> PressureModel:
    """The pressure model `model` names, built for `scene`: a preset (`PRESETS`: "wcsph"
    `WCSPHPressure`, "oracle" `OraclePressure`, "grid_eos" the network-free `GridEOSPressure`,
    "thesis" the bundled thesis model 3), a model folder or model.pt (a per-cell MLP runs as
    `NeuralPressure`, a U-Net as `UNetPressure`), or None for `DEFAULT`. `loaded`: the model
    file, already loaded. backend: MLP forward pass, "numba" or "torch". Raises
    `ModelFileError` (no, bad, or no pressure-model file) or `ModelSpecError` (the model does
    not fit the scene), both ValueErrors with a readable message.
    """
    P = params or SPHParams.from_scene(scene)
    name = DEFAULT if model is None else str(model)
    if loaded is None:
        if name == WCSPH:
            return WCSPHPressure()
        if name == ORACLE:
            return OraclePressure(scene)
        if name == GRID_EOS:
            return GridEOSPressure(scene, P)
        loaded = load_model(model_file(name))
    if loaded.kind == "gridnet":
        raise ModelFileError(f"{loaded.path}: a learned grid simulator is a solver of its own, not a pressure force "
                             "for WCSPH's step: run it as --solver (nnsph.factory.build_solver)")
    if loaded.kind == "unet":
        return UNetPressure(scene, P, loaded)
    return NeuralPressure(scene, P, loaded, backend)
