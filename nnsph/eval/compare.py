"""`nnsph compare`: every model on every scene, as ensembles against one WCSPH ensemble per scene.

Per scene, K WCSPH members (shared by all models) and K members of each model run from the
same nudged initial states (`nnsph.eval.ensemble`); pair metrics of model member k against
WCSPH member k, and WCSPH's noise floor, give each model's `ensemble` block and its `bars`.
Writes OUT/comparison.json (every number), OUT/comparison.md (models x scenes: medians with
their spread, pass/fail per bar), OUT/strips_<scene>.png (member 0 of WCSPH and of every model,
one strip above the other) and the runs under OUT/runs/<scene>/<model>/<k>/.
"""

from __future__ import annotations

import platform
import signal
import time
from pathlib import Path

import nnsph
from nnsph.eval.bars import BAR_NAMES, bar_cell, passes_all, quality_bars
from nnsph.eval.ensemble import (
    Nudge,
    RunJob,
    RunMismatch,
    ensemble_block,
    finished_run,
    floor_pairs_of,
    pair_job,
    run_member,
    score_pair,
    spread,
)
from nnsph.eval.metrics import PAIR_METRICS, RUN_METRICS
from nnsph.eval.parallel import Workers
from nnsph.eval.runs import strip_every
from nnsph.eval.single import flow_direction
from nnsph.io.atomic import write_json, write_text
from nnsph.io.trajectory import read_trajectory
from nnsph.pressure.factory import WCSPH
from nnsph.render import render_strip_rows
from nnsph.util.fmt import fmt_value
from nnsph.scene.config import Scene, scene_to_toml

THESIS_SCENES = ("dam_break", "resting_fluid", "falling_fluid")
HELD_OUT_SCENES = ("block_into_pool", "two_columns", "dam_break_wide")  # no model trains on these
REFERENCE = "WCSPH"
# rows of the markdown tables: run metrics (both solvers), then pair metrics with the noise floor
MD_RUN_ROWS = ("density_error_mean", "volume_error_mean", "late_speed", "ejected_fraction", "clamped_fraction",
               "nn_distance_q05")
MD_PAIR_ROWS = ("front_deviation", "front_error_mean", "mass_profile_x", "mass_profile_y", "late_profile_x",
                "late_profile_y", "com_distance", "chamfer_mean", "sinkhorn", "energy_mse", "mse20")


