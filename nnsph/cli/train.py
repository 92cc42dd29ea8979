"""``nnsph train``: train the pressure-force network on a dataset folder."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console


def _parse_hidden(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated integers like 20,20,20, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise typer.BadParameter(f"expected positive layer sizes, got {text!r}")
    return sizes


def train_command(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder (metadata.json + shard-*.h5).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Model folder to write.")],
    epochs: Annotated[int | None, typer.Option(min=1, help="Epochs in total (default 300).")] = None,
    hidden: Annotated[str | None, typer.Option(help="Hidden layer sizes (default 20,20,20).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed for initialisation and shuffling (default 0).")] = None,
    batch_size: Annotated[int | None, typer.Option(min=1, help="Batch size (default 1000).")] = None,
    lr: Annotated[float | None, typer.Option(help="Adam learning rate (default 0.001).")] = None,
    l2: Annotated[float | None, typer.Option(help="L2 regularisation lambda (default 0.001).")] = None,
    resume: Annotated[bool, typer.Option(
        help="Continue the run checkpointed in --out (options left out are taken from it).")] = False,
    threads: Annotated[int | None, typer.Option(
        min=1, help="Torch CPU threads (1 is the fastest at batch 1000 on 2 cores).")] = 1,
    tensorboard: Annotated[bool, typer.Option(help="Write TensorBoard logs to OUT/tb.")] = True,
    progress: Annotated[bool, typer.Option(help="Show the progress bar.")] = True,
    arch: Annotated[str, typer.Option(
        help="mlp: the per-cell network (thesis 4.2, per-cell dataset); cnn: the whole-field U-Net "
             "(issue 8, whole-frame dataset from `nnsph generate --samples frames`).")] = "mlp",
    width: Annotated[int | None, typer.Option(min=1, help="cnn: channels at the top level (default 8).")] = None,
    div_weight: Annotated[float | None, typer.Option(
        min=0.0, help="cnn: weight of the compression (divergence) term of the cost (default 1; 0 = forces only).")] = None,
    lookahead: Annotated[int | None, typer.Option(
        min=1, help="cnn: steps the divergence term looks ahead, tau = k dt (default 10).")] = None,
) -> None:
    """Train the pressure-force network and write OUT/model.pt: the per-cell MLP (thesis 4.2-4.3)
    or, with --arch cnn, the whole-field U-Net (thesis 8.2)."""
    if arch == "cnn":
        _train_cnn(dataset, out, epochs, seed, batch_size, lr, width, div_weight, lookahead, resume, threads, progress)
        return
    if arch != "mlp":
        raise typer.BadParameter(f"--arch must be mlp or cnn, not {arch!r}")
    from nnsph.data.dataset import DatasetError
    from nnsph.models.modelfile import ModelFileError
    from nnsph.train.mlp import TrainConfig, TrainError, read_checkpoint_config, train

    console = Console(soft_wrap=True)  # long paths stay copy-pasteable
    overrides = {"epochs": epochs, "seed": seed, "batch_size": batch_size, "learning_rate": lr, "l2_lambda": l2,
                 "hidden": _parse_hidden(hidden) if hidden is not None else None}
    try:
        base = (read_checkpoint_config(out) if resume else None) or TrainConfig()
        try:
            config = replace(base, **{k: v for k, v in overrides.items() if v is not None})
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from None
        result = train(dataset, out, config, resume=resume, show_progress=progress, tensorboard=tensorboard,
                       console=console, threads=threads)
    except (DatasetError, TrainError, ModelFileError) as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted[/yellow]; continue with: nnsph train {dataset} --out {out} --resume")
        raise typer.Exit(130) from None

    console.print(
        f"[bold]trained[/bold] {len(result.history)} epochs ({result.epochs_this_run} this run) on "
        f"{result.n_train:,} samples, tested on {result.n_test:,}, in {result.seconds:.1f} s\n"
        f"  speed: {result.samples_per_s:,.0f} samples/s (optimizer steps), "
        f"{result.samples_per_s_overall:,.0f} samples/s with per-epoch evaluation\n"
        f"  final cost per sample: train {result.train_cost:.4e}, test {result.test_cost:.4e}",
        highlight=False,
    )
    if result.n_test == 0:
        console.print("  [yellow]no test set[/yellow] (the dataset has a single simulation)")
    console.print("  files: " + ", ".join(str(p) for p in result.files), highlight=False)


def _train_cnn(dataset, out, epochs, seed, batch_size, lr, width, div_weight, lookahead, resume, threads,
               progress) -> None:
    from nnsph.data.dataset import DatasetError
    from nnsph.train.unet import CNNConfig, read_cnn_checkpoint_config, train_cnn
    from nnsph.models.modelfile import ModelFileError
    from nnsph.train.mlp import TrainError

    console = Console(soft_wrap=True)
    overrides = {"epochs": epochs, "seed": seed, "batch_size": batch_size, "learning_rate": lr, "width": width,
                 "div_weight": div_weight, "lookahead_steps": lookahead}
    base = (read_cnn_checkpoint_config(out) if resume else None) or CNNConfig()  # --resume: options left out
    try:                                                                           # come from the checkpoint
        config = replace(base, **{k: v for k, v in overrides.items() if v is not None})
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    try:
        res = train_cnn(dataset, out, config, resume=resume, show_progress=progress, console=console,
                        threads=threads)
    except (DatasetError, TrainError, ModelFileError) as exc:
        console.print(f"[red]error:[/red] {exc}", highlight=False)
        raise typer.Exit(1) from None
    last = res.history[-1] if res.history else {}
    console.print(
        f"[bold]trained[/bold] U-Net {len(res.history)} epochs ({res.epochs_this_run} this run) on {res.n_train:,} "
        f"frames, tested on {res.n_test:,}, in {res.seconds:.1f} s\n"
        f"  final cost per frame: train {last.get('train_cost', float('nan')):.4e} "
        f"(force {last.get('train_force', float('nan')):.4e}), test {last.get('test_cost', float('nan')):.4e} "
        f"(force {last.get('test_force', float('nan')):.4e}, compression {last.get('test_div', float('nan')):.4e})\n"
        "  files: " + ", ".join(str(p) for p in res.files), highlight=False)


def register(app: typer.Typer) -> None:
    """Add the ``train`` command to ``app``."""
    app.command("train")(train_command)
