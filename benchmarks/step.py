"""The whole time step of WCSPH against each model step (thesis model 3 = the bundled per-cell MLP,
the grid EOS, the U-Net), everything in a step except I/O, at the thesis dam break and the same
scene scaled to ~20k, ~100k and ~1M fluid particles, for 1 and 2 threads in one run.

    python benchmarks/step.py [--sizes thesis,20000,100000,1000000] [--threads 1,2]
                              [--solvers wcsph,mlp,grid_eos,unet] [--out benchmarks/results/step.json]

A model step is neighbour-free: grid viscosity (`nnsph.grid.viscosity`), walls from the flag
grid, no neighbour search. The U-Net is an untrained one of the default architecture
(`nnsph.pressure.unet.untrained_unet`): its cost does not depend on the weights.

Per size and thread count (the thesis scene at 1 thread only, as its runs use) the solvers advance in interleaved turns (so that a load shared with
other jobs hits them alike) in two copies each: one untimed inside (the whole step, timed per
turn around `Simulation.step`, fused paths on) and one with a timer per operation (the
breakdown; a model's fused path is then off). The thesis scene is timed over its whole run
(the mean per step), except the U-Net (a window of `UNET_THESIS_STEPS`); the large scenes over a
short window after the warm-up (median over turns). Peak memory: the peak resident set of a
fresh process that builds the simulation and runs a few steps at 1 thread, with the resident
set of the same process before it built anything (imports only) beside it.

Targets (same run, 2 threads) are evaluated in the JSON's "targets" and printed at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from neural import scaled_dam_break  # noqa: E402

SOLVERS = ("wcsph", "mlp", "grid_eos", "unet")
UNET_THESIS_STEPS = 600
# steps timed after the warm-up, by size (the thesis scene: its whole run)
WINDOW = {20000: 60, 100000: 20, 1000000: 3}
TURNS = {20000: 6, 100000: 4, 1000000: 3}
MEMORY_STEPS = 3


def cpu_model() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def scene_for(size: str):
    from nnsph.scene.config import load_scene

    # the neighbour-free model step: grid viscosity (the scenes' default is WCSPH's)
    if size == "thesis":
        return load_scene("dam_break", ["physics.model_viscosity=grid"])
    return scaled_dam_break(int(size), model_viscosity="grid")


def make_model(kind: str, scene):
    from nnsph.pressure.factory import pressure_model
    from nnsph.pressure.unet import untrained_unet
    from nnsph.pressure.wcsph import WCSPHPressure
    from nnsph.sph.params import SPHParams

    if kind == "wcsph":
        return WCSPHPressure()
    if kind == "mlp":
        return pressure_model(scene, "thesis")
    if kind == "unet":
        return untrained_unet(scene, SPHParams.from_scene(scene))
    return pressure_model(scene, kind)


def time_solvers(scene, kinds, threads: int, steps: int, turns: int, warmup: int, whole_run: bool) -> dict:
    """{kind: {"whole_ms", "ops_ms", "steps", "status"}} (see the module docstring). Clock: CPU time
    of this process at 1 thread (as thesis Table 6.1; robust to other jobs' load), wall time at more."""
    import torch

    from nnsph.run import set_threads
    from nnsph.simulation import SimulationError, make_simulation
    from nnsph.util.timers import Timers

    torch.set_num_threads(1)
    tick = time.process_time if threads == 1 else time.perf_counter
    sims, status = {}, {}
    for kind in kinds:
        sims[kind] = (make_simulation(scene, make_model(kind, scene)),
                      make_simulation(scene, make_model(kind, scene), timers=Timers(enabled=True, clock=tick)))
        status[kind] = "ok"
    set_threads(threads, sims[kinds[0]][0].n_fluid)
    whole = {k: [] for k in kinds}
    ops = {k: [] for k in kinds}
    timed = dict.fromkeys(kinds, 0)

    def advance(sim, n):
        for _ in range(n):
            sim.step()

    for kind in kinds:  # compiles, and starts the column moving
        for sim in sims[kind]:
            try:
                advance(sim, warmup)
            except SimulationError as err:
                status[kind] = str(err)
    bounds = np.linspace(0, steps, turns + 1).astype(int)
    for a, b in zip(bounds[:-1], bounds[1:]):
        n = int(b - a)
        if n == 0:
            continue
        for kind in kinds:
            if status[kind] != "ok":
                continue
            plain, timed_sim = sims[kind]
            try:
                t0 = tick()
                advance(plain, n)
                whole[kind].append((tick() - t0) * 1e3 / n)
                timed_sim.timers.total.clear()
                timed_sim.timers.steps = 0
                advance(timed_sim, n)
                ops[kind].append(timed_sim.timers.per_step_ms())
                timed[kind] += n
            except SimulationError as err:
                status[kind] = str(err)
    stat = np.mean if whole_run else np.median
    out = {}
    for kind in kinds:
        names = {name for row in ops[kind] for name in row}
        out[kind] = {"whole_ms": float(stat(whole[kind])) if whole[kind] else None,
                     "ops_ms": {name: float(stat([row.get(name, 0.0) for row in ops[kind]])) for name in sorted(names)},
                     "steps": timed[kind], "status": status[kind],
                     "active_cells_mean": getattr(sims[kind][0].pressure_model, "cells_per_call", None)}
    return out


def _status_mb(key: str) -> float:
    """A memory figure of this process from /proc/self/status (VmRSS, VmHWM) in MB; VmHWM is the
    peak of this process image (getrusage's ru_maxrss would carry the parent's over exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def memory_child(size: str, kind: str) -> None:
    """Run in a fresh process: print {"baseline_mb", "peak_mb"} for MEMORY_STEPS steps at 1 thread."""
    import numba
    import torch

    from nnsph.simulation import make_simulation

    numba.set_num_threads(1)
    torch.set_num_threads(1)
    scene = scene_for(size)
    base = _status_mb("VmRSS")
    sim = make_simulation(scene, make_model(kind, scene))
    for _ in range(MEMORY_STEPS):
        sim.step()
    print(json.dumps({"baseline_mb": base, "peak_mb": _status_mb("VmHWM")}))


def peak_memory(size: str, kind: str) -> dict:
    # the imports the simulation needs are loaded before the baseline (numba, torch, nnsph)
    code = ("import sys; sys.path.insert(0, %r); import step; import nnsph.simulation, nnsph.pressure.factory, "
            "nnsph.pressure.unet; step.memory_child(%r, %r)") % (str(Path(__file__).resolve().parent), size, kind)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if r.returncode != 0:
        return {"error": r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}"}
    return json.loads(r.stdout.strip().splitlines()[-1])


def evaluate_targets(rows: list[dict]) -> dict:
    """The issue's targets (stated for 2 threads), from the rows of each thread count: names end
    in _<threads>T. On a host shared with other jobs the 2-thread wall times are bound by the
    wait for descheduled threads at every parallel region; the 1-thread CPU times are not."""
    by = {(r["size"], r["threads"]): r for r in rows}
    t = {}

    def whole(size, kind, threads):
        r = by.get((size, threads))
        return None if r is None or r["solvers"].get(kind, {}).get("whole_ms") is None else r["solvers"][kind]["whole_ms"]

    for th in sorted({r["threads"] for r in rows if r["threads"]}):
        for size in ("20000", "100000"):
            for kind in ("grid_eos", "mlp", "unet"):
                w, m = whole(size, "wcsph", th), whole(size, kind, th)
                if w and m:
                    t[f"whole_step_ratio_{kind}_{size}_{th}T"] = {"value": m / w, "target": 0.5, "met": m / w <= 0.5}
        r = by.get(("100000", th))
        if r:
            wc = r["solvers"].get("wcsph", {}).get("ops_ms", {})
            for kind in ("mlp", "grid_eos"):
                ops = r["solvers"].get(kind, {}).get("ops_ms", {})
                if "density" in wc and "density_grid" in ops and "velocity_grid" in ops:
                    v = (ops["density_grid"] + ops["velocity_grid"]) / wc["density"]
                    t[f"density_momentum_splat_vs_wcsph_density_{kind}_100000_{th}T"] = {
                        "value": v, "target": 1 / 3, "met": v <= 1 / 3}
        for kind in SOLVERS:
            a, b = whole("100000", kind, th), whole("1000000", kind, th)
            if a and b:
                na, nb = by[("100000", th)]["n_fluid"], by[("1000000", th)]["n_fluid"]
                v = (b / nb) / (a / na)
                t[f"linearity_{kind}_1M_vs_100k_{th}T"] = {"value": v, "target": 1.3, "met": v <= 1.3}
        w = whole("100000", "wcsph", th)
        if w:
            n = by[("100000", th)]["n_fluid"]
            v = n / (w * 1e-3) / 1e6
            t[f"wcsph_particle_steps_per_s_M_100000_{th}T"] = {"value": v, "target": 6.0, "met": v >= 6.0,
                                                               "note": "measured at ~100k, the issue names 80k"}
    for r in rows:
        if r["size"] == "1000000":
            for kind, mem in r.get("memory", {}).items():
                if kind != "wcsph" and "peak_mb" in mem:
                    t[f"peak_memory_mb_{kind}_1M"] = {"value": mem["peak_mb"], "target": 1024,
                                                      "met": mem["peak_mb"] <= 1024}
    return t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="thesis,20000,100000,1000000")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--memory-only", action="store_true", help="only the peak-memory processes, no timing")
    ap.add_argument("--out", default="benchmarks/results/step.json")
    a = ap.parse_args()
    from nnsph.eval.bench import run_steps

    t_start = time.perf_counter()
    solvers = a.solvers.split(",")
    rows = []
    for size in a.sizes.split(","):
        scene = scene_for(size)
        kinds = [k for k in solvers if not (k == "unet" and size == "1000000")]  # its activations: several GB
        memory = {} if a.no_memory else {k: peak_memory(size, k) for k in kinds}
        if a.memory_only:
            from nnsph.scene.seeding import initial_fluid

            rows.append({"size": size, "scene": scene.name, "n_fluid": len(initial_fluid(scene)[0]), "threads": None,
                         "solvers": {}, "memory": memory})
            print(f"{scene.name}: " + ", ".join(f"{k} peak {m.get('peak_mb', float('nan')):.0f} MB "
                                                 f"(imports {m.get('baseline_mb', float('nan')):.0f})"
                                                 for k, m in memory.items()), flush=True)
            continue
        for threads in (int(t) for t in a.threads.split(",")):
            if size == "thesis" and threads > 1:
                continue  # a run of < 3000 particles uses one thread (`nnsph.run.set_threads`)
            if size == "thesis":
                total = run_steps(scene) - a.warmup
                res = time_solvers(scene, [k for k in kinds if k != "unet"], threads, total, 20, a.warmup, True)
                if "unet" in kinds:
                    res.update(time_solvers(scene, ["unet"], threads, UNET_THESIS_STEPS, 6, a.warmup, False))
            else:
                n = int(size)
                res = time_solvers(scene, kinds, threads, WINDOW[n], TURNS[n], a.warmup if n < 10**6 else 1, False)
            from nnsph.scene.seeding import initial_fluid

            row = {"size": size, "scene": scene.name, "n_fluid": len(initial_fluid(scene)[0]),
                   "grid": list(scene.shape), "threads": threads, "solvers": res, "memory": memory}
            rows.append(row)
            wc = res.get("wcsph", {}).get("whole_ms")
            print(f"{scene.name} n={row['n_fluid']} grid={scene.shape[0]}x{scene.shape[1]} {threads}T", flush=True)
            for kind, r in res.items():
                ratio = f"{r['whole_ms'] / wc:.2f}x WCSPH" if wc and r["whole_ms"] else ""
                top = sorted(((v, k) for k, v in r["ops_ms"].items() if k not in ("pressure_model", "step")), reverse=True)[:6]
                mem = memory.get(kind, {})
                mem_s = f"peak {mem['peak_mb']:.0f} MB (imports {mem['baseline_mb']:.0f})" if "peak_mb" in mem else \
                    (mem.get("error", "") if mem else "")
                whole_s = f"{r['whole_ms']:9.3f}" if r["whole_ms"] is not None else "      n/a"
                print(f"  {kind:<9} whole {whole_s} ms/step {ratio:<13} [{r['status'][:60]}] {mem_s}\n"
                      f"            " + ", ".join(f"{k} {v:.3f}" for v, k in top), flush=True)
    targets = evaluate_targets(rows)
    print("\ntargets (same run; the issue states them for 2 threads):")
    for name, t in targets.items():
        print(f"  {name:<58} {t['value']:10.3f}  target {t['target']:.3g}  {'met' if t['met'] else 'MISSED'}")
    import os

    load = os.getloadavg()
    result = {"benchmark": "step", "host": {"cpu": cpu_model(), "cores": os.cpu_count(), "loadavg_at_end": load},
              "command": "python benchmarks/step.py " + " ".join(sys.argv[1:]),
              "seconds": time.perf_counter() - t_start, "rows": rows, "targets": targets}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f"host {result['host']['cpu']}, load average at the end {load[0]:.1f}; {result['seconds']:.0f} s; wrote {out}")


if __name__ == "__main__":
    main()
