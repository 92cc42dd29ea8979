"""`nnsph` command-line entry point (Typer + Rich); exit codes as in `nnsph.cli.common`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from nnsph.cli.common import EXIT_FAILED, App, check_out_dir, check_out_file, fail, run_folder


app = App(add_completion=False, no_args_is_help=True,
          help="Neural-network-driven particle fluid simulation (2D WCSPH + learned pressure forces).")
console = Console(soft_wrap=True)


@app.command("scenes")
def scenes_cmd() -> None:
    """List the bundled scenes."""
    from nnsph.scene.config import bundled_scenes, load_scene

    t = Table("name", "grid", "fluid particles", "obstacles", "frames", "file")
    from nnsph.scene.seeding import initial_fluid

    for name, path in sorted(bundled_scenes().items()):
        s = load_scene(name)
        t.add_row(name, "x".join(map(str, s.shape)), str(len(initial_fluid(s)[0])), str(len(s.obstacle)),
                  str(s.time.frames), str(path.name))
    console.print(t)


@app.command("simulate")
def simulate_cmd(
    scene: str = typer.Argument(..., help="bundled scene name or path to a scene TOML"),
    out: Optional[Path] = typer.Option(None, "--out", help="output folder (default runs/<scene>-<solver>)"),
    frames: Optional[int] = typer.Option(None, "--frames", min=1, help="override the number of frames"),
    set_: list[str] = typer.Option([], "--set", help="override a scene key, e.g. physics.viscosity=0.1"),
    solver: str = typer.Option("wcsph", "--solver", help="wcsph | thesis | gridsim | grid_eos | oracle | apic | unet, "
                               "or a trained model folder; NAME:key=value,... sets a solver's options"),
    model: Optional[str] = typer.Option(None, "--model", help="with --solver neural: a model folder or a bundled "
                                        "model (default thesis); the same as --solver MODEL"),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="Numba threads (default: auto)"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Run a scene and write DIR/scene.toml and DIR/trajectory.h5 (frames appended as they come;
    Ctrl-C or SIGTERM keeps the frames so far, status "interrupted")."""
    from rich.markup import escape

    from nnsph.run import simulate
    from nnsph.scene.config import SceneError, load_scene, safe_name

    if out is not None:
        check_out_dir(out)
    try:
        sc = load_scene(scene, set_)
    except SceneError as err:
        fail(str(err))
    spec = solver_spec(solver, model)
    built = build_or_fail(sc, spec)
    out = out or run_folder("runs", f"{sc.name}-{safe_name(Path(spec).name if Path(spec).exists() else spec)}")
    res = simulate(sc, built, frames=frames, progress=not quiet, threads=threads, out_dir=out)
    status = "[green]ok[/green]" if res.ok else f"[red]stopped[/red]: {escape(res.status)}"
    fps = (res.trajectory.n_frames - 1) / max(res.seconds, 1e-9)
    console.print(f"{sc.name} \\[{escape(built.name)}]: {res.trajectory.n_frames} frames, {res.steps} steps in "
                  f"{res.seconds:.1f} s ({fps:.1f} frames/s, {res.steps_per_s:.0f} steps/s), "
                  f"{int((res.trajectory.kinds == 0).sum())} fluid particles; {status}\nwrote {escape(str(res.path))}",
                  highlight=False)
    for note in built.notes:
        console.print(f"note: {escape(note)}", highlight=False)
    if not res.ok:
        raise typer.Exit(EXIT_FAILED)


def solver_spec(solver: str, model: Optional[str]) -> str:
    """The solver spec of --solver / --model: ``--solver neural --model X`` is ``--solver X``
    (``--solver neural`` alone: the default pressure model, thesis)."""
    if solver == "neural":
        from nnsph.pressure.factory import DEFAULT

        return str(model) if model is not None else DEFAULT
    if model is not None:
        fail(f"--model only applies to --solver neural (give the model as --solver {model})")
    return solver


def build_or_fail(scene, spec: str):
    """`nnsph.factory.build_solver`, or exit 2 with its message (a bad name, option, model file
    or a model that does not fit the scene)."""
    from nnsph.factory import build_solver

    try:
        return build_solver(scene, spec)
    except ValueError as err:  # SolverSpecError, ModelFileError, ModelSpecError
        fail(f"--solver {spec}: {err}")


