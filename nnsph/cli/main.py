"""`nnsph` command-line entry point (Typer + Rich)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Neural-network-driven particle fluid simulation (2D WCSPH + learned pressure forces).")
console = Console()


def fail(message: str) -> None:
    console.print(f"[red]error:[/red] {message}")
    raise typer.Exit(2)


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
    solver: str = typer.Option("wcsph", "--solver", help="wcsph | neural"),
    model: Optional[Path] = typer.Option(None, "--model", help="trained model folder (neural solver)"),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="Numba threads (default: auto)"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Run a scene and write DIR/scene.toml and DIR/trajectory.h5."""
    from nnsph.run import simulate, write_run
    from nnsph.scene.config import SceneError, load_scene

    try:
        sc = load_scene(scene, set_)
    except SceneError as err:
        fail(str(err))
    pressure_model = _pressure_model(solver, model, sc)
    res = simulate(sc, pressure_model, frames=frames, progress=not quiet, threads=threads)
    out = out or Path("runs") / f"{sc.name}-{solver}"
    path = write_run(out, sc, res)
    status = "[green]ok[/green]" if res.ok else f"[red]stopped[/red]: {res.status}"
    console.print(f"{sc.name}: {res.trajectory.n_frames} frames, {res.steps} steps in {res.seconds:.1f} s "
                  f"({res.steps_per_s:.0f} steps/s), {int((res.trajectory.kinds == 0).sum())} fluid particles; "
                  f"{status}\nwrote {path}")
    if not res.ok:
        raise typer.Exit(1)


def _pressure_model(solver: str, model: Optional[Path], scene):
    if solver == "wcsph":
        if model is not None:
            fail("--model only applies to --solver neural")
        return None
    if solver == "neural":
        from nnsph.pressure.factory import pressure_model

        try:
            return pressure_model(scene, model)
        except ValueError as err:  # ModelFileError, ModelSpecError: readable, no traceback
            fail(str(err))
    fail(f"--solver must be wcsph or neural, got {solver!r}")


@app.command("render")
def render_cmd(
    run_dir: Path = typer.Argument(..., help="a run folder holding trajectory.h5 (or the file itself)"),
    video: Optional[Path] = typer.Option(None, "--video", help="write an animation (.mp4 or .gif)"),
    strip: Optional[str] = typer.Option(None, "--strip", help="write a frame strip, e.g. every=40"),
) -> None:
    """Render a run as a video and/or a frame strip (thesis Figures 5.3-5.5)."""
    from nnsph.io.trajectory import TrajectoryError, read_trajectory
    from nnsph.render import render_strip, render_video

    path = run_dir / "trajectory.h5" if run_dir.is_dir() else run_dir
    try:
        traj = read_trajectory(path)
    except TrajectoryError as err:
        fail(str(err))
    if video is None and strip is None:
        video, strip = path.parent / "video.mp4", "every=40"
    if strip is not None:
        every = _parse_every(strip)
        png = render_strip(traj, path.parent / f"strip_every{every}.png", every=every)
        console.print(f"wrote {png}")
    if video is not None:
        if video.suffix.lower() not in (".mp4", ".gif"):
            fail(f"--video {video}: the suffix must be .mp4 or .gif")
        console.print(f"wrote {render_video(traj, video)}")


def _parse_every(spec: str) -> int:
    key, _, val = spec.partition("=")
    if key.strip() != "every" or not val.strip().isdigit() or int(val) < 1:
        fail(f"--strip {spec!r}: expected every=N with N >= 1")
    return int(val)


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(Path("out/demo"), "--out"),
    frames: Optional[int] = typer.Option(None, "--frames", min=2, help="shorten the run (tests)"),
) -> None:
    """The bundled dam break with the bundled neural model and WCSPH: video, strip, metrics, timing in OUT."""
    from nnsph.demo import run_demo

    run_demo(out, frames=frames, console=console)


def _register_commands() -> None:
    """The sub-command modules of the pipeline stages add their commands to `app`."""
    from nnsph.cli import data, generate, neural, reproduce, train

    for module in (generate, data, train, neural, reproduce):
        module.register(app)


_register_commands()
