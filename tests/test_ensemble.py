"""Ensembles, the noise floor, the quality bars and `nnsph compare`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import tiny_scene
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.eval.bars import BAR_NAMES, passes_all, quality_bars
from nnsph.eval.ensemble import Nudge, spread
from nnsph.eval.metrics import PAIR_METRICS, RUN_METRICS, chamfer
from nnsph.eval.runs import evaluate, member_dirs
from nnsph.io.trajectory import read_trajectory
from nnsph.pressure.oracle import OraclePressure
from nnsph.scene.seeding import initial_fluid

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("one_thread")


def test_nudge_is_seeded_small_and_spares_member_0():
    sc = tiny_scene()
    x0, v0 = initial_fluid(sc)
    nudge = Nudge(scale=1e-6, seed=3)
    x, v = nudge.initial_state(sc, 0)
    assert np.array_equal(x, x0) and np.array_equal(v, v0)
    x1, v1 = nudge.initial_state(sc, 1)
    assert np.array_equal(x1, x0)
    dv = (v1 - v0) / sc.dx
    assert 0 < np.abs(dv).max() < 6e-6 and abs(dv.std() - 1e-6) < 2e-7  # N(0, 1e-6) cells/s
    assert np.array_equal(nudge.initial_state(sc, 1)[1], v1)  # reproducible
    assert not np.array_equal(nudge.initial_state(sc, 2)[1], v1)
    assert not np.array_equal(Nudge(seed=4).initial_state(sc, 1)[1], v1)
    rec = nudge.record(3)
    assert rec["member_seeds"] == [None, [3, 1], [3, 2]] and rec["scale"] == 1e-6 and rec["units"] == "cells/s"


def test_spread_leaves_out_unrated_members():
    assert spread([3.0, 1.0, None, 2.0]) == {"median": 2.0, "min": 1.0, "max": 3.0, "values": [3.0, 1.0, None, 2.0]}
    assert spread([None, None])["median"] is None


def _block(pair=None, floor=None, model=None, ref=None, statuses=("ok", "ok")):
    """An `ensemble` block with medians from the dicts (other metrics at harmless values)."""
    def stats(values: dict, keys, default):
        return {k: {"median": values.get(k, default.get(k, 0.0))} for k in keys}

    run_default = {"nn_distance_q05": 0.9, "late_speed": 0.1, "volume_error_mean": 1e-3, "ejected_fraction": 0.0,
                   "clamped_fraction": 0.0}
    return {"pair": stats(pair or {}, PAIR_METRICS, {}), "noise_floor": {k: (floor or {}).get(k, 0.0) for k in PAIR_METRICS},
            "model": stats(model or {}, RUN_METRICS, run_default), "reference": stats(ref or {}, RUN_METRICS, run_default),
            "status": {"model": list(statuses), "reference": ["ok", "ok"]}}


def test_bars_against_the_noise_floor_and_absolute_floors():
    assert set(quality_bars(_block())) == set(BAR_NAMES)
    assert passes_all(quality_bars(_block())) is True
    # 3x the floor, but never below the absolute floor (0.08 mass fraction)
    b = quality_bars(_block(pair={"mass_profile_x": 0.1}, floor={"mass_profile_x": 0.05}))["mass_profile_x"]
    assert b == {"value": 0.1, "limit": pytest.approx(0.15), "pass": True}
    b = quality_bars(_block(pair={"mass_profile_x": 0.1}, floor={"mass_profile_x": 0.01}))["mass_profile_x"]
    assert b["limit"] == 0.08 and b["pass"] is False
    # the settled shape: 3x, absolute 0.04; centre of mass: absolute 2 cells
    b = quality_bars(_block(pair={"late_profile_x": 0.11}, floor={"late_profile_x": 0.033}))["late_profile_x"]
    assert b["limit"] == pytest.approx(0.099) and b["pass"] is False
    assert quality_bars(_block(pair={"late_profile_x": 0.035}))["late_profile_x"]["pass"] is True
    assert quality_bars(_block(pair={"com_distance": 1.9}))["com_distance"]["pass"] is True
    assert quality_bars(_block(pair={"com_distance": 2.1}, floor={"com_distance": 0.5}))["com_distance"]["pass"] is False
    # no floor (one member): below the absolute floor passes, above it is undecided
    no_floor = {k: None for k in PAIR_METRICS}
    assert quality_bars(_block(pair={"late_profile_y": 0.03}, floor=no_floor))["late_profile_y"]["pass"] is True
    bars = quality_bars(_block(pair={"late_profile_y": 0.05}, floor=no_floor))
    assert bars["late_profile_y"]["pass"] is None and passes_all(bars) is None


def test_bars_relative_to_wcsph_and_absolute():
    bars = quality_bars(_block(model={"late_speed": 0.26, "volume_error_mean": 3.5e-3, "ejected_fraction": 0.05,
                                      "nn_distance_q05": 0.45, "clamped_fraction": 2e-3},
                               ref={"late_speed": 0.1, "volume_error_mean": 1e-3, "ejected_fraction": 0.02}))
    assert bars["late_speed"]["limit"] == pytest.approx(0.25) and bars["late_speed"]["pass"] is False
    assert bars["volume_error_mean"]["limit"] == pytest.approx(3e-3) and bars["volume_error_mean"]["pass"] is False
    # volume: 2x WCSPH's, but never below 0.3% (a 32-cell column 0.1 cell short)
    vol = lambda m, r: quality_bars(_block(model={"volume_error_mean": m}, ref={"volume_error_mean": r}))[  # noqa: E731
        "volume_error_mean"]
    assert vol(2.9e-3, 1e-4) == {"value": 2.9e-3, "limit": 3e-3, "pass": True}
    assert vol(4.1e-3, 2e-3)["limit"] == pytest.approx(4e-3) and vol(4.1e-3, 2e-3)["pass"] is False
    assert bars["ejected_fraction"]["limit"] == pytest.approx(0.04) and bars["ejected_fraction"]["pass"] is False
    assert bars["nn_distance_q05"] == {"value": 0.45, "limit": 0.5, "pass": False}
    assert bars["clamped_fraction"]["pass"] is False and passes_all(bars) is False
    # splash: at least half WCSPH's ejected share less one point (0.05 -> 0.015); none is needed
    # where WCSPH ejects under 2%
    ref = {"ejected_fraction": 0.05}
    assert quality_bars(_block(model={"ejected_fraction": 0.0}, ref=ref))["splash"] == {
        "value": 0.0, "limit": pytest.approx(0.015), "pass": False}
    assert quality_bars(_block(model={"ejected_fraction": 0.016}, ref=ref))["splash"]["pass"] is True
    assert quality_bars(_block(model={"ejected_fraction": 0.0}, ref={"ejected_fraction": 0.019}))["splash"]["pass"] is True
    wild = quality_bars(_block(model={"ejected_fraction": 0.5}, ref=ref))
    assert wild["splash"]["pass"] is True and wild["ejected_fraction"]["pass"] is False  # the two bound it


def test_a_failed_member_fails_the_status_bar_and_an_unrated_model_fails_every_bar():
    bars = quality_bars(_block(statuses=("ok", "NaN check failed at step 12")))
    assert bars["status"]["pass"] is False and "1 of 2" in bars["status"]["value"]
    none = {k: None for k in RUN_METRICS}
    bars = quality_bars(_block(pair={k: None for k in PAIR_METRICS}, model=none, statuses=("interrupted",) * 2))
    assert all(b["pass"] is False for b in bars.values())


def test_identical_members_have_no_spread_and_no_floor(tmp_path):
    sc = tiny_scene()
    r = evaluate(sc, OraclePressure(sc), tmp_path, frames=20, progress=False, video=False, ensemble=2,
                 nudge=Nudge(scale=0.0), workers=0)
    ens = r["ensemble"]
    assert ens["members"] == 2 and ens["noise_floor_pairs"] == 1
    for block in ("model", "reference", "pair"):
        for k, s in ens[block].items():
            assert s["min"] == s["max"], (block, k)
    assert all(v == 0.0 for v in ens["noise_floor"].values())
    assert r["mse20"] == ens["pair"]["mse20"]["median"]  # the top level is member 0


def test_a_chaotic_ensemble_spreads_and_its_floor_grows(tmp_path):
    sc = tiny_scene()
    r = evaluate(sc, OraclePressure(sc), tmp_path, frames=90, progress=False, video=False, ensemble=2, workers=0)
    ens = r["ensemble"]
    for block, k in (("reference", "density_error_mean"), ("model", "density_error_mean"), ("pair", "mse20")):
        assert ens[block][k]["max"] > ens[block][k]["min"], (block, k)
    assert ens["noise_floor"]["chamfer_mean"] > 0
    # a 1e-6 cells/s nudge moves a particle ~1e-6 cells in a second without chaos; the collapsing
    # column amplifies it (measured: member distance 300x larger at 3 s than at 1.3 s)
    a, b = (read_trajectory(d) for d in (member_dirs(tmp_path, 0)[0], member_dirs(tmp_path, 1)[0]))
    d = chamfer(a, b, sc.dx)
    assert d[89] > 30 * d[40] > 0
    assert r["ensemble"]["nudge"]["member_seeds"] == [None, [0, 1]]


def test_evaluate_cli_ensemble_in_worker_processes(scene_file, tmp_path):
    r = runner.invoke(app, ["evaluate", str(scene_file), "--model", "oracle", "--ensemble", "2", "--workers", "2",
                            "--frames", "8", "--out", str(tmp_path), "--quiet", "--no-video"])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "metrics.json").read_text())
    ens = m["ensemble"]
    assert ens["members"] == 2 and set(ens["noise_floor"]) == set(PAIR_METRICS)
    assert set(ens["model"]) == set(RUN_METRICS) and set(ens["pair"]) == set(PAIR_METRICS)
    assert set(m["bars"]) == set(BAR_NAMES) and all(b["pass"] is True for b in m["bars"].values())
    assert (tmp_path / "members" / "1" / "neural" / "trajectory.h5").exists()
    assert [x["model_run"]["status"] for x in m["run"]["members"]] == ["ok", "ok"]
    for text in ("noise floor", "quality bars", "passes every bar", "late_profile_x"):
        assert text in r.output, text


def test_compare_writes_the_table_strips_and_json(scene_file, tmp_path):
    out = tmp_path / "cmp"
    r = runner.invoke(app, ["compare", "--model", "oracle", "--model", "geos=grid_eos", "--scenes", str(scene_file),
                            "--ensemble", "2", "--frames", "6", "--workers", "0", "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    res = json.loads((out / "comparison.json").read_text())
    assert res["members"] == 2 and res["models"] == {"oracle": "oracle", "geos": "grid_eos"} and res["host"]
    entry = res["results"]["tiny_dam"]
    assert set(entry["models"]) == {"oracle", "geos"} and set(entry["noise_floor"]) == set(PAIR_METRICS)
    assert entry["models"]["geos"]["solver"] == "grid_eos" and entry["models"]["oracle"]["passes_all"] is True
    md = (out / "comparison.md").read_text()
    for text in ("## Bars passed", "| oracle | 12/12 |", "## tiny_dam", "| late_profile_x |", "noise floor",
                 "strips_tiny_dam.png", "nnsph compare --model oracle=oracle"):
        assert text in md, text
    assert (out / "strips_tiny_dam.png").stat().st_size > 0
    # the WCSPH ensemble is run once per scene and shared
    assert sorted(p.name for p in (out / "runs" / "tiny_dam").iterdir()) == ["WCSPH", "geos", "oracle"]
    # a model added with --resume runs only its own members; another configuration is refused
    stamp = (out / "runs" / "tiny_dam" / "WCSPH" / "1" / "trajectory.h5").stat().st_mtime_ns
    args = ["compare", "--model", "oracle", "--model", "geos=grid_eos", "--model", "w=wcsph", "--scenes",
            str(scene_file), "--ensemble", "2", "--workers", "0", "--out", str(out), "--quiet", "--resume"]
    r = runner.invoke(app, args + ["--frames", "6"])
    assert r.exit_code == 0, r.output
    assert (out / "runs" / "tiny_dam" / "WCSPH" / "1" / "trajectory.h5").stat().st_mtime_ns == stamp
    res = json.loads((out / "comparison.json").read_text())
    assert res["results"]["tiny_dam"]["models"]["w"]["ensemble"]["pair"]["mse20"]["max"] == 0.0  # WCSPH itself
    r = runner.invoke(app, args + ["--frames", "7"])
    assert r.exit_code == 2 and "another configuration" in r.output


def test_compare_errors_are_clear(scene_file, tmp_path):
    r = runner.invoke(app, ["compare", "--model", f"m={tmp_path / 'nope'}", "--scenes", str(scene_file),
                            "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "m=" in r.output and "not found" in r.output
    r = runner.invoke(app, ["compare", "--model", "a=oracle", "--model", "a=grid_eos", "--scenes", str(scene_file)])
    assert r.exit_code == 2 and "used twice" in r.output
    r = runner.invoke(app, ["compare", "--model", "oracle", "--scenes", "no_such_scene"])
    assert r.exit_code == 2 and "no_such_scene" in r.output
    assert not (tmp_path / "o").exists()  # nothing written before the checks pass
