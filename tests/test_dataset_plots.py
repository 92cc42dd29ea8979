"""`nnsph dataset info|plot` and the Figure 5.12 histogram helpers on small synthetic datasets."""

import numpy as np
import pytest
from matplotlib.image import imread
from typer.testing import CliRunner

from nnsph.cli.main import app
from nnsph.data.dataset import DatasetError, split_by_simulation, write_dataset
from nnsph.data.plots import (
    dataset_summary,
    normalized_forces,
    normalized_pressures,
    plot_dataset,
    plot_pressure_histograms,
    pressure_columns,
)
from nnsph.grid.features import FEATURE_ORDER

SHARDS_INFO = [
    {"file": "shard-0000.h5", "scene": "resting_fluid", "seed": 11, "gravity_multiplier": 1.5, "rotations": [0, 90],
     "samples": 128},
    {"file": "shard-0001.h5", "scene": "dam_break", "seed": 12, "gravity_multiplier": 2.0, "rotations": [0],
     "samples": 128},
    {"file": "shard-0002.h5", "scene": "falling_fluid", "seed": 13, "samples": 44},
]
runner = CliRunner()


def make_dataset(path, source="pseudo", n=300, n_sims=6, seed=0, shards_info=True):
    rng = np.random.default_rng(seed)
    pressure = rng.random((n, 9)) * 400.0
    pressure[rng.random((n, 9)) < 0.3] = 0.0  # many exact zeros, as near the free surface
    pressure[:20, 4] = 500.0  # the bound: pressure_max = 500
    flags = (rng.random((n, 9)) > 0.2).astype(np.float64)
    features = np.concatenate([pressure, flags], axis=1)
    targets = rng.normal(size=(n, 2)) * 3.0
    sim = np.repeat(np.arange(n_sims), n // n_sims)
    spec = {"feature_order": list(FEATURE_ORDER), "cell_size": 1.0, "kernel": "cubic_spline", "support": 2.0, "pressure_source": source,
            "rest_density": 1000.0, "p0": 1000.0, "gamma": 7.0}
    if shards_info:
        spec["shards_info"] = SHARDS_INFO
    meta = write_dataset(path, features, targets, sim, np.arange(n) % 7, spec, shard_rows=128)
    return meta, features.astype(np.float32), targets.astype(np.float32), sim


def test_summary_counts_and_split(tmp_path):
    meta, _, _, sim = make_dataset(tmp_path / "ds")
    s = dataset_summary(tmp_path / "ds")
    train, test = split_by_simulation(sim, meta)
    assert s["samples"] == 300 and s["sims"] == 6
    assert (s["train_samples"], s["test_samples"]) == (int(train.sum()), int(test.sum()))
    assert s["test_samples"] == 50 and s["test_sims"] == [3]  # round(0.15 * 6) = 1 sim, position 3
    assert s["normalization"]["pressure_max"] == pytest.approx(500.0)
    assert s["pressure_source"] == "pseudo" and s["spec"]["kernel"] == "cubic_spline"
    assert s["shards_info"] == SHARDS_INFO and s["problems"] == []


def test_info_cli_prints_counts_and_shards(tmp_path):
    make_dataset(tmp_path / "ds")
    r = runner.invoke(app, ["dataset", "info", str(tmp_path / "ds")], env={"COLUMNS": "250"})
    assert r.exit_code == 0, r.output
    out = r.output
    for text in ("300", "250 samples, 5 sims", "50 samples, 1 sims", "pressure_max", "500", "pseudo",
                 "cubic_spline", "resting_fluid", "dam_break", "falling_fluid", "seed", "11", "13",
                 "gravity_multiplier", "rotations", "[0, 90]"):
        assert text in out, f"{text!r} missing from:\n{out}"


def test_info_without_shards_info(tmp_path):
    make_dataset(tmp_path / "ds", shards_info=False)
    r = runner.invoke(app, ["dataset", "info", str(tmp_path / "ds")], env={"COLUMNS": "250"})
    assert r.exit_code == 0, r.output
    assert "no per-shard scene/seed info" in r.output and "shard-0000.h5" in r.output
    assert "resting_fluid" not in r.output


def test_normalized_values_and_subsampling(tmp_path):
    _, features, targets, _ = make_dataset(tmp_path / "ds")
    centre = normalized_pressures(tmp_path / "ds", "centre", max_rows=None)
    np.testing.assert_allclose(centre, features[:, 4] / 500.0, rtol=1e-6)
    every = normalized_pressures(tmp_path / "ds", "all", max_rows=None)
    assert every.shape == (300 * 9,) and every.max() == pytest.approx(1.0) and every.min() == 0.0
    np.testing.assert_allclose(every, (features[:, :9] / 500.0).ravel(), rtol=1e-6)
    # 300 rows over shards of 128, 128, 44; stride ceil(300 / 100) = 3 in each shard
    sub = normalized_pressures(tmp_path / "ds", "centre", max_rows=100)
    expected = np.concatenate([features[a:b:3, 4] for a, b in ((0, 128), (128, 256), (256, 300))]) / 500.0
    np.testing.assert_allclose(sub, expected, rtol=1e-6)
    forces = normalized_forces(tmp_path / "ds", max_rows=None)
    assert np.hypot(forces[:, 0], forces[:, 1]).max() == pytest.approx(1.0)
    np.testing.assert_allclose(forces * np.hypot(*targets.T).max(), targets, rtol=1e-5, atol=1e-6)
    assert pressure_columns({"feature_order": FEATURE_ORDER}, "centre") == [4]
    assert pressure_columns({"feature_order": FEATURE_ORDER}) == list(range(9))
    for name in ("p", "pressure"):  # both spellings of the pressure quantity, with or without signs
        for fmt in ("{a:+d},{b:+d}", "{a},{b}"):
            order = ["flag[0,0]"] + [f"{name}[{fmt.format(a=a, b=b)}]" for a in (-1, 0, 1) for b in (-1, 0, 1)]
            assert pressure_columns({"feature_order": order}, "centre") == [5]
            assert pressure_columns({"feature_order": order}) == list(range(1, 10))
    with pytest.raises(DatasetError, match="no pressure"):
        pressure_columns({"feature_order": ["flag[+0,+0]"]})


def test_plot_writes_pngs(tmp_path):
    make_dataset(tmp_path / "ds")
    paths = plot_dataset(tmp_path / "ds", tmp_path / "plots", max_rows=100)
    assert [p.name for p in paths] == ["pressure_hist.png", "force_hist.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    assert not list((tmp_path / "plots").glob("*.tmp"))
    r = runner.invoke(app, ["dataset", "plot", str(tmp_path / "ds"), "--column", "centre", "--linear"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "ds" / "plots" / "pressure_hist.png").stat().st_size > 5000
    assert (tmp_path / "ds" / "plots" / "force_hist.png").stat().st_size > 5000


def test_side_by_side_histograms(tmp_path):
    make_dataset(tmp_path / "pseudo", "pseudo", seed=1)
    make_dataset(tmp_path / "actual", "actual", seed=2)
    one = plot_pressure_histograms({"pseudo": tmp_path / "pseudo"}, tmp_path / "one.png")
    two = plot_pressure_histograms({"pseudo": tmp_path / "pseudo", "actual": tmp_path / "actual"},
                                   tmp_path / "two.png", column="centre")
    w1, w2 = imread(one).shape[1], imread(two).shape[1]
    assert w2 > 1.8 * w1  # one column of panels per dataset
    with pytest.raises(ValueError):
        plot_pressure_histograms({}, tmp_path / "none.png")


def test_missing_and_corrupt_datasets_are_clear_errors(tmp_path):
    r = runner.invoke(app, ["dataset", "info", str(tmp_path / "nope")])
    assert r.exit_code == 2 and "not found" in r.output
    r = runner.invoke(app, ["dataset", "plot", str(tmp_path / "nope")])
    assert r.exit_code == 2 and "not found" in r.output
    with pytest.raises(DatasetError):
        plot_pressure_histograms({"x": tmp_path / "nope"}, tmp_path / "x.png")

    make_dataset(tmp_path / "ds")
    (tmp_path / "ds" / "shard-0001.h5").write_bytes(b"garbage, not HDF5")
    r = runner.invoke(app, ["dataset", "info", str(tmp_path / "ds")])
    assert r.exit_code == 2 and "shard-0001.h5" in r.output and "corrupt" in r.output
    (tmp_path / "ds" / "shard-0001.h5").unlink()
    r = runner.invoke(app, ["dataset", "plot", str(tmp_path / "ds")])
    assert r.exit_code == 2 and "missing" in r.output

    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "metadata.json").write_text("{not json")
    r = runner.invoke(app, ["dataset", "info", str(tmp_path / "bad")])
    assert r.exit_code == 2 and "invalid JSON" in r.output
