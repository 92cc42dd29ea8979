"""Network, Xavier init, cost, the training loop (checkpoints, resume, outputs) and the CLI."""

import csv
import math
import re

import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

from nnsph.cli.train import register
from nnsph.data.dataset import dataset_hash, write_dataset
from nnsph.grid.features import FEATURE_ORDER
from nnsph.models.mlp import MLP, xavier_init_
from nnsph.models.modelfile import load_model
from nnsph.train.loop import NoCheckpointError, TrainError, TrainingDiverged
from nnsph.train.mlp import FlatAdam, TrainConfig, cost, cost_grad_, l2_term, mean_c0, train, train_epoch
from nnsph.train.plots import gaussian_smooth

SPEC = {"cell_size": 1.0, "kernel": "cubic_spline", "pressure_source": "pseudo",
        "rest_density": 1000.0, "p0": 1000.0, "gamma": 7.0, "feature_order": FEATURE_ORDER}
FAST = TrainConfig(hidden=(12, 12), epochs=2, batch_size=100)


@pytest.fixture(autouse=True)
def one_thread():
    # On a shared 2-core machine OpenMP threads fighting other processes make these tiny
    # matmuls many times slower; results are identical either way.
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def make_dataset(path, n_sims=5, per_sim=400, seed=0):
    """Synthetic cells: force = pressure difference across the cell, zeroed next to obstacles."""
    rng = np.random.default_rng(seed)
    n = n_sims * per_sim
    p = rng.gamma(2.0, 200.0, size=(n, 9)) * (rng.random((n, 1)) < 0.9)
    flags = (rng.random((n, 9)) > 0.1).astype(np.float64)
    force = np.stack([p[:, 1] - p[:, 7], p[:, 3] - p[:, 5]], axis=1) * flags[:, [7, 5]] * 0.3
    sim = np.repeat(np.arange(n_sims), per_sim)
    frame = np.tile(np.arange(per_sim), n_sims)
    write_dataset(path, np.concatenate([p, flags], axis=1), force, sim, frame, SPEC, shard_rows=700)
    return path


@pytest.fixture
def dataset(tmp_path):
    return make_dataset(tmp_path / "ds")


def weights(model_dir):
    return load_model(model_dir).net.state_dict()


def test_architecture_defaults():
    net = MLP(18)
    assert net.sizes == (18, 20, 20, 20, 2)
    assert net(torch.zeros(5, 18)).shape == (5, 2)
    assert TrainConfig() == TrainConfig(hidden=(20, 20, 20), epochs=300, batch_size=1000,
                                        learning_rate=1e-3, l2_lambda=1e-3, seed=0)


def test_xavier_bounds_and_uniformity():
    net = MLP(300, (200, 100), 2)
    xavier_init_(net, torch.Generator().manual_seed(0))
    for lin in net.linears:
        r = math.sqrt(6 / (lin.in_features + lin.out_features))
        w = lin.weight.detach()
        assert w.abs().max() <= r
        assert w.abs().max() > 0.97 * r  # fills the interval, not a narrower law
        if w.numel() > 1000:
            u = (w.flatten() / r + 1) / 2  # ~U(0, 1)
            hist = torch.histc(u, bins=10, min=0, max=1) / u.numel()
            assert (hist - 0.1).abs().max() < 0.02
            assert abs(float(w.mean())) < 0.02 * r
        assert torch.count_nonzero(lin.bias) == 0


def test_l2_term_by_hand():
    net = MLP(2, (2,), 1)
    with torch.no_grad():
        net.linears[0].weight.copy_(torch.tensor([[1.0, -2.0], [0.5, 3.0]]))
        net.linears[0].bias.copy_(torch.tensor([7.0, 7.0]))  # biases must not count
        net.linears[1].weight.copy_(torch.tensor([[-1.0, 2.0]]))
        net.linears[1].bias.fill_(9.0)
    # sum w^2 = 1 + 4 + 0.25 + 9 + 1 + 4 = 19.25; lambda / (2 n) = 0.001 / 20
    assert float(l2_term(net, 0.001, 10).detach()) == pytest.approx(19.25 * 0.001 / 20)
    x, y = torch.tensor([[1.0, 0.0], [0.0, 1.0]]), torch.tensor([[0.5], [-0.5]])
    pred = net(x).detach()
    c0 = float(((pred - y) ** 2).sum() / 2 / 2)
    assert float(cost(net, x, y, 0.001, 10).detach()) == pytest.approx(c0 + 19.25 * 0.001 / 20)


