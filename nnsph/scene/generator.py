"""Seeded random scenes for training data.

`random_falling_scene` is the thesis's section 5.1 scene: one block of fluid, centred
horizontally, its bottom 0-10% of the domain height above the floor, its height 15-20% and its
width 20-30% of the domain, falling onto the floor.

`random_scene` draws from a wider family for models that must generalise over layouts and grid
sizes: a block falling from a height, a column released against a side wall (a dam break), or a
shallow layer with a block falling into it, on grids of 40-96 x 40-72 cells, with 0-2 random
obstacles on the floor. 48 x 48 and 128 x 64 grids are never drawn (kept for judging).
"""

from __future__ import annotations

import numpy as np

from nnsph.scene.config import Scene, load_scene, scene_from_dict

RANDOM_WIDTHS = (40, 56, 64, 72, 80, 96)   # cells
RANDOM_HEIGHTS = (40, 56, 64, 72)          # cells
RANDOM_KINDS = ("fall", "column", "layer_fall")


def random_falling_scene(seed: int, base: str = "falling_fluid") -> Scene:
    """The bundled `base` scene with its fluid replaced by one random block drawn from `seed`."""
    scene = load_scene(base)
    nx, ny = scene.shape
    w = scene.domain.wall
    inner_w, inner_h = nx - 2 * w, ny - 2 * w
    rng = np.random.default_rng(seed)
    width = round(rng.uniform(0.20, 0.30) * inner_w)
    height = round(rng.uniform(0.15, 0.20) * inner_h)
    lift = round(rng.uniform(0.0, 0.10) * inner_h)
    x0 = w + (inner_w - width) // 2
    y0 = w + lift
    data = scene.model_dump(mode="python")
    data["name"] = f"random_falling_{seed}"
    data["fluid"] = [{"min": [float(x0), float(y0)], "max": [float(x0 + width), float(y0 + height)]}]
    data["physics"]["sound_speed"] = "auto"
    return scene_from_dict(data, source=f"random_falling_scene(seed={seed})")


def _obstacles(rng, nx: int, n: int) -> list[dict]:
    """n boxes on the floor (wall 1), 2-6 cells wide, 2-10 high, in the middle 70% of the width."""
    out = []
    for _ in range(n):
        w = int(rng.integers(2, 7))
        h = int(rng.integers(2, 11))
        x0 = int(rng.integers(int(0.15 * nx), int(0.85 * nx) - w))
        out.append({"min": [x0, 1], "max": [x0 + w, 1 + h]})
    return out


def _free(block: tuple[float, float, float, float], obstacles: list[dict]) -> bool:
    x0, y0, x1, y1 = block
    return all(x1 <= o["min"][0] or x0 >= o["max"][0] or y1 <= o["min"][1] or y0 >= o["max"][1]
               for o in obstacles)


def random_scene(seed: int) -> Scene:
    """One random scene drawn from `seed` (see the module docstring); wall 1, cell size 1,
    gravity -9.81 along y, c0 "auto", dt 1 ms, 30 fps."""
    rng = np.random.default_rng(seed)
    while True:
        nx = int(rng.choice(RANDOM_WIDTHS))
        ny = int(rng.choice(RANDOM_HEIGHTS))
        if (nx, ny) != (48, 48):
            break
    kind = RANDOM_KINDS[int(rng.integers(len(RANDOM_KINDS)))]
    iw, ih = nx - 2, ny - 2
    for _ in range(100):
        obstacles = _obstacles(rng, nx, int(rng.integers(0, 3)))
        fluid = []
        if kind == "fall":
            w = rng.uniform(0.15, 0.35) * iw
            h = rng.uniform(0.12, 0.30) * ih
            x0 = 1 + rng.uniform(0.0, iw - w)
            y0 = 1 + rng.uniform(0.0, 0.45) * ih
            fluid.append((x0, y0, x0 + w, min(y0 + h, ny - 1.0)))
        elif kind == "column":
            w = rng.uniform(0.15, 0.40) * iw
            h = rng.uniform(0.30, 0.75) * ih
            x0 = 1.0 if rng.random() < 0.5 else nx - 1.0 - w
            fluid.append((x0, 1.0, x0 + w, 1.0 + h))
        else:
            d = rng.uniform(0.08, 0.20) * ih
            fluid.append((1.0, 1.0, nx - 1.0, 1.0 + d))
            w = rng.uniform(0.15, 0.30) * iw
            h = rng.uniform(0.10, 0.20) * ih
            x0 = 1 + rng.uniform(0.0, iw - w)
            y0 = 1.0 + d + rng.uniform(0.15, 0.40) * ih
            fluid.append((x0, y0, x0 + w, min(y0 + h, ny - 1.0)))
            obstacles = [o for o in obstacles if o["max"][1] < 1.0 + d - 1.0] if obstacles else []
        blocks = [tuple(round(c) for c in b) for b in fluid]
        if all(b[2] - b[0] >= 2 and b[3] - b[1] >= 2 and _free(b, obstacles) for b in blocks):
            break
    data = {
        "name": f"random_{kind}_{seed}",
        "domain": {"cells": [nx, ny], "cell_size": 1.0, "wall": 1},
        "fluid": [{"min": [float(b[0]), float(b[1])], "max": [float(b[2]), float(b[3])],
                   **({"hydrostatic": True} if kind == "layer_fall" and k == 0 else {})}
                  for k, b in enumerate(blocks)],
        "obstacle": obstacles,
        "physics": {"gravity": [0.0, -9.81], "rest_density": 1000.0, "gamma": 7.0, "sound_speed": "auto",
                    "viscosity": 0.08},
        "time": {"dt": 0.001, "frames": 300, "fps": 30},
    }
    return scene_from_dict(data, source=f"random_scene(seed={seed})")
