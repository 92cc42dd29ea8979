"""The generation config (`nnsph generate`, a TOML under nnsph/configs/ or a path): its schema,
validated strictly (unknown keys and out-of-range values are errors naming the file and key),
and its loading. `nnsph.data.generate` plans and runs what a config asks for.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError, field_validator, model_validator

from nnsph.io.text import read_toml
from nnsph.scene.config import Integer, Number, format_validation


class GenerateConfigError(ValueError):
    """A generation config is invalid; the message names the file and the key."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Source(_Strict):
    """One bundled/path scene, `random_falling` seeded random falling-fluid scenes (5.1), or
    `random_scenes` seeded scenes of `nnsph.scene.generator.random_scene` (falls, columns,
    layers, obstacles, several grid sizes)."""

    scene: str | None = None
    random_falling: Integer | None = Field(None, ge=1, le=10_000, description="number of random scenes")
    random_scenes: Integer | None = Field(None, ge=1, le=10_000, description="number of random scenes")
    seed: Integer = Field(0, ge=0)

    @model_validator(mode="after")
    def _one_kind(self):
        if sum(v is not None for v in (self.scene, self.random_falling, self.random_scenes)) != 1:
            raise ValueError("give exactly one of 'scene', 'random_falling' or 'random_scenes'")
        return self


class Augment(_Strict):
    rotations: tuple[Integer, ...] = (0,)
    gravity_multipliers: tuple[Number, ...] = (1.0,)

    @field_validator("rotations")
    @classmethod
    def _rot(cls, v):
        bad = [r for r in v if r not in (0, 90, 180, 270)]
        if bad or not v or len(set(v)) != len(v):
            raise ValueError(f"rotations must be distinct values of 0, 90, 180, 270; got {list(v)}")
        return v

    @field_validator("gravity_multipliers")
    @classmethod
    def _grav(cls, v):
        if not v or any(not (0 < g <= 100) for g in v):
            raise ValueError(f"gravity multipliers must be in (0, 100]; got {list(v)}")
        return v


class Split(_Strict):
    test_fraction: Number = Field(0.15, gt=0.0, lt=1.0)
    test_sims: tuple[Integer, ...] | None = None


class GenerateConfig(_Strict):
    name: str = ""
    pressure_source: Literal["pseudo", "actual"] = "pseudo"
    samples: Literal["cells", "frames"] = "cells"  # per-cell rows (thesis) or whole frames (nnsph.data.frames)
    # std of a Gaussian displacement [cells] of every particle before a frame's features and targets are
    # computed (both from the displaced state): training on disturbed states for rollouts
    position_noise: Number = Field(0.0, ge=0.0, le=0.5)
    frames: Integer | None = Field(None, ge=1, le=100_000, description="override every scene's frame count")
    fps: Number | None = Field(None, gt=0, le=10_000, description="override every scene's frame rate")
    # whole-frame samples also store every frame's fluid positions and velocities (unrotated only)
    particles: StrictBool = False
    p0: Number | Literal["auto"] = "auto"   # pseudo-pressure stiffness; auto: Tait B of the first source
    source: tuple[Source, ...] = Field(..., min_length=1)
    augment: Augment = Augment()
    split: Split = Split()



def bundled_configs() -> dict[str, Path]:
    root = resources.files("nnsph") / "configs"
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def load_config(name_or_path: str | Path) -> tuple[GenerateConfig, Path]:
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists():
        cfgs = bundled_configs()
        if str(name_or_path) not in cfgs:
            raise GenerateConfigError(f"{name_or_path!r} is neither a config file nor a bundled config; "
                                      f"bundled: {', '.join(sorted(cfgs))}")
        p = cfgs[str(name_or_path)]
    if not p.exists():
        raise GenerateConfigError(f"{p}: no such config file")
    data = read_toml(p, "generation config (TOML)", GenerateConfigError)
    try:
        cfg = GenerateConfig.model_validate(data)
    except ValidationError as err:
        raise GenerateConfigError(format_validation(err, str(p), "generation config")) from None
    if not cfg.name:
        cfg = cfg.model_copy(update={"name": p.stem})
    return cfg, p
