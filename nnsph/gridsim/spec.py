"""The learned grid simulator's spec: everything the network's inputs and outputs mean.

Stored in the model file (``meta["feature_spec"]``) and checked against a scene before a run
(`check_scene`): a mismatch is refused with the differing keys (`ModelSpecError`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from nnsph.models.modelfile import ModelSpecError

KERNEL = "quadratic_bspline"
EVEN_INPUTS = ("phi", "u_y", "u_prev_y", "solid")  # mirror-even input channels
ODD_INPUTS = ("u_x", "u_prev_x")                    # mirror-odd input channels
OUTPUTS = ("velocity", "pressure")


@dataclass(frozen=True)
class GridSimSpec:
    """cell_size [length]; K: WCSPH steps of dt [s] per learned step of step_seconds [s];
    substeps B: grid velocities per learned step (time bundle); accel_scale A [length / s^2]:
    u*_b = U + b g delta + A delta r_b, delta = step_seconds / B; velocity_scale [length / s]
    divides the input velocities; pad [cells] around the fluid's bounding box; multiple: window
    sizes are multiples of it (the U-Net's pooling); flip: FLIP fraction (0: PIC); cfl: most
    cells a particle moves per advection sub-step; corrector_iterations and corrector_beta
    [cells^2] of the volume corrector (0 iterations: off), corrector_walls its wall condition
    ("neumann" or "density", `nnsph.gridsim.corrector`); output: what the network gives per
    sub-step, "velocity" (r_b, x and y: NeuralMPM-style) or "pressure" (a scalar p_b per sub-step,
    r_b = -grad p_b by central differences in cells: curl-free, projection-style)."""

    cell_size: float = 1.0
    kernel: str = KERNEL
    K: int = 33
    dt: float = 0.001
    step_seconds: float = 1.0 / 30.0
    substeps: int = 4
    accel_scale: float = 200.0
    velocity_scale: float = 10.0
    pad: int = 4
    multiple: int = 4
    flip: float = 0.0
    cfl: float = 0.5
    corrector_iterations: int = 2
    corrector_beta: float = 0.4
    corrector_walls: str = "neumann"
    output: str = "velocity"
    widths: tuple[int, ...] = (8, 16, 32)
    even_inputs: tuple[str, ...] = EVEN_INPUTS
    odd_inputs: tuple[str, ...] = ODD_INPUTS

    def __post_init__(self):
        if self.output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, got {self.output!r}")

    @property
    def net_outputs(self) -> tuple[int, int]:
        """(even, odd) output channels of the network: B r_y and B r_x, or B pressures."""
        return (self.substeps, self.substeps) if self.output == "velocity" else (self.substeps, 0)

    @property
    def delta(self) -> float:
        """Sub-step duration [s]."""
        return self.step_seconds / self.substeps

    def to_json(self) -> dict:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @staticmethod
    def from_json(d: dict) -> "GridSimSpec":
        names = {f.name for f in fields(GridSimSpec)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown gridsim spec keys {unknown}")
        return GridSimSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def with_runtime(self, **changes) -> "GridSimSpec":
        """A copy with run-time options changed (flip, cfl, corrector_*): ablations."""
        bad = sorted(set(changes) - {"flip", "cfl", "corrector_iterations", "corrector_beta", "corrector_walls"})
        if bad:
            raise ValueError(f"{bad} are not run-time options of a trained model")
        d = asdict(self)
        d.update(changes)
        return GridSimSpec(**d)


def steps_per_frame(spec: GridSimSpec, frame_seconds: float) -> int | None:
    """Learned steps per frame of `frame_seconds`, or None if it is not a whole number."""
    n = frame_seconds / spec.step_seconds
    r = round(n)
    return r if r >= 1 and math.isclose(n, r, rel_tol=1e-6) else None


def check_scene(spec: GridSimSpec, scene) -> int:
    """Refuse a scene the model does not fit (`ModelSpecError` naming the keys): another cell
    size, or a frame interval that is not a whole number of learned steps. Returns the learned
    steps per frame."""
    bad = []
    if not math.isclose(spec.cell_size, scene.dx, rel_tol=1e-9):
        bad.append(("cell_size", spec.cell_size, scene.dx))
    n = steps_per_frame(spec, 1.0 / scene.time.fps)
    if n is None:
        bad.append(("step_seconds", spec.step_seconds, f"a whole fraction of the scene's frame interval "
                                                       f"1/{scene.time.fps:g} s"))
    if bad:
        raise ModelSpecError(bad)
    return n
