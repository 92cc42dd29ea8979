"""End to end: `nnsph reproduce --scale quick` and the demo on a shortened scene."""

import json

import pytest
from typer.testing import CliRunner

from nnsph.cli.main import app

runner = CliRunner()


@pytest.mark.slow
def test_reproduce_quick_writes_report_and_resumes(tmp_path):
    out = tmp_path / "repro"
    r = runner.invoke(app, ["reproduce", "--scale", "quick", "--out", str(out), "--workers", "0"])
    assert r.exit_code == 0, r.output
    md = (out / "report.md").read_text()
    for part in ("Datasets and training", "Cost curves", "Figure 5.12", "| dam_break | WCSPH |", "| resting_fluid | model3 |",
                 "Quality bars", "Table 6.1", "Discussion"):
        assert part in md, part
    assert "](models/model1/cost.png)" in md and not (out / "report.html").exists()
    # the whole-field U-Net has its column beside the thesis models
    assert "| dam_break | cnn |" in md and "(U-Net)" in md and "ours (cnn)" in md and "Whole-field U-Net" in md
    assert (out / "models" / "cnn" / "model.pt").exists() and (out / "datasets" / "cnn" / "metadata.json").exists()
    for m in ("model1", "model2", "model3"):
        assert (out / "models" / m / "model.pt").exists() and (out / "models" / m / "cost.png").exists()
        for s in ("falling_fluid", "resting_fluid", "dam_break"):
            rep = json.loads((out / "eval" / m / s / "metrics.json").read_text())
            assert rep["model"]["in_solids"] == 0 and rep["model"]["escaped"] == 0
            assert (out / "eval" / m / s / "strip.png").exists()
    # a second run finds every stage done and only rewrites the report
    stamp = (out / "models" / "model2" / "model.pt").stat().st_mtime_ns
    r = runner.invoke(app, ["reproduce", "--scale", "quick", "--out", str(out), "--workers", "0"])
    assert r.exit_code == 0, r.output
    assert (out / "models" / "model2" / "model.pt").stat().st_mtime_ns == stamp
    assert "training" not in r.output and "evaluating" not in r.output


def test_demo_shows_wcsph_apic_gridsim_and_thesis_with_bars(tmp_path):
    """The demo on a shortened dam break: four solvers side by side, the bars and speed of each."""
    import imageio_ffmpeg

    r = runner.invoke(app, ["demo", "--out", str(tmp_path / "demo"), "--frames", "4", "--ensemble", "2",
                            "--workers", "0"])
    assert r.exit_code == 0, r.output
    demo = tmp_path / "demo"
    for f in ("side_by_side.mp4", "strips_dam_break.png", "comparison.md", "comparison.json", "speed.json",
              "timing.md"):
        assert (demo / f).stat().st_size > 0, f
    result = json.loads((demo / "comparison.json").read_text())
    assert result["models"] == {"apic": "apic", "gridsim": "gridsim", "thesis": "thesis"} and result["members"] == 2
    bars = {m: result["results"]["dam_break"]["models"][m]["bars"] for m in ("apic", "gridsim", "thesis")}
    for m, label in (("apic", "apic"), ("gridsim", "gridsim"), ("thesis", "thesis model 3 (default)")):
        passed = sum(b["pass"] is True for b in bars[m].values())
        assert f"{label:24s} {passed}/{len(bars[m])}" in r.output
    reader = imageio_ffmpeg.read_frames(str(demo / "side_by_side.mp4"))
    meta = next(reader)
    assert meta["size"][0] == 4 * meta["size"][1]  # WCSPH | apic | gridsim | thesis, square panels
    speed = json.loads((demo / "speed.json").read_text())
    assert [s["solver"] for s in speed] == ["apic", "gridsim"]
    for s in speed:
        line = f"{s['solver']} {s['model']['sim_seconds_per_wall_second']:.2f} = {s['speedup']:.1f}x WCSPH"
        assert line in r.output
    assert "thesis: 3.98x" in r.output


def test_stage_keys_survive_new_default_fields(tmp_path):
    from nnsph.data.generate import load_config
    from nnsph.reproduce.pipeline import _config_key, _done, _mark

    cfg, _ = load_config("thesis_model3")
    key = {"config": _config_key(cfg), "frames": 24}
    assert "position_noise" not in key["config"] and key["config"]["pressure_source"] == "actual"
    # a field set away from its default is part of the key
    assert _config_key(cfg.model_copy(update={"position_noise": 0.03}))["position_noise"] == 0.03
    _mark(tmp_path / "b", key)
    assert _done(tmp_path / "b", key) and not _done(tmp_path / "b", {**key, "frames": 25})