def host_cpu() -> str:
    """The CPU model name (Linux /proc/cpuinfo), else the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run_dir(out: Path, scene: str, name: str, k: int) -> Path:
    return out / "runs" / scene / name / str(k)


def compare(models: dict[str, str], scenes: dict[str, Scene], out: Path, ensemble: int = 4,
            frames: int | None = None, nudge: Nudge = Nudge(), workers: int | None = None,
            progress: bool = True, command: str | None = None, resume: bool = False) -> dict:
    """Run and score every model (name -> factory spec: model folder or preset) on every scene
    (name -> `Scene`) with `ensemble` members each; write OUT's files; return comparison.json's content.

    Every (model, scene) must build (`nnsph.factory.build_solver`): the caller checks.
    resume: reuse member runs finished under OUT/runs with the same key (a model added to an
    earlier comparison runs only its own members); raises `RunMismatch` before any compute
    when a folder holds a run of another configuration.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    K = int(ensemble)
    t0 = time.perf_counter()
    tomls = {s: scene_to_toml(sc) for s, sc in scenes.items()}
    solvers = {REFERENCE: WCSPH, **models}
    jobs = {(s, name, k): RunJob(tomls[s], spec, k, str(run_dir(out, s, name, k)), nudge, frames, resume)
            for s in scenes for name, spec in solvers.items() for k in range(K)}
    if resume:
        for job in jobs.values():
            finished_run(job)  # RunMismatch here, not in a worker
    try:
        with Workers(workers) as pool:
            done = dict(pool.map(run_member, jobs.values(), f"runs ({len(jobs)})", progress))
            info = {key: done[job] for key, job in jobs.items()}
            direction = {s: flow_direction(read_trajectory(run_dir(out, s, REFERENCE, 0))) for s in scenes}
            pair_jobs = {(s, name, k): pair_job(tomls[s], info[s, REFERENCE, k], info[s, name, k], direction[s])
                         for s in scenes for name in models for k in range(K)}
            floor_jobs = {(s, i, j): pair_job(tomls[s], info[s, REFERENCE, i], info[s, REFERENCE, j], direction[s])
                          for s in scenes for i, j in floor_pairs_of(K)}
            all_pairs = list(pair_jobs.values()) + list(floor_jobs.values())
            scored = dict(pool.map(score_pair, all_pairs, f"scores ({len(all_pairs)})", progress))
        results = {}
        for s in scenes:
            ref = [info[s, REFERENCE, k] for k in range(K)]
            floors = [scored[job] for (sc, _, _), job in floor_jobs.items() if sc == s]
            entry = {"reference": {k: spread([r["metrics"].get(k) for r in ref]) for k in RUN_METRICS},
                     "reference_status": [r["status"] for r in ref],
                     "noise_floor": {k: spread([f["pair"][k] for f in floors])["median"] for k in PAIR_METRICS},
                     "models": {}}
            for name in models:
                mine = [info[s, name, k] for k in range(K)]
                block = ensemble_block(ref, mine, [scored[pair_jobs[s, name, k]] for k in range(K)], floors, nudge)
                bars = quality_bars(block)
                entry["models"][name] = {"solver": mine[0]["solver"], "source": mine[0]["source"],
                                         "steps_per_s": spread([r["steps_per_s"] for r in mine]),
                                         "ensemble": block, "bars": bars, "passes_all": passes_all(bars)}
            results[s] = entry
        result = {"command": command, "host": host_cpu(), "nnsph_version": nnsph.__version__, "members": K,
                  "frames": frames, "nudge": nudge.record(K), "scenes": list(scenes), "models": dict(models),
                  "results": results, "seconds": time.perf_counter() - t0}
        figures = [write_strips(out, s, list(solvers)) for s in scenes]
        result["figures"] = [p.name for p in figures]
        write_json(out / "comparison.json", result)
        write_text(out / "comparison.md", comparison_markdown(result))
        return result
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM as `nnsph.cli.common.Terminated`
        kept = sum(_reusable(job) for job in jobs.values())
        raise CompareInterrupted(kept, len(jobs), getattr(exc, "signum", signal.SIGINT)) from None


class CompareInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a comparison: `.kept` of its `.total` member runs are finished
    in OUT/runs (a `--resume` reuses them), `.signum` the signal, so a CLI can exit 128 + signum."""

    def __init__(self, kept: int, total: int, signum: int):
        self.kept, self.total, self.signum = kept, total, signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}: {kept} of {total} member run(s) finished")


def _reusable(job: RunJob) -> bool:
    """Whether job.out_dir holds a finished run that a resume of the same job would reuse."""
    try:
        return finished_run(job) is not None
    except RunMismatch:
        return False


def failed_runs(result: dict) -> list[str]:
    """'scene solver member k: status' for every member run of a comparison (`compare`'s
    result or comparison.json) that is not ok, WCSPH's included."""
    out = []
    for s in result["scenes"]:
        entry = result["results"][s]
        for k, status in enumerate(entry["reference_status"]):
            if status != "ok":
                out.append(f"{s} {REFERENCE} member {k}: {status}")
        for name, m in entry["models"].items():
            for k, status in enumerate(m["ensemble"]["status"]["model"]):
                if status != "ok":
                    out.append(f"{s} {name} member {k}: {status}")
    return out


