"""Neural vs WCSPH pressure force per operation (thesis Table 6.1) at the thesis dam break and at
~20k and ~100k fluid particles (the same scene scaled up), for each MLP backend and thread count.

    python benchmarks/neural.py [--model DIR] [--sizes thesis,20000,100000] [--backends numba,torch]
                                [--threads 1] [--steps 200] [--out benchmarks/results/neural.json]

The thesis scene is timed over its whole run (10k steps, the mean per step, as Table 6.1); the
large scenes over a short window after the warm-up (`--steps` at 5k particles, scaled down with
size), which is the still-ordered column: WCSPH's cheapest phase (see `nnsph.eval.bench.bench`).

Without --model it uses the bundled model, or else trains a quick one on the dam break (a short
WCSPH run, ~20 s): the timings depend on the network's size and the number of active cells,
not on its weights, but a trained model keeps the large runs stable.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

from rich.console import Console

from nnsph.cli.neural import print_bench
from nnsph.eval.bench import bench, write_bench_json
from nnsph.models.modelfile import bundled_model_path
from nnsph.scene.config import load_scene, scene_from_dict


def scaled_dam_break(n_fluid: int, model_viscosity: str = "sph"):
    """The thesis dam break (64 x 64 cells, 16 x 32 column at the right wall, 4 x 8 obstacle)
    scaled by s = sqrt(n_fluid / 512) in both directions: about n_fluid particles, one per cell.
    The column starts hydrostatically compressed, so after the short warm-up the pressure (and
    the set of active cells) covers the whole column, as it does in the thesis scene after a while."""
    s = math.sqrt(n_fluid / 512)
    n, w, h = round(64 * s), round(16 * s), round(32 * s)
    ox, ow, oh = round(24 * s), max(round(4 * s), 1), round(8 * s)
    return scene_from_dict({
        "name": f"dam_break_x{s:.3g}",
        "domain": {"cells": [n, n], "cell_size": 1.0, "wall": 1},
        "fluid": [{"min": [n - 1 - w, 1], "max": [n - 1, 1 + h], "hydrostatic": True}],
        "obstacle": [{"min": [ox, 1], "max": [ox + ow, 1 + oh]}],
        "physics": {"viscosity": 0.08, "model_viscosity": model_viscosity},
        "time": {"dt": "auto"},
    })


def quick_model(root: Path) -> Path:
    """Train the thesis network briefly on 60 frames of the bundled dam break; returns the folder."""
    import torch

    from nnsph.data.generate import GenerateConfig, Source, generate
    from nnsph.train.mlp import TrainConfig, train

    generate(GenerateConfig(source=[Source(scene="dam_break")], frames=60), root / "ds", workers=0, progress=False)
    torch.set_num_threads(1)
    train(root / "ds", root / "model", TrainConfig(epochs=20, batch_size=256), show_progress=False, tensorboard=False)
    return root / "model"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None)
    ap.add_argument("--sizes", default="thesis,20000,100000")
    ap.add_argument("--backends", default="numba,torch")
    ap.add_argument("--threads", default="1")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--out", default="benchmarks/results/neural.json")
    a = ap.parse_args()
    console = Console(width=110)
    with tempfile.TemporaryDirectory() as tmp:
        model = a.model or (bundled_model_path("thesis") if bundled_model_path("thesis").is_file() else None)
        if model is None:
            console.print("no --model and no bundled model: training a quick one on the dam break ...")
            model = quick_model(Path(tmp))
        rows = []
        for size in a.sizes.split(","):
            scene = load_scene("dam_break") if size == "thesis" else scaled_dam_break(int(size))
            # fewer steps for the large scenes (50 at 20k, 10 at 100k for --steps 200) keep it to minutes
            steps = None if size == "thesis" else max(10, a.steps * 5000 // int(size))
            for threads in (int(t) for t in a.threads.split(",")):
                for backend in a.backends.split(","):
                    r = bench(scene, model, steps=steps, warmup=a.warmup, threads=threads, backend=backend)
                    print_bench(console, r)
                    rows.append(r)
    console.print("\nsummary: ms per step of the pressure-force part")
    for r in rows:
        console.print(f"  {r['scene']:<18} n={r['n_fluid']:>6}  {r['threads']}T  {r['backend']:<5}  "
                      f"WCSPH {r['wcsph']['overall']:8.3f}  neural {r['neural']['overall']:8.3f}  "
                      f"(prediction {r['neural']['prediction']:7.3f}, {r['active_cells_mean']:.0f} cells)  "
                      f"ratio {r['ratio']:.2f}x", highlight=False)
    console.print(f"wrote {write_bench_json(a.out, rows)}")


if __name__ == "__main__":
    main()
