"""Dataset generation: rotation consistency, zero-sample dropping, Dask run, resume, errors."""

import json
import tomllib

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.data.dataset import DatasetError, dataset_hash, load_dataset, read_metadata
from nnsph.data.generate import FrameFeatures, SimTask, load_config, plan, run_task
from nnsph.grid.features import rotate_grid, rotate_vectors
from nnsph.run import simulate
from nnsph.scene.config import scene_from_dict, scene_to_toml

runner = CliRunner()

BLOCKS = {"fluid": [{"min": [3, 1], "max": [11, 14]}], "obstacle": [{"min": [14, 1], "max": [16, 5]}]}


def rotated_scene_dict(k):
    """A small dam break, geometry and gravity turned k quarter turns counter-clockwise."""
    n = 24

    def rot(pmin, pmax):
        (x0, y0), (x1, y1) = pmin, pmax
        for _ in range(k):
            (x0, y0), (x1, y1) = (n - y1, x0), (n - y0, x1)
        return [x0, y0], [x1, y1]

    g = np.array([0.0, -9.81])
    for _ in range(k):
        g = np.array([-g[1], g[0]])
    d = {"domain": {"cells": [n, n], "wall": 1}, "physics": {"gravity": g.tolist(), "sound_speed": 120.0},
         "fluid": [], "obstacle": []}
    for b in BLOCKS["fluid"]:
        lo, hi = rot(b["min"], b["max"])
        d["fluid"].append({"min": lo, "max": hi})
    for b in BLOCKS["obstacle"]:
        lo, hi = rot(b["min"], b["max"])
        d["obstacle"].append({"min": [int(v) for v in lo], "max": [int(v) for v in hi]})
    return d


def task_for(scene, rotations=(0,), source="pseudo"):
    return SimTask(0, scene_to_toml(scene), "t", None, 1.0, rotations, None, source, scene.stiffness(),
                   tuple(range(len(rotations))))


@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.parametrize("source", ["pseudo", "actual"])
def test_rotating_recorded_grids_equals_simulating_rotated_scene(k, source):
    base = scene_from_dict(rotated_scene_dict(0))
    turned = scene_from_dict(rotated_scene_dict(k))
    grids = {}
    for name, sc in (("base", base), ("turned", turned)):
        coll = FrameFeatures(sc, task_for(sc, source=source), 96)
        out = []
        simulate(sc, frames=4, progress=False, on_frame=lambda f, sim: out.append(
            tuple(np.array(g) for g in coll.grids(sim))))
        grids[name] = out
    scale_p = max(np.abs(pb).max() for pb, _ in grids["base"])
    scale_f = max(np.abs(fb).max() for _, fb in grids["base"])
    assert scale_f > 100.0                 # the column has started to push (forces ~ m g ~ 1e4)
    for (pb, fb), (pt, ft) in zip(grids["base"], grids["turned"]):
        assert np.allclose(rotate_grid(pb, k), pt, atol=1e-6 * scale_p)
        assert np.allclose(rotate_vectors(rotate_grid(fb, k), k), ft, atol=1e-6 * scale_f)


def test_samples_drop_exactly_the_all_zero_cells(tmp_path):
    sc = scene_from_dict(rotated_scene_dict(0))
    task = task_for(sc, rotations=(0, 1))
    info = run_task(SimTask(**{**task.__dict__, "frames": 3}), str(tmp_path))
    with h5py.File(tmp_path / task.shard) as f:
        feats, sims, frames = f["features"][:], f["sim"][:], f["frame"][:]
    assert info["samples"] == len(feats) > 0
    assert (np.abs(feats[:, :9]).max(axis=1) > 0).all()
    # every rotation keeps the same number of samples per frame (a permutation of the cells)
    for fr in range(3):
        assert (sims[frames == fr] == 0).sum() == (sims[frames == fr] == 1).sum()
    # count against a direct numpy count on one frame's grid
    coll = FrameFeatures(sc, task, 96)
    got = []
    simulate(sc, frames=1, progress=False, on_frame=lambda f, sim: got.append(np.array(coll.grids(sim)[0])))
    p = np.pad(got[0], 1)
    nz = sum(np.abs(p[1 + a:p.shape[0] - 1 + a, 1 + b:p.shape[1] - 1 + b]) for a in (-1, 0, 1) for b in (-1, 0, 1)) > 0
    assert nz.sum() == (sims[frames == 0] == 0).sum()


def test_bundled_configs_reproduce_thesis_datasets():
    c1, _ = load_config("thesis_model1")
    c2, _ = load_config("thesis_model2")
    c3, _ = load_config("thesis_model3")
    assert len(plan(c1)) == 6 and sum(len(t.sim_ids) for t in plan(c1)) == 6
    assert len(plan(c2)) == 3 and sum(len(t.sim_ids) for t in plan(c2)) == 12
    assert c3.pressure_source == "actual" and plan(c3)[0].scene_toml == plan(c2)[0].scene_toml
    g = [tomllib.loads(t.scene_toml)["physics"]["gravity"][1] for t in plan(c2)]
    assert g == pytest.approx([-9.81, -49.05, -147.15])
    c = {tomllib.loads(t.scene_toml)["physics"]["sound_speed"] for t in plan(c2)}
    assert len(c) == 1                        # gravity multipliers keep the base scene's sound speed


CONFIG = """
name = "tiny"
pressure_source = "pseudo"
[[source]]
scene = "dam_break"
[[source]]
random_falling = 1
seed = 4
[augment]
rotations = [0, 180]
"""


