"""Property tests: mutated scenes, generation configs and --set strings thrown at the loaders and at
the CLI entry. No traceback escapes; every rejection names a key or a file; what is accepted is
finite, typed as declared, and its written scene.toml loads back to the same scene."""

import copy
import math
import tomllib
from pathlib import Path

from hypothesis import HealthCheck, given, settings, strategies as st
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.data.generate import GenerateConfigError, bundled_configs, load_config
from nnsph.scene.config import SceneError, bundled_scenes, load_scene, scene_from_dict, scene_to_toml, toml_string

SCENES = {name: tomllib.loads(path.read_text()) for name, path in bundled_scenes().items()}
CONFIGS = {name: tomllib.loads(path.read_text()) for name, path in bundled_configs().items()}
TINY = {"name": "tiny", "domain": {"cells": [16, 16], "wall": 1}, "fluid": [{"min": [9, 1], "max": [15, 6]}],
        "physics": {"sound_speed": 100.0}, "time": {"frames": 2}}
SCENE_KEYS = {"name", "domain", "cells", "cell_size", "wall", "fluid", "min", "max", "velocity", "hydrostatic",
              "obstacle", "physics", "gravity", "rest_density", "gamma", "sound_speed", "viscosity", "kernel",
              "boundary", "time", "dt", "frames", "fps", "cfl"}
CONFIG_KEYS = {"name", "pressure_source", "samples", "position_noise", "frames", "p0", "source", "scene",
               "random_falling", "seed", "augment", "rotations", "gravity_multipliers", "split", "test_fraction",
               "test_sims", "random_scenes", "fps", "particles"}
FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

scalars = st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from(["auto", "cubic_spline", "free_slip", "pseudo", "", "../x", 'a"b', "dam_break"]),
                    st.text(max_size=6))