def write_strips(out: Path, scene: str, names: list[str]) -> Path:
    """OUT/strips_<scene>.png: member 0 of every solver, WCSPH first, one strip above the other."""
    rows = [(read_trajectory(run_dir(out, scene, name, 0)), name) for name in names]
    return render_strip_rows(rows, out / f"strips_{scene}.png", every=strip_every(rows[0][0].n_frames),
                             title=f"{scene}: member 0 of each solver, every {strip_every(rows[0][0].n_frames)} frames")


_fmt = fmt_value


def _cell(s: dict, K: int) -> str:
    if s["median"] is None:
        return "-"
    if K == 1:
        return _fmt(s["median"])
    return f"{_fmt(s['median'])} [{_fmt(s['min'])}, {_fmt(s['max'])}]"


def comparison_markdown(result: dict) -> str:
    """comparison.md: the summary (bars passed per model and scene), then per scene the run
    metrics, the pair metrics beside WCSPH's noise floor, and every bar."""
    K, scenes, models = result["members"], result["scenes"], list(result["models"])
    res = result["results"]
    frames = result["frames"] or "the scenes' own"
    L = ["# Every model against WCSPH, as ensembles", "",
         f"{K} members per solver and scene, {frames} frames, initial velocities nudged by "
         f"{result['nudge']['scale']:g} {result['nudge']['units']} (member 0 un-nudged); values are medians "
         "over members with [min, max]; pair metrics are model member k against WCSPH member k, and the noise "
         "floor is the median over WCSPH member pairs. Bars: `docs/quality_bars.md`.", "",
         f"Host: {result['host']}; nnsph {result['nnsph_version']}; {result['seconds'] / 60:.1f} min.", ""]
    if result.get("command"):
        L += ["```", result["command"], "```", ""]
    held = [s for s in scenes if s in HELD_OUT_SCENES]
    if held:
        L += [f"Held-out scenes (no model trained on them): {', '.join(held)}.", ""]
    L += ["## Bars passed", "", "| model | " + " | ".join(scenes) + " |", "|---|" + "---|" * len(scenes)]
    for m in models:
        cells = []
        for s in scenes:
            bars = res[s]["models"][m]["bars"]
            n_pass = sum(b["pass"] is True for b in bars.values())
            failed = [n for n, b in bars.items() if b["pass"] is False]
            cells.append(f"{n_pass}/{len(bars)}" + (f" (fails {', '.join(failed)})" if failed else ""))
        L.append(f"| {m} | " + " | ".join(cells) + " |")
    L.append("")
    for s in scenes:
        r = res[s]
        L += [f"## {s}", "", f"![{s}](strips_{s}.png)", "",
              "| metric | " + REFERENCE + " | " + " | ".join(models) + " |", "|---|" + "---|" * (len(models) + 1)]
        for k in MD_RUN_ROWS:
            L.append(f"| {k} | {_cell(r['reference'][k], K)} | "
                     + " | ".join(_cell(r["models"][m]["ensemble"]["model"][k], K) for m in models) + " |")
        L.append("| steps/s | | " + " | ".join(_cell(r["models"][m]["steps_per_s"], K) for m in models) + " |")
        L.append("| status | " + ", ".join(sorted(set(r["reference_status"]))) + " | "
                 + " | ".join(", ".join(sorted(set(r["models"][m]["ensemble"]["status"]["model"])))[:60]
                              for m in models) + " |")
        L += ["", "| pair metric | noise floor | " + " | ".join(models) + " |", "|---|" + "---|" * (len(models) + 1)]
        for k in MD_PAIR_ROWS:
            L.append(f"| {k} | {_fmt(r['noise_floor'][k])} | "
                     + " | ".join(_cell(r["models"][m]["ensemble"]["pair"][k], K) for m in models) + " |")
        L += ["", "| bar | " + " | ".join(models) + " |", "|---|" + "---|" * len(models)]
        for b in BAR_NAMES:
            L.append(f"| {b} | " + " | ".join(bar_cell(r["models"][m]["bars"][b]) for m in models) + " |")
        L.append("")
    return "\n".join(L) + "\n"

