"""`nnsph reproduce`: the thesis's experiments end to end."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("reproduce")
    def reproduce_cmd(
        scale: str = typer.Option("quick", "--scale", help="quick (minutes), standard (thesis data, 100 epochs) or full (the thesis's settings)"),
        out: Path = typer.Option(Path("out/reproduction"), "--out"),
        resume: bool = typer.Option(False, "--resume", help="continue interrupted stages"),
        workers: Optional[int] = typer.Option(None, "--workers", min=0, help="Dask workers for data generation"),
    ) -> None:
        """Datasets, trainings and evaluations of thesis chapter 5; writes OUT/report.md."""
        from nnsph.reproduce import SCALES, reproduce

        if scale not in SCALES:
            typer.echo(f"error: --scale must be one of {', '.join(SCALES)}, got {scale!r}", err=True)
            raise typer.Exit(2)
        reproduce(out, scale, resume=resume, workers=workers)
