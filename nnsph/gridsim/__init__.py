"""Learned grid simulator at the flow's time scale (NeuralMPM-style).

One learned step spans K WCSPH steps (K = 33: one 30 fps frame). Modules, one per concept:

- `spec`: the model's `GridSimSpec` (grid, time bundle, scales, corrector) and its check
  against a scene;
- `grid`: the fluid's window on the scene's cell grid, quadratic B-spline particle-to-grid
  state (volume fraction, velocity, previous velocity, solid flags) and no-penetration;
- `particles`: RK2 advection with the interpolated grid velocity, projection out of solids;
- `corrector`: the neighbour-free, compression-only volume corrector;
- `step`: one learned step at run time (Numba kernels + the network's forward pass);
- `differentiable`: the same step in torch, for training;
- `solver`: the `nnsph.solver.Solver` that steps a scene's frames (`GridSimSolver`).
"""
