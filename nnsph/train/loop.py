"""One training loop for every network: checkpoint, exact resume, history, TensorBoard, progress.

An architecture plugs in with an `Architecture` (listed in `nnsph.train.registry`): its config
class and ``prepare(dataset_dir, config) -> Trainer``, which loads the data and builds the
network with fresh weights. The loop drives the `Trainer` one epoch at a time and owns the rest.

Files written into OUT_DIR:

    checkpoint.pt  every epoch, atomically: architecture, config, dataset hash, history and the
                   trainer's state (weights, optimizer, RNG), enough to continue bit-identically
    history.csv    every epoch: ``epoch``, the trainer's costs (``train_cost``, ``test_cost``,
                   then its own columns), ``seconds``, ``train_seconds``, ``samples_per_s``
    tb/            TensorBoard scalars of every history column (``cost/train``, ``cost/test``, ...)
    model.pt       at the end (`nnsph.models.modelfile`), with the trainer's cost.png beside it

A resume continues from the checkpoint's last finished epoch. It refuses another architecture,
another dataset (metadata hash) and a config that differs in any key but ``Architecture.
resumable`` (``epochs``), naming the differing keys. A non-finite training cost stops the run;
the checkpoint keeps the last finite epoch.

A new architecture is a module ``nnsph/train/<name>.py`` with its config dataclass, a class
that implements `Trainer` and ``ARCH = Architecture(...)``, plus one `register` line in
`nnsph.train.registry`. What an epoch is (one pass over the samples, or a number of batches of
unrolled multi-step windows) is the trainer's choice; ``n_train`` is what it counts per epoch.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Protocol

import torch
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from torch.utils.tensorboard import SummaryWriter

from nnsph.data.dataset import dataset_hash, read_metadata
from nnsph.io.atomic import torch_save, write_text
from nnsph.util.fmt import fmt_value

CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_FORMAT = "nnsph-checkpoint"
CHECKPOINT_VERSION = 2
HISTORY_NAME = "history.csv"


class TrainError(RuntimeError):
    """Training cannot start or resume: bad output folder, missing or mismatching checkpoint."""


class NoCheckpointError(TrainError):
    """A resume was asked for, but the output folder holds no checkpoint."""


class TrainingDiverged(RuntimeError):
    """The training cost became non-finite; the checkpoint keeps the last finite epoch."""


class Trainer(Protocol):
    """The per-architecture pieces of a run, built by ``Architecture.prepare`` with fresh weights.

    ``n_train`` / ``n_test``: samples (cells, frames, ...) in the training and test sets.
    """

    n_train: int
    n_test: int

    def state(self) -> dict:
        """Weights, optimizer and RNG state (tensors and plain values, loadable with
        ``weights_only=True``): after `load_state`, the next epoch equals an uninterrupted run's."""

    def load_state(self, state: dict) -> None:
        """Restore what `state` returned."""

    def train_epoch(self, epoch: int, report: Callable[[int], None]) -> None:
        """One epoch of optimizer steps (``epoch`` counts from 1); calls ``report(samples done
        in this epoch)`` now and then for the progress display."""

    def evaluate(self) -> dict[str, float]:
        """Costs after an epoch: ``train_cost``, ``test_cost`` (NaN without a test set), then
        any further columns of the history."""

    def save_model(self, out_dir: Path, history: list[dict]) -> Path:
        """Write the trained model (``model.pt``) into out_dir; returns its path."""

    def plot(self, history: list[dict], path: Path) -> Path:
        """Write the cost curves as a PNG to path; returns it."""


def _metadata_hash(dataset_dir: Path) -> str:
    """The hash of a valid nnsph dataset folder's metadata.json (`DatasetError` if invalid)."""
    read_metadata(dataset_dir)
    return dataset_hash(dataset_dir)


@dataclass(frozen=True)
class Architecture:
    """What `fit` needs to train one kind of network.

    config: frozen dataclass of hyper-parameters with at least ``epochs`` and ``seed``;
    prepare(dataset_dir, config): a `Trainer` on that dataset (errors: `DatasetError`, `TrainError`);
    unit: what one sample is ("sample", "frame"); resumable: config keys a resume may change;
    threads: torch CPU threads when the caller gives none (None: leave torch's setting);
    dataset_hash(dataset_dir): checks the folder is a dataset and identifies it (`DatasetError`
    otherwise), before any data is loaded; the default reads an nnsph dataset's metadata.json.
    """

    name: str
    summary: str
    config: type
    prepare: Callable[[Path, Any], Trainer]
    unit: str = "sample"
    resumable: tuple[str, ...] = ("epochs",)
    threads: int | None = None
    dataset_hash: Callable[[Path], str] = _metadata_hash


def config_to_json(config) -> dict:
    """A config dataclass as plain JSON values (tuples become lists)."""
    return json.loads(json.dumps(asdict(config)))


def config_from_json(cls: type, values: dict):
    """``cls`` from JSON values; keys ``cls`` does not know are ignored."""
    return cls(**{f.name: values[f.name] for f in fields(cls) if f.name in values})


