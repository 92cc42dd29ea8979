"""Speed of the learned grid simulator against WCSPH: simulated seconds per wall second over
whole runs (start-up excluded), both in this process, one after the other.

    python benchmarks/gridsim.py [--model gridsim|MODEL_DIR] [--frames-20k 90] [--threads 1]
                                 [--out benchmarks/results/gridsim.json]

Scenes: the thesis dam break (512 particles, 300 frames) and a ~20k-particle dam break
(docs/gridsim/scenes/dam_break_20k.toml, `--frames-20k` frames). Target: >= 10x WCSPH on
both. The CPU model is recorded in the JSON.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from nnsph.eval.compare import host_cpu
from nnsph.eval.bench import frame_bench
from nnsph.io.atomic import write_json
from nnsph.scene.config import load_scene

TARGET = 10.0
SCENE_20K = Path(__file__).resolve().parents[1] / "docs" / "gridsim" / "scenes" / "dam_break_20k.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="gridsim", help="model folder or bundled model (default: gridsim)")
    ap.add_argument("--frames", type=int, default=None, help="frames of the thesis dam break (default 300)")
    ap.add_argument("--frames-20k", type=int, default=90)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="benchmarks/results/gridsim.json")
    a = ap.parse_args()
    rows = []
    for scene, frames in ((load_scene("dam_break"), a.frames), (load_scene(SCENE_20K), a.frames_20k)):
        r = frame_bench(scene, a.model, frames, a.threads)
        rows.append(r)
        print(f"{r['scene']}: {r['n_fluid']} particles, {r['model']['frames']} frames: WCSPH "
              f"{r['wcsph']['ms_per_frame']:.2f} ms/frame, gridsim {r['model']['ms_per_frame']:.2f} ms/frame, "
              f"speed-up {r['speedup']:.2f}x (target {TARGET:g}x)", flush=True)
    out = write_json(Path(a.out), {"cpu": host_cpu(), "threads": a.threads, "target": TARGET, "runs": rows})
    print(f"wrote {out} ({host_cpu()})")


if __name__ == "__main__":
    main()
