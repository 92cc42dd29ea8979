"""APIC grid fluid: a MAC-grid solver at the frame's time scale.

Modules by concept: `mac` (the staggered grid, cell and face flags), `transfer` (APIC / FLIP /
PIC particle <-> grid transfers), `viscosity` (WCSPH's viscosity on the grid), `projection`
(the pressure Poisson solve, MIC(0)-PCG), `multigrid` (multigrid-preconditioned CG for large
grids), `volume` (the density-error correction), `clumping` (the anti-clumping pass),
`advection` (grid -> particles, particle motion, walls), `step` (one sub-step and one frame),
`solver` (the `nnsph.solver.Solver`, run by `nnsph.run.simulate` like every solver). docs/apic.md
describes the method, its sources and its measured quality and speed. Everything is float64; kernels
are Numba functions of arrays.
"""

from nnsph.util.fastmath import NAN_SAFE as FASTMATH  # noqa: E402  (no nnan / ninf: a NaN stays a NaN)

# Measured (numba 0.68): with these five flags together math.isfinite(nan) compiles to True
# (each flag alone keeps it), so the health checks (`advection.health`) compile without fastmath.
