"""Scene configuration: typed defaults -> TOML file -> command-line overrides.

Coordinates are in grid cells (floats allowed), so the obstacle flag grid describes solids
exactly (thesis 4.1.3, 4.4.1). Unknown keys, wrong types and out-of-range values are errors
that name the file, the key path and the allowed range. Types are strict where TOML would
let a mistake through: a boolean or a string is not a number, numbers are finite, and a
scene `name` (it names run folders) is a plain file name (`NAME_PATTERN`).
"""

from __future__ import annotations

import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StrictBool, ValidationError, field_validator, \
    model_validator

from nnsph.io.text import read_toml


class SceneError(ValueError):
    """A scene file or override is invalid; the message names file, key path and allowed range."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


def _number(v):
    """Reject what lax validation would turn into a number: booleans (true -> 1.0) and strings."""
    if isinstance(v, (bool, str)) or v is None:
        raise ValueError(f"expected a number, not a {type(v).__name__}")
    return v


# A finite float, never a bool or a string; an int, never a bool, a string or 2.5.
Number = Annotated[float, BeforeValidator(_number), Field(allow_inf_nan=False)]
Integer = Annotated[int, BeforeValidator(_number)]
Vec2 = tuple[Number, Number]

# Scene names become folder names (runs/<name>-<solver>): letters, digits and _ . + - only,
# not starting with a dot, so no name can climb out of the output root or hide a file.
NAME_PATTERN = r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,127}"


def safe_name(text: str) -> str:
    """`text` turned into a valid scene name: other characters become '_' (a file stem as default)."""
    name = re.sub(r"[^A-Za-z0-9_.+-]", "_", text)[:128]
    return name if re.fullmatch(NAME_PATTERN, name) else ("_" + name)[:128]


class Domain(_Strict):
    cells: tuple[Integer, Integer] = Field((64, 64), description="grid resolution nx, ny")
    cell_size: Number = Field(1.0, gt=0, le=1e6, description="edge of a cell in length units")
    wall: Integer = Field(1, ge=1, le=8, description="cells of solid wall on every side")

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
    hydrostatic: StrictBool = Field(False, description="start compressed to hydrostatic equilibrium under gravity -y")

    @model_validator(mode="after")
    def _ordered(self):
        if not (self.max[0] > self.min[0] and self.max[1] > self.min[1]):
            raise ValueError(f"max {list(self.max)} must exceed min {list(self.min)} in both axes")
        return self


class Obstacle(_Strict):
    min: tuple[Integer, Integer]
    max: tuple[Integer, Integer]

    @model_validator(mode="after")
    def _ordered(self):
        if not (self.max[0] > self.min[0] and self.max[1] > self.min[1]):
            raise ValueError(f"max {list(self.max)} must exceed min {list(self.min)} in both axes")
        return self


class Physics(_Strict):
    gravity: Vec2 = (0.0, -9.81)
    rest_density: Number = Field(1000.0, gt=0, le=1e6)
    gamma: Number = Field(7.0, ge=1.0, le=10.0, description="Tait exponent")
    sound_speed: Number | Literal["auto"] = "auto"
    viscosity: Number = Field(0.08, ge=0.0, le=10.0, description="artificial viscosity alpha")
    kernel: Literal["cubic_spline"] = "cubic_spline"
    boundary: Literal["no_slip", "free_slip"] = Field("no_slip", description="viscosity against wall particles or not")
    model_viscosity: Literal["grid", "sph"] = Field(
        "sph", description="viscosity of a learned/grid model step: sph (WCSPH's, with its neighbour search) "
                           "or grid (neighbour-free); WCSPH always uses its own")

    @field_validator("gravity")
    @classmethod
    def _g(cls, v):
        if any(abs(g) > 1e4 for g in v):
            raise ValueError(f"each component must be in [-1e4, 1e4], got {list(v)}")
        return v

    @field_validator("sound_speed")
    @classmethod
    def _c0(cls, v):
        if v != "auto" and not (0 < v <= 1e5):
            raise ValueError(f'must be "auto" or a number in (0, 1e5], got {v}')
        return v


class Time(_Strict):
    dt: Number | Literal["auto"] = 0.001
    frames: Integer = Field(300, ge=1, le=100_000)
    fps: Number = Field(30.0, gt=0, le=10_000)
    cfl: Number = Field(0.4, gt=0, le=1.0, description="Courant number for dt = auto and the blow-up check")

    @field_validator("dt")
    @classmethod
    def _dt(cls, v):
        if v != "auto" and not (0 < v <= 1.0):
            raise ValueError(f'must be "auto" or a number in (0, 1], got {v}')
        return v


class Scene(_Strict):
    """A validated scene. All coordinates in cells; see `cell_size` for length units."""

    name: str = Field("", pattern=f"^(|{NAME_PATTERN})$",
                      description="letters, digits, _ . + - (at most 128, not starting with a dot)")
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


# pydantic names the members of a union in the error location ("literal['auto']",
# "function-after[...]"); they are not keys of the file
_UNION_TAG = re.compile(r"^(literal\[|function-(after|before|wrap|plain)\[|(float|int|str|bool)$)")


def _fmt_loc(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif not _UNION_TAG.match(str(part)):
            out += ("." if out else "") + str(part)
    return out


def _message(e: dict) -> str:
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        msg = "unknown key"
    elif e["type"] == "string_pattern_mismatch":
        msg = "must be letters, digits and _ . + - only (at most 128, not starting with a dot)"
    ctx = e.get("ctx") or {}
    bounds = {k: ctx[k] for k in ("gt", "ge", "lt", "le") if k in ctx}
    if bounds:
        sym = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
        msg += " (allowed: " + ", ".join(f"{sym[k]} {v}" for k, v in bounds.items()) + ")"
    return msg


def _short(text: str, limit: int = 200) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def format_validation(err: ValidationError, source: str, what: str = "scene") -> str:
    """The errors of `err` as ``SOURCE: invalid WHAT`` and one line per key path, with the allowed
    range; the failures of a union's members are joined with 'or'."""
    by_loc: dict[str, tuple[list[str], object]] = {}
    for e in err.errors():
        loc = _fmt_loc(e["loc"]) or "<root>"
        msgs, _ = by_loc.setdefault(loc, ([], e.get("input")))
        msg = _message(e)
        if msg not in msgs:
            msgs.append(msg)
    lines = [f"{source}: invalid {what}"]
    lines += [f"  {loc}: {' or '.join(msgs)}; got {_short(repr(value))}" for loc, (msgs, value) in by_loc.items()]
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
    """Validate a scene dict; `default_name` (made safe) names a scene without a `name`."""
    if not isinstance(data, dict):
        raise SceneError(f"{source}: a scene is a TOML table, got {type(data).__name__}")
    try:
        scene = Scene.model_validate(data)
    except ValidationError as err:
        raise SceneError(format_validation(err, source)) from None
    if not scene.name:
        scene = scene.model_copy(update={"name": safe_name(default_name)})
    _check_geometry(scene, source)
    return scene


