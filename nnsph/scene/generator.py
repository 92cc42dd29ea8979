"""Seeded random falling-fluid scenes (thesis section 5.1).

One block of fluid, centred horizontally, its bottom 0-10% of the domain height above the
floor, its height 15-20% and its width 20-30% of the domain, falling onto the floor.
"""

from __future__ import annotations

import numpy as np

from nnsph.scene.config import Scene, load_scene, scene_from_dict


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
