"""Scene configuration: typed defaults -> TOML file -> command-line overrides.

Coordinates are in grid cells (floats allowed), so the obstacle flag grid describes solids
exactly (thesis 4.1.3, 4.4.1). Unknown keys, wrong types and out-of-range values are errors
that name the file, the key path and the allowed range.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class SceneError(ValueError):
    """A scene file or override is invalid; the message names file, key path and allowed range."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


Vec2 = tuple[float, float]


class Domain(_Strict):
    cells: tuple[int, int] = Field((64, 64), description="grid resolution nx, ny")
    cell_size: float = Field(1.0, gt=0, description="edge of a cell in length units")
    wall: int = Field(1, ge=1, le=8, description="cells of solid wall on every side")

    @field_validator("cells")
    @classmethod
    def _cells_range(cls, v):
        for n in v:
            if not 4 <= n <= 4096:
                raise ValueError(f"each entry must be in [4, 4096], got {n}")
        return v


class FluidBlock(_Strict):
    min: Vec2
    max: Vec2
    velocity: Vec2 = (0.0, 0.0)
    hydrostatic: bool = Field(False, description="start compressed to hydrostatic equilibrium under gravity -y")

    @model_validator(mode="after")
    def _ordered(self):
        if not (self.max[0] > self.min[0] and self.max[1] > self.min[1]):
            raise ValueError(f"max {list(self.max)} must exceed min {list(self.min)} in both axes")
        return self


class Obstacle(_Strict):
    min: tuple[int, int]
    max: tuple[int, int]

    @model_validator(mode="after")
    def _ordered(self):
        if not (self.max[0] > self.min[0] and self.max[1] > self.min[1]):
            raise ValueError(f"max {list(self.max)} must exceed min {list(self.min)} in both axes")
        return self


class Physics(_Strict):
    gravity: Vec2 = (0.0, -9.81)
    rest_density: float = Field(1000.0, gt=0, le=1e6)
    gamma: float = Field(7.0, ge=1.0, le=10.0, description="Tait exponent")
    sound_speed: float | Literal["auto"] = "auto"
    viscosity: float = Field(0.08, ge=0.0, le=10.0, description="artificial viscosity alpha")
    kernel: Literal["cubic_spline"] = "cubic_spline"
    boundary: Literal["no_slip", "free_slip"] = Field("no_slip", description="viscosity against wall particles or not")

    @field_validator("sound_speed")
    @classmethod
    def _c0(cls, v):
        if v != "auto" and not (0 < v <= 1e5):
            raise ValueError(f'must be "auto" or a number in (0, 1e5], got {v}')
        return v


class Time(_Strict):
    dt: float | Literal["auto"] = 0.001
    frames: int = Field(300, ge=1, le=100_000)
    fps: float = Field(30.0, gt=0, le=10_000)
    cfl: float = Field(0.4, gt=0, le=1.0, description="Courant number for dt = auto and the blow-up check")

    @field_validator("dt")
    @classmethod
    def _dt(cls, v):
        if v != "auto" and not (0 < v <= 1.0):
            raise ValueError(f'must be "auto" or a number in (0, 1], got {v}')
        return v


class Scene(_Strict):
    """A validated scene. All coordinates in cells; see `cell_size` for length units."""

    name: str = ""
    domain: Domain = Domain()
    fluid: tuple[FluidBlock, ...] = Field(..., min_length=1)
    obstacle: tuple[Obstacle, ...] = ()
    physics: Physics = Physics()
    time: Time = Time()

    # ---- derived quantities (length units unless noted) ----
    @property
    def dx(self) -> float:
        return self.domain.cell_size

    @property
    def h(self) -> float:
        """Smoothing length; one fluid particle per cell at rest, so h = cell_size."""
        return self.domain.cell_size

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.domain.cells)

    @property
    def g(self) -> np.ndarray:
        return np.asarray(self.physics.gravity, dtype=np.float64)

    def fluid_height(self) -> float:
        """H: highest fluid point above the domain floor (inner wall surface), length units."""
        top = max(b.max[1] for b in self.fluid)
        return (top - self.domain.wall) * self.dx

    def sound_speed(self) -> float:
        """c0 = 10 sqrt(2 |g| H) for "auto" (Becker & Teschner 2007: v_max^2 ~ 2 g H, Mach 0.1)."""
        if self.physics.sound_speed != "auto":
            return float(self.physics.sound_speed)
        gmag = float(np.hypot(*self.physics.gravity))
        v_max = max(math.sqrt(2.0 * gmag * self.fluid_height()),
                    max(math.hypot(*b.velocity) for b in self.fluid))
        return 10.0 * max(v_max, 1e-3)

    def stiffness(self) -> float:
        """Tait B = rho0 c0^2 / gamma (Becker & Teschner 2007, eq. 7)."""
        return self.physics.rest_density * self.sound_speed() ** 2 / self.physics.gamma

    def time_step(self) -> float:
        if self.time.dt != "auto":
            return float(self.time.dt)
        return self.time.cfl * self.h / self.sound_speed()

    def solid_mask(self) -> np.ndarray:
        """Boolean [nx, ny]: True for wall and obstacle cells."""
        nx, ny = self.shape
        w = self.domain.wall
        s = np.zeros((nx, ny), dtype=bool)
        s[:w, :] = s[-w:, :] = True
        s[:, :w] = s[:, -w:] = True
        for o in self.obstacle:
            s[max(o.min[0], 0):min(o.max[0], nx), max(o.min[1], 0):min(o.max[1], ny)] = True
        return s


