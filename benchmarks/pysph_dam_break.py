"""PySPH's 2D dam break (`pysph.examples.dam_break_2d`, WCSPH scheme) at a given fluid particle
count with the same kernel support as nnsph (cubic spline, h = dx: support 2 dx); prints one
JSON line {"n_fluid", "threads", "ms_per_step", "steps"}. Run by `benchmarks/wcsph.py` with an
interpreter that has PySPH (it need not be nnsph's):

    python benchmarks/pysph_dam_break.py --n 80000 --threads 2 [--steps 100] [--warmup 20]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, required=True, help="fluid particles (the column is 1 x 2: n = 2 / dx^2)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=20)
    a = ap.parse_args()
    os.environ["OMP_NUM_THREADS"] = str(a.threads)
    from pysph.examples.dam_break_2d import DamBreak2D

    stamps: list[float] = []

    class Timed(DamBreak2D):
        def post_step(self, solver):
            stamps.append(time.perf_counter())

    dx = math.sqrt(2.0 / a.n)
    out = tempfile.mkdtemp(prefix="pysph_bench_")
    app = Timed(fname="dam_break_bench", output_dir=out)
    argv = ["--dx", str(dx), "--hdx", "1.0", "--kernel", "CubicSpline", "--max-steps", str(a.warmup + a.steps),
            "--disable-output", "-q", "--openmp"]
    app.run(argv)
    n_fluid = int(app.particles[0].get_number_of_particles()) if app.particles else a.n
    if len(stamps) < a.warmup + 2:
        sys.exit(f"PySPH ran only {len(stamps)} steps")
    t = stamps[a.warmup:]
    print(json.dumps({"n_fluid": n_fluid, "threads": a.threads, "steps": len(t) - 1,
                      "ms_per_step": 1e3 * (t[-1] - t[0]) / (len(t) - 1)}))


if __name__ == "__main__":
    main()
