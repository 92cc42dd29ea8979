"""``nnsph dataset info|plot`` and ``nnsph export-lagrangebench``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.console import Console
from rich.table import Table

from nnsph.cli.common import check_out_dir

dataset_app = typer.Typer(add_completion=False, no_args_is_help=True,
                          help="Inspect and plot training-data folders (metadata.json + shards).")


def _console() -> Console:
    return Console(soft_wrap=True)  # long paths stay copy-pasteable


def _fail(console: Console, message: str) -> None:
    console.print(f"[red]error:[/red] {message}", highlight=False)
    raise typer.Exit(2)


def _fmt(value: Any) -> str:
    from nnsph.util.fmt import fmt_value

    return fmt_value(value, 6)


def _short(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _id_list(ids: list[int], limit: int = 20) -> str:
    if not ids:
        return "-"
    text = ", ".join(map(str, ids[:limit]))
    return text + (f", ... ({len(ids)} in all)" if len(ids) > limit else "")


@dataset_app.command("info")
def info_command(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder (metadata.json + shard-*.h5).")],
) -> None:
    """Counts, train/test split, normalisation bounds, feature spec and per-shard scenes of a dataset."""
    from nnsph.data.dataset import DatasetError
    from nnsph.data.plots import dataset_summary

    console = _console()
    try:
        s = dataset_summary(dataset)
    except DatasetError as exc:
        _fail(console, str(exc))
    t = Table("item", "value", title=f"dataset {dataset}", title_justify="left")
    t.add_row("format", f"{_fmt(s['format'])} v{_fmt(s['format_version'])}, nnsph {_fmt(s['nnsph_version'])}")
    t.add_row("samples", f"{s['samples']:,}")
    t.add_row("simulations with samples", str(s["sims"]))
    extra = {k: v for k, v in s["counts"].items() if k != "samples"}
    if extra:
        t.add_row("counts (metadata)", _fmt(extra))
    t.add_row("train", f"{s['train_samples']:,} samples, {len(s['train_sims'])} sims: {_id_list(s['train_sims'])}")
    t.add_row("test", f"{s['test_samples']:,} samples, {len(s['test_sims'])} sims: {_id_list(s['test_sims'])}")
    if s["split"]:
        t.add_row("split rule", _fmt(s["split"]))
    for key, value in s["normalization"].items():
        t.add_row(f"normalization.{key}", _fmt(value))
    t.add_row("pressure_source", _fmt(s["pressure_source"]))
    for key, value in s["spec"].items():
        t.add_row(key, _fmt(value))
    t.add_row("features", f"{s['n_features']}: {', '.join(s['feature_order'])}")
    t.add_row("shards", f"{len(s['shards'])}: {_id_list(s['shards'], 6)}" if s["shards"] else "0")
    console.print(t)
    info = s["shards_info"]
    if isinstance(info, list) and info:
        columns: list[str] = ["file", "scene", "seed", "source", "gravity_multiplier", "rotations", "samples",
                              "status"]  # these first (if present), the rest as found
        for row in info:
            for key in row if isinstance(row, dict) else ():
                if key not in columns:
                    columns.append(key)
        columns = [c for c in columns if any(isinstance(r, dict) and c in r for r in info)]
        st = Table(*columns, title="shards_info", title_justify="left")
        for row in info:
            row = row if isinstance(row, dict) else {}
            st.add_row(*(_short(_fmt(row.get(c))) for c in columns))
        console.print(st)
    else:
        console.print("no per-shard scene/seed info (metadata has no shards_info list)", highlight=False)
    for problem in s["problems"]:
        console.print(f"[yellow]warning:[/yellow] {problem}", highlight=False)


@dataset_app.command("plot")
def plot_command(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder (metadata.json + shard-*.h5).")],
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Folder for the PNGs (default DATASET/plots).")] = None,
    column: Annotated[str, typer.Option(help="Pressure columns to histogram: all (the 9 features) or centre.")] = "all",
    log: Annotated[bool, typer.Option("--log/--linear", help="Logarithmic or linear count axis.")] = True,
    max_rows: Annotated[int, typer.Option(min=1, help="Subsample to at most this many samples.")] = 2_000_000,
) -> None:
    """Write pressure_hist.png (thesis Figure 5.12, with a zoom on [0, 0.02]) and force_hist.png."""
    from nnsph.data.dataset import DatasetError
    from nnsph.data.plots import plot_dataset

    console = _console()
    check_out_dir(out if out is not None else Path(dataset) / "plots")
    if column not in ("all", "centre", "center"):
        _fail(console, f"--column must be all or centre, got {column!r}")
    try:
        paths = plot_dataset(dataset, out, column=column, log=log, max_rows=max_rows)
    except DatasetError as exc:
        _fail(console, str(exc))
    for p in paths:
        console.print(f"wrote {p}", highlight=False)


def export_command(
    run_dirs: Annotated[list[Path], typer.Argument(help="Run folders holding trajectory.h5, in split order.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for metadata.json and train/valid/test.h5.")],
    valid: Annotated[Optional[int], typer.Option("--valid", min=0, help="Runs for valid.h5 (default 1 with >= 3 runs).")] = None,
    test: Annotated[Optional[int], typer.Option("--test", min=0, help="Last runs for test.h5 (default 1 with >= 3 runs).")] = None,
    case: Annotated[Optional[str], typer.Option("--case", help="Dataset name in the metadata (default: scene names).")] = None,
) -> None:
    """Write runs as a LagrangeBench dataset (GNS/SEGNN training on nnsph WCSPH data).

    The last --test runs go to test.h5, the --valid before them to valid.h5, the rest to train.h5.
    With fewer than 3 runs and no sizes given, all go to train and valid/test repeat the last run.
    """
    from nnsph.data.lagrangebench import ExportError, export_lagrangebench
    from nnsph.io.trajectory import TrajectoryError

    console = _console()
    check_out_dir(out)
    try:
        meta = export_lagrangebench(run_dirs, out, n_valid=valid, n_test=test, case=case)
    except (TrajectoryError, ExportError) as exc:
        _fail(console, str(exc))
    t = Table("split", "group", "run", "frames kept", "particles", "status", title=f"LagrangeBench dataset {out}",
              title_justify="left")
    for r in meta["runs"]:
        t.add_row(r["split"], r["group"], r["path"], f"{r['frames_exported']}/{r['frames']}", str(r["particles"]),
                  _fmt(r["status"]))
    for split in meta["repeated_splits"]:
        t.add_row(split, "00000", "(copy of the last run)", str(meta[f"num_frames_{split}"]), "", "")
    console.print(t)
    console.print(
        f"case {meta['case']}: dx {meta['dx']:g}, dt {meta['dt']:.6g} s per frame, bounds {_fmt(meta['bounds'])}, "
        f"radius {meta['default_connectivity_radius']:g}, vel_std {_fmt(meta['vel_std'])}, "
        f"acc_std {_fmt(meta['acc_std'])} (per frame)\nwrote {Path(out) / 'metadata.json'} and train/valid/test.h5",
        highlight=False,
    )
    if meta["num_frames_train"] < 8:
        console.print(f"[yellow]warning:[/yellow] {meta['num_frames_train']} frames per training trajectory; "
                      "LagrangeBench's default input_seq_length 6 needs at least 8", highlight=False)


def register(app: typer.Typer) -> None:
    """Add the ``dataset`` sub-commands and ``export-lagrangebench`` to ``app``."""
    app.add_typer(dataset_app, name="dataset")
    app.command("export-lagrangebench")(export_command)
