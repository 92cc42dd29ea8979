"""Grid quantities of the neural model (thesis section 4.1).

`transfer` moves values between particles and cell centres: kernel splats (density grid,
pressure grids; thesis 4.1.1, by distribution or gathering, Figure 4.2) and bilinear
interpolation in both directions (thesis 4.1.2, 4.1.4). `features` builds the pseudo
pressure, the flag grid, the 18-value feature vector of each cell, the 90-degree rotations
of the augmentation (thesis 5.2) and `GridWorkspace`, the allocation-free per-step bundle.

Conventions (docs/CONTRIBUTING_NOTES.md): grids are (nx, ny) float64 indexed [i, j] with i
along x; cell (i, j) has its centre at ((i + 0.5) dx, (j + 0.5) dx); flat cell index
c = i * ny + j; vector grids are (nx, ny, 2).
"""
