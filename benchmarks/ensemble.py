"""Ensemble cost: a K-member `nnsph evaluate` (K WCSPH + K model runs, in worker processes, and
their K + K(K-1)/2 pair scores) against one plain pair (one WCSPH + one model run, here).

    python benchmarks/ensemble.py [--scene dam_break] [--model thesis] [--members 4] [--frames N]
                                  [--out benchmarks/results/ensemble.json]

Target (2 cores): the K = 4 ensemble of a 300-frame thesis scene takes at most ~4x one pair.
Both are timed in the same process, one after the other, so the ratio is comparable across
hosts; the CPU model is recorded beside it.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import nnsph
from nnsph.eval.compare import host_cpu
from nnsph.eval.runs import evaluate
from nnsph.io.atomic import write_json
from nnsph.scene.config import load_scene

TARGET_RATIO = 4.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="dam_break")
    ap.add_argument("--model", default="thesis", help="factory name or model folder")
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default="benchmarks/results/ensemble.json")
    a = ap.parse_args()
    scene = load_scene(a.scene)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, k in (("pair", 1), ("ensemble", a.members)):
            t0 = time.perf_counter()
            r = evaluate(scene, a.model, Path(tmp) / label, frames=a.frames, progress=False,
                         video=False, ensemble=k, workers=a.workers)
            seconds = time.perf_counter() - t0
            sim = sum(m[s]["seconds"] for m in r["run"]["members"] for s in ("reference", "model_run"))
            rows[label] = {"members": k, "seconds": seconds, "simulation_seconds_summed": sim,
                           "statuses": [m["model_run"]["status"] for m in r["run"]["members"]]}
            print(f"{label:<9} K={k}: {seconds:7.1f} s wall ({sim:.1f} s of simulation summed over runs)", flush=True)
    ratio = rows["ensemble"]["seconds"] / rows["pair"]["seconds"]
    verdict = "meets" if ratio <= TARGET_RATIO else "misses"
    print(f"ensemble / pair = {ratio:.2f}x ({verdict} the target {TARGET_RATIO:.0f}x) on {host_cpu()}, "
          f"{os.cpu_count()} cores")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, {"scene": a.scene, "model": a.model, "frames": a.frames or scene.time.frames, "rows": rows,
                     "ratio": ratio, "target_ratio": TARGET_RATIO,
                     "machine": {"cpu": host_cpu(), "cores": os.cpu_count(), "python": platform.python_version(),
                                 "nnsph": nnsph.__version__, "date": time.strftime("%Y-%m-%d")}}, indent=1)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