@app.command("render")
def render_cmd(
    run_dir: Path = typer.Argument(..., help="a run folder holding trajectory.h5 (or the file itself)"),
    video: Optional[Path] = typer.Option(None, "--video", help="write an animation (.mp4 or .gif)"),
    strip: Optional[str] = typer.Option(None, "--strip", help="write a frame strip, e.g. every=40"),
    fields: Optional[str] = typer.Option(None, "--fields", help="draw a grid field under the particles: density | "
                                         "pseudo_pressure | flags | force (the model's cell forces as arrows)"),
    model: Optional[str] = typer.Option(None, "--model", help="model folder for --fields force / pseudo_pressure "
                                        "(default for force: the bundled thesis model 3, 'thesis')"),
) -> None:
    """Render a run as a video and/or a frame strip (thesis Figures 5.3-5.5), or with --fields the
    grid quantities the model sees under the particles (thesis 5.5.1)."""
    from nnsph.io.trajectory import TrajectoryError, read_trajectory
    from nnsph.render import render_strip, render_video

    path = run_dir / "trajectory.h5" if run_dir.is_dir() else run_dir
    if video is not None:
        check_out_file(video, "--video")
        if video.suffix.lower() not in (".mp4", ".gif"):
            fail(f"--video {video}: the suffix must be .mp4 or .gif")
    every = _parse_every(strip) if strip is not None else None
    if video is None and strip is None:
        video, every = path.parent / ("video.mp4" if fields is None else f"fields_{fields}.mp4"), 40
    check_out_dir(path.parent, "RUN_DIR")
    try:
        traj = read_trajectory(path)
    except TrajectoryError as err:
        fail(str(err))
    if fields is not None:
        _render_fields(traj, path.parent, fields, model, every, video)
        return
    if every is not None:
        png = render_strip(traj, path.parent / f"strip_every{every}.png", every=every)
        console.print(f"wrote {png}", highlight=False)
    if video is not None:
        console.print(f"wrote {render_video(traj, video)}", highlight=False)


def _render_fields(traj, folder: Path, field: str, model: Optional[str], every: Optional[int],
                   video: Optional[Path]) -> None:
    from nnsph.render_fields import FIELDS, FieldError, FieldSource, render_field_strip, render_field_video

    if field not in FIELDS:
        fail(f"--fields must be one of {' | '.join(FIELDS)}, got {field!r}")
    built = None
    if field == "force" or model is not None:
        import tomllib

        from nnsph.pressure.factory import THESIS, pressure_model
        from nnsph.scene.config import SceneError, scene_from_dict

        try:  # the cell forces of a grid pressure model: the bundled thesis model unless one is named
            built = pressure_model(scene_from_dict(tomllib.loads(traj.scene), source=f"{folder}: scene"),
                                   model or THESIS)
        except (ValueError, SceneError) as err:  # ModelFileError, ModelSpecError
            fail(str(err))
    try:
        src = FieldSource(traj, field, built)
        if every is not None:
            png = render_field_strip(src, folder / f"fields_{field}_every{every}.png", every=every)
            console.print(f"wrote {png}", highlight=False)
        if video is not None:
            console.print(f"wrote {render_field_video(src, video, fps=_fps(traj))}", highlight=False)
    except FieldError as err:
        fail(str(err))


def _fps(traj) -> float:
    times = traj.times
    return float(1.0 / (times[1] - times[0])) if len(times) > 1 and times[1] > times[0] else 30.0


@app.command("export-vtk")
def export_vtk_cmd(
    run_dir: Path = typer.Argument(..., help="a run folder holding trajectory.h5 (or the file itself)"),
    out: Path = typer.Option(..., "--out", help="folder for frame_KKKKK.vtu and trajectory.pvd"),
    every: int = typer.Option(1, "--every", min=1, help="export every N-th frame"),
) -> None:
    """Write a run as VTK files for ParaView: one .vtu per frame (positions, velocity, density,
    pressure, pressure force, kind) and a .pvd time series."""
    from nnsph.io.trajectory import TrajectoryError, read_trajectory
    from nnsph.io.vtk import export_vtk

    check_out_dir(out)
    try:
        traj = read_trajectory(run_dir)
    except TrajectoryError as err:
        fail(str(err))
    paths = export_vtk(traj, out, every=every)
    status = traj.attrs.get("status", "-")
    console.print(f"{len(paths) - 1} frame(s) of {traj.n_frames} ({traj.n_particles} particles, status {status}) "
                  f"-> {out}; open {paths[-1]} in ParaView", highlight=False)


def _parse_every(spec: str) -> int:
    key, _, val = spec.partition("=")
    if key.strip() != "every" or not val.strip().isdigit() or int(val) < 1:
        fail(f"--strip {spec!r}: expected every=N with N >= 1")
    return int(val)


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("out/demo"), "--out"),
    frames: Optional[int] = typer.Option(None, "--frames", min=2, help="shorten the run (tests)"),
    ensemble: int = typer.Option(4, "--ensemble", min=2, help="members per solver (the bars need at least 2)"),
    workers: Optional[int] = typer.Option(None, "--workers", min=0, help="processes (default: one per core; "
                                          "0: in this process)"),
) -> None:
    """The bundled dam break run by WCSPH, the learned grid simulator and thesis model 3 (the
    default model), as ensembles: video, strips, quality bars, speed and timing in OUT."""
    from nnsph.demo import run_demo

    check_out_dir(out)
    run_demo(out, frames=frames, console=console, ensemble=ensemble, workers=workers)


def _register_commands() -> None:
    """The sub-command modules of the pipeline stages add their commands to `app`."""
    from nnsph.cli import compare, data, generate, neural, reproduce, train

    for module in (generate, data, train, neural, reproduce, compare):
        module.register(app)


_register_commands()
