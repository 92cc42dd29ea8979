"""Semi-implicit (symplectic) Euler: kick, collision enforcement, drift; plus blow-up checks."""

import math

from numba import njit, prange

from nnsph.sph.boundary import enforce_collisions


@njit(parallel=True, fastmath=True, cache=True)
def kick(v, f_p, a_visc, inv_m, gx, gy, dt):
    """v += dt (f_p / m + a_visc + g)."""
    for i in prange(v.shape[0]):
        v[i, 0] += dt * (f_p[i, 0] * inv_m + a_visc[i, 0] + gx)
        v[i, 1] += dt * (f_p[i, 1] * inv_m + a_visc[i, 1] + gy)


@njit(parallel=True, fastmath=True, cache=True)
def drift(x, v, dt):
    """x += dt v."""
    for i in prange(x.shape[0]):
        x[i, 0] += dt * v[i, 0]
        x[i, 1] += dt * v[i, 1]


def advance(x, v, f_p, a_visc, inv_m, g, dt, solid, inv_dx, clipped):
    """One semi-implicit Euler step in place: kick, collision enforcement (4.4.1), drift.
    Returns the number of particles whose velocity the collision enforcement clamped."""
    kick(v, f_p, a_visc, inv_m, g[0], g[1], dt)
    n_clipped = enforce_collisions(x, v, dt, solid, inv_dx, clipped)
    drift(x, v, dt)
    return n_clipped


# No fastmath in the checks below: it lets the compiler assume finite values and drop the tests.
@njit(cache=True)
def health(x, v, width, height):
    """(n_non_finite, max_speed, n_outside, first_bad_index) over particles: non-finite (NaN or
    inf) positions or velocities, the fastest finite speed, particles outside [0, width] x
    [0, height]; serial scan, O(n)."""
    n_nan = 0
    n_out = 0
    vmax2 = 0.0
    first = -1
    for i in range(x.shape[0]):
        a = x[i, 0]
        b = x[i, 1]
        s2 = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1]
        if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(v[i, 0]) and math.isfinite(v[i, 1])):
            n_nan += 1
            if first < 0:
                first = i
            continue
        if s2 > vmax2:
            vmax2 = s2
        if a < 0.0 or b < 0.0 or a > width or b > height:
            n_out += 1
            if first < 0:
                first = i
    return n_nan, math.sqrt(vmax2), n_out, first


@njit(cache=True)
def non_finite_forces(rho, p, f, a_visc):
    """(n_bad, field, first) over particles with a non-finite density rho [n] (field 0), pressure
    p [n] (1), pressure force f [n, 2] (2) or viscous acceleration a_visc [n, 2] (3); field and
    first are those of the first bad particle (-1, -1 when all are finite); serial scan, O(n)."""
    n_bad = 0
    field = -1
    first = -1
    for i in range(rho.shape[0]):
        k = -1
        if not math.isfinite(rho[i]):
            k = 0
        elif not math.isfinite(p[i]):
            k = 1
        elif not (math.isfinite(f[i, 0]) and math.isfinite(f[i, 1])):
            k = 2
        elif not (math.isfinite(a_visc[i, 0]) and math.isfinite(a_visc[i, 1])):
            k = 3
        if k >= 0:
            n_bad += 1
            if first < 0:
                first = i
                field = k
    return n_bad, field, first
