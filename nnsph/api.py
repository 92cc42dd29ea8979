"""The Python API: scenes, runs, evaluations and comparisons as the CLI makes them, as objects.

    import nnsph
    scene = nnsph.load_scene("dam_break", ["time.frames=60"])
    traj = nnsph.simulate(scene, solver="apic")          # a nnsph.io.trajectory.Trajectory
    x = traj.positions[:, traj.fluid]                       # (F, n_fluid, 2) [length]

Solver names and options are the CLI's (`nnsph.factory`). A run that a health check stops
raises `SimulationFailed`, which carries the frames recorded before it; bad input raises a
ValueError naming the file, field or option.
"""

from __future__ import annotations

from pathlib import Path

from nnsph.io.trajectory import Trajectory
from nnsph.scene.config import Scene
from nnsph.scene.config import load_scene as _load_scene


class SimulationFailed(RuntimeError):
    """A run stopped by a health check: `.status` is the diagnostic, `.trajectory` the frames
    recorded before it."""

    def __init__(self, status: str, trajectory: Trajectory):
        super().__init__(status)
        self.status, self.trajectory = status, trajectory


def _scene(scene: Scene | str | Path) -> Scene:
    return scene if isinstance(scene, Scene) else _load_scene(scene)


def load_scene(name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scene:
    """A bundled scene by name, or a scene TOML file, with ``key=value`` overrides (as ``--set``);
    `nnsph.scene.config.SceneError` (a ValueError) names the file, key and allowed range."""
    return _load_scene(name_or_path, list(overrides))


def simulate(scene: Scene | str, solver: str = "wcsph", frames: int | None = None, out: str | Path | None = None,
             progress: bool = False, threads: int | None = None) -> Trajectory:
    """Run `scene` (a `Scene` or a name) with `solver` (a name, ``NAME:key=value,...`` or a
    model folder) for `frames` frames (default: the scene's). Returns the `Trajectory`:
    positions and velocities (F, N, 2), fluid then boundary particles (``traj.fluid`` masks
    the fluid). out: also write OUT/scene.toml and OUT/trajectory.h5, as ``nnsph simulate``."""
    from nnsph.factory import build_solver
    from nnsph.run import simulate as run

    sc = _scene(scene)
    res = run(sc, build_solver(sc, solver), frames=frames, progress=progress, threads=threads, out_dir=out)
    if not res.ok:
        raise SimulationFailed(res.status, res.trajectory)
    return res.trajectory


def evaluate(scene: Scene | str, solver: str = "thesis", out: str | Path = "eval", frames: int | None = None,
             ensemble: int = 1, workers: int | None = None, video: bool = False, progress: bool = False) -> dict:
    """``nnsph evaluate``: WCSPH and `solver` from the same (nudged) states into OUT; returns the
    report (metrics.json's content: metrics, "ensemble", "bars")."""
    from nnsph.eval.runs import evaluate as run_evaluation
    from nnsph.factory import build_solver

    sc = _scene(scene)
    build_solver(sc, solver)  # bad input fails here, before any run
    return run_evaluation(sc, solver, Path(out), frames=frames, ensemble=ensemble, workers=workers, video=video,
                          progress=progress)


def compare(models: dict[str, str], scenes: list[Scene | str], out: str | Path = "compare", ensemble: int = 4,
            frames: int | None = None, workers: int | None = None, resume: bool = False,
            progress: bool = False) -> dict:
    """``nnsph compare``: every model (name -> solver spec) on every scene as K-member ensembles
    against WCSPH into OUT; returns comparison.json's content ("results" per scene and model,
    with "bars")."""
    from nnsph.eval.compare import compare as run_comparison
    from nnsph.factory import build_solver

    loaded = {}
    for s in scenes:
        sc = _scene(s)
        if frames:
            sc = sc.model_copy(update={"time": sc.time.model_copy(update={"frames": frames})})
        if sc.name in loaded:
            raise ValueError(f"two scenes are named {sc.name!r}: give each scene a name of its own")
        loaded[sc.name] = sc
    for name, spec in models.items():
        for sc in loaded.values():
            build_solver(sc, spec)
    return run_comparison(dict(models), loaded, Path(out), ensemble=ensemble, frames=frames, workers=workers,
                          progress=progress, resume=resume)
