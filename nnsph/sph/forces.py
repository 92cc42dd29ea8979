"""WCSPH pair forces: the symmetric pressure force and Monaghan's artificial viscosity.

Pressure force (thesis 3.1; Becker & Teschner 2007 eq. 5):
    f_i = -sum_j m_i m_j (p_i / rho_i^2 + p_j / rho_j^2) grad W_ij
Boundary particles b carry their own pressure, extrapolated from the fluid each step
(Adami, Hu & Adams 2012, eq. 27; `wall_pressure`):
    p_b = [sum_f p_f W_bf + g . sum_f rho_f (x_b - x_f) W_bf] / sum_f W_bf,
    rho_b = rho0 (p_b / B + 1)^(1 / gamma),
and push with -m_i m_b (p_i / rho_i^2 + p_b / rho_b^2) grad W_ib. Mirroring p_b = p_i leaves a
wall column without the hydrostatic gradient and pumped a circulation along the walls of a
resting pool; Akinci's one-sided p_i / rho_i^2 halves the floor's push, so the bottom rows
compress to twice their hydrostatic pressure. m_b = m: wall particles continue the fluid
lattice, so a fluid particle at rest beside a wall sums to rho0. The push of the walls is part
of the per-particle pressure force that the learned models use as ground truth.

Artificial viscosity (Becker & Teschner 2007 eqs. 11-12):
    a_i = -sum_j m_j Pi_ij grad W_ij,
    Pi_ij = -nu min(v_ij . x_ij, 0) / (|x_ij|^2 + eps h^2),  nu = 2 alpha h c0 / (rho_i + rho_j)
(the kernels accumulate pi = -Pi_ij, so a_i = +sum_j m_j pi_ij grad W_ij)
Against boundary particles only when `no_slip`, with the no-slip ghost velocity v_b = -v_i
(mirrored across the wall, Morris et al. 1997) and rho_b = rho_i.
"""

import math

from numba import njit, prange

from nnsph.sph.kernel import W, dW_over_r