@dataclass(frozen=True)
class TrainResult:
    """Outcome of `fit`. Costs are the last epoch's; ``seconds`` and the rates cover every epoch
    in the history, including those before a resume."""

    architecture: str
    unit: str
    out_dir: Path
    model_path: Path
    history: tuple[dict, ...]
    epochs_this_run: int
    n_train: int
    n_test: int
    seconds: float
    samples_per_s: float  # optimizer steps only
    samples_per_s_overall: float  # including the per-epoch evaluation
    train_cost: float
    test_cost: float
    files: tuple[Path, ...]

    def summary(self) -> str:
        """The end-of-run summary (Rich markup)."""
        u = self.unit
        last = self.history[-1]
        extra = {k: v for k, v in last.items() if k not in ("epoch", "train_cost", "test_cost", "seconds",
                                                             "train_seconds", "samples_per_s")}
        lines = [
            f"[bold]trained[/bold] {self.architecture}: {_count(len(self.history), 'epoch')} "
            f"({self.epochs_this_run} this run) on {self.n_train:,} {u}s, tested on {self.n_test:,}, "
            f"in {self.seconds:.1f} s",
            f"  speed: {self.samples_per_s:,.0f} {u}s/s (optimizer steps), "
            f"{self.samples_per_s_overall:,.0f} {u}s/s with per-epoch evaluation",
            f"  final cost per {u}: train {_fmt(self.train_cost)}, test {_fmt(self.test_cost)}",
        ]
        if extra:
            lines.append("  " + ", ".join(f"{k} {_fmt(v)}" for k, v in extra.items()))
        if self.n_test == 0:
            lines.append("  [yellow]no test set[/yellow] (the dataset has a single simulation)")
        lines.append("  files: " + ", ".join(str(p) for p in self.files))
        return "\n".join(lines)


def _count(n: int, noun: str) -> str:
    return f"{n:,} {noun}{'' if n == 1 else 's'}"


def _fmt(c: float) -> str:
    return fmt_value(c, 5, sci=True)


def _load_checkpoint(path: Path) -> dict:
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # any torch/zip/unpickling failure means the file is unusable
        raise TrainError(f"{path}: unreadable checkpoint ({type(exc).__name__}); delete it to start over") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise TrainError(f"{path}: not an nnsph training checkpoint")
    if ckpt.get("format_version") != CHECKPOINT_VERSION:
        raise TrainError(f"{path}: checkpoint format version {ckpt.get('format_version', 1)!r}, this nnsph "
                         f"resumes {CHECKPOINT_VERSION}; train into a new folder")
    return ckpt


def read_checkpoint(out_dir) -> tuple[str, dict] | None:
    """(architecture name, config as JSON) of the run checkpointed in out_dir, or None."""
    path = Path(out_dir) / CHECKPOINT_NAME
    if not path.is_file():
        return None
    ckpt = _load_checkpoint(path)
    return ckpt["architecture"], ckpt["config"]


def _check_resumable(ckpt: dict, arch: Architecture, config, data_hash: str, path: Path) -> None:
    if ckpt["architecture"] != arch.name:
        raise TrainError(f"{path}: checkpoint of a {ckpt['architecture']!r} run, not {arch.name!r}")
    saved, now = ckpt["config"], config_to_json(config)
    diffs = [f"{k}: checkpoint {saved.get(k)!r}, now {now[k]!r}" for k in now
             if k not in arch.resumable and saved.get(k) != now[k]]
    if diffs:
        raise TrainError(f"{path}: cannot resume with a different config ({'; '.join(diffs)})")
    if ckpt["dataset_hash"] != data_hash:
        raise TrainError(f"{path}: checkpoint was trained on a different dataset (metadata hash differs)")
    if len(ckpt["history"]) > config.epochs:
        raise TrainError(f"{path}: checkpoint already has {len(ckpt['history'])} epochs, more than "
                         f"epochs={config.epochs}")


