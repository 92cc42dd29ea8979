"""``nnsph train``: train a network of `nnsph.train.registry` on a dataset folder."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.console import Console

from nnsph.cli.common import check_out_dir

EXIT_BAD_INPUT = 2  # bad dataset, options, output folder or checkpoint
EXIT_FAILED = 1  # the training itself failed (non-finite cost)
EXIT_INTERRUPTED = 130

# CLI option -> config field; an option the chosen architecture's config lacks is an error.
_OPTION_FIELDS = {"epochs": "epochs", "seed": "seed", "batch_size": "batch_size", "lr": "learning_rate",
                  "l2": "l2_lambda", "hidden": "hidden", "width": "width", "div_weight": "div_weight",
                  "lookahead": "lookahead_steps"}


def _fail(console: Console, message: str, code: int = EXIT_BAD_INPUT) -> None:
    console.print(f"[red]error:[/red] {message}", highlight=False)
    raise typer.Exit(code)


def _parse_hidden(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated integers like 20,20,20, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise typer.BadParameter(f"expected positive layer sizes, got {text!r}")
    return sizes


def _parse_value(key: str, text: str, like: Any) -> Any:
    """``--set KEY=TEXT`` as the type of the field's current value ``like``."""
    try:
        if isinstance(like, bool):
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError
            return text.lower() in ("true", "1")
        if isinstance(like, tuple):  # 8,16,32 or [8, 16, 32] or (8, 16, 32)
            kind = type(like[0]) if like else float
            return tuple(kind(s) for s in text.strip().strip("[]()").split(",") if s.strip())
        return type(like)(text) if like is not None else text
    except ValueError:
        example = ",".join(map(str, like)) if isinstance(like, tuple) else repr(like)
        raise typer.BadParameter(f"--set {key}={text}: expected a value like {example}") from None


def _config(arch, base, named: dict[str, Any], sets: list[str]):
    """``base`` with the named options and the ``--set KEY=VALUE`` pairs applied."""
    known = [f.name for f in dataclasses.fields(arch.config)]
    values = {}
    for option, value in named.items():
        if value is None:
            continue
        if _OPTION_FIELDS[option] not in known:
            raise typer.BadParameter(f"--{option.replace('_', '-')} does not apply to --arch {arch.name} "
                                     f"(its settings: {', '.join(known)})")
        values[_OPTION_FIELDS[option]] = value
    for item in sets:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in known:
            raise typer.BadParameter(f"--set {item!r}: expected KEY=VALUE with KEY one of {', '.join(known)}")
        values[key] = _parse_value(key, text.strip(), getattr(base, key))
    try:
        return dataclasses.replace(base, **values)
    except (TypeError, ValueError) as exc:
        raise typer.BadParameter(str(exc)) from None


def train_command(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder (metadata.json + shard-*.h5).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Model folder to write.")],
    arch: Annotated[Optional[str], typer.Option(
        help="mlp: the per-cell network (thesis 4.2, per-cell dataset); unet (or cnn): the whole-field U-Net "
             "(thesis 8.2, whole-frame dataset from `nnsph generate --samples frames`); gridsim: the learned "
             "grid simulator, one step per frame (`nnsph generate gridsim_default`). Default: the "
             "checkpoint's on --resume, else mlp.")] = None,
    epochs: Annotated[Optional[int], typer.Option(min=1, help="Epochs in total (mlp 300, unet 30).")] = None,
    hidden: Annotated[Optional[str], typer.Option(help="mlp: hidden layer sizes (default 20,20,20).")] = None,
    seed: Annotated[Optional[int], typer.Option(help="Seed for initialisation and shuffling (default 0).")] = None,
    batch_size: Annotated[Optional[int], typer.Option(min=1, help="Batch size (mlp 1000, unet 8).")] = None,
    lr: Annotated[Optional[float], typer.Option(help="Adam learning rate (mlp 0.001, unet 0.002).")] = None,
    l2: Annotated[Optional[float], typer.Option(help="mlp: L2 regularisation lambda (default 0.001).")] = None,
    width: Annotated[Optional[int], typer.Option(min=1, help="unet: channels at the top level (default 8).")] = None,
    div_weight: Annotated[Optional[float], typer.Option(
        min=0.0, help="unet: weight of the compression (divergence) term (default 1; 0 = forces only).")] = None,
    lookahead: Annotated[Optional[int], typer.Option(
        min=1, help="unet: steps the divergence term looks ahead, tau = k dt (default 10).")] = None,
    set_: Annotated[list[str], typer.Option(
        "--set", help="Any setting of the architecture's config, e.g. --set levels=2 (repeatable).")] = [],
    resume: Annotated[bool, typer.Option(
        help="Continue the run checkpointed in --out (options left out are taken from it); "
             "a folder without a checkpoint is an error.")] = False,
    resume_or_start: Annotated[bool, typer.Option(
        help="Continue the run in --out if it has a checkpoint, else start one.")] = False,
    threads: Annotated[Optional[int], typer.Option(
        min=1, help="Torch CPU threads (default 1: the fastest for the MLP at batch 1000 on 2 cores).")] = 1,
    tensorboard: Annotated[bool, typer.Option(help="Write TensorBoard logs to OUT/tb.")] = True,
    progress: Annotated[bool, typer.Option(help="Show the progress bar.")] = True,
) -> None:
    """Train a network and write OUT/model.pt: the per-cell MLP (thesis 4.2-4.3), with --arch unet
    the whole-field U-Net (thesis 8.2), with --arch gridsim the learned grid simulator."""
    from nnsph.data.dataset import DatasetError
    from nnsph.models.modelfile import ModelFileError
    from nnsph.train.loop import TrainError, TrainingDiverged, config_from_json, fit, read_checkpoint
    from nnsph.train.registry import architecture

    check_out_dir(out)
    console = Console(soft_wrap=True)  # long paths stay copy-pasteable
    named = {"epochs": epochs, "seed": seed, "batch_size": batch_size, "lr": lr, "l2": l2, "width": width,
             "div_weight": div_weight, "lookahead": lookahead,
             "hidden": _parse_hidden(hidden) if hidden is not None else None}
    try:
        saved = read_checkpoint(out) if resume or resume_or_start else None
        try:
            chosen = architecture(arch or (saved[0] if saved else "mlp"))
        except KeyError as exc:
            raise typer.BadParameter(exc.args[0]) from None
        base = config_from_json(chosen.config, saved[1]) if saved and saved[0] == chosen.name else chosen.config()
        config = _config(chosen, base, named, set_)
        result = fit(chosen, dataset, out, config, resume=resume, or_start=resume_or_start,
                     show_progress=progress, tensorboard=tensorboard, console=console, threads=threads)
    except (DatasetError, TrainError, ModelFileError) as exc:
        _fail(console, str(exc))
    except TrainingDiverged as exc:
        _fail(console, str(exc), EXIT_FAILED)
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted[/yellow]; continue with: nnsph train {dataset} --out {out} --resume")
        raise typer.Exit(EXIT_INTERRUPTED) from None
    console.print(result.summary(), highlight=False)


def register(app: typer.Typer) -> None:
    """Add the ``train`` command to ``app``."""
    app.command("train")(train_command)
