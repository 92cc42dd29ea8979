"""`nnsph evaluate` and `nnsph bench`: files, metric keys, the timing table, CLI errors."""

import json

import numpy as np
import pytest
from conftest import TINY_SCENE, build_tiny_model, tiny_scene
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.io.trajectory import read_trajectory
from nnsph.eval.bench import NEURAL_OPS, WCSPH_OPS, bench, run_steps
from nnsph.eval.runs import evaluate
from nnsph.pressure.base import PressureModel
from nnsph.pressure.factory import pressure_model
from nnsph.scene.config import scene_from_dict

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("one_thread")
ORACLE_MSE20_BAR = 1e-9  # cells^2 over the tiny dam's first 3 frames
RUN_KEYS = {"n_frames", "status", "density_error_mean", "density_error_max", "rest_speed", "ejected_fraction",
            "impact_frame", "in_solids", "escaped"}
SERIES_KEYS = {"times", "density_error_mean", "density_error_max", "kinetic_energy", "front_position", "in_solids",
               "escaped"}


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return build_tiny_model(tmp_path_factory.mktemp("tiny"), frames=15, epochs=8)


def test_evaluate_writes_metrics_plots_video_and_runs(model_dir, tmp_path):
    sc = tiny_scene()
    report = evaluate(sc, pressure_model(sc, model_dir), tmp_path, frames=4, progress=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m == json.loads(json.dumps(report))
    assert RUN_KEYS <= set(m["reference"]) and RUN_KEYS <= set(m["model"])
    for key in ("mse20", "chamfer_mean", "front_deviation", "n_frames_compared", "direction"):
        assert key in m
    assert SERIES_KEYS <= set(m["series"]["reference"]) and SERIES_KEYS <= set(m["series"]["model"])
    assert m["n_frames_compared"] == 4 and m["model"]["n_frames"] == 4
    assert m["reference"]["in_solids"] == 0 and m["model"]["in_solids"] == 0
    assert m["mse20"] is not None and m["mse20"] >= 0
    assert m["run"]["solver"] == "neural" and m["run"]["model_run"]["status"] == "ok"
    for name in ("kinetic_energy.png", "front_position.png", "density_error.png", "strip_pair.png",
                 "side_by_side.mp4"):
        assert (tmp_path / name).stat().st_size > 0, name
    ref = read_trajectory(tmp_path / "wcsph" / "trajectory.h5")
    mod = read_trajectory(tmp_path / "neural" / "trajectory.h5")
    assert ref.attrs["solver"] == "wcsph" and mod.attrs["solver"] == "neural"
    assert np.array_equal(ref.positions[0], mod.positions[0])  # same initial state
    assert not np.array_equal(ref.positions[-1], mod.positions[-1])


def test_evaluate_cli_with_the_oracle(scene_file, tmp_path):
    r = runner.invoke(app, ["evaluate", str(scene_file), "--model", "oracle", "--out", str(tmp_path),
                            "--frames", "3", "--quiet", "--no-video"])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["run"]["solver"] == "oracle" and "mse20" in r.output
    assert not (tmp_path / "side_by_side.mp4").exists()
    # the oracle's only error is the grid round trip: over 3 frames its mse20 is 2.9e-11 cells^2
    # (measured), a zero-force model's 1.1e-5 (test below)
    assert m["mse20"] < ORACLE_MSE20_BAR


def test_evaluate_takes_a_pressure_model_object(tmp_path):
    from nnsph.pressure.oracle import OraclePressure
    from nnsph.pressure.wcsph import WCSPHPressure

    sc = tiny_scene()
    m = evaluate(sc, OraclePressure(sc), tmp_path / "o", frames=3, progress=False, video=False)
    assert m["run"]["solver"] == "oracle" and m["mse20"] < ORACLE_MSE20_BAR
    wc = WCSPHPressure()
    wc.model = type("M", (), {"path": "wcsph"})  # what the report names as the model
    m = evaluate(sc, wc, tmp_path / "w", frames=3, progress=False, video=False)
    assert m["mse20"] == 0.0 and m["front_deviation"] == 0.0  # the same solver twice: identical runs


class ZeroForce(PressureModel):
    """No pressure at all: the fluid falls through itself onto the floor."""

    name = "zero"

    def __call__(self, x, v, P, out, nbrs=None, timers=None):
        out.rho.fill(P.rho0)
        out.p.fill(0.0)
        out.f.fill(0.0)


def test_a_zero_force_model_fails_its_run_and_every_bar(tmp_path):
    """A pressure model whose force is identically zero (a saturated network) while gravity
    presses the fluid on the floor: once a cell holds 1.25 times its volume, the zero-force
    health check stops the run, and a failed run is never rated."""
    sc = tiny_scene()
    m = evaluate(sc, ZeroForce(), tmp_path / "z21", frames=21, progress=False, video=False)
    assert m["reference"]["status"] == "ok"
    assert m["model"]["status"].startswith("zero-force check failed at frame"), m["model"]["status"]
    assert 1 <= m["model"]["n_frames"] < 21 and m["mse20"] is None
    assert m["bars"]["status"]["pass"] is False


def test_a_nan_force_model_fails_evaluate(model_dir, scene_file, tmp_path, monkeypatch):
    """A model whose weights are finite but whose force is NaN (here: a forward pass that
    returns NaN): the run fails, is never rated, and evaluate exits 1. (NaN weights are refused
    at load, exit 2: test_modelfile.)"""
    import torch

    nan_dir = tmp_path / "nan_model"
    nan_dir.mkdir()
    payload = torch.load(model_dir / "model.pt", weights_only=False)
    first = next(iter(payload["state_dict"]))
    payload["state_dict"][first][0, 0] = float("nan")
    torch.save(payload, nan_dir / "model.pt")
    r = runner.invoke(app, ["evaluate", str(scene_file), "--model", str(nan_dir), "--out", str(tmp_path / "e2"),
                            "--frames", "5", "--quiet", "--no-video"])
    assert r.exit_code == 2 and "weight tensor" in r.output and "non-finite" in r.output
    from nnsph.pressure.mlp import NeuralPressure

    real = NeuralPressure.__call__

    def nan_force(self, x, v, P, out, *rest):
        real(self, x, v, P, out, *rest)
        out.f[:] = np.nan

    monkeypatch.setattr(NeuralPressure, "__call__", nan_force)
    out = tmp_path / "eval"
    r = runner.invoke(app, ["evaluate", str(scene_file), "--model", str(model_dir), "--out", str(out),
                            "--frames", "5", "--quiet", "--no-video", "--workers", "0"])
    assert r.exit_code == 1, r.output
    assert "failed run, not rated" in r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["model"]["status"] != "ok" and m["reference"]["status"] == "ok"
    assert m["model"]["density_error_mean"] is None and m["mse20"] is None and m["late_profile_x"] is None
    assert m["bars"]["status"]["pass"] is False
    assert all(b["pass"] is False for name, b in m["bars"].items() if name != "status")


def test_bench_table_and_json(model_dir, tmp_path):
    # WCSPH's viscosity in the model step: its wall term brakes the falling column at the floor, so
    # the bottom rows compress (and cells turn active) within these few steps
    res = bench(tiny_scene(model_viscosity="sph"), model_dir, steps=5, warmup=2, threads=1)
    assert set(res["wcsph"]) == {label for label, _ in WCSPH_OPS} | {"overall"}
    assert set(res["neural"]) == {label for label, _ in NEURAL_OPS} | {"overall"}
    rows = {k: {op: ms for op, ms in res[k].items() if op != "overall"} for k in ("wcsph", "neural")}
    # a row whose section the step never enters would read 0.0 (bench's default): every row is timed
    assert min(min(r.values()) for r in rows.values()) > 0
    assert res["ops_sum"] == pytest.approx({k: sum(r.values()) for k, r in rows.items()}, rel=1e-12)
    assert res["ratio"] == pytest.approx(res["neural"]["overall"] / res["wcsph"]["overall"], rel=1e-12)
    assert res["shared"]["neural"]["viscosity"] > 0 and res["shared"]["neural"]["neighbours_for_viscosity"] > 0
    ws = res["whole_step"]
    assert ws["viscosity"] == "sph" and ws["ratio"] == pytest.approx(ws["neural"] / ws["wcsph"], rel=1e-12)
    assert res["steps"] == {"wcsph": 5, "neural": 5} and res["active_cells_mean"] > 0
    assert res["window"] == f"steps 2-7 of {run_steps(tiny_scene())}"
    r = runner.invoke(app, ["bench", "dam_break", "--model", str(model_dir), "--steps", "3", "--warmup", "1",
                            "--set", "physics.model_viscosity=grid", "--json", str(tmp_path / "b.json")])
    assert r.exit_code == 0, r.output
    for text in ("neighbour_data", "prediction", "viscosity (shared)", "3.98x", "whole step", "(grid viscosity)"):
        assert text in r.output, text
    saved = json.loads((tmp_path / "b.json").read_text())
    assert saved["scene"] == "dam_break" and saved["thesis"]["wcsph"]["overall"] == 3.7342
    # the ratios printed are the recorded times' ratios
    text = " ".join(r.output.split())
    assert f"= {saved['neural']['overall'] / saved['wcsph']['overall']:.2f}x (thesis 3.98x)" in text
    assert f"= {saved['whole_step']['neural'] / saved['whole_step']['wcsph']:.2f}x" in text


def test_bench_defaults_to_the_whole_run(model_dir):
    """Table 6.1 is the mean per step over the run: steps=None times every step after the warm-up."""
    sc = scene_from_dict({**TINY_SCENE, "time": {"dt": 0.001, "frames": 4, "fps": 100}})
    total = run_steps(sc)
    assert total == 31  # 3 frame intervals of 10 steps, and the step that computes the last frame
    res = bench(sc, model_dir, warmup=3, threads=1, chunk=4)
    assert res["window"] == "whole run" and res["steps"] == {"wcsph": total - 3, "neural": total - 3}
    assert all(s == "ok" for s in res["status"].values()) and len(res["status"]) == 6


def test_cli_errors_are_clear(model_dir, tmp_path):
    r = runner.invoke(app, ["bench", "dam_break", "--model", str(tmp_path / "nope")])
    assert r.exit_code == 2 and "not found" in r.output
    r = runner.invoke(app, ["evaluate", "dam_break", "--model", str(model_dir), "--set", "physics.rest_density=500",
                            "--out", str(tmp_path)])
    assert r.exit_code == 2 and "rest_density" in r.output
    r = runner.invoke(app, ["bench", "dam_break", "--model", "oracle", "--backend", "gpu"])
    assert r.exit_code == 2