def test_generate_with_dask_and_resume(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "ds"
    r = runner.invoke(app, ["generate", str(cfg), "--out", str(out), "--workers", "2", "--frames", "3"])
    assert r.exit_code == 0, r.output
    meta = read_metadata(out)
    assert meta["counts"]["simulations_run"] == 2 and meta["counts"]["sims"] == 4
    ds = load_dataset(out)
    assert len(ds) == meta["counts"]["samples"] > 0
    assert ds.features.shape[1] == 18 and ds.features.dtype == np.float32
    assert meta["normalization"]["pressure_max"] >= np.abs(ds.features[:, :9]).max()
    # without --resume an existing dataset is not overwritten
    r = runner.invoke(app, ["generate", str(cfg), "--out", str(out), "--workers", "0", "--frames", "3"])
    assert r.exit_code == 2 and "--resume" in r.output
    # a killed run: one shard lost, one corrupt -> resume redoes both, keeps nothing stale
    (out / "shard-0001.h5").write_bytes(b"not hdf5")
    mtime0 = (out / "shard-0000.h5").stat().st_mtime_ns
    r = runner.invoke(app, ["generate", str(cfg), "--out", str(out), "--workers", "0", "--frames", "3", "--resume"])
    assert r.exit_code == 0, r.output
    assert (out / "shard-0000.h5").stat().st_mtime_ns == mtime0
    again = load_dataset(out)
    assert np.array_equal(again.features, ds.features) and np.array_equal(again.sim, ds.sim)
    # a resume with nothing to do keeps metadata.json byte for byte, and so the dataset hash that
    # model checkpoints record, even if the package's config gained a default-valued field since
    meta_path = out / "metadata.json"
    old = json.loads(meta_path.read_text())
    old["config"].pop("position_noise")                  # as written before that field existed
    meta_path.write_text(json.dumps(old))
    h0 = dataset_hash(out)
    r = runner.invoke(app, ["generate", str(cfg), "--out", str(out), "--workers", "0", "--frames", "3", "--resume"])
    assert r.exit_code == 0, r.output
    assert dataset_hash(out) == h0
    # but a resume that had to redo a shard writes fresh metadata
    (out / "shard-0001.h5").unlink()
    r = runner.invoke(app, ["generate", str(cfg), "--out", str(out), "--workers", "0", "--frames", "3", "--resume"])
    assert r.exit_code == 0, r.output
    assert "position_noise" in read_metadata(out)["config"]
    # a corrupt shard is a clear error when loading
    (out / "shard-0000.h5").write_bytes(b"truncated")
    with pytest.raises(DatasetError, match="shard-0000.h5"):
        load_dataset(out)


def test_generate_list_and_bad_config(tmp_path):
    r = runner.invoke(app, ["generate", "--list"])
    assert r.exit_code == 0 and "thesis_model2" in r.output
    bad = tmp_path / "bad.toml"
    bad.write_text('[[source]]\nscene = "dam_break"\n[augment]\nrotations = [45]\n')
    r = runner.invoke(app, ["generate", str(bad), "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "augment.rotations" in r.output


def test_position_noise_records_disturbed_states_consistently():
    """Features and targets both come from the displaced state: its pseudo-pressure grid and its
    own WCSPH forces (total force = sum of the cell targets), and they differ from the undisturbed."""
    sc = scene_from_dict(rotated_scene_dict(0))
    plain = FrameFeatures(sc, task_for(sc), 96)
    noisy = FrameFeatures(sc, SimTask(0, scene_to_toml(sc), "t", None, 1.0, (0,), None, "pseudo", sc.stiffness(),
                                      (0,), "cells", 0.05), 96)
    seen = []

    def cb(frame, sim):
        plain(frame, sim)
        d = noisy.disturbed(sim)
        assert not np.allclose(np.sort(d.x, axis=0), np.sort(sim.x, axis=0))
        assert np.abs(d.x - sim.x[d.ids]).max() < 0.5  # d.ids: slot -> index into the x0 it was given
        _, f_grid = noisy.grids(d)
        seen.append((f_grid.reshape(-1, 2).sum(0), d.f_p.sum(0)))

    simulate(sc, frames=3, progress=False, on_frame=cb)
    for grid_total, particle_total in seen:
        assert np.allclose(grid_total, particle_total, rtol=1e-9, atol=1e-6 * np.abs(particle_total).max())
    with pytest.raises(Exception, match="position_noise"):
        from nnsph.data.generate import GenerateConfig

        GenerateConfig.model_validate({"source": [{"scene": "dam_break"}], "position_noise": 0.9})


def test_the_generation_config_is_its_own_module_and_generate_still_offers_it(tmp_path):
    """nnsph.data.config holds the config schema and loading; the old import path still works and
    the config still refuses what it refused (the generation module stays under 450 lines)."""
    from pathlib import Path

    import nnsph.data.config as config
    import nnsph.data.generate as generate

    for name in ("GenerateConfig", "GenerateConfigError", "Source", "Augment", "Split", "load_config",
                 "bundled_configs"):
        assert getattr(generate, name) is getattr(config, name), name
    assert len(Path(generate.__file__).read_text().splitlines()) < 450
    bad = tmp_path / "bad.toml"
    bad.write_text('[[source]]\nscene = "dam_break"\n[augment]\nrotations = [45]\n')
    with pytest.raises(config.GenerateConfigError, match="rotations"):
        config.load_config(bad)
    cfg, path = config.load_config("thesis_model1")
    assert cfg.name == "thesis_model1" and path.name == "thesis_model1.toml"
