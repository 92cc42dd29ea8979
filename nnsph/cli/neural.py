"""``nnsph evaluate`` and ``nnsph bench``: the neural solver against WCSPH (thesis chapter 5, Table 6.1)."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from nnsph.cli.common import EXIT_FAILED, check_out_dir, check_out_file, fail, run_folder
from nnsph.util.fmt import fmt_value

MODEL_HELP = ('A solver (as simulate --solver): a trained model folder (or model.pt), or thesis (the bundled '
              'thesis model 3, the default), gridsim (the bundled learned grid simulator), apic, grid_eos (the '
              'network-free grid-pressure baseline), oracle (WCSPH\'s forces through the grid), wcsph; '
              'NAME:key=value,... sets options.')


def _load_scene(console: Console, scene: str, overrides: list[str]):
    from nnsph.scene.config import SceneError, load_scene

    try:
        return load_scene(scene, overrides)
    except SceneError as err:
        console.print(f"[red]error:[/red] {err}", highlight=False)
        raise typer.Exit(2) from None


def _fmt(v) -> str:
    return fmt_value(v, 4)


RUN_ROWS = ("n_frames", "density_error_mean", "density_error_max", "volume_error_mean", "rest_speed", "late_speed",
            "ejected_fraction", "impact_frame", "in_solids", "escaped", "clamped_fraction", "nn_distance_q05")
PAIR_ROWS = ("mse20", "chamfer_mean", "front_deviation", "front_error_mean", "mass_profile_x", "mass_profile_y",
             "late_profile_x", "late_profile_y", "com_distance", "energy_mse", "sinkhorn")


def _spread(s: dict) -> str:
    """median [min, max] of an ensemble statistic (Rich markup escaped)."""
    if s["median"] is None:
        return "-"
    return f"{_fmt(s['median'])} \\[{_fmt(s['min'])}, {_fmt(s['max'])}]"


def print_evaluation(console: Console, report: dict) -> None:
    """The run table (ensemble medians with their range when K > 1), pair metrics, bars, failures."""
    from nnsph.eval.bars import bar_cell, passes_all

    run, ens = report["run"], report["ensemble"]
    K = ens["members"]
    title = (f"{run['scene']}: WCSPH vs {run['solver']} ({run['n_fluid']} fluid particles"
             + (f"; median \\[min, max] over {K} members)" if K > 1 else ")"))
    t = Table("metric", "WCSPH", run["solver"], title=title)
    for key in RUN_ROWS:
        if K > 1 and key in ens["reference"]:
            t.add_row(key, _spread(ens["reference"][key]), _spread(ens["model"][key]))
        else:
            t.add_row(key, _fmt(report["reference"][key]), _fmt(report["model"][key]))
    t.add_row("steps/s", _fmt(run["reference"]["steps_per_s"]), _fmt(run["model_run"]["steps_per_s"]))
    console.print(t)
    p = Table("pair metric", f"{run['solver']} vs WCSPH", "noise floor (WCSPH vs WCSPH)",
              title=f"pair metrics over {report['n_frames_compared']} frames"
                    + (f", median \\[min, max] over {K} pairs; floor: median of {ens['noise_floor_pairs']} pairs"
                       if K > 1 else " (one member: no noise floor)"))
    for key in PAIR_ROWS:
        value = _spread(ens["pair"][key]) if K > 1 else _fmt(report[key])
        p.add_row(key, value, _fmt(ens["noise_floor"][key]))
    console.print(p)
    b = Table("bar", "verdict (value vs limit)", title="quality bars (docs/quality_bars.md)")
    for name, bar in report["bars"].items():
        b.add_row(name, bar_cell(bar))
    console.print(b)
    verdict = {True: "[green]passes every bar[/green]", False: "[red]fails a bar[/red]",
               None: "[yellow]no bar failed, some undecided (run --ensemble 2 or more for the noise floor)[/yellow]"}
    console.print(f"{run['solver']}: {verdict[passes_all(report['bars'])]}", highlight=False)
    for note in run["notes"]:
        console.print(f"[yellow]note:[/yellow] {escape(note)}", highlight=False)


def evaluate_command(
    scene: Annotated[str, typer.Argument(help="Bundled scene name or scene TOML.")],
    model: Annotated[Optional[str], typer.Option("--model", help=MODEL_HELP)] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Output folder (default eval/<scene>).")] = None,
    frames: Annotated[Optional[int], typer.Option("--frames", min=2, help="Override the number of frames.")] = None,
    ensemble: Annotated[int, typer.Option("--ensemble", min=1, help="Members K: K WCSPH and K model runs from "
                                          "nudged initial states (median, spread, WCSPH's noise floor).")] = 1,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the members' nudges.")] = 0,
    workers: Annotated[Optional[int], typer.Option("--workers", min=0, help="Processes for an ensemble's runs "
                                                   "(default: one per core; 0: in this process).")] = None,
    set_: Annotated[list[str], typer.Option("--set", help="Override a scene key, e.g. physics.viscosity=0.1.")] = [],
    threads: Annotated[Optional[int], typer.Option("--threads", min=1, help="Numba threads (default: auto).")] = None,
    video: Annotated[bool, typer.Option(help="Write the side-by-side video.")] = True,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bars.")] = False,
) -> None:
    """Run WCSPH and the neural model from the same states; write metrics.json, plots, video, strips.

    Exits 1 when a run failed (stopped, or a non-finite value in a stored field); such a run
    is never rated.
    """
    from nnsph.cli.main import build_or_fail
    from nnsph.eval.ensemble import Nudge
    from nnsph.eval.runs import evaluate, failed_runs
    from nnsph.pressure.factory import DEFAULT

    console = Console(soft_wrap=True, width=max(Console().width, 100))
    if out is not None:
        check_out_dir(out)
    sc = _load_scene(console, scene, set_)
    out = out or run_folder("eval", sc.name)
    spec = model or DEFAULT
    build_or_fail(sc, spec)  # a bad name, option or model file: exit 2 before any run
    report = evaluate(sc, spec, out, frames=frames, threads=threads, progress=not quiet, video=video,
                      ensemble=ensemble, nudge=Nudge(seed=seed), workers=workers)
    print_evaluation(console, report)
    run = report["run"]
    console.print(f"wrote {out}/: " + ", ".join(Path(p).relative_to(out).as_posix() for p in run["files"]),
                  highlight=False)
    failed = failed_runs(report)
    for line in failed:
        console.print(f"[red]failed run, not rated:[/red] {escape(line)}", highlight=False)
    if failed:
        raise typer.Exit(EXIT_FAILED)


def print_bench(console: Console, r: dict) -> None:
    """Table 6.1 layout: WCSPH and model operations side by side with the thesis's numbers (a
    frame model: whole-run speed of both)."""
    if r.get("kind") == "frames":
        w, m = r["wcsph"], r["model"]
        console.print(f"{r['scene']}: {r['n_fluid']} fluid particles, {w['frames']} frames; WCSPH {w['ms_per_frame']:.2f} "
                      f"ms/frame ({w['sim_seconds_per_wall_second']:.3f} simulated s per wall s), {r['solver']} "
                      f"{m['ms_per_frame']:.2f} ms/frame ({m['sim_seconds_per_wall_second']:.3f}); speed-up "
                      f"[bold]{r['speedup']:.2f}x[/bold] ({r['cpu']})", highlight=False)
        return
    th = r["thesis"]
    t = Table("WCSPH", "ms", "thesis", "model" if r["solver"] == "neural" else r["solver"], "ms", "thesis",
              title=f"{r['scene']}: {r['n_fluid']} fluid particles, grid {r['grid'][0]}x{r['grid'][1]}, "
                    f"{r['threads']} thread(s), ms per step ({r['clock']} time)")
    wc = [(k, v) for k, v in r["wcsph"].items() if k != "overall"]
    nn = [(k, v) for k, v in r["neural"].items() if k != "overall"]
    for k in range(max(len(wc), len(nn))):
        left = (wc[k][0], f"{wc[k][1]:.4f}", _fmt(th["wcsph"].get(wc[k][0]))) if k < len(wc) else ("", "", "")
        right = (nn[k][0], f"{nn[k][1]:.4f}", _fmt(th["neural"].get(nn[k][0]))) if k < len(nn) else ("", "", "")
        t.add_row(*left, *right)
    if "ops_sum" in r:
        t.add_row("sum of the rows", f"{r['ops_sum']['wcsph']:.4f}", "", "sum of the rows", f"{r['ops_sum']['neural']:.4f}", "")
    t.add_row("overall (one timer)", f"{r['wcsph']['overall']:.4f}", _fmt(th["wcsph"]["overall"]),
              "overall (one timer)", f"{r['neural']['overall']:.4f}", _fmt(th["neural"]["overall"]), style="bold")
    sw, sn = r["shared"]["wcsph"], r["shared"]["neural"]
    t.add_row("viscosity (shared)", f"{sw['viscosity']:.4f}", "", "viscosity (shared)", f"{sn['viscosity']:.4f}", "")
    t.add_row("", "", "", "  + its neighbour search", f"{sn['neighbours_for_viscosity']:.4f}", "")
    console.print(t)
    ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}x"
    active = "" if r["active_cells_mean"] is None else f", {r['active_cells_mean']:.0f} active cells per step"
    window = r.get("window", "")
    console.print(f"pressure-force part {r['solver']} / WCSPH = [bold]{ratio}[/bold] (thesis {th['ratio']:.2f}x); "
                  f"backend {r['backend']}{active}; {r['steps']['wcsph']} / {r['steps']['neural']} steps timed"
                  + (f" ({window})" if window else ""), highlight=False)
    ws = r.get("whole_step")
    if ws and ws["ratio"] is not None:
        console.print(f"whole step (everything but I/O): WCSPH {ws['wcsph']:.4f} ms, {r['solver']} {ws['neural']:.4f} ms "
                      f"({ws['viscosity']} viscosity) = [bold]{ws['ratio']:.2f}x[/bold]", highlight=False)
    for name, status in r["status"].items():
        if status != "ok":
            console.print(f"[yellow]{name} stopped early:[/yellow] {status}", highlight=False)
    console.print("rows: a timer per operation; overall: one timer around the whole pressure-force call "
                  "(+ the neighbour search for WCSPH), in separate interleaved runs", style="dim", highlight=False)


@contextmanager
def _bench_progress(console: Console):
    """A progress bar (steps, rate, ETA) for `bench`'s interleaved runs; yields its callback."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("bench"), BarColumn(), MofNCompleteColumn(), TextColumn("steps per solver"),
                  TimeRemainingColumn(), console=console, transient=True) as bar:
        task = bar.add_task("bench", total=None)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield update