def test_hand_backprop_matches_autograd():
    net = MLP(18, (20, 20, 20), 2)
    xavier_init_(net, torch.Generator().manual_seed(3))
    x, y = torch.randn(64, 18), torch.randn(64, 2)
    grads = [torch.empty_like(p) for lin in net.linears for p in (lin.weight, lin.bias)]
    with torch.no_grad():
        cost_grad_(net, x, y, grads)
    cost(net, x, y, 0.0, 1).backward()
    auto = [p.grad for lin in net.linears for p in (lin.weight, lin.bias)]
    for g, a in zip(grads, auto):
        torch.testing.assert_close(g, a, rtol=1e-5, atol=1e-7)


def test_flat_adam_equals_adam_on_the_thesis_cost():
    """Fused flat Adam with the L2 decay vector == torch Adam on autograd of C = C0 + L2."""
    ref, ours = MLP(18, (20, 20), 2), MLP(18, (20, 20), 2)
    xavier_init_(ref, torch.Generator().manual_seed(1))
    ours.load_state_dict(ref.state_dict())
    lam, n = 0.5, 40  # large lambda / n so a missing or wrong L2 gradient shows
    trainer = FlatAdam(ours, 1e-2, lam, n)
    opt = torch.optim.Adam(ref.parameters(), lr=1e-2)
    for step in range(5):
        x, y = torch.randn(20, 18), torch.randn(20, 2)
        opt.zero_grad()
        cost(ref, x, y, lam, n).backward()
        opt.step()
        with torch.no_grad():
            trainer.step(x, y)
    for (k, a), b in zip(ref.state_dict().items(), ours.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=k)


@pytest.mark.parametrize("name, f, epochs, tol", [
    ("sin(5x)", lambda x: torch.sin(5 * x), 150, 1e-3),
    ("x^3 - x/2", lambda x: x**3 - 0.5 * x, 60, 5e-4),
    ("x^2", lambda x: x**2, 60, 5e-4),
])
def test_network_learns_simple_functions(name, f, epochs, tol):
    """Thesis 4.2: the 3 x 20 tanh network fits sin(5x) and low-order polynomials."""
    g = torch.Generator().manual_seed(0)
    x = torch.linspace(-1, 1, 1000).unsqueeze(1)
    y = f(x)
    net = MLP(1, (20, 20, 20), 1)
    xavier_init_(net, g)
    before = mean_c0(net, x, y)
    trainer = FlatAdam(net, 3e-3, 1e-3, x.shape[0])
    for _ in range(epochs):
        train_epoch(trainer, x, y, 50, g)
    after = mean_c0(net, x, y)
    assert after < tol < before, (name, before, after)


def test_training_reduces_cost_and_writes_outputs(dataset, tmp_path):
    out = tmp_path / "model"
    result = train(dataset, out, TrainConfig(hidden=(12, 12), epochs=4, batch_size=100), show_progress=False)
    costs = [r["train_cost"] for r in result.history]
    assert costs[-1] < 0.7 * costs[0]
    assert result.history[-1]["test_cost"] < result.history[0]["test_cost"]
    assert (result.n_train, result.n_test) == (1600, 400)  # 5 sims -> 1 test sim
    with open(out / "history.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["epoch", "train_cost", "test_cost", "seconds", "train_seconds", "samples_per_s"]
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4]
    assert float(rows[-1]["train_cost"]) == pytest.approx(costs[-1])
    assert (out / "cost.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list((out / "tb").glob("events.out.tfevents.*"))
    meta = load_model(out).meta
    assert meta["dataset_hash"] == dataset_hash(dataset)
    assert meta["architecture"] == {"type": "mlp", "layers": [18, 12, 12, 2], "activation": "tanh"}
    assert meta["feature_spec"]["support"] == 2.0 and meta["feature_spec"]["pressure_source"] == "pseudo"
    assert meta["training"]["epochs_done"] == 4 and meta["training"]["seed"] == 0
    assert meta["dataset"]["test_sims"] == [2]
    assert result.samples_per_s > 0 and out / "model.pt" in result.files


def test_same_seed_same_weights_other_seed_differs(dataset, tmp_path):
    train(dataset, tmp_path / "a", FAST, show_progress=False, tensorboard=False)
    train(dataset, tmp_path / "b", FAST, show_progress=False, tensorboard=False)
    train(dataset, tmp_path / "c", TrainConfig(hidden=(12, 12), epochs=2, batch_size=100, seed=1),
          show_progress=False, tensorboard=False)
    a, b, c = weights(tmp_path / "a"), weights(tmp_path / "b"), weights(tmp_path / "c")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["linears.0.weight"], c["linears.0.weight"])


