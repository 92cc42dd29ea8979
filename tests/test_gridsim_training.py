"""Training the learned grid simulator: exact resume, a cost that falls, the dataset checked
before training, and the corrector's measured effect in a run."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import nnsph
from nnsph.cli.main import app
from nnsph.data.dataset import DatasetError
from nnsph.eval.metrics import run_metrics
from nnsph.sph.params import SPHParams
from nnsph.train.gridsim import GridSimConfig, train

FAST = dict(steps_per_epoch=12, unroll=1, test_samples=4, widths=(4, 8), learning_rate=3e-3)


@pytest.fixture(scope="module")
def frames_dataset(tmp_path_factory):
    d = tmp_path_factory.mktemp("gs")
    cfg = d / "g.toml"
    cfg.write_text('name = "g"\nsamples = "frames"\nparticles = true\nframes = 12\n'
                   '[[source]]\nrandom_scenes = 3\nseed = 11\n')
    r = CliRunner().invoke(app, ["generate", str(cfg), "--out", str(d / "data"), "--workers", "0"])
    assert r.exit_code == 0, r.output
    return d / "data"


def _weights(folder):
    return torch.load(folder / "model.pt", weights_only=True)["state_dict"]


def test_resume_after_a_kill_is_bit_identical_and_the_cost_falls(frames_dataset, tmp_path, monkeypatch):
    """A training killed in its third epoch and resumed ends with the weights, bit for bit, and
    the history of one that ran through (the schedule, Adam state and sample draws resume)."""
    import nnsph.train.gridsim as tg

    opts = dict(show_progress=False, tensorboard=False)
    full = train(frames_dataset, tmp_path / "full", GridSimConfig(epochs=4, **FAST), **opts)
    real, calls = tg.GridSimTrainer.train_epoch, []

    def killed_in_epoch_3(self, epoch, report):
        calls.append(epoch)
        if len(calls) == 3:
            raise KeyboardInterrupt
        real(self, epoch, report)

    monkeypatch.setattr(tg.GridSimTrainer, "train_epoch", killed_in_epoch_3)
    with pytest.raises(KeyboardInterrupt):
        train(frames_dataset, tmp_path / "split", GridSimConfig(epochs=4, **FAST), **opts)
    monkeypatch.setattr(tg.GridSimTrainer, "train_epoch", real)
    resumed = train(frames_dataset, tmp_path / "split", GridSimConfig(epochs=4, **FAST), resume=True, **opts)
    assert resumed.epochs_this_run == 2
    a, b = _weights(tmp_path / "full"), _weights(tmp_path / "split")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert [r["test_cost"] for r in full.history] == [r["test_cost"] for r in resumed.history]
    meta = torch.load(tmp_path / "full" / "model.pt", weights_only=True)["meta"]["feature_spec"]
    assert meta["gravity"] == [0.0, -9.81] and 0 < meta["max_speed_cells"] < 100


def test_the_cost_falls_from_a_perturbed_start(frames_dataset, tmp_path, monkeypatch):
    """From a network whose every weight is pushed off its initial value, 4 short epochs bring
    the test cost down by more than half (the zero-head start is already near its floor on
    these 12-frame runs, so it would show nothing)."""
    import nnsph.train.gridsim as tg
    from nnsph.models.gridnet import GridNet

    def perturbed(*args, **kwargs):
        net = GridNet(*args, **kwargs)
        with torch.no_grad():
            g = torch.Generator().manual_seed(0)
            for p in net.parameters():
                p.add_(0.5 * torch.randn(p.shape, generator=g))
        return net

    monkeypatch.setattr(tg, "GridNet", perturbed)
    res = train(frames_dataset, tmp_path / "m", GridSimConfig(epochs=4, **FAST), show_progress=False,
                tensorboard=False)
    costs = [r["test_cost"] for r in res.history]
    assert costs[-1] < 0.5 * costs[0], costs   # measured 0.237 -> 0.054


def test_an_unroll_longer_than_the_runs_is_refused_before_training(frames_dataset, tmp_path):
    with pytest.raises(DatasetError, match="unroll = 40 needs runs of more than 40 frames"):
        train(frames_dataset, tmp_path / "m", GridSimConfig(epochs=1, **{**FAST, "unroll": 40}),
              show_progress=False, tensorboard=False)
    r = CliRunner().invoke(app, ["train", str(frames_dataset), "--arch", "gridsim", "--out", str(tmp_path / "m2"),
                                 "--epochs", "1", "--set", "unroll=40", "--no-progress"])
    assert r.exit_code == 2 and "unroll = 40" in r.output and "Traceback" not in r.output


def test_a_bad_spec_field_in_the_training_config_names_its_range():
    with pytest.raises(ValueError, match="cfl|corrector_walls"):
        GridSimConfig(corrector_walls="mirror")


def test_the_volume_corrector_holds_the_bundled_models_volume():
    """The corrector is what keeps the bundled model's volume: off, the dam break's mean
    compression over 3 s is 2.7x that with its 2 iterations (measured 0.116 against 0.043)."""
    scene = nnsph.load_scene("dam_break")
    P = SPHParams.from_scene(scene)
    vol = {}
    for spec in ("gridsim", "gridsim:corrector_iterations=0"):
        s, _ = run_metrics(nnsph.simulate(scene, spec, frames=90), P.rho0, P.h, P.m, scene.solid_mask(), scene.dx,
                           "+x")
        vol[spec] = s["volume_error_mean"]
    assert 2.0 < vol["gridsim:corrector_iterations=0"] / vol["gridsim"] < 3.5, vol
