"""Whole-field U-Net (thesis 8.2): whole-frame samples, the network, its cost, training and use."""

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.data.dataset import DatasetError, load_dataset
from nnsph.data.frames import CHANNELS, FrameGrids, load_frames
from nnsph.data.generate import GenerateConfig, SimTask, generate
from nnsph.grid.features import rotate_grid, rotate_vectors
from nnsph.models.unet import UNet, active_mask
from nnsph.train.unet import CNNConfig, cnn_cost, divergence, train as train_cnn
from nnsph.models.modelfile import ModelSpecError, load_model
from nnsph.pressure.unet import UNetPressure
from nnsph.pressure.factory import pressure_model
from nnsph.run import simulate
from nnsph.scene.config import scene_from_dict, scene_to_toml

runner = CliRunner()

SCENE = {"name": "box", "domain": {"cells": [24, 24], "wall": 1},
         "fluid": [{"min": [3, 1], "max": [11, 14]}], "obstacle": [{"min": [14, 1], "max": [16, 5]}],
         "physics": {"sound_speed": 120.0}, "time": {"frames": 6}}


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("frames")
    path = root / "box.toml"
    path.write_text(scene_to_toml(scene_from_dict(SCENE)))
    cfg = GenerateConfig.model_validate({"name": "box", "samples": "frames", "frames": 6,
                                         "source": [{"scene": str(path)}],
                                         "augment": {"rotations": [0, 90], "gravity_multipliers": [1.0, 3.0]}})
    generate(cfg, root / "ds", workers=0, progress=False)
    return root / "ds"


def test_whole_frame_samples_rotate_like_the_grids_and_hold_every_particle(frames_dir):
    ds = load_frames(frames_dir)
    meta = ds.metadata
    assert meta["layout"] == "frames" and meta["channels"] == list(CHANNELS) and meta["counts"]["samples"] == 24
    assert ds.inputs.shape == (24, 4, 24, 24) and ds.targets.shape == ds.velocity.shape == (24, 2, 24, 24)
    n_fluid = 8 * 13
    # the weight channel is a partition of unity: every particle is counted once
    assert np.allclose(ds.inputs[:, 3].sum(axis=(1, 2)), n_fluid, rtol=1e-5)
    # rotation 90 of a frame = the rotated grids and vectors of rotation 0 (same sim step)
    for s0 in np.unique(ds.sim)[::2]:
        a, b = np.flatnonzero(ds.sim == s0), np.flatnonzero(ds.sim == s0 + 1)
        assert np.array_equal(ds.frame[a], ds.frame[b])
        for c in range(4):
            assert np.allclose(ds.inputs[b, c], np.stack([rotate_grid(g, 1) for g in ds.inputs[a, c]]))
        f0 = np.moveaxis(ds.targets[a], 1, -1)
        turned = np.stack([rotate_vectors(rotate_grid(g, 1), 1) for g in f0])
        assert np.allclose(np.moveaxis(ds.targets[b], 1, -1), turned, atol=1e-3)
        assert np.allclose(ds.gravity[b], rotate_vectors(ds.gravity[a].astype(np.float64), 1))
    # gravity multiplier 3 is in the second task's frames
    assert np.allclose(np.abs(ds.gravity).max(axis=1), [9.81] * 12 + [3 * 9.81] * 12, rtol=1e-5)
    with pytest.raises(DatasetError, match="whole-frame"):
        load_dataset(frames_dir)


def test_target_force_grid_sums_to_the_total_pressure_force():
    sc = scene_from_dict(SCENE)
    task = SimTask(0, scene_to_toml(sc), "t", None, 1.0, (0,), 3, "pseudo", sc.stiffness(), (0,), "frames")
    coll = FrameGrids(sc, task, 104)
    totals = []

    def cb(frame, sim):
        coll(frame, sim)
        totals.append(sim.f_p.sum(axis=0))

    simulate(sc, frames=3, progress=False, on_frame=cb)
    arr = coll.arrays()
    assert np.abs(np.array(totals)).max() > 1.0  # walls push: a nonzero total force
    scale = np.abs(np.array(totals)).max()
    assert np.allclose(arr["targets"].sum(axis=(2, 3)), totals, rtol=0, atol=1e-5 * scale)  # float32 grids


