"""Physical and numerical parameters of one run, resolved once from the scene."""

from __future__ import annotations

from dataclasses import dataclass

from nnsph.scene.config import Scene
from nnsph.sph.boundary import particle_mass


@dataclass(frozen=True)
class SPHParams:
    """Physical and numerical parameters of one run (length units, seconds, mass units)."""

    dx: float          # cell size = particle spacing at rest
    h: float           # smoothing length (= dx); kernel support 2h
    m: float           # fluid particle mass, calibrated so the rest lattice sums to rho0
    mb: float          # boundary particle mass (same lattice, same mass)
    rho0: float
    gamma: float
    B: float           # Tait stiffness rho0 c0^2 / gamma
    c0: float          # numerical sound speed
    alpha: float       # artificial viscosity
    no_slip: bool      # viscosity against boundary particles
    gravity: tuple[float, float]
    dt: float
    cfl: float
    width: float       # domain extent, length units
    height: float

    @staticmethod
    def from_scene(scene: Scene) -> "SPHParams":
        dx = scene.dx
        m = particle_mass(scene.physics.rest_density, scene.h, dx)
        nx, ny = scene.shape
        return SPHParams(
            dx=dx, h=scene.h, m=m, mb=m, rho0=scene.physics.rest_density, gamma=scene.physics.gamma,
            B=scene.stiffness(), c0=scene.sound_speed(), alpha=scene.physics.viscosity,
            no_slip=scene.physics.boundary == "no_slip", gravity=tuple(scene.physics.gravity),
            dt=scene.time_step(), cfl=scene.time.cfl, width=nx * dx, height=ny * dx,
        )

    @property
    def max_speed(self) -> float:
        """Fastest particle speed the CFL condition admits: cfl h / dt."""
        return self.cfl * self.h / self.dt