def _parse_override(item: str) -> tuple[list[str], object]:
    if "=" not in item:
        raise SceneError(f"--set {item!r}: expected KEY=VALUE, e.g. physics.viscosity=0.1")
    key, raw = item.split("=", 1)
    path = [k.strip() for k in key.split(".")]
    if not all(path):
        raise SceneError(f"--set {item!r}: {key.strip()!r} is not a dotted key path such as physics.viscosity")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # bare strings such as dt=auto
    return path, value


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
                raise SceneError(f"--set {item!r}: {k} is not a table (arrays of tables such as fluid "
                                 "cannot be set with --set)")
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
        if p.is_dir():
            raise SceneError(f"{p}: is a folder, expected a scene file (TOML)")
        return p
    scenes = bundled_scenes()
    if str(name_or_path) in scenes:
        return scenes[str(name_or_path)]
    raise SceneError(f"{name_or_path!r} is neither a scene file nor a bundled scene; "
                     f"bundled: {', '.join(sorted(scenes))}")


def load_scene(name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scene:
    """Load a bundled scene by name or a TOML file, apply overrides, validate."""
    path = resolve_scene_path(name_or_path)
    data = read_toml(path, "scene file (TOML)", SceneError)
    data = apply_overrides(data, overrides)
    return scene_from_dict(data, source=str(path), default_name=path.stem)


_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def toml_string(text: str) -> str:
    """`text` as a TOML basic string: quotes, backslashes and control characters escaped."""
    out = []
    for ch in text:
        if ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(v) -> str:
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def scene_to_toml(scene: Scene) -> str:
    """The resolved scene as TOML text (round-trips through `scene_from_dict`)."""
    d = scene.model_dump(mode="python")
    out = [f"name = {toml_string(d['name'])}", ""]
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
