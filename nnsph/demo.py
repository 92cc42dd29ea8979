"""`make demo`: the bundled dam break with the bundled neural model and with WCSPH.

Writes OUT/ with the side-by-side video (WCSPH | neural), a frame strip, metrics.json, the
per-operation timing table (thesis Table 6.1) and both trajectories, then prints a
five-line summary. Without a bundled model it runs and renders WCSPH alone.
"""

from __future__ import annotations

from pathlib import Path

from rich.console import Console

from nnsph.io.atomic import write_text
from nnsph.scene.config import load_scene


def run_demo(out: Path, frames: int | None = None, console: Console | None = None,
             bench_steps: int | None = None) -> dict:
    from nnsph.eval.bench import bench
    from nnsph.eval.runs import evaluate
    from nnsph.pressure.factory import bundled_model_path, pressure_model

    console = console or Console()
    out = Path(out)
    scene = load_scene("dam_break")
    if not bundled_model_path().is_file():
        return _wcsph_only(scene, out, frames, console)
    report = evaluate(scene, pressure_model(scene), out, frames=frames, video=True)
    # Table 6.1 is the mean per step over the run (its first `frames` frames when shortened)
    timing = bench(load_scene("dam_break", [f"time.frames={frames}"]) if frames else scene, None, steps=bench_steps)
    _write_timing(out, timing)
    m, r = report["model"], report["reference"]
    run = report["run"]
    lines = [
        f"nnsph demo: dam break, {run['n_fluid']} fluid particles, {m['n_frames']} frames; files in {out}/",
        f"  video {out / 'side_by_side.mp4'} | strip {out / 'strip_pair.png'} | metrics {out / 'metrics.json'} | timing {out / 'timing.md'}",
        f"  pressure-force time per step ({timing['window']}): neural {timing['neural']['overall']:.3f} ms vs WCSPH "
        f"{timing['wcsph']['overall']:.3f} ms = {timing['ratio']:.2f}x (thesis: 3.98x)",
        (f"  front deviation from WCSPH {report['front_deviation']:.1%}; mean compression neural "
         f"{m['density_error_mean']:.2e} vs WCSPH {r['density_error_mean']:.2e}" if m["status"] == "ok"
         else "  the neural run failed and is not rated (its metrics are null)"),
        f"  particles in solids {m['in_solids']}, escaped {m['escaped']}; neural run status: {m['status']}",
    ]
    for line in lines:
        console.print(line, highlight=False)
    return {"report": report, "timing": timing}


def _write_timing(out: Path, t: dict) -> Path:
    from nnsph.eval.bench import write_bench_json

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
    return write_text(out / "timing.md", "\n".join(rows))


def _wcsph_only(scene, out: Path, frames, console: Console) -> dict:
    from nnsph.render import render_strip, render_video
    from nnsph.run import simulate, write_run

    res = simulate(scene, frames=frames)
    traj_path = write_run(out, scene, res)
    strip = render_strip(res.trajectory, out / "strip.png", every=40 if res.trajectory.n_frames > 80 else 1)
    video = render_video(res.trajectory, out / "dam_break.mp4", fps=scene.time.fps)
    console.print(f"nnsph demo (no bundled model yet: WCSPH only): {res.trajectory.n_frames} frames, "
                  f"{res.steps_per_s:.0f} steps/s, status {res.status}\n  {traj_path}\n  {video}\n  {strip}")
    return {"trajectory": traj_path, "video": video, "strip": strip}
