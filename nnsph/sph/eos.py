"""Tait equation of state (Becker & Teschner 2007, eq. 6; thesis section 3.1)."""

from numba import njit, prange


@njit(inline="always", fastmath=True, cache=True)
def power(x, gamma):
    """x^gamma, by repeated multiplication when gamma is a whole number (6x faster than pow)."""
    k = int(gamma)
    if k == gamma and 0 < k <= 16:
        r = x
        for _ in range(k - 1):
            r *= x
        return r
    return x ** gamma


@njit(inline="always", fastmath=True, cache=True)
def tait(rho, rho0, B, gamma):
    """p = B ((rho / rho0)^gamma - 1), clamped at 0 (no negative pressure; thesis 4.1.2)."""
    p = B * (power(rho / rho0, gamma) - 1.0)
    return p if p > 0.0 else 0.0


@njit(parallel=True, fastmath=True, cache=True)
def pressure(rho, rho0, B, gamma, p_out, p_rho2_out):
    """Per-particle pressure p_out[n] [force/length] from densities rho[n], and p / rho^2
    (the per-particle factor of the symmetric pressure force, so the pair loop divides nothing)."""
    for i in prange(rho.shape[0]):
        p = tait(rho[i], rho0, B, gamma)
        p_out[i] = p
        p_rho2_out[i] = p / (rho[i] * rho[i])
