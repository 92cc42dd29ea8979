"""The learned grid simulator's spec: everything the network's inputs and outputs mean.

Stored in the model file (``meta["feature_spec"]``), validated when a model is loaded
(`GridSimSpec.from_model`: every field present, with its type and range) and checked against a
scene before a run (`check_scene`): a mismatch is refused with the differing keys
(`ModelSpecError`).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from nnsph.models.modelfile import ModelFileError, ModelSpecError
from nnsph.scene.config import Integer, Number, format_validation

KERNEL = "quadratic_bspline"
EVEN_INPUTS = ("phi", "u_y", "u_prev_y", "solid")  # mirror-even input channels
ODD_INPUTS = ("u_x", "u_prev_x")                    # mirror-odd input channels
OUTPUTS = ("velocity", "pressure")
RUNTIME_OPTIONS = ("flip", "cfl", "corrector_iterations", "corrector_beta", "corrector_walls")


class GridSimSpec(BaseModel):
    """cell_size [length]; K: WCSPH steps of dt [s] per learned step of step_seconds [s];
    substeps B: grid velocities per learned step (time bundle); accel_scale A [length / s^2]:
    u*_b = U + b g delta + A delta r_b, delta = step_seconds / B; velocity_scale [length / s]
    divides the input velocities; pad [cells] around the fluid's bounding box (at least; the
    window also covers the step's largest displacement); multiple: window sizes are multiples of
    it (the U-Net's pooling); flip: FLIP fraction (0: PIC); cfl: most cells a particle moves per
    advection sub-step; corrector_iterations and corrector_beta [cells^2] of the volume corrector
    (0 iterations: off), corrector_walls its wall condition ("neumann" or "density",
    `nnsph.gridsim.corrector`); output: what the network gives per sub-step, "velocity" (r_b, x
    and y: NeuralMPM-style) or "pressure" (a scalar p_b per sub-step, r_b = -grad p_b by central
    differences in cells: curl-free, projection-style); gravity [length / s^2]: the training
    scenes' gravity; max_speed_cells [cells / s]: the fastest particle speed of the training
    data, beyond which the model has never stepped a fluid."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cell_size: Number = Field(1.0, gt=0, le=1e6)
    kernel: Literal["quadratic_bspline"] = KERNEL
    K: Integer = Field(33, ge=1, le=100_000)
    dt: Number = Field(0.001, gt=0, le=1.0)
    step_seconds: Number = Field(1.0 / 30.0, gt=0, le=10.0)
    substeps: Integer = Field(4, ge=1, le=64)
    accel_scale: Number = Field(200.0, gt=0, le=1e9)
    velocity_scale: Number = Field(10.0, gt=0, le=1e9)
    pad: Integer = Field(4, ge=1, le=256)
    multiple: Integer = Field(4, ge=1, le=256)
    flip: Number = Field(0.0, ge=0, le=1)
    cfl: Number = Field(0.5, gt=0, le=10)
    corrector_iterations: Integer = Field(2, ge=0, le=100)
    corrector_beta: Number = Field(0.4, ge=0, le=10)
    corrector_walls: Literal["neumann", "density"] = "neumann"
    output: Literal["velocity", "pressure"] = "velocity"
    widths: tuple[Integer, ...] = Field((8, 16, 32), min_length=1, max_length=6)
    even_inputs: tuple[Literal[EVEN_INPUTS], ...] = EVEN_INPUTS
    odd_inputs: tuple[Literal[ODD_INPUTS], ...] = ODD_INPUTS
    gravity: tuple[Number, Number] = (0.0, -9.81)
    max_speed_cells: Number = Field(40.0, gt=0, le=1e9)

    @model_validator(mode="after")
    def _consistent(self):
        if tuple(self.even_inputs) != EVEN_INPUTS or tuple(self.odd_inputs) != ODD_INPUTS:
            raise ValueError(f"inputs must be {list(EVEN_INPUTS)} | {list(ODD_INPUTS)}, got "
                             f"{list(self.even_inputs)} | {list(self.odd_inputs)}")
        if self.multiple != 2 ** (len(self.widths) - 1):
            raise ValueError(f"multiple {self.multiple} must be 2^(levels - 1) = {2 ** (len(self.widths) - 1)} "
                             f"for widths {list(self.widths)}")
        return self

    @property
    def net_outputs(self) -> tuple[int, int]:
        """(even, odd) output channels of the network: B r_y and B r_x, or B pressures."""
        return (self.substeps, self.substeps) if self.output == "velocity" else (self.substeps, 0)

    @property
    def delta(self) -> float:
        """Sub-step duration [s]."""
        return self.step_seconds / self.substeps

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.model_dump().items()}

    @staticmethod
    def from_model(loaded) -> "GridSimSpec":
        """The spec of a loaded gridnet model (`nnsph.models.modelfile.LoadedModel`): every field
        required, with its type and range, and consistent with the network; `ModelFileError`
        naming the file and the keys otherwise."""
        d = loaded.meta["feature_spec"]
        missing = [k for k in GridSimSpec.model_fields if k not in d]
        if missing:
            raise ModelFileError(f"{loaded.path}: meta.feature_spec: missing key(s) {', '.join(missing)}")
        try:
            spec = GridSimSpec.model_validate(d)
        except ValidationError as err:
            raise ModelFileError(format_validation(err, f"{loaded.path}", "gridsim feature_spec")) from None
        net = loaded.net
        want = (4, 2, *spec.net_outputs, tuple(spec.widths))
        got = (net.e_in, net.o_in, net.e_out, net.o_out, net.widths)
        if got != want:
            raise ModelFileError(f"{loaded.path}: the network's (e_in, o_in, e_out, o_out, widths) = {got} do not "
                                 f"fit the feature_spec (output {spec.output!r}, {spec.substeps} sub-steps): {want}")
        return spec

    def with_runtime(self, **changes) -> "GridSimSpec":
        """A copy with run-time options changed (`RUNTIME_OPTIONS`), validated: ablations."""
        bad = sorted(set(changes) - set(RUNTIME_OPTIONS))
        if bad:
            raise ValueError(f"{bad} are not run-time options of a trained model; run-time options: "
                             f"{', '.join(RUNTIME_OPTIONS)}")
        try:
            return GridSimSpec.model_validate({**self.model_dump(), **changes})
        except ValidationError as err:
            raise ValueError(format_validation(err, "gridsim run-time options", "option")) from None