def test_resume_equals_uninterrupted(dataset, tmp_path):
    full = train(dataset, tmp_path / "full", TrainConfig(hidden=(12, 12), epochs=3, batch_size=100),
                 show_progress=False, tensorboard=False)
    train(dataset, tmp_path / "split", TrainConfig(hidden=(12, 12), epochs=1, batch_size=100),
          show_progress=False, tensorboard=False)
    resumed = train(dataset, tmp_path / "split", TrainConfig(hidden=(12, 12), epochs=3, batch_size=100),
                    resume=True, show_progress=False, tensorboard=False)
    assert resumed.epochs_this_run == 2
    a, b = weights(tmp_path / "full"), weights(tmp_path / "split")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [r["train_cost"] for r in full.history] == [r["train_cost"] for r in resumed.history]


def test_resume_guards(dataset, tmp_path):
    out = tmp_path / "m"
    train(dataset, out, FAST, show_progress=False, tensorboard=False)
    with pytest.raises(TrainError, match="already holds a training run"):
        train(dataset, out, FAST, show_progress=False, tensorboard=False)
    with pytest.raises(TrainError, match="seed: checkpoint 0, now 5"):
        train(dataset, out, TrainConfig(hidden=(12, 12), epochs=2, batch_size=100, seed=5), resume=True,
              show_progress=False, tensorboard=False)
    with pytest.raises(TrainError, match="already has 2 epochs"):
        train(dataset, out, TrainConfig(hidden=(12, 12), epochs=1, batch_size=100), resume=True,
              show_progress=False, tensorboard=False)
    other = make_dataset(tmp_path / "other", seed=1)
    with pytest.raises(TrainError, match="different dataset"):
        train(other, out, FAST, resume=True, show_progress=False, tensorboard=False)
    with pytest.raises(NoCheckpointError, match="no checkpoint.pt to resume"):
        train(dataset, tmp_path / "fresh", FAST, resume=True, show_progress=False, tensorboard=False)
    assert not (tmp_path / "fresh").exists()
    started = train(dataset, tmp_path / "fresh", FAST, or_start=True, show_progress=False, tensorboard=False)
    assert started.epochs_this_run == 2
    (tmp_path / "afile").write_text("x")
    with pytest.raises(TrainError, match="which is a file"):
        train(dataset, tmp_path / "afile" / "m", FAST, show_progress=False, tensorboard=False)


def test_non_finite_cost_stops_and_keeps_the_last_good_epoch(dataset, tmp_path, monkeypatch):
    import nnsph.train.mlp as mlp

    out = tmp_path / "m"
    train(dataset, out, FAST, show_progress=False, tensorboard=False)
    monkeypatch.setattr(mlp.MLPTrainer, "evaluate", lambda self: {"train_cost": math.nan, "test_cost": math.nan})
    with pytest.raises(TrainingDiverged, match="epoch 3: the training cost is nan; checkpoint.pt keeps epoch 2"):
        train(dataset, out, TrainConfig(hidden=(12, 12), epochs=3, batch_size=100), resume=True,
              show_progress=False, tensorboard=False)
    assert torch.load(out / "checkpoint.pt", weights_only=True)["history"][-1]["epoch"] == 2


def test_single_simulation_has_no_test_cost(tmp_path):
    ds = make_dataset(tmp_path / "ds", n_sims=1)
    result = train(ds, tmp_path / "m", TrainConfig(hidden=(8,), epochs=1, batch_size=100),
                   show_progress=False, tensorboard=False)
    assert result.n_test == 0 and math.isnan(result.test_cost) and result.train_cost > 0


def test_gaussian_smooth():
    np.testing.assert_allclose(gaussian_smooth(np.full(30, 2.0), 3.0), 2.0)
    y = np.array([0.0, 0, 0, 10, 0, 0, 0])
    s = gaussian_smooth(y, 1.0)
    assert 0 < s[3] < 10 and s[3] == s.max() and s[2] == pytest.approx(s[4]) and s[0] > 0
    with_gap = gaussian_smooth(np.array([1.0, np.nan, 1.0]), 1.0)
    np.testing.assert_allclose(with_gap, 1.0)