def _check_out_dir(out_dir: Path) -> None:
    """Refuse an output folder that cannot be written, before any data is loaded."""
    if out_dir.exists() and not out_dir.is_dir():
        raise TrainError(f"{out_dir}: exists and is not a folder")
    parent = out_dir
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise TrainError(f"{out_dir}: lies under {parent}, which is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise TrainError(f"{out_dir}: {parent} is not writable")


def _write_history(path: Path, history: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(history[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    write_text(path, buf.getvalue())


def _tag(key: str) -> str:
    """TensorBoard tag of a history column: train_cost -> cost/train, samples_per_s -> speed/..."""
    for side in ("train", "test"):
        if key.startswith(side + "_"):
            return f"{key[len(side) + 1:]}/{side}"
    return "speed/samples_per_s" if key == "samples_per_s" else f"time/{key}"


def _log_epoch(writer: SummaryWriter | None, row: dict) -> None:
    if writer is None:
        return
    for key, value in row.items():
        if key != "epoch" and math.isfinite(value):
            writer.add_scalar(_tag(key), value, row["epoch"])
    writer.flush()


def _progress(console: Console, disable: bool) -> Progress:
    return Progress(
        TextColumn("{task.description} epoch {task.fields[epoch]}"),
        BarColumn(),
        TextColumn("{task.fields[rate]}"),
        TextColumn("train {task.fields[train]}  test {task.fields[test]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=disable,
    )


def fit(arch: Architecture, dataset_dir, out_dir, config, *, resume: bool = False, or_start: bool = False,
        show_progress: bool = True, tensorboard: bool = True, console: Console | None = None,
        threads: int | None = None) -> TrainResult:
    """Train ``arch`` on DATASET_DIR into OUT_DIR (files: see the module docstring).

    resume: continue OUT_DIR/checkpoint.pt (`NoCheckpointError` if there is none, unless
    or_start); or_start: continue it if it exists, else start fresh. Without either, an existing
    checkpoint is an error. threads: torch CPU threads (None: ``arch.threads``). Same dataset,
    config and seed give the same weights on the same machine and thread count, also across an
    interruption and resume.
    """
    threads = arch.threads if threads is None else threads
    if threads is not None:
        torch.set_num_threads(threads)
    dataset_dir, out_dir = Path(dataset_dir), Path(out_dir)
    ckpt_path = out_dir / CHECKPOINT_NAME
    _check_out_dir(out_dir)
    data_hash = arch.dataset_hash(dataset_dir)  # a bad dataset folder is refused before anything else
    ckpt = None
    if ckpt_path.exists():
        if not (resume or or_start):
            raise TrainError(f"{out_dir} already holds a training run ({CHECKPOINT_NAME}); pass resume/--resume "
                             "to continue it or choose another output folder")
        ckpt = _load_checkpoint(ckpt_path)
        _check_resumable(ckpt, arch, config, data_hash, ckpt_path)
    elif resume and not or_start:
        raise NoCheckpointError(f"{out_dir}: no {CHECKPOINT_NAME} to resume; pass --resume-or-start to start a "
                                "fresh run there")
    trainer = arch.prepare(dataset_dir, config)
    if trainer.n_train == 0:
        raise TrainError(f"{dataset_dir}: no training samples")
    history: list[dict] = []
    if ckpt is not None:
        trainer.load_state(ckpt["state"])
        history = list(ckpt["history"])
    out_dir.mkdir(parents=True, exist_ok=True)
    start, n = len(history), trainer.n_train
    last = history[-1] if history else {"train_cost": math.nan, "test_cost": math.nan}
    # purge_step drops TensorBoard events of epochs that a resumed run redoes.
    writer = SummaryWriter(str(out_dir / "tb"), purge_step=start + 1) if tensorboard else None
    try:
        with _progress(console or Console(), disable=not show_progress) as progress:
            task = progress.add_task(arch.name, total=config.epochs * n, completed=start * n,
                                     epoch=f"{start}/{config.epochs}", rate="",
                                     train=_fmt(last["train_cost"]), test=_fmt(last["test_cost"]))
            for epoch in range(start + 1, config.epochs + 1):
                t0 = time.perf_counter()

                def report(done: int) -> None:
                    progress.update(task, completed=(epoch - 1) * n + done, epoch=f"{epoch}/{config.epochs}",
                                    rate=f"{done / max(time.perf_counter() - t0, 1e-9):,.0f} {arch.unit}s/s")

                trainer.train_epoch(epoch, report)
                t1 = time.perf_counter()
                row = {"epoch": epoch, **trainer.evaluate()}
                row.update(seconds=time.perf_counter() - t0, train_seconds=t1 - t0, samples_per_s=n / (t1 - t0))
                if not math.isfinite(row["train_cost"]):
                    raise TrainingDiverged(f"{out_dir}: epoch {epoch}: the training cost is {row['train_cost']}; "
                                           f"{CHECKPOINT_NAME} keeps epoch {epoch - 1}")
                history.append(row)
                torch_save({"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
                            "architecture": arch.name, "config": config_to_json(config), "dataset_hash": data_hash,
                            "history": history, "state": trainer.state()}, ckpt_path)
                _write_history(out_dir / HISTORY_NAME, history)
                _log_epoch(writer, row)
                report(n)
                progress.update(task, train=_fmt(row["train_cost"]), test=_fmt(row["test_cost"]))
    finally:
        if writer is not None:
            writer.close()

    model_path = trainer.save_model(out_dir, history)
    plot_path = trainer.plot(history, out_dir / "cost.png")
    files = (model_path, out_dir / HISTORY_NAME, plot_path, ckpt_path) + ((out_dir / "tb",) if tensorboard else ())
    seconds = sum(r["seconds"] for r in history)
    final = history[-1]
    return TrainResult(
        architecture=arch.name, unit=arch.unit, out_dir=out_dir, model_path=model_path, history=tuple(history),
        epochs_this_run=len(history) - start, n_train=n, n_test=trainer.n_test, seconds=seconds,
        samples_per_s=n * len(history) / sum(r["train_seconds"] for r in history),
        samples_per_s_overall=n * len(history) / seconds,
        train_cost=final["train_cost"], test_cost=final["test_cost"], files=files,
    )
