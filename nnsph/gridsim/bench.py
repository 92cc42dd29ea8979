"""Whole-run speed of a frame model against WCSPH: simulated seconds per wall second.

Both run the scene's whole trajectory in this process, one after the other, after a short
warm-up run of each (compilation, caches); start-up (building the solver) is excluded,
`nnsph.run.RunResult.seconds` is the frame loop's wall time.
"""

from __future__ import annotations

from nnsph.eval.compare import host_cpu
from nnsph.run import simulate
from nnsph.scene.config import Scene
from nnsph.scene.seeding import initial_fluid

WARMUP_FRAMES = 3


def _run(scene: Scene, model, frames: int, threads: int | None) -> dict:
    simulate(scene, model, frames=WARMUP_FRAMES, progress=False, threads=threads)
    res = simulate(scene, model, frames=frames, progress=False, threads=threads)
    simulated = (res.trajectory.n_frames - 1) / scene.time.fps
    return {"status": res.status, "frames": res.trajectory.n_frames, "steps": res.steps, "seconds": res.seconds,
            "simulated_seconds": simulated, "sim_seconds_per_wall_second": simulated / max(res.seconds, 1e-12),
            "ms_per_frame": 1e3 * res.seconds / max(res.trajectory.n_frames - 1, 1), "n_clipped": res.n_clipped}


def frame_bench(scene: Scene, model, frames: int | None = None, threads: int | None = None) -> dict:
    """WCSPH and `model` (a `FrameModel`) over `frames` frames (default: the scene's) of `scene`;
    "speedup" is the ratio of simulated seconds per wall second, model / WCSPH."""
    frames = frames or scene.time.frames
    wc = _run(scene, None, frames, threads)
    md = _run(scene, model, frames, threads)
    return {"kind": "frames", "scene": scene.name, "n_fluid": len(initial_fluid(scene)[0]), "grid": list(scene.shape),
            "threads": threads, "solver": model.name, "source": model.source, "cpu": host_cpu(),
            "wcsph": wc, "model": md,
            "speedup": md["sim_seconds_per_wall_second"] / max(wc["sim_seconds_per_wall_second"], 1e-12)}
