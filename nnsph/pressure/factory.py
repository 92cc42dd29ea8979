"""Pressure models by name: the presets and model files that `--model` accepts."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from nnsph.models.modelfile import ModelFileError, load_model
from nnsph.pressure.base import PressureModel
from nnsph.pressure.grid_eos import GRID_EOS, GridEOSPressure
from nnsph.pressure.mlp import NeuralPressure
from nnsph.pressure.oracle import ORACLE, OraclePressure
from nnsph.pressure.unet import CNNPressure
from nnsph.pressure.wcsph import WCSPHPressure
from nnsph.scene.config import Scene
from nnsph.sph.params import SPHParams

WCSPH = "wcsph"      # the reference solver
THESIS = "thesis"    # the bundled thesis-faithful per-cell pressure-force MLP (thesis model 3)
GRIDSIM = "gridsim"  # the bundled learned grid simulator (nnsph.gridsim), one learned step per frame
DEFAULT = THESIS     # what `--model` means when it is left out (docs/gridsim.md: why not gridsim)
BUNDLED = (THESIS, GRIDSIM)
PRESETS = (ORACLE, GRID_EOS, THESIS, GRIDSIM)


def bundled_model_path(name: str = DEFAULT) -> Path:
    """Path of a bundled model, nnsph/pretrained/<name>/model.pt (may not exist); name in BUNDLED."""
    if name not in BUNDLED:
        raise ValueError(f"no bundled model {name!r}; bundled: {', '.join(BUNDLED)}")
    return Path(str(resources.files("nnsph") / "pretrained" / name / "model.pt"))


def pressure_model(scene: Scene, model: str | Path | None = None, backend: str = "numba",
                   params: SPHParams | None = None) -> PressureModel:
    """The pressure model `--model` names, built for `scene`.

    model: a model folder or model.pt (its architecture type picks the class: a per-cell MLP
    runs as `NeuralPressure`, a U-Net as `CNNPressure`, a learned grid simulator as the
    `nnsph.pressure.base.FrameModel` `nnsph.gridsim.stepper.GridSimModel`); a preset: "oracle" (`OraclePressure`),
    "grid_eos" (the network-free `GridEOSPressure`), "thesis" (the bundled thesis model 3,
    nnsph/pretrained/thesis/), "gridsim" (the bundled learned grid simulator,
    nnsph/pretrained/gridsim/), "wcsph" (`WCSPHPressure`); None for the default, "thesis".
    backend: MLP forward pass, "numba" or "torch". Raises `ModelFileError` (no or bad model
    file) or `ModelSpecError` (the model does not fit the scene), both ValueErrors with a
    readable message.
    """
    P = params or SPHParams.from_scene(scene)
    name = None if model is None else str(model)
    if name == WCSPH:
        return WCSPHPressure()
    if name == ORACLE:
        return OraclePressure(scene)
    if name == GRID_EOS:
        return GridEOSPressure(scene, P)
    name = DEFAULT if name is None else name
    path = bundled_model_path(name) if name in BUNDLED else Path(name)
    if name in BUNDLED and not path.is_file():
        raise ModelFileError(f"no bundled model {name!r} (nnsph/pretrained/{name}/ holds no model.pt); "
                             "pass --model MODEL_DIR with a trained model folder")
    loaded = load_model(path)
    if loaded.meta["architecture"]["type"] == "gridnet":  # the learned grid simulator: a FrameModel
        from nnsph.gridsim.stepper import GridSimModel

        return GridSimModel(scene, loaded)
    if loaded.meta["architecture"]["type"] == "unet":  # load_model admits "mlp" and "unet"
        return CNNPressure(scene, P, loaded)
    return NeuralPressure(scene, P, loaded, backend)
