"""Initial fluid particles of a scene: one per cell centre of every fluid block."""

from __future__ import annotations

import numpy as np

from nnsph.scene.config import Scene, fluid_block_points


def hydrostatic_heights(z: np.ndarray, H: float, rho0: float, g: float, B: float, gamma: float) -> np.ndarray:
    """Heights z' above the block's floor of particles seeded at z in a block of height H,
    compressed so the density follows hydrostatic Tait: rho(d) = rho0 (1 + rho0 g d / B)^(1/gamma).

    Mass conservation per column: dz' = (rho0 / rho(d)) dz, integrated from the floor up.
    """
    s = np.linspace(0.0, H, 2049)
    ratio = (1.0 + rho0 * g * (H - s) / B) ** (-1.0 / gamma)        # rho0 / rho at height s
    zc = np.concatenate([[0.0], np.cumsum(0.5 * (ratio[1:] + ratio[:-1]) * np.diff(s))])
    return np.interp(z, s, zc)


def initial_fluid(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Seed positions [n, 2] (length units) and velocities of all fluid blocks, one per cell."""
    xs, vs = [], []
    for k, b in enumerate(scene.fluid):
        pts = fluid_block_points(b) * scene.dx
        if b.hydrostatic:
            gx, gy = scene.physics.gravity
            if gx != 0.0 or gy >= 0.0:
                raise ValueError(f"fluid[{k}].hydrostatic needs gravity along -y, got {list(scene.physics.gravity)}")
            y0, H = b.min[1] * scene.dx, (b.max[1] - b.min[1]) * scene.dx
            pts[:, 1] = y0 + hydrostatic_heights(pts[:, 1] - y0, H, scene.physics.rest_density, -gy,
                                                 scene.stiffness(), scene.physics.gamma)
        xs.append(pts)
        vs.append(np.tile(np.asarray(b.velocity, dtype=np.float64), (len(pts), 1)))
    x = np.concatenate(xs)
    # overlapping blocks seed the same cell centre twice: keep one particle per cell
    _, keep = np.unique(np.round(x / scene.dx, 6), axis=0, return_index=True)
    keep.sort()
    return np.ascontiguousarray(x[keep]), np.ascontiguousarray(np.concatenate(vs)[keep])
