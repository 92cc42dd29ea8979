"""`nnsph reproduce`: the thesis's experiments end to end."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from nnsph.cli.common import check_out_dir, fail


def register(app: typer.Typer) -> None:
    @app.command("reproduce")
    def reproduce_cmd(
        scale: str = typer.Option("quick", "--scale", help="quick (minutes), standard (thesis data, 100 epochs) or full (the thesis's settings)"),
        out: Path = typer.Option(Path("out/reproduction"), "--out"),
        resume: bool = typer.Option(False, "--resume", help="continue interrupted stages"),
        workers: Optional[int] = typer.Option(None, "--workers", min=0, help="Dask workers for data generation"),
    ) -> None:
        """Datasets, trainings and evaluations of thesis chapter 5; writes OUT/report.md."""
        from nnsph.data.resume import ResumeError
        from nnsph.reproduce import SCALES, reproduce

        if scale not in SCALES:
            fail(f"--scale must be one of {', '.join(SCALES)}, got {scale!r}")
        check_out_dir(out)
        try:
            reproduce(out, scale, resume=resume, workers=workers)
        except ResumeError as err:
            fail(str(err))
