"""Speed of the APIC grid fluid against WCSPH: simulated seconds per wall second over whole runs
(start-up and compilation excluded), both in this process, one after the other; and the
measurement that chose the projection's linear solver.

    python benchmarks/apic.py [--frames 300] [--frames-20k 60] [--threads-20k 2] [--skip-20k]
                              [--out benchmarks/results/apic.json]

Scenes: the thesis dam break (512 particles, 1 thread) and the ~20k-particle dam break of the
gridsim benchmark (docs/gridsim/scenes/dam_break_20k.toml, 2 threads). WCSPH runs through
`nnsph.run.simulate`, APIC through the same frame loop (the same per-frame copy into
a recorder); each after a 3-frame warm-up run, the runs taken in turns and the fastest of
`--repeats` runs of each counting (the machine is shared: the slower runs measure the neighbours). Target: APIC >= 10x WCSPH. Also: the per-operation
split of an APIC run (`Timers`), and the linear solvers on projection systems taken from both
dam breaks mid-run: the compiled MIC(0)-PCG and multigrid-PCG against scipy's spsolve (SuperLU)
and unpreconditioned scipy cg, to a relative residual of 1e-8. The CPU model is recorded in the JSON.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numba
import numpy as np

from nnsph.apic import step
from nnsph.apic import multigrid, projection
from nnsph.apic.solver import APICOptions, APICSolver
from nnsph.eval.compare import host_cpu
from nnsph.io.atomic import write_json
from nnsph.run import simulate
from nnsph.scene.config import load_scene
from nnsph.scene.seeding import initial_fluid
from nnsph.util.timers import Timers

TARGET = 10.0
WARMUP = 3
SCENE_20K = Path(__file__).resolve().parents[1] / "docs" / "gridsim" / "scenes" / "dam_break_20k.toml"



def run_frames(scene, frames=None, options=APICOptions(), initial=None, solver=None, threads=None):
    """(trajectory, solver, seconds of the frame loop) of an APIC run through the one frame loop."""
    res = simulate(scene, solver or APICSolver(scene, initial, options), frames=frames, progress=False,
                   threads=threads)
    return res.trajectory, res.solver, res.seconds

def _pair(scene, frames: int, threads: int, repeats: int) -> tuple[dict, dict]:
    """WCSPH and APIC runs taken in turns (W, A, W, A, ...), so a change of load on the shared
    machine hits both; the fastest run of each counts."""
    simulate(scene, frames=WARMUP, progress=False, threads=threads)
    numba.set_num_threads(threads)
    run_frames(scene, WARMUP, threads=threads)
    w_runs, a_runs = [], []
    for _ in range(repeats):
        w_runs.append(simulate(scene, frames=frames, progress=False, threads=threads))
        numba.set_num_threads(threads)
        a_runs.append(run_frames(scene, frames, threads=threads))
    res = min(w_runs, key=lambda r: r.seconds)
    sim = (res.trajectory.n_frames - 1) / scene.time.fps
    wc = {"status": res.status, "frames": res.trajectory.n_frames, "steps": res.steps, "seconds": res.seconds,
          "seconds_all": [r.seconds for r in w_runs], "sim_seconds_per_wall_second": sim / res.seconds,
          "ms_per_frame": 1e3 * res.seconds / (res.trajectory.n_frames - 1)}
    traj, solver, seconds = min(a_runs, key=lambda r: r[2])
    timers = Timers(enabled=True)  # a separate run for the split (sections cost ~1 us each)
    run_frames(scene, frames, solver=APICSolver(scene, timers=timers), threads=threads)
    split = {k: 1e3 * v / (frames - 1) for k, v in timers.total.items() if k != "step"}
    ap = {"status": traj.attrs["status"], "frames": traj.n_frames, "steps": solver.steps, "seconds": seconds,
          "seconds_all": [r[2] for r in a_runs], "sim_seconds_per_wall_second": sim / seconds,
          "ms_per_frame": 1e3 * seconds / (traj.n_frames - 1), "steps_per_frame": solver.steps / (traj.n_frames - 1),
          "n_clipped": solver.n_clipped, "ms_per_frame_by_operation": split}
    return wc, ap


def linear_solvers(scene, frames: int, repeats: int = 5) -> dict:
    """Time the projection system of the state after `frames` frames with each solver."""
    import scipy.sparse.linalg as spla

    solver = APICSolver(scene)
    for k in range(1, frames + 1):
        solver.advance(k / scene.time.fps)
    ws = solver.ws
    step.grid_velocities(ws, solver.g)
    ws.v[:, 1:-1] += -9.81 * solver.last_dt
    ws.target.fill(0.0)
    m = projection.assemble(ws.flags, ws.phi_all, ws.u, ws.v, ws.target, ws.index, ws.cells, ws.nbr, ws.diag, ws.b)
    b = ws.b[:m].copy()
    A = projection.scipy_matrix(m, ws.nbr, ws.diag)
    out = {"fluid_cells": m}

    def best(f):
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            r = f()
            ts.append(time.perf_counter() - t0)
        return 1e3 * min(ts), r

    ms, (it, res) = best(lambda: projection.pcg(m, ws.nbr, ws.diag, ws.b, ws.qc, ws.precon, ws.r, ws.zz, ws.s,
                                                ws.tmp, 1e-8, 5000, False))
    q_ref = spla.spsolve(A.tocsc(), b)
    err = lambda q: float(np.abs(q - q_ref).max() / np.abs(q_ref).max())  # noqa: E731
    out["mic0_pcg"] = {"ms": ms, "iterations": int(it), "rel_error_vs_spsolve": err(ws.qc[:m])}
    H = multigrid.Hierarchy(*ws.shape)
    ms, (it, res) = best(lambda: multigrid.mgpcg(ws.flags, m, ws.cells, ws.nbr, ws.diag, ws.b, ws.qc, ws.r, ws.zz,
                                                 ws.s, ws.tmp, H.shape, H.off, H.box, H.flags, H.diag, H.inv, H.x,
                                                 H.b, H.r, 1e-8, 5000, False))
    out["multigrid_pcg"] = {"ms": ms, "iterations": int(it), "rel_error_vs_spsolve": err(ws.qc[:m])}
    ms, q = best(lambda: spla.spsolve(A.tocsc(), b))
    out["scipy_spsolve"] = {"ms": ms}
    ms, (q, info) = best(lambda: spla.cg(A, b, rtol=1e-8, maxiter=20000))
    out["scipy_cg"] = {"ms": ms, "info": int(info), "rel_error_vs_spsolve": err(q)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--frames-20k", type=int, default=60)
    ap.add_argument("--threads-20k", type=int, default=2)
    ap.add_argument("--skip-20k", action="store_true")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each solver; the fastest counts (a shared machine)")
    ap.add_argument("--out", default="benchmarks/results/apic.json")
    a = ap.parse_args()
    cases = [(load_scene("dam_break"), a.frames, 1)]
    if not a.skip_20k:
        cases.append((load_scene(SCENE_20K), a.frames_20k, a.threads_20k))
    runs, solvers = [], {}
    for scene, frames, threads in cases:
        n = len(initial_fluid(scene)[0])
        wc, ap_ = _pair(scene, frames, threads, a.repeats)
        speedup = ap_["sim_seconds_per_wall_second"] / wc["sim_seconds_per_wall_second"]
        runs.append({"scene": scene.name, "n_fluid": n, "grid": list(scene.shape), "threads": threads,
                     "options": APICOptions().model_dump(), "wcsph": wc, "apic": ap_, "speedup": speedup})
        print(f"{scene.name}: {n} particles, {frames} frames, {threads} thread(s): WCSPH {wc['ms_per_frame']:.2f} "
              f"ms/frame, APIC {ap_['ms_per_frame']:.3f} ms/frame ({ap_['steps_per_frame']:.2f} sub-steps/frame): "
              f"{speedup:.1f}x (target {TARGET:g}x)", flush=True)
        print("  APIC ms/frame by operation: " + ", ".join(f"{k} {v:.3f}" for k, v in
                                                        ap_["ms_per_frame_by_operation"].items()), flush=True)
        numba.set_num_threads(1)
        solvers[scene.name] = ls = linear_solvers(scene, min(frames, 60))
        print(f"  projection ({ls['fluid_cells']} fluid cells): MIC(0)-PCG {ls['mic0_pcg']['ms']:.3f} ms "
              f"({ls['mic0_pcg']['iterations']} it), multigrid-PCG {ls['multigrid_pcg']['ms']:.3f} ms "
              f"({ls['multigrid_pcg']['iterations']} it), scipy spsolve {ls['scipy_spsolve']['ms']:.3f} ms, "
              f"scipy cg {ls['scipy_cg']['ms']:.3f} ms", flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    out = write_json(Path(a.out), {"cpu": host_cpu(), "target": TARGET, "runs": runs, "linear_solvers": solvers},
                     indent=1)
    print(f"wrote {out} ({host_cpu()})")


if __name__ == "__main__":
    main()
