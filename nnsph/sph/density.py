"""SPH density summation (thesis section 3.1: rho_i = sum_j m_j W(x_i - x_j))."""

import math

from numba import njit, prange

from nnsph.sph.kernel import W


@njit(parallel=True, fastmath=True, cache=True)
def density(x, cell_start, xb, cell_start_b, inv, ncx, ncy, m, mb, h, rho_out):
    """Density rho_out[n] [mass/length^2] of fluid particles x[n, 2] (sorted by cell).

    Sums fluid neighbours (self included) with mass m and boundary particles xb[nb, 2]
    (sorted by cell, their own `cell_start_b`) with mass mb (Akinci et al. 2012).
    """
    r2max = 4.0 * h * h
    for i in prange(x.shape[0]):
        xi = x[i, 0]
        yi = x[i, 1]
        cx = min(max(int(xi * inv), 0), ncx - 1)
        cy = min(max(int(yi * inv), 0), ncy - 1)
        sf = 0.0
        sb = 0.0
        x0 = max(cx - 2, 0)
        x1 = min(cx + 2, ncx - 1) + 1
        for gy in range(max(cy - 2, 0), min(cy + 3, ncy)):
            row = gy * ncx
            for j in range(cell_start[row + x0], cell_start[row + x1]):
                dx = xi - x[j, 0]
                dy = yi - x[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max:
                    sf += W(math.sqrt(r2), h)
            for j in range(cell_start_b[row + x0], cell_start_b[row + x1]):
                dx = xi - xb[j, 0]
                dy = yi - xb[j, 1]
                r2 = dx * dx + dy * dy
                if r2 < r2max:
                    sb += W(math.sqrt(r2), h)
        rho_out[i] = m * sf + mb * sb