# mostly scalars (near-valid documents), sometimes nested lists and tables
values = st.one_of(scalars, st.lists(scalars, min_size=2, max_size=2), st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=3) | st.dictionaries(
        st.sampled_from(sorted(SCENE_KEYS | CONFIG_KEYS | {"bogus"})), inner, max_size=2), max_leaves=6))


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{toml_string(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


def toml_dump(d: dict) -> str:
    return "".join(f"{toml_string(k)} = {toml_value(v)}\n" for k, v in d.items())


def _paths(node, prefix=()):
    yield prefix
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        yield from _paths(v, (*prefix, k))


@st.composite
def mutated(draw, bases: dict):
    """A base document with 1-3 mutations: a value replaced, a key deleted, a key added."""
    d = copy.deepcopy(draw(st.sampled_from(sorted(bases.items())))[1])
    touched = set()
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from([p for p in _paths(d) if p]))
        *head, last = path
        node = d
        for k in head:
            node = node[k]
        op = draw(st.sampled_from(["replace", "delete", "add"]))
        if op == "add" and isinstance(node, dict):
            last = draw(st.sampled_from(sorted(SCENE_KEYS | CONFIG_KEYS | {"bogus", "extra"})))
            op = "replace"
        if op == "delete" and isinstance(node, dict):
            del node[last]
        else:
            node[last] = draw(values)
        touched |= {str(k) for k in path if isinstance(k, str)} | {str(last)}
    return d, touched


def names_a_key(message: str, keys: set[str]) -> bool:
    return any(k in message for k in keys)


STRING_KEYS = {"name", "kernel", "boundary", "sound_speed", "dt"}  # the only keys a string may fill


def _leaves(node, path=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _leaves(v, (*path, i))
    else:
        yield path, node


def assert_no_lax_coercion(data: dict) -> None:
    """An accepted document had no boolean where a number belongs, nor a string."""
    for path, v in _leaves(data):
        keys = [k for k in path if isinstance(k, str)]
        if isinstance(v, bool):
            assert keys[-1] == "hydrostatic", path
        elif isinstance(v, str):
            assert keys[-1] in STRING_KEYS, path


def assert_accepted_scene_is_sound(scene) -> None:
    nums = [*scene.physics.gravity, scene.physics.rest_density, scene.physics.gamma, scene.physics.viscosity,
            scene.domain.cell_size, scene.time.fps, scene.time.cfl]
    nums += [c for b in scene.fluid for c in (*b.min, *b.max, *b.velocity)]
    assert all(type(x) is float and math.isfinite(x) for x in nums)
    assert all(type(n) is int for n in (*scene.domain.cells, scene.domain.wall, scene.time.frames))
    assert all(type(b.hydrostatic) is bool for b in scene.fluid)
    assert scene_from_dict(tomllib.loads(scene_to_toml(scene)), default_name="other") == scene


@FUZZ
@given(case=mutated(SCENES))
def test_mutated_scenes_load_or_are_rejected_naming_file_and_key(tmp_path_factory, case):
    data, touched = case
    path = tmp_path_factory.mktemp("scene") / "mutated.toml"
    path.write_text(toml_dump(data))
    try:
        scene = load_scene(path)
    except SceneError as err:
        msg = str(err)
        assert msg.startswith(str(path)) and names_a_key(msg, SCENE_KEYS | touched), msg
    else:
        assert_no_lax_coercion(data)
        assert_accepted_scene_is_sound(scene)


@FUZZ
@given(case=mutated(CONFIGS))
def test_mutated_generation_configs_load_or_are_rejected_naming_file_and_key(tmp_path_factory, case):
    data, touched = case
    path = tmp_path_factory.mktemp("cfg") / "mutated.toml"
    path.write_text(toml_dump(data))
    try:
        cfg, _ = load_config(path)
    except GenerateConfigError as err:
        msg = str(err)
        assert msg.startswith(str(path)) and names_a_key(msg, CONFIG_KEYS | touched), msg
    else:
        for path, v in _leaves(data):  # no boolean or string stood for a number
            keys = [k for k in path if isinstance(k, str)]
            assert (not isinstance(v, bool) or keys[-1] == "particles") and (not isinstance(v, str) or keys[-1] in
                                                {"name", "pressure_source", "samples", "p0", "scene"}), path
        assert all(math.isfinite(g) and type(g) is float for g in cfg.augment.gravity_multipliers)
        assert all(type(r) is int for r in cfg.augment.rotations)


dotted = st.sampled_from(["physics.gravity", "physics.rest_density", "physics.sound_speed", "physics.viscosity",
                          "physics.boundary", "domain.cells", "domain.wall", "domain.cell_size", "time.dt",
                          "time.frames", "time.fps", "time.cfl", "name", "fluid", "physics", "physics.bogus",
                          "bogus.key", "physics..gamma", ".x", "time.dt.x"])
set_strings = st.one_of(
    st.builds(lambda k, v: f"{k}={toml_value(v)}", dotted, values),
    st.builds(lambda k, v: f"{k}={v}", dotted, st.text(max_size=8)),
    st.text(max_size=12))


@FUZZ
@given(items=st.lists(set_strings, min_size=1, max_size=3))
def test_set_strings_apply_or_are_rejected_naming_a_key(items):
    try:
        scene = load_scene("resting_fluid", items)
    except SceneError as err:
        msg = str(err)
        assert "--set" in msg or names_a_key(msg, SCENE_KEYS | {"bogus"}), msg
    else:
        assert_accepted_scene_is_sound(scene)


small = st.one_of(st.booleans(), st.integers(-3, 40), st.floats(-50, 50), st.sampled_from([math.nan, math.inf]),
                  st.sampled_from(["auto", "x", ""]), st.lists(st.one_of(st.integers(-3, 40), st.floats(-5, 40)),
                                                              max_size=3))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(items=st.lists(st.builds(lambda k, v: f"{k}={toml_value(v)}", dotted, small) | st.text(max_size=10),
                      max_size=3),
       drop=st.sampled_from([None, "physics", "time", "name", "fluid"]))
def test_cli_entry_never_shows_a_traceback(tmp_path_factory, items, drop):
    root = tmp_path_factory.mktemp("cli")
    data = {k: v for k, v in TINY.items() if k != drop}
    (root / "s.toml").write_text(toml_dump(data))
    args = ["simulate", str(root / "s.toml"), "--frames", "1", "--quiet", "--out", str(root / "out")]
    r = CliRunner().invoke(app, [*args, *(a for item in items for a in ("--set", item))])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.output
    assert r.exit_code in (0, 1, 2) and "Traceback" not in r.output, r.output
    if r.exit_code == 2:
        assert str(root / "s.toml") in r.output or "--set" in r.output or "Usage" in r.output, r.output
    if r.exit_code == 0:
        assert (root / "out" / "trajectory.h5").is_file()
        assert load_scene(Path(root / "out" / "scene.toml")).name == load_scene(root / "s.toml", items).name