def cli():
    app = typer.Typer()
    app.callback()(lambda: None)  # keep "train" a sub-command, as in the real app
    register(app)
    return app


def test_cli_train_and_resume(dataset, tmp_path):
    out = tmp_path / "m"
    runner = CliRunner()
    args = ["train", str(dataset), "--out", str(out), "--no-progress", "--batch-size", "100"]
    res = runner.invoke(cli(), args + ["--epochs", "1", "--hidden", "6,6", "--seed", "3"])
    assert res.exit_code == 0, res.output
    assert "samples/s" in res.output and "final cost per sample" in res.output and "model.pt" in res.output
    # Resume takes the options left out (hidden, seed) from the checkpoint.
    res = runner.invoke(cli(), args + ["--epochs", "2", "--resume"])
    assert res.exit_code == 0, res.output
    assert "2 epochs (1 this run)" in res.output
    # options that differ from the checkpoint are refused, naming the key
    res = runner.invoke(cli(), args + ["--epochs", "3", "--resume", "--set", "l2_lambda=0.5"])
    assert res.exit_code == 2 and "l2_lambda: checkpoint 0.001, now 0.5" in res.output
    assert list((out / "tb").glob("events.out.tfevents.*"))
    assert load_model(out).meta["architecture"]["layers"] == [18, 6, 6, 2]
    assert load_model(out).meta["training"]["seed"] == 3


def _text(res) -> str:
    """The output with Rich's error panel and its line wrapping taken out."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", res.output).split())


def test_cli_errors(dataset, tmp_path):
    runner = CliRunner()
    res = runner.invoke(cli(), ["train", str(tmp_path / "nope"), "--out", str(tmp_path / "m"), "--no-progress"])
    assert res.exit_code == 2 and "metadata.json" in res.output and "not found" in res.output
    res = runner.invoke(cli(), ["train", str(tmp_path), "--out", str(tmp_path / "m"), "--hidden", "20,x"])
    assert res.exit_code == 2 and "comma-separated" in res.output
    # --resume without a checkpoint says so and writes nothing; --resume-or-start starts
    args = ["train", str(dataset), "--out", str(tmp_path / "m"), "--no-progress", "--epochs", "1", "--hidden", "4"]
    res = runner.invoke(cli(), args + ["--resume"])
    assert res.exit_code == 2 and "no checkpoint.pt to resume" in res.output and not (tmp_path / "m").exists()
    res = runner.invoke(cli(), args + ["--resume-or-start", "--set", "batch_size=200"])
    assert res.exit_code == 0 and "1 epoch (1 this run)" in res.output, res.output
    assert load_model(tmp_path / "m").meta["training"]["batch_size"] == 200
    res = runner.invoke(cli(), args + ["--set", "nonsense=1"])
    assert res.exit_code == 2 and "KEY one of hidden, epochs" in _text(res)
    res = runner.invoke(cli(), args + ["--width", "4"])
    assert res.exit_code == 2 and "--width does not apply to --arch mlp" in _text(res)


def test_cli_bad_dataset_exits_like_dataset_info(tmp_path):
    """The same bad dataset gives the same exit code in `dataset info` and `train`."""
    from nnsph.cli.main import app

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metadata.json").write_text("{not json")
    runner = CliRunner()
    info = runner.invoke(app, ["dataset", "info", str(bad)])
    trained = runner.invoke(app, ["train", str(bad), "--out", str(tmp_path / "m"), "--no-progress"])
    assert info.exit_code == trained.exit_code == 2
    assert "invalid JSON" in info.output and "invalid JSON" in trained.output


def test_set_parses_a_tuple_in_any_common_spelling_and_names_the_syntax():
    import typer

    from nnsph.cli.train import _parse_value

    for text in ("8,16,32,64", "[8, 16, 32, 64]", "(8, 16, 32, 64)"):
        assert _parse_value("widths", text, (8, 16, 32)) == (8, 16, 32, 64)
    with pytest.raises(typer.BadParameter, match=r"widths=a,b: expected a value like 8,16,32"):
        _parse_value("widths", "a,b", (8, 16, 32))
