"""WCSPH speed: ms/step and fluid particle-steps/s for a 2D dam break at ~5k, 20k and 80k
fluid particles, on 1 and 2 threads, with the per-operation breakdown of thesis Table 6.1.

    python benchmarks/wcsph.py [--sizes 5000,20000,80000] [--threads 1,2] [--steps 200] [--repeats 3]

Kernel support 2 dx (h = cell_size), float64, median of `repeats` runs. The PySPH and
SPlisHSPlasH figures are the reference measurements quoted in issue 2 (same machine kind, same
N and support). With PySPH installed (in this interpreter, or in the one `--pysph-python`
names), its dam break (`benchmarks/pysph_dam_break.py`: cubic spline, h = dx) also runs here at
each size and thread count, and the table gets the ratio measured in the same run. Caveat,
measured with PySPH 1.0b2 from PyPI on this machine: its stock example at h = dx runs 5-30x
slower than the issue's PySPH figures (11.6 ms at 5k 1T; 770 ms at 80k 2T in a 3-step run) and segfaults after
a few dozen steps at 20k and more, so the issue's figures stay the reference.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

import llvmlite.binding as llvm
import numba

from nnsph.io.atomic import write_json
from nnsph.scene.config import scene_from_dict
from nnsph.simulation import make_simulation
from nnsph.util.timers import Timers

REFERENCE = {  # issue 2: median of 3, same machine kind, 2D dam break, support 2 dx, float64
    "PySPH 1.0b2": {80000: (41.1, 25.1)},
    "SPlisHSPlasH 2.19": {5000: (3.15, 1.95), 80000: (58.8, 33.3)},
}


OPS = ("neighbours", "density", "pressure", "pressure_forces", "integration")  # Table 6.1's rows + the integrator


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
    timers = Timers(enabled=True, only=OPS)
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


def pysph_python(arg: str | None) -> str | None:
    """The interpreter to run PySPH with: `arg`, else this one if it has PySPH, else None."""
    if arg:
        return arg
    return sys.executable if importlib.util.find_spec("pysph") is not None else None


def time_pysph(python: str, n_fluid: int, threads: int, steps: int) -> dict | None:
    """PySPH's dam break at n_fluid particles (median of 3 runs; None if it fails)."""
    script = Path(__file__).with_name("pysph_dam_break.py")
    runs = []
    for _ in range(3):
        p = subprocess.run([python, str(script), "--n", str(n_fluid), "--threads", str(threads), "--steps", str(steps),
                            "--warmup", "5"], capture_output=True, text=True)
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        if p.returncode != 0 or not lines:
            why = f"killed by signal {-p.returncode}" if p.returncode < 0 else (p.stderr or p.stdout).strip()[-300:]
            print(f"  PySPH run failed (n={n_fluid}, {threads}T): {why}")
            return None
        runs.append(json.loads(lines[-1]))
    med = sorted(runs, key=lambda r: r["ms_per_step"])[1]
    med["ms_per_step_all"] = [r["ms_per_step"] for r in runs]
    return med


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="5000,20000,80000")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/results/wcsph.json")
    ap.add_argument("--pysph-python", default=None, help="a Python with PySPH (default: this one, if it has it)")
    a = ap.parse_args()
    pyth = pysph_python(a.pysph_python)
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
            if pyth:
                ps = time_pysph(pyth, n, th, min(a.steps, 20))  # its example crashes after some dozens at h = dx
                if ps:
                    med["pysph"] = ps
                    print(f"          PySPH  n={ps['n_fluid']:>6}  {ps['ms_per_step']:8.3f} ms/step   "
                          f"ours / PySPH = {med['ms_per_step'] / ps['ms_per_step']:.2f} (same run)", flush=True)
    print("\nReference (issue 2, same machine kind): ms/step 1T / 2T")
    for tool, d in REFERENCE.items():
        for n, (t1, t2) in d.items():
            ours = {r["threads"]: r["ms_per_step"] for r in rows if abs(r["n_fluid"] - n) / n < 0.05}
            ratio = "  ".join(f"{th}T ours/theirs = {ours[th] / (t1 if th == 1 else t2):.2f}" for th in ours if th in (1, 2))
            print(f"  {tool:<20} n={n:>6}: {t1} / {t2} ms   {ratio}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    machine = {"cpu": _cpu_name(), "llvm_cpu": llvm.get_host_cpu_name(), "cores": numba.config.NUMBA_NUM_THREADS,
               "python": platform.python_version(), "numba": numba.__version__, "date": time.strftime("%Y-%m-%d")}
    write_json(out, {"numba_threads_max": numba.config.NUMBA_NUM_THREADS, "machine": machine, "rows": rows}, indent=1)
    print(f"\nwrote {out}")


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


if __name__ == "__main__":
    main()