def bench_command(
    scene: Annotated[str, typer.Argument(help="Bundled scene name or scene TOML.")],
    model: Annotated[Optional[str], typer.Option("--model", help=MODEL_HELP)] = None,
    steps: Annotated[str, typer.Option("--steps", help="Steps timed per solver after the warm-up, or 'all': the rest "
                                       "of the scene's whole run, as thesis Table 6.1 (its mean per step).")] = "all",
    warmup: Annotated[int, typer.Option("--warmup", min=0, help="Untimed steps first (compilation).")] = 20,
    set_: Annotated[list[str], typer.Option("--set", help="Override a scene key.")] = [],
    threads: Annotated[Optional[int], typer.Option("--threads", min=1, help="Numba threads (default: auto).")] = None,
    backend: Annotated[str, typer.Option("--backend", help="MLP forward pass: numba | torch.")] = "numba",
    clock: Annotated[Optional[str], typer.Option("--clock", help="process (CPU time, as the thesis; default with 1 thread) | wall.")] = None,
    json_path: Annotated[Optional[Path], typer.Option("--json", help="Also write the result as JSON.")] = None,
) -> None:
    """Per-operation timings of WCSPH and the neural pressure force (thesis Table 6.1)."""
    from nnsph.eval.bench import bench, write_bench_json
    from nnsph.models.mlp_fused import BACKENDS

    console = Console(soft_wrap=True, width=max(Console().width, 110))  # the table needs ~100 columns
    if json_path is not None:
        check_out_file(json_path, "--json")
    if backend not in BACKENDS:
        raise typer.BadParameter(f"expected one of {', '.join(BACKENDS)}, got {backend!r}", param_hint="--backend")
    if clock not in (None, "process", "wall"):
        raise typer.BadParameter(f"expected process or wall, got {clock!r}", param_hint="--clock")
    if steps != "all" and not (steps.isdigit() and int(steps) >= 1):
        raise typer.BadParameter(f"expected 'all' or a whole number >= 1, got {steps!r}", param_hint="--steps")
    sc = _load_scene(console, scene, set_)
    try:
        with _bench_progress(console) as progress:
            result = bench(sc, model, steps=None if steps == "all" else int(steps), warmup=warmup, threads=threads,
                           backend=backend, clock=clock, progress=progress)
    except ValueError as err:  # SolverSpecError, ModelFileError, ModelSpecError: one error path
        fail(f"--model {model}: {err}")
    print_bench(console, result)
    if json_path is not None:
        console.print(f"wrote {write_bench_json(json_path, result)}", highlight=False)


def register(app: typer.Typer) -> None:
    """Add the ``evaluate`` and ``bench`` commands to ``app``."""
    app.command("evaluate")(evaluate_command)
    app.command("bench")(bench_command)
