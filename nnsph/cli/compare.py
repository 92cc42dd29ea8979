"""``nnsph compare``: one table of every model on every scene, as ensembles against WCSPH."""

from __future__ import annotations

import re
import shlex
import signal
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from nnsph.cli.common import EXIT_FAILED, check_out_dir, err_console, exit_code, fail

DEFAULT_SCENES = "dam_break,resting_fluid,falling_fluid,block_into_pool,two_columns,dam_break_wide"


def parse_models(items: list[str]) -> dict[str, str]:
    """NAME=PATH items (PATH: a model folder, model.pt or a preset) -> {name: spec}; a bare
    preset name stands for itself. A name names the model's run folders under OUT/runs, so it
    follows the scene-name rule (`nnsph.scene.config.NAME_PATTERN`); others exit 2."""
    from nnsph.scene.config import NAME_PATTERN

    models = {}
    for item in items:
        name, sep, spec = item.partition("=")
        if not sep:
            name, spec = item, item
        name, spec = name.strip(), spec.strip()
        if not name or not spec:
            fail(f"--model {item!r}: expected NAME=PATH (a model folder or a preset)")
        if not re.fullmatch(NAME_PATTERN, name):
            fail(f"--model {item!r}: the name {name!r} may hold only letters, digits, _ . + - (at most 128, not "
                 "starting with a dot); give the model one as NAME=PATH")
        if name in models or name == "WCSPH":
            fail(f"--model {item!r}: the name {name!r} is {'WCSPH' if name == 'WCSPH' else 'used twice'}")
        models[name] = spec
    return models


def compare_command(
    model: Annotated[list[str], typer.Option("--model", help='NAME=PATH, repeatable; PATH a model folder or model.pt, '
                                             'or a preset: oracle, grid_eos, thesis, gridsim, wcsph.')],
    scenes: Annotated[str, typer.Option("--scenes", help="Comma-separated bundled scene names or scene TOMLs.")] = DEFAULT_SCENES,
    ensemble: Annotated[int, typer.Option("--ensemble", min=1, help="Members per solver and scene.")] = 4,
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out/comparison"),
    frames: Annotated[Optional[int], typer.Option("--frames", min=2, help="Override every scene's frames.")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the members' nudges.")] = 0,
    workers: Annotated[Optional[int], typer.Option("--workers", min=0, help="Processes (default: one per core; "
                                                   "0: in this process).")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Reuse member runs finished in OUT/runs with the same "
                                         "scene, model file, member, nudge and frames.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bars.")] = False,
    viscosity: Annotated[Optional[str], typer.Option("--viscosity", help="grid | sph: the viscosity of the model "
                                                     "runs (scene key physics.model_viscosity; default: each "
                                                     "scene's, normally sph). WCSPH always runs its own.")] = None,
) -> None:
    """Every model on every scene as K-member ensembles against one WCSPH ensemble per scene:
    OUT/comparison.md and .json (medians with spread, pass/fail per bar), OUT/strips_<scene>.png.

    Exits 1 after writing the report when any member run failed, of any model or of WCSPH (a
    failed run is not rated, and a comparison that rates fewer runs than asked is no clean
    result), naming each failed run; exits 2 before any run for bad input; exits 130 (143 for
    SIGTERM) on Ctrl-C with one line: the member runs kept and the command that resumes.
    """
    from nnsph.eval.bars import passes_all
    from nnsph.eval.compare import CompareInterrupted, compare, failed_runs
    from nnsph.eval.ensemble import Nudge, RunMismatch
    from nnsph.factory import build_solver
    from nnsph.scene.config import SceneError, load_scene

    console = Console(soft_wrap=True, width=max(Console().width, 100))
    check_out_dir(out)
    if not model:
        fail("give at least one --model NAME=PATH")
    models = parse_models(model)
    if viscosity not in (None, "grid", "sph"):
        fail(f"--viscosity must be grid or sph, got {viscosity!r}")
    overrides = ([f"time.frames={frames}"] if frames else []) + \
        ([f"physics.model_viscosity={viscosity}"] if viscosity else [])
    loaded, sources = {}, {}
    for name in [s.strip() for s in scenes.split(",") if s.strip()]:
        try:
            sc = load_scene(name, overrides)
        except SceneError as err:
            fail(str(err))
        if sc.name in loaded:  # one scene name, one run folder: the later would replace the earlier
            fail(f"--scenes: {sources[sc.name]} and {name} are both scenes named {sc.name!r}; give each scene "
                 "a name of its own (its TOML's name key)")
        loaded[sc.name], sources[sc.name] = sc, name
    if not loaded:
        fail("--scenes names no scene")
    for m, spec in models.items():  # every model must fit every scene before anything runs
        for s, sc in loaded.items():
            try:
                build_solver(sc, spec)
            except ValueError as err:  # SolverSpecError, ModelFileError, ModelSpecError
                fail(f"--model {m}={spec} on scene {s}: {err}")
    args = [a for m, spec in models.items() for a in ("--model", f"{m}={spec}")]
    args += ["--scenes", ",".join(sources.values()), "--ensemble", str(ensemble), "--out", str(out)]
    args += (["--frames", str(frames)] if frames else []) + (["--seed", str(seed)] if seed else [])
    args += ["--viscosity", viscosity] if viscosity else []
    command = "nnsph compare " + " ".join(shlex.quote(a) for a in args)
    try:
        result = compare(models, loaded, out, ensemble=ensemble, frames=frames, nudge=Nudge(seed=seed),
                         workers=workers, progress=not quiet, command=command, resume=resume)
    except RunMismatch as err:
        fail(str(err))
    except CompareInterrupted as exc:  # one line and how to go on, no worker's traceback
        err_console.print(f"[yellow]interrupted[/yellow] by {signal.Signals(exc.signum).name}: {exc.kept} of "
                          f"{exc.total} member runs finished and kept in {escape(str(out))}/runs; no report written. "
                          f"Continue with: {escape(command)} --resume")
        raise typer.Exit(exit_code(exc.signum)) from None
    t = Table("model", *result["scenes"], title=f"bars passed ({ensemble} members; {escape(result['host'])})")
    for m in models:
        cells = []
        for s in result["scenes"]:
            r = result["results"][s]["models"][m]
            n = sum(b["pass"] is True for b in r["bars"].values())
            mark = {True: "[green]all[/green]", False: "[red]fail[/red]", None: "[yellow]?[/yellow]"}[passes_all(r["bars"])]
            cells.append(f"{n}/{len(r['bars'])} {mark}")
        t.add_row(m, *cells)
    console.print(t)
    console.print(f"wrote {out}/comparison.md, comparison.json, " + ", ".join(result["figures"])
                  + f" in {result['seconds'] / 60:.1f} min", highlight=False, markup=False)
    failed = failed_runs(result)
    for line in failed:
        console.print(f"[red]failed run, not rated:[/red] {escape(line)}", highlight=False)
    if failed:
        raise typer.Exit(EXIT_FAILED)


def register(app: typer.Typer) -> None:
    """Add the ``compare`` command to ``app``."""
    app.command("compare")(compare_command)
