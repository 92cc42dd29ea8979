"""WCSPH speed: ms/step and fluid particle-steps/s for a 2D dam break at ~5k, 20k and 80k
fluid particles, on 1 and 2 threads, with the per-operation breakdown of thesis Table 6.1.

    python benchmarks/wcsph.py [--sizes 5000,20000,80000] [--threads 1,2] [--steps 200] [--repeats 3]

Kernel support 2 dx (h = cell_size), float64, median of `repeats` runs. The PySPH and
SPlisHSPlasH figures are the reference measurements quoted in issue 2 (same machine kind, same
N and support); PySPH is not installed here, so it is not re-timed in the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numba

from nnsph.scene.config import scene_from_dict
from nnsph.sph.solver import Timers, make_simulation

REFERENCE = {  # issue 2: median of 3, same machine kind, 2D dam break, support 2 dx, float64
    "PySPH 1.0b2": {80000: (41.1, 25.1)},
    "SPlisHSPlasH 2.19": {5000: (3.15, 1.95), 80000: (58.8, 33.3)},
}


def dam_break_scene(n_fluid: int):
    """A column of width L, height 2L (L^2 * 2 = n_fluid) at the left wall of a 4L x 2.5L tank."""
    L = int(round(math.sqrt(n_fluid / 2)))
    nx, ny = 4 * L + 2, int(2.5 * L) + 2
    return scene_from_dict({
        "name": f"dam_break_{2 * L * L}",
        "domain": {"cells": [nx, ny], "cell_size": 1.0, "wall": 1},
        "fluid": [{"min": [1, 1], "max": [1 + L, 1 + 2 * L]}],
        "time": {"dt": "auto"},
    })


def time_run(n_fluid: int, threads: int, steps: int, warmup: int = 20) -> dict:
    numba.set_num_threads(threads)
    scene = dam_break_scene(n_fluid)
    timers = Timers(enabled=True)
    sim = make_simulation(scene, timers=timers)
    for _ in range(warmup):  # also lets the column start moving, so the sort does real work
        sim.step()
    timers.total.clear()
    timers.steps = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    ms = 1e3 * (time.perf_counter() - t0) / steps
    return {"n_fluid": sim.n_fluid, "threads": threads, "ms_per_step": ms,
            "particle_steps_per_s": sim.n_fluid / ms * 1e3, "ops_ms": timers.per_step_ms()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="5000,20000,80000")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/results/wcsph.json")
    a = ap.parse_args()
    sizes = [int(s) for s in a.sizes.split(",")]
    threads = [int(t) for t in a.threads.split(",")]
    rows = []
    for n in sizes:
        for th in threads:
            runs = [time_run(n, th, a.steps) for _ in range(a.repeats)]
            med = sorted(runs, key=lambda r: r["ms_per_step"])[len(runs) // 2]
            med["ms_per_step_all"] = [r["ms_per_step"] for r in runs]
            rows.append(med)
            ops = "  ".join(f"{k} {v:.3f}" for k, v in med["ops_ms"].items())
            print(f"n={med['n_fluid']:>6}  threads={th}  {med['ms_per_step']:8.3f} ms/step  "
                  f"{med['particle_steps_per_s'] / 1e6:6.2f} M particle-steps/s   [{ops}]", flush=True)
    print("\nReference (issue 2, same machine kind): ms/step 1T / 2T")
    for tool, d in REFERENCE.items():
        for n, (t1, t2) in d.items():
            ours = {r["threads"]: r["ms_per_step"] for r in rows if abs(r["n_fluid"] - n) / n < 0.05}
            ratio = "  ".join(f"{th}T ours/theirs = {ours[th] / (t1 if th == 1 else t2):.2f}" for th in ours if th in (1, 2))
            print(f"  {tool:<20} n={n:>6}: {t1} / {t2} ms   {ratio}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"numba_threads_max": numba.config.NUMBA_NUM_THREADS, "rows": rows}, indent=1))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