@njit(parallel=True, fastmath=True, cache=True)
def wall_pressure(xb, x, rho, p, cell_start, inv, ncx, ncy, h, gx, gy, rho0, B, gamma, ab_out):
    """p_b / rho_b^2 of every boundary particle xb[nb, 2] from the fluid x[n, 2] (sorted by cell)."""
    r2max = 4.0 * h * h
    for b in prange(xb.shape[0]):
        xw = xb[b, 0]
        yw = xb[b, 1]
        cx = min(max(int(xw * inv), 0), ncx - 1)
        cy = min(max(int(yw * inv), 0), ncy - 1)
        sw = 0.0
        sp = 0.0
        sgx = 0.0
        sgy = 0.0
        x0 = max(cx - 2, 0)
        x1 = min(cx + 2, ncx - 1) + 1
        for gy_ in range(max(cy - 2, 0), min(cy + 3, ncy)):
            row = gy_ * ncx
            for j in range(cell_start[row + x0], cell_start[row + x1]):
                dx = xw - x[j, 0]
                dy = yw - x[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max:
                    w = W(math.sqrt(r2), h)
                    sw += w
                    sp += p[j] * w
                    sgx += rho[j] * dx * w
                    sgy += rho[j] * dy * w
        if sw > 0.0:
            pb = (sp + gx * sgx + gy * sgy) / sw
            pb = pb if pb > 0.0 else 0.0
        else:
            pb = 0.0
        rb = rho0 * (pb / B + 1.0) ** (1.0 / gamma)
        ab_out[b] = pb / (rb * rb)


@njit(inline="always", fastmath=True, cache=True)
def visc_pi(vdotx, r2, rho_sum, k, eps_h2):
    """-Pi_ij for an approaching pair (vdotx < 0), else 0; k = 2 alpha h c0."""
    if vdotx < 0.0:
        return k * vdotx / (rho_sum * (r2 + eps_h2))  # one division per pair, not two
    return 0.0


@njit(parallel=True, fastmath=True, cache=True)
def pressure_force(x, p_rho2, cell_start, xb, ab, cell_start_b, inv, ncx, ncy, m, mb, h, f_out):
    """Pressure force f_out[n, 2] [mass length / s^2] on fluid particles sorted by cell, from
    p_rho2[n] = p / rho^2 of the fluid and ab[nb] = p_b / rho_b^2 of the boundary particles."""
    r2max = 4.0 * h * h
    for i in prange(x.shape[0]):
        xi = x[i, 0]
        yi = x[i, 1]
        ai = p_rho2[i]
        cx = min(max(int(xi * inv), 0), ncx - 1)
        cy = min(max(int(yi * inv), 0), ncy - 1)
        fx = 0.0
        fy = 0.0
        bx = 0.0
        by = 0.0
        x0 = max(cx - 2, 0)
        x1 = min(cx + 2, ncx - 1) + 1
        for gy in range(max(cy - 2, 0), min(cy + 3, ncy)):
            row = gy * ncx
            for j in range(cell_start[row + x0], cell_start[row + x1]):
                dx = xi - x[j, 0]
                dy = yi - x[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max and j != i:
                    s = (ai + p_rho2[j]) * dW_over_r(math.sqrt(r2), h)
                    fx += s * dx
                    fy += s * dy
            for j in range(cell_start_b[row + x0], cell_start_b[row + x1]):
                dx = xi - xb[j, 0]
                dy = yi - xb[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max:
                    s = (ai + ab[j]) * dW_over_r(math.sqrt(r2), h)
                    bx += s * dx
                    by += s * dy
        f_out[i, 0] = -m * (m * fx + mb * bx)
        f_out[i, 1] = -m * (m * fy + mb * by)


@njit(parallel=True, fastmath=True, cache=True)
def viscosity(x, v, rho, cell_start, xb, cell_start_b, inv, ncx, ncy, m, mb, h, alpha, c0, no_slip, a_out):
    """Artificial-viscosity acceleration a_out[n, 2] [length / s^2], particles sorted by cell."""
    r2max = 4.0 * h * h
    eps_h2 = 0.01 * h * h
    k = 2.0 * alpha * h * c0
    for i in prange(x.shape[0]):
        xi = x[i, 0]
        yi = x[i, 1]
        cx = min(max(int(xi * inv), 0), ncx - 1)
        cy = min(max(int(yi * inv), 0), ncy - 1)
        ax = 0.0
        ay = 0.0
        x0 = max(cx - 2, 0)
        x1 = min(cx + 2, ncx - 1) + 1
        for gy in range(max(cy - 2, 0), min(cy + 3, ncy)):
            row = gy * ncx
            for j in range(cell_start[row + x0], cell_start[row + x1]):
                dx = xi - x[j, 0]
                dy = yi - x[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max and j != i:
                    vx = (v[i, 0] - v[j, 0]) * dx + (v[i, 1] - v[j, 1]) * dy
                    s = m * visc_pi(vx, r2, rho[i] + rho[j], k, eps_h2) * dW_over_r(math.sqrt(r2), h)
                    ax += s * dx
                    ay += s * dy
            if no_slip:
                for j in range(cell_start_b[row + x0], cell_start_b[row + x1]):
                    dx = xi - xb[j, 0]
                    dy = yi - xb[j, 1]
                    r2 = dx * dx + dy * dy
                    if r2 < r2max:
                        # ghost velocity -v_i mirrored across the wall: v_ib = 2 v_i
                        vx = 2.0 * (v[i, 0] * dx + v[i, 1] * dy)
                        s = mb * visc_pi(vx, r2, 2.0 * rho[i], k, eps_h2) * dW_over_r(math.sqrt(r2), h)
                        ax += s * dx
                        ay += s * dy
        a_out[i, 0] = ax
        a_out[i, 1] = ay


@njit(parallel=True, fastmath=True, cache=True)
def pressure_viscosity(x, v, rho, p_rho2, cell_start, xb, ab, cell_start_b, inv, ncx, ncy, m, mb, h, alpha, c0,
                       no_slip, f_out, a_out):
    """`pressure_force` and `viscosity` in one neighbour pass (same terms; tests check equality)."""
    r2max = 4.0 * h * h
    eps_h2 = 0.01 * h * h
    k = 2.0 * alpha * h * c0
    for i in prange(x.shape[0]):
        xi = x[i, 0]
        yi = x[i, 1]
        ai = p_rho2[i]
        cx = min(max(int(xi * inv), 0), ncx - 1)
        cy = min(max(int(yi * inv), 0), ncy - 1)
        fx = 0.0
        fy = 0.0
        bx = 0.0
        by = 0.0
        ax = 0.0
        ay = 0.0
        x0 = max(cx - 2, 0)
        x1 = min(cx + 2, ncx - 1) + 1
        for gy in range(max(cy - 2, 0), min(cy + 3, ncy)):
            row = gy * ncx
            for j in range(cell_start[row + x0], cell_start[row + x1]):
                dx = xi - x[j, 0]
                dy = yi - x[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max and j != i:
                    g = dW_over_r(math.sqrt(r2), h)
                    s = (ai + p_rho2[j]) * g
                    fx += s * dx
                    fy += s * dy
                    vx = (v[i, 0] - v[j, 0]) * dx + (v[i, 1] - v[j, 1]) * dy
                    s = m * visc_pi(vx, r2, rho[i] + rho[j], k, eps_h2) * g
                    ax += s * dx
                    ay += s * dy
            for j in range(cell_start_b[row + x0], cell_start_b[row + x1]):
                dx = xi - xb[j, 0]
                dy = yi - xb[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max:
                    g = dW_over_r(math.sqrt(r2), h)
                    s = (ai + ab[j]) * g
                    bx += s * dx
                    by += s * dy
                    if no_slip:
                        vx = 2.0 * (v[i, 0] * dx + v[i, 1] * dy)
                        s = mb * visc_pi(vx, r2, 2.0 * rho[i], k, eps_h2) * g
                        ax += s * dx
                        ay += s * dy
        f_out[i, 0] = -m * (m * fx + mb * bx)
        f_out[i, 1] = -m * (m * fy + mb * by)
        a_out[i, 0] = ax
        a_out[i, 1] = ay
