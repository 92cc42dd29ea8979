"""Solvers by name: what ``--solver`` and ``compare --model NAME=SOLVER`` accept.

A solver spec is ``NAME`` or ``NAME:key=value,key=value`` (values in TOML syntax, options per
solver), or a trained model folder (or its model.pt) with the same optional options:

- ``wcsph``: the reference WCSPH solver;
- ``thesis``: WCSPH's step with the bundled thesis model 3 (per-cell MLP pressure force);
- ``gridsim``: the bundled learned grid simulator (options: `nnsph.gridsim.solver.OPTIONS`);
- ``grid_eos``: WCSPH's step with the network-free grid equation-of-state pressure force;
- ``oracle``: WCSPH's step with WCSPH's own forces passed through the grid (the pipeline's limit);
- ``unet``: WCSPH's step with a whole-field U-Net pressure force (a trained model folder; none
  is bundled);
- ``apic``: the APIC grid fluid (options: `nnsph.apic.solver.APICOptions`);
- a model folder: its architecture picks the solver (mlp -> thesis-style, unet, gridnet ->
  gridsim).

This module sits above every solver package and below the commands that use it; errors are
ValueErrors (`ModelFileError`, `ModelSpecError`, `SolverSpecError`) with a readable message.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from pydantic import ValidationError

from nnsph.apic.solver import APICOptions, APICSolver
from nnsph.gridsim.solver import GridSimSolver
from nnsph.models.modelfile import BUNDLED, load_model
from nnsph.pressure.factory import PRESETS, model_file, pressure_model
from nnsph.scene.config import Scene, format_validation
from nnsph.simulation import ParticleSolver
from nnsph.solver import Solver
from nnsph.sph.params import SPHParams
from nnsph.util.timers import Timers

WCSPH, THESIS, GRIDSIM, GRID_EOS, ORACLE, UNET, APIC = "wcsph", "thesis", "gridsim", "grid_eos", "oracle", "unet", "apic"
SOLVERS = {
    WCSPH: "the reference WCSPH solver",
    THESIS: "WCSPH's step with the bundled thesis model 3 (per-cell MLP pressure force)",
    GRIDSIM: "the bundled learned grid simulator, one learned step per frame",
    GRID_EOS: "WCSPH's step with the network-free grid EOS pressure force",
    ORACLE: "WCSPH's step with WCSPH's forces through the grid (the pipeline's limit)",
    UNET: "WCSPH's step with a U-Net pressure force (give a trained model folder)",
    APIC: "the APIC grid fluid: projection and volume correction, about one step per frame",
}


class SolverSpecError(ValueError):
    """A solver spec names no solver, or gives an option the solver does not take."""


def _value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string option (e.g. transfer=flip)


def parse_spec(spec: str | Path) -> tuple[str, dict]:
    """(name or path, options) of a solver spec ``NAME[:key=value,...]``. A solver name wins
    over a folder of the same name; an existing path is taken whole (it may hold a ':')."""
    text = str(spec).strip()
    if not text:
        raise SolverSpecError("empty solver spec; solvers: " + ", ".join(SOLVERS) + ", or a model folder")
    if text.partition(":")[0].strip() not in SOLVERS and Path(text).exists():
        return text, {}
    name, sep, rest = text.partition(":")
    options = {}
    for item in (rest.split(",") if sep else []):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise SolverSpecError(f"solver spec {text!r}: option {item!r} is not key=value")
        options[key.strip()] = _value(value.strip())
    return name.strip(), options


def _no_options(name: str, options: dict) -> None:
    if options:
        raise SolverSpecError(f"solver {name!r} takes no options, got {', '.join(sorted(options))}")


def build_solver(scene: Scene, spec: str | Path = WCSPH, initial: tuple[np.ndarray, np.ndarray] | None = None,
                 backend: str = "numba", timers: Timers | None = None, params: SPHParams | None = None) -> Solver:
    """The solver `spec` names (module docstring), built for `scene` from `initial` (fluid x0,
    v0; default the scene's seeding). backend: the MLP's forward pass, "numba" or "torch";
    params: SPH parameters of a particle solver (default the scene's)."""
    name, options = parse_spec(spec)
    if name == APIC:
        return _apic(scene, spec, options, initial, timers)
    if name == UNET:
        raise SolverSpecError("no U-Net model is bundled: train one (nnsph train DATA --arch unet --out DIR) and "
                              "pass its folder, --solver DIR")
    loaded = None
    if name not in PRESETS:
        if name not in BUNDLED and not Path(name).exists():
            raise SolverSpecError(f"{name!r} not found: neither a solver ({', '.join(SOLVERS)}) nor an existing "
                                  "model folder or model.pt")
        loaded = load_model(model_file(name))
        if loaded.kind == "gridnet":
            return GridSimSolver(scene, loaded, initial=initial, options=options, timers=timers)
    _no_options(name, options)
    model = pressure_model(scene, name, backend, params, loaded)
    return ParticleSolver(scene, model, initial=initial, timers=timers, params=params)


def _apic(scene: Scene, spec, options: dict, initial, timers) -> Solver:
    try:
        opts = APICOptions(**options)
    except ValidationError as err:
        raise SolverSpecError(format_validation(err, f"--solver {spec}", "option")) from None
    return APICSolver(scene, initial=initial, options=opts, timers=timers)
