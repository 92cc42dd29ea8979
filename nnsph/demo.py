"""`make demo`: the bundled dam break, rendered to out/demo/."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console

from nnsph.render import render_strip, render_video
from nnsph.run import simulate, write_run
from nnsph.scene.config import load_scene


def run_demo(out: Path, frames: int | None = None, console: Console | None = None) -> dict:
    console = console or Console()
    scene = load_scene("dam_break")
    res = simulate(scene, frames=frames)
    traj_path = write_run(out, scene, res)
    strip = render_strip(res.trajectory, out / "strip.png", every=40 if res.trajectory.n_frames > 80 else 1)
    video = render_video(res.trajectory, out / "dam_break.mp4", fps=scene.time.fps)
    console.print(f"[bold]nnsph demo[/bold]: {scene.name}, {int((res.trajectory.kinds == 0).sum())} fluid particles, "
                  f"{res.trajectory.n_frames} frames, {res.steps} steps in {res.seconds:.1f} s "
                  f"({res.steps_per_s:.0f} steps/s), status {res.status}")
    console.print(f"  trajectory: {traj_path}\n  video:      {video}\n  strip:      {strip}")
    return {"trajectory": traj_path, "video": video, "strip": strip, "result": res}
