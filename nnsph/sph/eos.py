"""Tait equation of state (Becker & Teschner 2007, eq. 6; thesis section 3.1)."""

from numba import njit, prange


@njit(inline="always", fastmath=True, cache=True)
def tait(rho, rho0, B, gamma):
    """p = B ((rho / rho0)^gamma - 1), clamped at 0 (no negative pressure; thesis 4.1.2)."""
    p = B * ((rho / rho0) ** gamma - 1.0)
    return p if p > 0.0 else 0.0


@njit(parallel=True, fastmath=True, cache=True)
def pressure(rho, rho0, B, gamma, p_out):
    """Per-particle pressure p_out[n] [force/length] from densities rho[n]."""
    for i in prange(rho.shape[0]):
        p_out[i] = tait(rho[i], rho0, B, gamma)