# ---------------------------------------------------------------- validation & loading


def _fmt_loc(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _format_validation(err: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid scene"]
    for e in err.errors():
        loc = _fmt_loc(e["loc"])
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        ctx = e.get("ctx") or {}
        bounds = {k: ctx[k] for k in ("gt", "ge", "lt", "le") if k in ctx}
        if bounds:
            sym = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
            msg += " (allowed: " + ", ".join(f"{sym[k]} {v}" for k, v in bounds.items()) + ")"
        lines.append(f"  {loc or '<root>'}: {msg}; got {e.get('input')!r}")
    return "\n".join(lines)


def _check_geometry(scene: Scene, source: str) -> None:
    nx, ny = scene.shape
    w = scene.domain.wall
    solid = scene.solid_mask()
    for k, o in enumerate(scene.obstacle):
        if o.min[0] < 0 or o.min[1] < 0 or o.max[0] > nx or o.max[1] > ny:
            raise SceneError(f"{source}: obstacle[{k}] {list(o.min)}-{list(o.max)} lies outside the domain "
                             f"[0, {nx}] x [0, {ny}] cells")
    for k, b in enumerate(scene.fluid):
        if b.min[0] < w or b.min[1] < w or b.max[0] > nx - w or b.max[1] > ny - w:
            raise SceneError(f"{source}: fluid[{k}] {list(b.min)}-{list(b.max)} overlaps the wall or lies outside "
                             f"the fluid region [{w}, {nx - w}] x [{w}, {ny - w}] cells")
        pts = fluid_block_points(b)
        if len(pts) == 0:
            raise SceneError(f"{source}: fluid[{k}] {list(b.min)}-{list(b.max)} holds no particle "
                             "(blocks are seeded at cell centres; make it at least one cell wide)")
        ij = np.floor(pts).astype(int)
        if solid[ij[:, 0], ij[:, 1]].any():
            raise SceneError(f"{source}: fluid[{k}] {list(b.min)}-{list(b.max)} overlaps an obstacle")


def fluid_block_points(b: FluidBlock) -> np.ndarray:
    """Particle seeds of a block, one per cell centre inside [min, max), in cells [n, 2]."""
    xs = np.arange(math.floor(b.min[0]), math.ceil(b.max[0])) + 0.5
    ys = np.arange(math.floor(b.min[1]), math.ceil(b.max[1])) + 0.5
    xs = xs[(xs >= b.min[0]) & (xs < b.max[0])]
    ys = ys[(ys >= b.min[1]) & (ys < b.max[1])]
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([X.ravel(), Y.ravel()], axis=1)


def scene_from_dict(data: dict, source: str = "<scene>", default_name: str = "scene") -> Scene:
    try:
        scene = Scene.model_validate(data)
    except ValidationError as err:
        raise SceneError(_format_validation(err, source)) from None
    if not scene.name:
        scene = scene.model_copy(update={"name": default_name})
    _check_geometry(scene, source)
    return scene


def _parse_override(item: str) -> tuple[list[str], object]:
    if "=" not in item:
        raise SceneError(f"--set {item!r}: expected KEY=VALUE, e.g. physics.viscosity=0.1")
    key, raw = item.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # bare strings such as dt=auto
    return key.strip().split("."), value


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...]) -> dict:
    """Apply dotted KEY=VALUE overrides (TOML values) to a scene dict; returns a new dict."""
    import copy

    data = copy.deepcopy(data)
    for item in overrides:
        path, value = _parse_override(item)
        node = data
        for k in path[:-1]:
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise SceneError(f"--set {item!r}: {k} is not a table")
        node[path[-1]] = value
    return data


def bundled_scenes() -> dict[str, Path]:
    """Bundled scene names -> file paths (nnsph/scenes/*.toml)."""
    root = resources.files("nnsph") / "scenes"
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def resolve_scene_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise SceneError(f"{p}: no such scene file")
        return p
    scenes = bundled_scenes()
    if str(name_or_path) in scenes:
        return scenes[str(name_or_path)]
    raise SceneError(f"{name_or_path!r} is neither a scene file nor a bundled scene; "
                     f"bundled: {', '.join(sorted(scenes))}")


def load_scene(name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scene:
    """Load a bundled scene by name or a TOML file, apply overrides, validate."""
    path = resolve_scene_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"{path}: not valid TOML: {err}") from None
    data = apply_overrides(data, overrides)
    return scene_from_dict(data, source=str(path), default_name=path.stem)


def _toml_value(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def scene_to_toml(scene: Scene) -> str:
    """The resolved scene as TOML text (round-trips through `scene_from_dict`)."""
    d = scene.model_dump(mode="python")
    out = [f'name = "{d["name"]}"', ""]
    for table in ("domain",):
        out.append(f"[{table}]")
        out += [f"{k} = {_toml_value(v)}" for k, v in d[table].items()]
        out.append("")
    for arr in ("fluid", "obstacle"):
        for item in d[arr]:
            out.append(f"[[{arr}]]")
            out += [f"{k} = {_toml_value(v)}" for k, v in item.items()]
            out.append("")
    for table in ("physics", "time"):
        out.append(f"[{table}]")
        out += [f"{k} = {_toml_value(v)}" for k, v in d[table].items()]
        out.append("")
    return "\n".join(out)
