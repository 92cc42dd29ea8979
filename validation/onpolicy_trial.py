"""On-policy training data for a per-cell model (issue 7, direction 4: train for rollouts).

The thesis trains on states that WCSPH visits; a model simulation soon visits others (a
compressed, disordered fluid), where its one-step error is untested. This trial runs the model
itself on the training scenes of its generation config, and at every frame of the model's run
labels the model's own state with WCSPH: density, pressure and pressure forces recomputed at
those positions, then the usual grids, rotations and cell features (`nnsph.data.generate`).
Those samples are added to the original dataset as extra simulations (one DAgger round,
Ross et al. 2011); a model trained on the union is then compared with the original.

    python validation/onpolicy_trial.py --config thesis_model3 --data out/reproduction_full300/datasets/model3 \\
        --model out/reproduction_full300/models/model3 --out out/m3_onpolicy_data
    nnsph train out/m3_onpolicy_data --out out/m3_onpolicy --epochs 100 --threads 1
    python validation/model_comparison.py --model onpolicy=out/m3_onpolicy --out out/cmp_onpolicy

Writes OUT/ as an nnsph dataset: hard links to the original shards plus one shard per model
run (`onpolicy-NNNN.h5`), and metadata.json with the union's counts and normalisation.
On-policy samples outside the original data's range (|p| > its pressure_max or |F| > its
force_max: states compressed far beyond WCSPH's, labels up to 1e20) are clipped to it and counted.
"""

from __future__ import annotations

import argparse
import json
import os
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from nnsph.data.dataset import read_metadata, write_shard
from nnsph.data.generate import FrameFeatures, load_config, plan
from nnsph.io.atomic import write_text
from nnsph.neural.pressure import neural_pressure_model
from nnsph.run import simulate
from nnsph.scene.config import scene_from_dict
from nnsph.sph.solver import WCSPHPressure, initial_fluid, make_simulation


class OnPolicyFeatures(FrameFeatures):
    """`FrameFeatures` of the WCSPH labels of the model run's own state."""

    def __call__(self, frame: int, sim) -> None:
        wc = make_simulation(self.scene, WCSPHPressure(), x0=sim.x, v0=sim.v)
        wc.prepare()  # WCSPH density, pressure, pressure force at the model's positions
        super().__call__(frame, wc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, help="generation config of the original dataset")
    ap.add_argument("--data", required=True, help="the original dataset folder")
    ap.add_argument("--model", required=True, help="the model whose runs give the states")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    cfg, _ = load_config(a.config)
    src, out = Path(a.data), Path(a.out)
    meta = read_metadata(src)
    out.mkdir(parents=True, exist_ok=True)
    for name in meta["shards"]:
        if not (out / name).exists():
            os.link(src / name, out / name)
    next_sim = int(meta["counts"]["sims"])
    p_lim, f_lim = meta["normalization"]["pressure_max"], meta["normalization"]["force_max"]
    infos = []
    for task in plan(cfg):
        task = replace(task, sim_ids=tuple(next_sim + k for k in range(len(task.sim_ids))))
        next_sim += len(task.sim_ids)
        scene = scene_from_dict(tomllib.loads(task.scene_toml), source=task.label)
        collect = OnPolicyFeatures(scene, task, len(initial_fluid(scene)[0]))
        res = simulate(scene, neural_pressure_model(scene, a.model), frames=task.frames, progress=False,
                       on_frame=collect, threads=1)
        feats, targets, sim, frame = collect.arrays()
        # clip to the original data's range: where the model compressed the fluid far beyond anything
        # WCSPH does, Tait's p ~ rho^7 gives labels up to 1e20, which would crush every other sample
        # under max normalisation. Clipping keeps those samples' direction ("push apart, hard"),
        # the signal the model lacks; pressures are capped at pressure_max, force magnitudes at force_max.
        n_all = len(feats)
        big_p = np.abs(feats[:, :9]) > p_lim
        np.clip(feats[:, :9], -p_lim, p_lim, out=feats[:, :9])
        mag = np.hypot(targets[:, 0].astype(np.float64), targets[:, 1])
        big_f = mag > f_lim
        targets[big_f] *= (f_lim / mag[big_f])[:, None].astype(np.float32)
        n_clipped = int((big_p.any(axis=1) | big_f).sum())
        shard = f"onpolicy-{task.index:04d}.h5"
        info = {"file": shard, "scene": scene.name, "source": f"on-policy run of {a.model} on {task.label}",
                "seed": task.seed, "gravity_multiplier": task.gravity_multiplier,
                "rotations": [90 * r for r in task.rotations], "sim_ids": list(task.sim_ids),
                "frames": res.trajectory.n_frames, "samples": int(len(feats)), "samples_clipped": n_clipped,
                "pressure_max": float(np.abs(feats[:, :9]).max()) if len(feats) else 0.0,
                "force_max": float(np.hypot(targets[:, 0].astype(np.float64), targets[:, 1]).max()) if len(feats) else 0.0,
                "status": res.status, "seconds": res.seconds}
        write_shard(out / shard, feats, targets, sim, frame, attrs={"info": json.dumps(info)})
        infos.append(info)
        print(f"{shard}: {task.label} x{task.gravity_multiplier:g}, {info['frames']} frames, {len(feats):,} samples "
              f"({n_clipped:,} of {n_all:,} clipped to the original range), model run {res.status}", flush=True)
    union = dict(meta)
    union["name"] = meta["name"] + "_onpolicy"
    union["shards"] = list(meta["shards"]) + [i["file"] for i in infos]
    union["shards_info"] = list(meta["shards_info"]) + infos
    union["normalization"] = {
        "pressure_max": max([meta["normalization"]["pressure_max"]] + [i["pressure_max"] for i in infos]),
        "force_max": max([meta["normalization"]["force_max"]] + [i["force_max"] for i in infos])}
    c = dict(meta["counts"])
    c["samples"] += sum(i["samples"] for i in infos)
    c["sims"] = next_sim
    c["simulations_run"] += len(infos)
    c["frames"] += sum(i["frames"] for i in infos)
    union["counts"] = c
    union["onpolicy"] = {"model": str(a.model), "original": str(src), "original_samples": meta["counts"]["samples"]}
    write_text(out / "metadata.json", json.dumps(union, indent=2, sort_keys=True) + "\n")
    print(f"wrote {out}: {c['samples']:,} samples ({c['samples'] - meta['counts']['samples']:,} on-policy), "
          f"normalisation {union['normalization']}")


if __name__ == "__main__":
    main()