def steps_per_frame(spec: GridSimSpec, frame_seconds: float) -> int | None:
    """Learned steps per frame of `frame_seconds`, or None if it is not a whole number."""
    n = frame_seconds / spec.step_seconds
    r = round(n)
    return r if r >= 1 and math.isclose(n, r, rel_tol=1e-6) else None


def check_scene(spec: GridSimSpec, scene, v0: np.ndarray | None = None, other_gravity: bool = False) -> int:
    """Refuse a scene the model does not fit (`ModelSpecError` naming the keys): another cell
    size, a frame interval that is not a whole number of learned steps, another gravity than
    the training scenes' (unless `other_gravity`), or initial velocities v0 [n, 2] faster than
    any the model was trained on. Returns the learned steps per frame."""
    bad = []
    if not math.isclose(spec.cell_size, scene.dx, rel_tol=1e-9):
        bad.append(("cell_size", spec.cell_size, scene.dx))
    n = steps_per_frame(spec, 1.0 / scene.time.fps)
    if n is None:
        bad.append(("step_seconds", spec.step_seconds, f"a whole fraction of the scene's frame interval "
                                                       f"1/{scene.time.fps:g} s"))
    g_model, g_scene = np.asarray(spec.gravity, dtype=float), np.asarray(scene.g, dtype=float)
    if not other_gravity and np.abs(g_model - g_scene).max() > 1e-6 * max(np.abs(g_model).max(), 1e-12):
        bad.append(("gravity", list(spec.gravity), f"the scene's {list(scene.physics.gravity)} (trained with "
                                                   f"the model's only; option other_gravity=true runs it anyway)"))
    if v0 is not None and len(v0):
        fastest = float(np.sqrt((np.asarray(v0) ** 2).sum(1).max())) / scene.dx
        if fastest > spec.max_speed_cells:
            bad.append(("max_speed_cells", spec.max_speed_cells, f"an initial speed of {fastest:.4g} cells/s: "
                                                                 "faster than any training flow"))
    if bad:
        raise ModelSpecError(bad)
    return n
