"""`make demo`: the bundled dam break run by WCSPH, the APIC grid fluid, the learned grid
simulator and thesis model 3.

Writes OUT/:
- side_by_side.mp4: WCSPH | apic | gridsim | thesis, member 0 of each;
- strips_dam_break.png: every 40th frame of the same runs, one row per solver;
- comparison.md / comparison.json: K-member ensembles of each model against K WCSPH members,
  with the quality bars of docs/quality_bars.md (WCSPH's member-to-member distance as tolerance);
- speed.json: apic's and the learned grid simulator's simulated seconds per wall second against
  WCSPH's, whole runs on one thread;
- timing.md / timing.json: thesis Table 6.1, thesis model 3's pressure-force time per step;
- runs/: every member's scene.toml and trajectory.h5;
then prints a short summary with the bars. Without bundled models it runs WCSPH alone.
"""

from __future__ import annotations

from pathlib import Path

from rich.console import Console

from nnsph.io.atomic import write_json, write_text
from nnsph.scene.config import load_scene

SCENE = "dam_break"
LABELS = {"WCSPH": "WCSPH", "apic": "apic", "gridsim": "gridsim", "thesis": "thesis model 3"}


def _label(name: str) -> str:
    from nnsph.pressure.factory import DEFAULT

    return LABELS.get(name, name) + (" (default)" if name == DEFAULT else "")


def run_demo(out: Path, frames: int | None = None, console: Console | None = None, ensemble: int = 4,
             workers: int | None = None, bench_steps: int | None = None) -> dict:
    """Run the demo into `out` (see the module docstring); returns {"comparison", "speed", "timing"}.

    frames: shorten every run (tests); ensemble: members K per solver; workers: processes for
    the member runs (default one per core)."""
    from nnsph.eval.bars import AT_LEAST, BAR_NAMES, fmt_value
    from nnsph.eval.compare import REFERENCE, compare, run_dir
    from nnsph.io.trajectory import read_trajectory
    from nnsph.factory import APIC, GRIDSIM, THESIS
    from nnsph.models.modelfile import bundled_model_path
    from nnsph.render import render_videos

    console = console or Console()
    out = Path(out)
    scene = load_scene(SCENE, [f"time.frames={frames}"] if frames else [])
    models = {name: name for name in (GRIDSIM, THESIS) if bundled_model_path(name).is_file()}
    if not models:
        return _wcsph_only(scene, out, console)
    models = {APIC: APIC, **models}
    command = "nnsph demo" + (f" --frames {frames}" if frames else "")
    result = compare(models, {scene.name: scene}, out, ensemble=ensemble, workers=workers, command=command)
    names = [REFERENCE, *models]
    trajs = [read_trajectory(run_dir(out, scene.name, name, 0)) for name in names]
    video = render_videos(trajs, [_label(n) for n in names], out / "side_by_side.mp4", fps=scene.time.fps)
    speed = _speed(scene, out, [m for m in (APIC, GRIDSIM) if m in models])
    timing = _timing(scene, out, bench_steps) if THESIS in models else None

    entry = result["results"][scene.name]
    lines = [f"nnsph demo: dam break, {trajs[0].fluid.sum()} fluid particles, {trajs[0].n_frames} frames, "
             f"{ensemble} nudged members per solver; files in {out}/",
             f"  video {video.name} ({' | '.join(names)}) | strips {result['figures'][0]} | "
             f"bars comparison.md | speed.json | timing.md"]
    lines.append(f"  quality bars passed (docs/quality_bars.md; tolerance: WCSPH's own member-to-member distance):")
    for name in models:
        bars = entry["models"][name]["bars"]
        passed = sum(b["pass"] is True for b in bars.values())
        failed = [f"{k} {fmt_value(bars[k]['value'])} {'<' if k in AT_LEAST else '>'} {fmt_value(bars[k]['limit'])}"
                  for k in BAR_NAMES if k in bars and bars[k]["pass"] is False]
        lines.append(f"    {_label(name):24s} {passed}/{len(bars)}" + (f"; fails {', '.join(failed)}" if failed else ""))
    if speed:
        wc = speed[0]["wcsph"]["sim_seconds_per_wall_second"]
        lines.append(f"  speed, simulated s per wall s (one thread, whole run): WCSPH {wc:.2f}, " + ", ".join(
            f"{s['solver']} {s['model']['sim_seconds_per_wall_second']:.2f} = {s['speedup']:.1f}x WCSPH" for s in speed))
    if timing is not None:
        lines.append(f"  thesis model 3 pressure-force time per step ({timing['window']}): {timing['ratio']:.2f}x "
                     f"WCSPH (thesis: 3.98x)")
    for line in lines:
        console.print(line, highlight=False)
    return {"comparison": result, "speed": speed, "timing": timing}


def _speed(scene, out: Path, solvers: list[str]) -> list[dict]:
    """speed.json: WCSPH and each of `solvers` over the whole run, one thread each."""
    from nnsph.eval.bench import frame_bench

    speed = [frame_bench(scene, s, threads=1) for s in solvers]
    write_json(out / "speed.json", speed)
    return speed



def _timing(scene, out: Path, bench_steps: int | None) -> dict:
    """timing.md / timing.json: thesis Table 6.1 with thesis model 3."""
    from nnsph.eval.bench import bench, write_bench_json
    from nnsph.pressure.factory import THESIS

    t = bench(scene, THESIS, steps=bench_steps)
    write_bench_json(out / "timing.json", t)
    rows = ["| operation | WCSPH ms | thesis ms | | operation | neural ms | thesis ms |", "|---|---|---|---|---|---|---|"]
    w, n = list(t["wcsph"].items()), list(t["neural"].items())
    for k in range(max(len(w), len(n))):
        a = w[k] if k < len(w) else ("", None)
        b = n[k] if k < len(n) else ("", None)
        fa = f"{a[1]:.4f}" if a[1] is not None else ""
        fb = f"{b[1]:.4f}" if b[1] is not None else ""
        ta, tb = t["thesis"]["wcsph"].get(a[0], ""), t["thesis"]["neural"].get(b[0], "")
        rows.append(f"| {a[0]} | {fa} | {ta} | | {b[0]} | {fb} | {tb} |")
    rows.append(f"\nratio neural / WCSPH: {t['ratio']:.3f} (thesis 3.98); {t['n_fluid']} fluid particles, "
                f"{t['threads']} thread(s); mean per step over {t.get('window', 'the timed steps')} "
                f"({t['steps']['wcsph']} steps); operation rows timed one by one, overall by one timer around "
                "the whole call in separate interleaved runs\n")
    write_text(out / "timing.md", "\n".join(rows))
    return t


def _wcsph_only(scene, out: Path, console: Console) -> dict:
    from nnsph.render import render_strip, render_video
    from nnsph.run import simulate, write_run

    res = simulate(scene)
    traj_path = write_run(out, scene, res)
    strip = render_strip(res.trajectory, out / "strip.png", every=40 if res.trajectory.n_frames > 80 else 1)
    video = render_video(res.trajectory, out / "dam_break.mp4", fps=scene.time.fps)
    console.print(f"nnsph demo (no bundled model: WCSPH only): {res.trajectory.n_frames} frames, "
                  f"{res.steps_per_s:.0f} steps/s, status {res.status}\n  {traj_path}\n  {video}\n  {strip}")
    return {"trajectory": traj_path, "video": video, "strip": strip}
