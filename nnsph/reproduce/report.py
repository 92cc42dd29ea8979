"""The report of `nnsph reproduce`: DIR/report.md, generated from the stage outputs in DIR.

Markdown only, with relative links to the figures in DIR (cost curves, histograms, frame strips):
any Markdown viewer shows it, and it diffs in review.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from nnsph.util.fmt import fmt_value

import nnsph
from nnsph.data.plots import plot_pressure_histograms
from nnsph.eval.bars import passes_all
from nnsph.eval.bench import THESIS_NEURAL, THESIS_WCSPH
from nnsph.io.atomic import write_text
from nnsph.io.trajectory import read_trajectory
from nnsph.reproduce.scales import ALL_MODELS, CNN, MODELS, SCENES, Scale

THESIS_TRAINING = {"model1": (941_260, 29.803), "model2": (4_123_891, 98.169), "model3": (4_273_956, 118.759)}
METRIC_KEYS = ("density_error_mean", "density_error_max", "rest_speed", "front_deviation", "ejected_fraction",
               "mse20", "chamfer_mean", "in_solids", "escaped")


def _load_metrics(out: Path) -> dict:
    res = {}
    for m in ALL_MODELS:
        for s in SCENES:
            f = out / "eval" / m / s / "metrics.json"
            if f.exists():
                res[(m, s)] = json.loads(f.read_text())
    return res


def fmt(v, digits=3) -> str:
    """`nnsph.util.fmt.fmt_value`, in exponent form outside [1e-3, 1000) (the report's columns)."""
    big_or_small = isinstance(v, (float, np.floating)) and v == v and (abs(v) >= 1000 or 0 < abs(v) < 1e-3)
    return fmt_value(v, digits, sci=big_or_small)


def scalar(report: dict, side: str, key: str):
    """A metric of the reference ("reference") or model ("model") run, or a pair metric; NaN
    where the report has none (a failed run is not rated)."""
    value = report[side][key] if key in report.get(side, {}) else report.get(key)
    return math.nan if value is None else value


def wall_climb(edir: Path, side_cells: float = 3.0, seconds: float = 1.0) -> tuple[float, float]:
    """Mean upward speed of fluid within `side_cells` of a side wall over the first `seconds`
    (WCSPH, model): the thesis's 'particles resting against the right wall fly up' (Fig. 5.3)."""
    out = []
    for run in ("wcsph", "neural"):
        tr = read_trajectory(edir / run / "trajectory.h5")
        fl = tr.fluid
        nx = tr.attrs.get("domain_cells", [64, 64])[0]
        w = tr.attrs.get("wall", 1)
        dx = tr.attrs.get("cell_size", 1.0)
        sel = tr.times <= seconds
        x = tr.positions[sel][:, fl, 0] / dx
        vy = tr.velocities[sel][:, fl, 1] / dx
        near = (x < w + side_cells) | (x > nx - w - side_cells)
        out.append(float(np.where(near, vy, 0.0).sum() / max(near.sum(), 1)))
    return out[0], out[1]


def write_report(out: Path, sc: Scale) -> Path:
    metrics = _load_metrics(out)
    bench = json.loads((out / "bench.json").read_text())["rows"] if (out / "bench.json").exists() else {}
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    _figures(out, fig_dir)
    L = [f"# Reproduction of Brand (2017), chapter 5 — scale `{sc.name}`", ""]
    L += [f"Produced by `nnsph reproduce --scale {sc.name} --out {out}` (nnsph {nnsph.__version__}).",
          "Every number below is read from the stage outputs in this folder; the discussion is generated from them.", ""]
    # datasets and training
    L += ["## Datasets and training", "",
          "| model | dataset | samples (ours) | samples (thesis) | train / test samples | epochs | training time (ours) | thesis | ours samples/s |",
          "|---|---|---|---|---|---|---|---|---|"]
    for m in ALL_MODELS:
        meta = read_json(out / "datasets" / m / "metadata.json")
        st = read_json(out / "models" / m / "stage.json")
        ns, tmin = THESIS_TRAINING.get(m, (0, math.nan))
        if meta and st and m == CNN:
            L.append(f"| {m} (U-Net) | {meta.get('name')} (whole frames) | {meta['counts']['samples']:,} frames | - | "
                     f"{st.get('n_train', 0):,} / {st.get('n_test', 0):,} frames | {epochs_trained(out / 'models' / m)} | "
                     f"{st.get('seconds', 0) / 60:.2f} min | - | {st.get('samples_per_s', 0):,.1f} frames/s |")
        elif meta and st:
            epochs = epochs_trained(out / "models" / m)
            L.append(f"| {m} | {meta.get('name')} ({meta.get('pressure_source')}) | {meta['counts']['samples']:,} | {ns:,} | "
                     f"{st.get('n_train', 0):,} / {st.get('n_test', 0):,} | {epochs} | "
                     f"{st.get('seconds', 0) / 60:.2f} min | {tmin:.1f} min (300 epochs) | {st.get('samples_per_s', 0):,.0f} |")
    L += ["", "Thesis rate: 941k x 300 / 29.8 min = 158k samples/s (model 1); 210k (model 2); 180k (model 3).", ""]
    L += ["### Cost curves (thesis Figures 5.2, 5.7, 5.13; the U-Net's in its own units)", ""]
    for m in ALL_MODELS:
        if (out / "models" / m / "cost.png").exists():
            L.append(f"![{m} cost](models/{m}/cost.png)")
    L += ["", "### Pressure histograms (thesis Figure 5.12)", "", "![histograms](figures/pressure_hist.png)", ""]
    # metrics table
    L += ["## Test scenes: metrics (nnsph evaluate)", "",
          "density_error_* = max(rho/rho0 - 1, 0) of the run's own particles (SPH summation), mean/max over fluid, averaged over frames; "
          "rest_speed = mean speed over the second half [cells/s]; front_deviation = max relative front difference to WCSPH; "
          "ejected_fraction = share above the initial top after impact; mse20 = position MSE over the first 20 frames [cells^2]; "
          "chamfer = mean Chamfer distance [cells]; in_solids / escaped = particle counts.", "",
          "| scene | run | " + " | ".join(METRIC_KEYS) + " |", "|---|---|" + "---|" * len(METRIC_KEYS)]
    for s in SCENES:
        ref = next((metrics[(m, s)] for m in ALL_MODELS if (m, s) in metrics), None)
        if ref is None:
            continue
        L.append(f"| {s} | WCSPH | " + " | ".join(fmt(scalar(ref, "reference", k)) if k not in ("front_deviation", "mse20", "chamfer_mean") else "0"
                                                 for k in METRIC_KEYS) + " |")
        for m in ALL_MODELS:
            if (m, s) in metrics:
                r = metrics[(m, s)]
                L.append(f"| {s} | {m} | " + " | ".join(fmt(scalar(r, "model", k)) for k in METRIC_KEYS) + " |")
    L.append("")
    # bars
    L += _quality_bars(metrics)
    L += _closing_the_gaps(out, metrics)
    # strips
    L += ["## Frame strips (WCSPH above, model below; thesis Figures 5.3-5.5, 5.8-5.10, 5.14-5.16)", ""]
    for m in ALL_MODELS:
        for s in SCENES:
            if (out / "eval" / m / s / "strip.png").exists():
                L += [f"**{m}, {s}**", "", f"![{m} {s}](eval/{m}/{s}/strip.png)", ""]
    # timing
    L += _timing_table(bench)
    L += _discussion(out, metrics)
    text = "\n".join(L) + "\n"
    return write_text(out / "report.md", text)


def epochs_trained(mdir: Path) -> int:
    """Epochs in the model's history.csv (a resumed run with fewer epochs keeps its longer history)."""
    f = mdir / "history.csv"
    return max(len(f.read_text().strip().splitlines()) - 1, 0) if f.exists() else 0


def read_json(p: Path):
    """The JSON in p, or None if there is no such file."""
    return json.loads(p.read_text()) if p.exists() else None


def _figures(out: Path, fig_dir: Path) -> None:
    d2, d3 = out / "datasets" / "model2", out / "datasets" / "model3"
    if (d2 / "metadata.json").exists() and (d3 / "metadata.json").exists():
        plot_pressure_histograms({"pseudo pressure (model 2)": d2, "actual pressure (model 3)": d3},
                                 fig_dir / "pressure_hist.png")


def _quality_bars(metrics: dict) -> list[str]:
    """The quality bars of `nnsph.eval.bars` (docs/quality_bars.md), as evaluate computed them."""
    L = ["## Quality bars (docs/quality_bars.md)", "",
         "Bars passed per scene (`bars` of each metrics.json). One member per run: a bar relative to WCSPH's "
         "noise floor whose value lies above its absolute floor is undecided (?); `nnsph compare --ensemble 4` "
         "decides it.", "", "| model | " + " | ".join(SCENES) + " | all |", "|---|" + "---|" * (len(SCENES) + 1)]
    for m in ALL_MODELS:
        bars = {s: metrics[(m, s)].get("bars") for s in SCENES if (m, s) in metrics}
        if not bars or not all(bars.values()):
            continue
        cells = []
        for b in bars.values():
            failed = [n for n, x in b.items() if x["pass"] is False]
            undecided = [n for n, x in b.items() if x["pass"] is None]
            cells.append(f"{sum(x['pass'] is True for x in b.values())}/{len(b)}" + (f"; fails {', '.join(failed)}" if failed else "")
                         + (f"; ? {', '.join(undecided)}" if undecided else ""))
        verdicts = [passes_all(b) for b in bars.values()]
        overall = "NO" if False in verdicts else ("?" if None in verdicts else "yes")
        L.append(f"| {m} | " + " | ".join(cells) + f" | {overall} |")
    return L + [""]


def _best_test_epoch(model_dir: Path) -> tuple[int, float, float, int] | None:
    """(best epoch, its held-out test cost, the last epoch's, epochs) from a per-cell model's history.csv."""
    path = model_dir / "history.csv"
    if not path.exists():
        return None
    with path.open() as f:
        costs = [float(r["test_cost"]) for r in csv.DictReader(f)]
    if not costs:
        return None
    k = int(np.argmin(costs))
    return k + 1, costs[k], costs[-1], len(costs)


def _closing_the_gaps(out: Path, metrics: dict) -> list[str]:
    """What the numbers say would close the missed bars."""
    L = ["### What would close the gaps", ""]
    rest = metrics.get(("model3", "resting_fluid")) or next((v for (m, s), v in metrics.items() if s == "resting_fluid"), None)
    if rest:
        wc_rest = scalar(rest, "reference", "rest_speed")
        if wc_rest is not None:
            L.append(f"- WCSPH's own resting-pool rest speed is {fmt(wc_rest)} cells/s: the settled-speed bar is relative "
                     "to it (`late_speed` at most 2x WCSPH's + 0.05 cells/s, `docs/quality_bars.md`), not a fixed "
                     "fraction of the dam break's peak speed, which WCSPH itself missed.")
    for m in MODELS:
        best = _best_test_epoch(out / "models" / m)
        if best and best[0] < 0.9 * best[3]:
            L.append(f"- {m}: the held-out one-step test cost is lowest at epoch {best[0]} ({fmt(best[1])}), "
                     f"{fmt(best[2])} after the last epoch. That cost does not rank rollouts, though: model 3 "
                     "stopped at its best epoch simulates worse (`docs/ablation/early_stopping.md`), so a "
                     "validation criterion would have to be a rollout metric.")
    def compression(m, sc):
        r = metrics.get((m, sc))
        return None if r is None else scalar(r, "model", "density_error_mean") / max(
            scalar(r, "reference", "density_error_mean"), 1e-12)

    ratios = [c for m in MODELS for sc in SCENES if (c := compression(m, sc)) is not None]
    if ratios:
        L.append(f"- Compression (mean density error, {fmt(min(ratios))}x to {fmt(max(ratios))}x WCSPH's for the "
                 "per-cell models): the features explain little of the targets (`docs/ablation/feature_ablation.md`); "
                 "partition-of-unity (B-spline) transfers with wall particles, a 5x5 neighbourhood with the density "
                 "grid and per-cell pressure scaling help one-step accuracy, yet not rollouts "
                 "(`docs/ablation/feature_rollout.md`, `docs/ablation/rollout_training.md`).")
    cnn = [compression(CNN, sc) for sc in SCENES]
    if all(c is not None for c in cnn) and ratios:
        below = sum(all(cnn[k] < c for m in MODELS if (c := compression(m, sc)) is not None)
                    for k, sc in enumerate(SCENES))
        fd = scalar(metrics[(CNN, "dam_break")], "model", "front_deviation")
        L.append(f"- The whole-field U-Net compresses less than every per-cell model on {below} of "
                 f"{len(SCENES)} scenes, but its dam front is {fmt(fd)} off: its look-ahead penalty weighs "
                 "compression only, not the flow.")
    return L + [""]


def _timing_table(bench: dict) -> list[str]:
    if not bench:
        return []
    L = ["## Per-operation timing, dam break (thesis Table 6.1), ms per step", "",
         "| operation | thesis | " + " | ".join(f"ours ({m})" for m in bench) + " |", "|---|---|" + "---|" * len(bench)]
    first = next(iter(bench.values()))
    for op in first["wcsph"]:
        L.append(f"| WCSPH {op} | {fmt(THESIS_WCSPH.get(op))} | " + " | ".join(fmt(b['wcsph'][op]) for b in bench.values()) + " |")
    for op in first["neural"]:
        L.append(f"| model {op} | {fmt(THESIS_NEURAL.get(op))} | " + " | ".join(fmt(b['neural'].get(op)) for b in bench.values()) + " |")
    L.append("| ratio model / WCSPH | 3.98 | " + " | ".join(fmt(b["ratio"]) for b in bench.values()) + " |")
    L += ["", f"{first['n_fluid']} fluid particles, {first['threads']} thread(s), mean per step over "
          f"{first.get('window', 'the timed steps')} (as Table 6.1); rows timed one by one, overall by one timer "
          "around each solver's whole call; viscosity (shared by both, not a pressure-force operation) is reported "
          "in bench.json.", ""]
    return L


def _discussion(out: Path, metrics: dict) -> list[str]:
    """Where the thesis's qualitative findings hold, decided by the numbers above."""
    L = ["## Discussion (generated from the numbers)", ""]
    if not all((m, s) in metrics for m in MODELS for s in SCENES):
        return L + ["Not every model/scene pair was evaluated; no discussion.", ""]

    def mv(m, s, k):
        return scalar(metrics[(m, s)], "model", k)

    climb = {m: wall_climb(out / "eval" / m / "dam_break") for m in MODELS}
    w, m1 = climb["model1"]
    L.append(f"- **Upward forces near side walls (model 1, thesis 5.1):** mean upward speed of fluid within 3 cells of a side "
             f"wall in the first second of the dam break: WCSPH {w:.3g}, model 1 {m1:.3g}, model 2 {climb['model2'][1]:.3g} cells/s. "
             + ("The thesis's finding holds: model 1 pushes wall-side fluid upward more than WCSPH and model 2."
                if m1 > max(w, climb['model2'][1]) else "The thesis's finding does not hold here: model 1 does not lift wall-side fluid more than the others."))
    better = [s for s in SCENES if mv("model2", s, "density_error_mean") < mv("model1", s, "density_error_mean")]
    L.append(f"- **Rotations and gravity multipliers (model 2, thesis 5.2):** model 2 has a lower mean density error than "
             f"model 1 on {len(better)} of 3 scenes ({', '.join(better) or 'none'}); dam-break front deviation "
             f"{fmt(mv('model1', 'dam_break', 'front_deviation'))} (model 1) vs {fmt(mv('model2', 'dam_break', 'front_deviation'))} (model 2). "
             + ("The thesis's improvement holds." if len(better) >= 2 else "The thesis's improvement does not hold on these metrics."))
    r2, r3 = mv("model2", "resting_fluid", "rest_speed"), mv("model3", "resting_fluid", "rest_speed")
    worse = [s for s in ("falling_fluid", "dam_break") if mv("model3", s, "density_error_mean") > mv("model2", s, "density_error_mean")]
    L.append(f"- **Actual pressure (model 3, thesis 5.3):** resting-fluid rest speed {fmt(r3)} (model 3) vs {fmt(r2)} (model 2); "
             f"model 3 is worse than model 2 on the density error of {', '.join(worse) or 'neither'} of falling fluid / dam break. "
             + ("Mixed results, as in the thesis: calmer at rest, worse in motion." if r3 < r2 and worse
                else "The thesis's mixed result is not reproduced in this form."))
    if all((CNN, s) in metrics for s in SCENES):
        d = {s: (mv(CNN, s, "density_error_mean"), mv("model3", s, "density_error_mean")) for s in SCENES}
        less = [s for s in SCENES if d[s][0] < d[s][1]]
        fc, f3 = mv(CNN, "dam_break", "front_deviation"), mv("model3", "dam_break", "front_deviation")
        L.append(f"- **Whole-field U-Net (thesis 8.2):** mean density error below model 3's on {len(less)} of 3 "
                 f"scenes ({', '.join(less) or 'none'}); dam-break front deviation {fmt(fc)} vs model 3's {fmt(f3)}. "
                 + ("Predicting the whole field at once helps on both." if len(less) >= 2 and fc <= f3
                    else "Predicting the whole field at once does not, on these numbers, beat the per-cell model on both."))
    return L + [""]