@pytest.mark.parametrize("shape", [(64, 64), (37, 50), (8, 8)])
def test_unet_is_fully_convolutional(shape):
    net = UNet()
    assert net.n_parameters() < 300_000
    out = net(torch.zeros((2, 4, *shape)))
    assert out.shape == (2, 2, *shape)


def test_active_mask_is_the_3x3_dilation_of_nonzero_pressure():
    p = torch.zeros((1, 7, 9))
    p[0, 3, 4] = 5.0
    p[0, 0, 0] = -1.0
    m = active_mask(p)[0].numpy()
    want = np.zeros((7, 9))
    want[2:5, 3:6] = 1
    want[0:2, 0:2] = 1
    assert np.array_equal(m, want)


def test_compression_term_by_hand():
    nx = ny = 9
    dx, tau, a = 1.0, 0.01, 3.0
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    u = torch.tensor(np.stack([-a * i, -a * j]), dtype=torch.float64)[None]  # div u = -2a: compression
    assert torch.allclose(divergence(u, dx)[0, 1:-1, 1:-1], torch.full((nx - 2, ny - 2), -2 * a, dtype=torch.float64))
    inputs = torch.zeros((1, 4, nx, ny), dtype=torch.float64)
    inputs[:, 3] = 1.0  # one particle per cell everywhere
    zero = torch.zeros((1, 2, nx, ny), dtype=torch.float64)
    g = torch.zeros((1, 2), dtype=torch.float64)
    total, c_f, c_d = cnn_cost(zero, zero, inputs, u, g, 1.0, 1.0, dx, tau, 2.0)
    assert c_f == 0 and c_d == pytest.approx((2 * a * tau) ** 2) and total == pytest.approx(2.0 * c_d)
    _, _, c_d = cnn_cost(zero, zero, inputs, -u, g, 1.0, 1.0, dx, tau, 2.0)
    assert c_d == 0  # expansion is not penalised
    # a force field that cancels the compression over tau: F = m a_needed, a = -u / tau
    F = -u / tau * 1.0
    _, _, c_d = cnn_cost(F, zero, inputs, u, g, 1.0, 1.0, dx, tau, 2.0)
    assert c_d == pytest.approx(0.0, abs=1e-20)


