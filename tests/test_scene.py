"""Scene files: validation errors name file, key path and range; overrides; round trip."""

import numpy as np
import pytest

from nnsph.scene.config import SceneError, load_scene, scene_from_dict, scene_to_toml, bundled_scenes
from nnsph.scene.generator import random_falling_scene
from nnsph.scene.seeding import initial_fluid


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = """
[domain]
cells = [32, 32]
[[fluid]]
min = [1.0, 1.0]
max = [9.0, 9.0]
"""


def test_bundled_scenes_match_thesis_setup():
    assert {"dam_break", "resting_fluid", "falling_fluid"} <= set(bundled_scenes())
    for name in ("dam_break", "resting_fluid", "falling_fluid"):
        s = load_scene(name)
        assert s.shape == (64, 64) and s.time.dt == 0.001 and s.time.frames == 300 and s.time.fps == 30
    assert load_scene("dam_break").stiffness() == pytest.approx(9e6, rel=0.02)   # B = 9e6, issue 7


def test_default_name_is_file_stem(tmp_path):
    s = load_scene(write(tmp_path, BASE, "my_pool.toml"))
    assert s.name == "my_pool"


@pytest.mark.parametrize("snippet, expect", [
    ("[physics]\ngamma = 12.0", ["physics.gamma", "<= 10"]),
    ("[physics]\nviscosity = -1.0", ["physics.viscosity", ">= 0"]),
    ("[physics]\nsurface_tension = 1.0", ["physics.surface_tension", "unknown key"]),
    ("[time]\nframes = \"many\"", ["time.frames"]),
    ("[domain]\nwall = 0", []),
])
def test_errors_name_file_key_and_range(tmp_path, snippet, expect):
    text = BASE + "\n" + snippet if not snippet.startswith("[domain]") else BASE.replace("[domain]", "[domain]\nwall = 0")
    p = write(tmp_path, text)
    with pytest.raises(SceneError) as e:
        load_scene(p)
    msg = str(e.value)
    assert str(p) in msg
    for part in expect or ["domain.wall", ">= 1"]:
        assert part in msg


def test_fluid_overlapping_obstacle_or_wall_names_the_block(tmp_path):
    p = write(tmp_path, BASE + "\n[[obstacle]]\nmin = [4, 1]\nmax = [6, 5]\n")
    with pytest.raises(SceneError, match=r"fluid\[0\].*overlaps an obstacle"):
        load_scene(p)
    p = write(tmp_path, BASE.replace("min = [1.0, 1.0]", "min = [0.0, 1.0]"))
    with pytest.raises(SceneError, match=r"fluid\[0\].*wall"):
        load_scene(p)
    p = write(tmp_path, BASE.replace("max = [9.0, 9.0]", "max = [40.0, 9.0]"))
    with pytest.raises(SceneError, match=r"fluid\[0\]"):
        load_scene(p)


def test_overrides_and_round_trip():
    s = load_scene("dam_break", ["physics.viscosity=0.1", "time.dt=\"auto\"", "time.frames=5"])
    assert s.physics.viscosity == 0.1 and s.time.dt == "auto" and s.time.frames == 5
    assert s.time_step() == pytest.approx(0.4 / s.sound_speed())
    import tomllib

    again = scene_from_dict(tomllib.loads(scene_to_toml(s)))
    assert again == s
    with pytest.raises(SceneError, match="KEY=VALUE"):
        load_scene("dam_break", ["physics.viscosity"])


def test_one_particle_per_cell_and_auto_sound_speed():
    s = load_scene("dam_break")
    x, v = initial_fluid(s)
    assert len(x) == 16 * 32
    assert np.allclose(x % 1.0, 0.5)
    H = 32.0
    assert s.sound_speed() == pytest.approx(10 * np.sqrt(2 * 9.81 * H))


@pytest.mark.parametrize("seed", range(8))
def test_random_falling_scenes_follow_thesis_ranges(seed):
    s = random_falling_scene(seed)
    b = s.fluid[0]
    inner = 62
    w, hgt = b.max[0] - b.min[0], b.max[1] - b.min[1]
    assert 0.2 * inner - 0.5 <= w <= 0.3 * inner + 0.5
    assert 0.15 * inner - 0.5 <= hgt <= 0.2 * inner + 0.5
    assert 0 <= b.min[1] - 1 <= 0.1 * inner + 0.5
    assert abs((b.min[0] + b.max[0]) / 2 - 32) <= 0.5
    assert random_falling_scene(seed) == s          # seeded
