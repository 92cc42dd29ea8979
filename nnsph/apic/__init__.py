"""APIC grid fluid: a MAC-grid solver at the frame's time scale (issue 26).

Modules by concept: `mac` (the staggered grid, cell and face flags), `transfer` (APIC / FLIP /
PIC particle <-> grid transfers), `viscosity` (WCSPH's viscosity on the grid), `projection`
(the pressure Poisson solve, MIC(0)-PCG), `multigrid` (multigrid-preconditioned CG for large
grids), `volume` (the density-error correction), `clumping` (the anti-clumping pass),
`advection` (grid -> particles, particle motion, walls), `step` (one sub-step and one frame),
`solver` (the `nnsph.solver.Solver`), `record` (a plain frame loop into a Trajectory). docs/apic.md
describes the method, its sources and its measured quality and speed. Everything is float64; kernels
are Numba functions of arrays.
"""

# fastmath without nnan / ninf: a NaN must stay a NaN where a health check reads the result
FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}  # a set: Numba takes no frozenset
# Measured (numba 0.68): with these five flags together math.isfinite(nan) compiles to True
# (each flag alone keeps it), so the health checks (`advection.health`) compile without fastmath.