@pytest.fixture(scope="module")
def cnn_model(frames_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("cnn") / "model"
    res = train_cnn(frames_dir, out, CNNConfig(epochs=3, batch_size=4, width=4, levels=2), show_progress=False,
                    threads=1)
    assert len(res.history) == 3 and all(np.isfinite(h["train_cost"]) for h in res.history)
    return out


@pytest.mark.parametrize("seed", [0, 3])
def test_training_lowers_the_cost(frames_dir, tmp_path, seed):
    """Ten epochs (width 8, learning rate 5e-3) lower the training cost of epoch 1 by 12-28% over
    seeds 0-5 (measured: last / first 0.716, 0.791, 0.830, 0.836, 0.813, 0.883): at least 7% here.
    The test cost does not follow on 24 frames of one scene (it rises for most seeds): memorising."""
    cfg = CNNConfig(epochs=10, batch_size=4, width=8, levels=2, learning_rate=5e-3, seed=seed)
    history = train_cnn(frames_dir, tmp_path / "m", cfg, show_progress=False, threads=1).history
    assert history[-1]["train_cost"] <= 0.93 * history[0]["train_cost"], [h["train_cost"] for h in history]


def test_cnn_model_file_and_simulation(cnn_model):
    model = load_model(cnn_model)
    assert model.meta["architecture"]["type"] == "unet" and model.meta["feature_spec"]["feature_order"] == list(CHANNELS)
    sc = scene_from_dict(SCENE)
    pm = pressure_model(sc, cnn_model)
    assert isinstance(pm, UNetPressure)
    res = simulate(sc, pm, frames=4, progress=False)
    assert res.ok and np.isfinite(res.trajectory.positions).all()
    assert pm.calls > 0 and pm.n_active > 0
    # any grid size runs (fully convolutional), with a note that it differs from training
    big = scene_from_dict({**SCENE, "domain": {"cells": [40, 32], "wall": 1}})
    pm2 = pressure_model(big, cnn_model)
    assert any("trained on 24 x 24" in n for n in pm2.notes)
    assert simulate(big, pm2, frames=2, progress=False).ok
    # zero pressure everywhere: exactly zero force (the active mask)
    inp = torch.zeros((1, 4, 24, 24))
    inp[0, 1] = 1.0
    inp[0, 3] = 1.0
    assert not np.any(pm.cell_forces(inp))
    with pytest.raises(ModelSpecError, match="gamma"):
        pressure_model(scene_from_dict({**SCENE, "physics": {"sound_speed": 120.0, "gamma": 5.0}}), cnn_model)


def test_train_cli_cnn_on_a_cell_dataset_is_a_clear_error(tmp_path):
    from nnsph.data.dataset import write_dataset
    from nnsph.grid.features import FEATURE_ORDER

    spec = {"feature_order": list(FEATURE_ORDER), "cell_size": 1.0, "kernel": "cubic_spline", "pressure_source": "pseudo",
            "rest_density": 1000.0, "p0": 1e5, "gamma": 7.0}
    write_dataset(tmp_path / "cells", np.ones((10, 18), np.float32), np.ones((10, 2), np.float32),
                  np.zeros(10, np.int64), np.arange(10), spec)
    r = runner.invoke(app, ["train", str(tmp_path / "cells"), "--out", str(tmp_path / "m"), "--arch", "cnn",
                            "--no-progress"])
    assert r.exit_code == 2 and "--samples frames" in r.output
    r = runner.invoke(app, ["train", str(tmp_path / "cells"), "--out", str(tmp_path / "m"), "--arch", "rnn"])
    assert r.exit_code == 2 and "unknown architecture 'rnn'" in r.output and "unet (cnn)" in r.output
    r = runner.invoke(app, ["train", str(tmp_path / "cells"), "--out", str(tmp_path / "m"), "--arch", "cnn",
                            "--l2", "0.1"])
    assert r.exit_code == 2 and "--l2 does not apply to --arch unet" in r.output


def test_generate_cli_samples_option(tmp_path):
    r = runner.invoke(app, ["generate", "thesis_model1", "--out", str(tmp_path / "d"), "--samples", "grids"])
    assert r.exit_code == 2 and "cells or frames" in r.output


def test_cnn_training_resumes_with_more_epochs(frames_dir, tmp_path):
    out = tmp_path / "m"
    args = ["train", str(frames_dir), "--out", str(out), "--arch", "cnn", "--width", "4", "--batch-size", "4",
            "--no-progress"]
    r = runner.invoke(app, args + ["--epochs", "1"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["train", str(frames_dir), "--out", str(out), "--arch", "cnn", "--resume", "--epochs", "2",
                            "--no-progress"])
    assert r.exit_code == 0, r.output
    hist = (out / "history.csv").read_text().splitlines()
    assert len(hist) == 3 and hist[0].startswith("epoch,train_cost,test_cost,train_force") and "(1 this run)" in r.output
    r = runner.invoke(app, args + ["--epochs", "3"])  # no --resume over an existing checkpoint
    assert r.exit_code == 2 and "--resume" in r.output
    # --arch left out on --resume: the checkpoint's; another architecture is refused
    r = runner.invoke(app, ["train", str(frames_dir), "--out", str(out), "--resume", "--epochs", "2", "--no-progress"])
    assert r.exit_code == 0 and "trained unet" in r.output, r.output
    r = runner.invoke(app, ["train", str(frames_dir), "--out", str(out), "--arch", "mlp", "--resume", "--no-progress"])
    assert r.exit_code == 2 and "checkpoint of a 'unet' run" in r.output


def test_cnn_resume_equals_uninterrupted(frames_dir, tmp_path):
    cfg = CNNConfig(epochs=2, batch_size=4, width=4, levels=2)
    full = train_cnn(frames_dir, tmp_path / "full", cfg, show_progress=False, tensorboard=False, threads=1)
    train_cnn(frames_dir, tmp_path / "split", CNNConfig(epochs=1, batch_size=4, width=4, levels=2),
              show_progress=False, tensorboard=False, threads=1)
    resumed = train_cnn(frames_dir, tmp_path / "split", cfg, resume=True, show_progress=False, tensorboard=False,
                        threads=1)
    assert resumed.epochs_this_run == 1
    a, b = load_model(tmp_path / "full").net.state_dict(), load_model(tmp_path / "split").net.state_dict()
    assert [r["train_cost"] for r in full.history][1] == resumed.history[1]["train_cost"]
    assert all(torch.equal(a[k], b[k]) for k in a)
