"""Side-by-side table of pressure models (issues 7, 8): every model on the thesis's three test
scenes and on held-out scenes, each against WCSPH from the same initial state, plus the
pressure-force time per step (thesis Table 6.1) at the thesis dam break.

    python validation/model_comparison.py --model thesis_m3=bundled --model cnn=out/cnn_model \\
        [--scenes dam_break,resting_fluid,falling_fluid,block_into_pool,two_columns,dam_break_wide] \\
        [--frames N] [--out docs/comparison]

A model is NAME=PATH (a model folder, "bundled" for nnsph/pretrained, or "oracle"). Writes
OUT/comparison.md (the tables, with the quality bars of issue 6 checked per model) and
OUT/comparison.json (all numbers); each evaluation's files go to OUT/runs/<model>/<scene>/.
Scenes the models were not trained on: block_into_pool, two_columns, dam_break_wide (another
grid size and obstacle layout); the thesis trains its models 2 and 3 on resting_fluid itself.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from nnsph.neural.evaluate import bench, evaluate
from nnsph.scene.config import load_scene

METRICS = ("density_error_mean", "density_error_max", "volume_error_mean", "rest_speed", "front_deviation",
           "ejected_fraction", "mse20", "chamfer_mean", "in_solids", "escaped")
HELD_OUT = ("block_into_pool", "two_columns", "dam_break_wide")


def _row(rep: dict) -> dict:
    m, r = rep["model"], rep["reference"]
    out = {"status": m["status"], "wcsph_status": r["status"]}
    for k in METRICS:
        if k in m:
            out[k], out["wcsph_" + k] = m[k], r.get(k)
        else:
            out[k] = rep.get(k)
    out["peak_mean_speed_wcsph"] = r.get("peak_mean_speed")
    out["steps_per_s"] = rep["run"]["model_run"]["steps_per_s"]
    return out


def versus_wcsph(rep: dict) -> dict:
    """One `evaluate` report in the trials' summary form: compression (SPH summation and volume)
    as multiples of WCSPH's, the rollout metrics with WCSPH's beside them."""
    m, w = rep["model"], rep["reference"]
    return {"status": m["status"], "compression_x_wcsph": m["density_error_mean"] / w["density_error_mean"],
            "volume_x_wcsph": m["volume_error_mean"] / max(w["volume_error_mean"], 1e-12),
            "rest_speed": m["rest_speed"], "wcsph_rest_speed": w["rest_speed"],
            "peak_mean_speed_wcsph": w["peak_mean_speed"], "front_deviation": rep["front_deviation"],
            "ejected_fraction": m["ejected_fraction"], "wcsph_ejected_fraction": w["ejected_fraction"],
            "in_solids": m["in_solids"], "escaped": m["escaped"]}


def versus_line(label: str, r: dict, seconds: float) -> str:
    """A progress line for one `versus_wcsph` row."""
    return (f"{label}: {r['status'][:40]}  compression {r['compression_x_wcsph']:.3g}x  volume "
            f"{r['volume_x_wcsph']:.3g}x  rest speed {r['rest_speed']:.3g} (WCSPH {r['wcsph_rest_speed']:.3g})  "
            f"front {r['front_deviation']:.3f}  ejected {r['ejected_fraction']:.3f} "
            f"(WCSPH {r['wcsph_ejected_fraction']:.3f})  solids {r['in_solids']} escaped {r['escaped']}  "
            f"[{seconds:.0f} s]")


def versus_table(rows: dict, scenes, column: str = "model") -> list[str]:
    """Markdown rows of {name: {scene: versus_wcsph row}}, per scene then name."""
    md = [f"| scene | {column} | compression x WCSPH | volume x WCSPH | rest speed | front dev. | ejected | "
          "solids / escaped |", "|---|---|---|---|---|---|---|---|"]
    for sn in scenes:
        for name, per_scene in rows.items():
            r = per_scene[sn]
            md.append(f"| {sn} | {name} | {r['compression_x_wcsph']:.3g} | {r['volume_x_wcsph']:.3g} | "
                      f"{r['rest_speed']:.3g} (WCSPH {r['wcsph_rest_speed']:.3g}) | {r['front_deviation']:.3f} | "
                      f"{r['ejected_fraction']:.3f} (WCSPH {r['wcsph_ejected_fraction']:.3f}) | "
                      f"{r['in_solids']} / {r['escaped']} |")
    return md


def quality_bars(rows: dict) -> dict:
    """Issue 6's bars per model on the three thesis scenes: {bar: (value, limit, passed)}."""
    bars = {}
    d, rst, fal = rows.get("dam_break"), rows.get("resting_fluid"), rows.get("falling_fluid")
    if d and rst:
        limit = 0.01 * d["peak_mean_speed_wcsph"]
        bars["resting rest_speed < 1% of dam-break peak mean speed"] = (rst["rest_speed"], limit,
                                                                       rst["rest_speed"] < limit)
    if d:
        bars["dam front_deviation <= 10%"] = (d["front_deviation"], 0.10, d["front_deviation"] <= 0.10)
    if fal:
        lim = fal["wcsph_ejected_fraction"] + 0.02
        bars["falling ejected_fraction <= WCSPH + 2 points"] = (fal["ejected_fraction"], lim,
                                                                fal["ejected_fraction"] <= lim)
    for name in ("dam_break", "resting_fluid", "falling_fluid"):
        r = rows.get(name)
        if r:
            lim = 2 * r["wcsph_density_error_mean"]
            bars[f"{name} density_error_mean <= 2x WCSPH"] = (r["density_error_mean"], lim,
                                                              r["density_error_mean"] <= lim)
            bars[f"{name} in_solids = escaped = 0"] = (r["in_solids"] + r["escaped"], 0,
                                                       r["in_solids"] + r["escaped"] == 0)
    return bars


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def write_markdown(result: dict, path: Path) -> None:
    lines = ["# Pressure models side by side", "",
             "Each model against WCSPH from the same initial state (`nnsph evaluate`); held-out scenes "
             f"(no model trained on them): {', '.join(HELD_OUT)}.", ""]
    models = list(result["models"])
    for scene in result["scenes"]:
        lines += [f"## {scene}", "", "| metric | WCSPH | " + " | ".join(models) + " |",
                  "|---|---:|" + "---:|" * len(models)]
        first = result["models"][models[0]]["scenes"][scene]
        for k in METRICS + ("steps_per_s", "status"):
            ref = first.get("wcsph_" + k, "") if k not in ("front_deviation", "mse20", "chamfer_mean") else "0"
            if k == "steps_per_s":
                ref = ""
            vals = [_fmt(result["models"][m]["scenes"][scene].get(k)) for m in models]
            lines.append(f"| {k} | {_fmt(ref) if ref != '' else ''} | " + " | ".join(vals) + " |")
        lines.append("")
    lines += ["## Quality bars (issue 6) on the thesis scenes", "", "| bar | " + " | ".join(models) + " |",
              "|---|" + "---|" * len(models)]
    bar_names = list(next(iter(result["models"].values()))["bars"])
    for b in bar_names:
        cells = []
        for m in models:
            v, lim, ok = result["models"][m]["bars"][b]
            cells.append(f"{'pass' if ok else 'FAIL'} ({_fmt(v)} vs {_fmt(lim)})")
        lines.append(f"| {b} | " + " | ".join(cells) + " |")
    lines += ["", "## Pressure-force time per step, dam break (thesis Table 6.1)", "",
              "| model | WCSPH ms | model ms | model / WCSPH |", "|---|---:|---:|---:|"]
    for m in models:
        b = result["models"][m]["bench"]
        lines.append(f"| {m} | {b['wcsph']['overall']:.3f} | {b['neural']['overall']:.3f} | {b['ratio']:.2f}x |")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", action="append", required=True, help="NAME=PATH (repeatable)")
    ap.add_argument("--scenes", default="dam_break,resting_fluid,falling_fluid," + ",".join(HELD_OUT))
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--out", default="validation/results/comparison")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    scenes = [s for s in a.scenes.split(",") if s]
    result = {"scenes": scenes, "frames": a.frames, "models": {}}
    for spec in a.model:
        name, _, path = spec.partition("=")
        model = None if path in ("", "bundled") else path
        rows = {}
        for scene in scenes:
            rep = evaluate(load_scene(scene), model, out / "runs" / name / scene, frames=a.frames, progress=False,
                           video=False)
            rows[scene] = _row(rep)
            print(f"{name} {scene}: " + ", ".join(f"{k} {_fmt(rows[scene].get(k))}" for k in METRICS), flush=True)
        b = bench(load_scene("dam_break"), model, steps=200)
        result["models"][name] = {"path": path, "scenes": rows, "bars": quality_bars(rows),
                                  "bench": {"wcsph": b["wcsph"], "neural": b["neural"], "ratio": b["ratio"]}}
    (out / "comparison.json").write_text(json.dumps(result, indent=1))
    write_markdown(result, out / "comparison.md")
    print(f"wrote {out / 'comparison.md'}")


if __name__ == "__main__":
    main()
