"""APIC's cost and memory against the particle count: the thesis dam break scaled to ~20k, ~100k
and ~1M fluid particles (`benchmarks/neural.py: scaled_dam_break`, one particle per cell).

    python benchmarks/apic_scaling.py [--sizes 20000,100000,1000000] [--threads 2]
                                      [--out benchmarks/results/apic_scaling.json]

Per size, in a fresh process each (so the peak resident set is the run's): build the solver,
one warm-up frame (compilation; the column starts hydrostatic), then `FRAMES` frames timed
(the column's first collapse, where the sub-steps per frame are at their highest); reported
per frame and per particle, with the resident set before the solver was built (imports only)
and the peak after. Targets: cost linear in N (ms per frame per particle within 2x of the 20k
figure at every size) and under 1 GB at 1M particles, imports excluded. Records the CPU.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from neural import scaled_dam_break  # noqa: E402

FRAMES = 5


def one(size: int, threads: int) -> dict:
    import numba

    from nnsph.apic.solver import APICSolver
    from nnsph.eval.compare import host_cpu

    numba.set_num_threads(threads)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    scene = scaled_dam_break(size)
    solver = APICSolver(scene)
    fps = scene.time.fps
    solver.advance(1 / fps)
    steps0 = solver.counters()["steps"]
    t0 = time.perf_counter()
    for k in range(2, FRAMES + 2):
        solver.advance(k / fps)
    seconds = time.perf_counter() - t0
    n = solver.n_fluid
    steps = solver.counters()["steps"] - steps0
    return {"n_fluid": n, "grid": list(scene.shape), "threads": threads, "frames": FRAMES,
            "ms_per_frame": 1e3 * seconds / FRAMES, "ns_per_particle_frame": 1e9 * seconds / FRAMES / n,
            "substeps_per_frame": steps / FRAMES, "rss_imports_mb": rss0,
            "rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "cpu": host_cpu()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="20000,100000,1000000")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/results/apic_scaling.json")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one is not None:
        print(json.dumps(one(a.one, a.threads)))
        return
    rows = []
    for size in (int(s) for s in a.sizes.split(",")):
        out = subprocess.run([sys.executable, __file__, "--one", str(size), "--threads", str(a.threads)],
                             capture_output=True, text=True, check=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
        rows.append(row)
        print(f"{row['n_fluid']:>8} particles, grid {row['grid'][0]}x{row['grid'][1]}: {row['ms_per_frame']:.1f} ms/frame "
              f"({row['ns_per_particle_frame']:.0f} ns per particle-frame, {row['substeps_per_frame']:.2f} sub-steps), "
              f"peak {row['rss_peak_mb']:.0f} MB ({row['rss_peak_mb'] - row['rss_imports_mb']:.0f} MB above the imports)",
              flush=True)
    base = rows[0]["ns_per_particle_frame"]
    targets = {"linear_within_2x": all(r["ns_per_particle_frame"] <= 2 * base for r in rows),
               "under_1GB_at_largest": rows[-1]["rss_peak_mb"] - rows[-1]["rss_imports_mb"] < 1024}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"rows": rows, "targets": targets}, indent=1) + "\n")
    print(f"targets: {targets}; wrote {a.out}")


if __name__ == "__main__":
    main()
