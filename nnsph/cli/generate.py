"""`nnsph generate`: training datasets from WCSPH simulations (thesis 4.1, 5.1-5.3)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from nnsph.cli.common import check_out_dir, fail

console = Console(soft_wrap=True)


def register(app: typer.Typer) -> None:
    @app.command("generate")
    def generate_cmd(
        config: Optional[str] = typer.Argument(None, help="generation config: TOML path or bundled name"),
        out: Optional[Path] = typer.Option(None, "--out", help="dataset folder to write"),
        workers: Optional[int] = typer.Option(None, "--workers", min=0,
                                              help="local Dask workers (default: cores; 0 = in-process)"),
        scheduler: Optional[str] = typer.Option(None, "--scheduler", help="address of a dask.distributed scheduler"),
        resume: bool = typer.Option(False, "--resume", help="keep finished shards, run the rest"),
        frames: Optional[int] = typer.Option(None, "--frames", min=1, help="shorten every simulation"),
        samples: Optional[str] = typer.Option(None, "--samples",
                                              help="cells (one row per active cell, thesis) or frames (whole "
                                                   "grids per frame, for --arch unet); default: the config's"),
        list_: bool = typer.Option(False, "--list", help="list the bundled configs and exit"),
    ) -> None:
        """Run the config's simulations (one Dask task each) and write DIR/metadata.json + shard-*.h5."""
        from nnsph.data.dataset import DatasetError
        from nnsph.data.generate import GenerateConfigError, bundled_configs, generate, load_config, plan
        from nnsph.data.resume import ResumeError
        from nnsph.scene.config import SceneError

        if list_:
            t = Table("config", "simulations", "variations", "pressure", "file")
            for name, path in sorted(bundled_configs().items()):
                cfg, _ = load_config(name)
                tasks = plan(cfg)
                t.add_row(name, str(len(tasks)), str(sum(len(k.sim_ids) for k in tasks)), cfg.pressure_source,
                          path.name)
            console.print(t)
            return
        if config is None or out is None:
            fail("CONFIG and --out are required (or --list)")
        if samples not in (None, "cells", "frames"):
            fail(f"--samples must be cells or frames, not {samples!r}")
        check_out_dir(out)
        try:
            cfg, path = load_config(config)
            meta = generate(cfg, out, workers=workers, scheduler=scheduler, resume=resume, frames=frames,
                            samples=samples)
        except (GenerateConfigError, DatasetError, ResumeError, SceneError) as err:
            fail(str(err))
        c = meta["counts"]
        kind = "whole-frame samples" if meta.get("layout") == "frames" else "samples after dropping all-zero cells"
        console.print(f"{cfg.name}: {c['simulations_run']} simulations ({c['sims']} variations), {c['frames']} frames, "
                      f"{c['samples']:,} {kind}; bounds |p| <= "
                      f"{meta['normalization']['pressure_max']:.4g}, |f| <= {meta['normalization']['force_max']:.4g}"
                      + (f"; [red]{c['failed_simulations']} simulation(s) stopped early[/red]"
                         if c["failed_simulations"] else "") + f"\nwrote {out}/metadata.json", highlight=False)
