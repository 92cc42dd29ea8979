"""Dataset folder layer: shards, metadata, corrupt-file errors, split by simulation."""

import json

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nnsph.data.dataset import (
    FEATURE_COUNT,
    REQUIRED_KEYS,
    DatasetError,
    choose_test_sims,
    dataset_hash,
    feature_divisors,
    load_dataset,
    normalization_bounds,
    read_metadata,
    split_by_simulation,
    write_dataset,
    write_metadata,
    write_shard,
)
from nnsph.grid.features import FEATURE_ORDER  # the real column names ("pressure[-1,+0]", "flag[...]")

SPEC = {"cell_size": 1.0, "kernel": "cubic_spline", "pressure_source": "pseudo",
        "rest_density": 1000.0, "p0": 1000.0, "gamma": 7.0, "feature_order": FEATURE_ORDER}


def samples(n=300, n_sims=3, seed=0):
    rng = np.random.default_rng(seed)
    features = np.concatenate([rng.random((n, 9)) * 50, rng.random((n, 9)) > 0.2], axis=1).astype(np.float32)
    targets = rng.normal(size=(n, 2)).astype(np.float32)
    sim = np.repeat(np.arange(n_sims), -(-n // n_sims))[:n]
    frame = np.arange(n) % 7
    return features, targets, sim, frame


def test_round_trip_over_shards(tmp_path):
    f, t, s, fr = samples(300)
    meta = write_dataset(tmp_path, f, t, s, fr, SPEC, shard_rows=128)
    assert meta["shards"] == ["shard-0000.h5", "shard-0001.h5", "shard-0002.h5"]
    assert meta["counts"]["samples"] == 300 and meta["counts"]["sims"] == 3
    assert meta["feature_order"] == list(FEATURE_ORDER) and len(FEATURE_ORDER) == FEATURE_COUNT
    ds = load_dataset(tmp_path)
    assert len(ds) == 300
    assert ds.features.dtype == np.float32 and ds.targets.dtype == np.float32
    assert ds.sim.dtype == np.int64 and ds.frame.dtype == np.int64
    np.testing.assert_array_equal(ds.features, f)
    np.testing.assert_array_equal(ds.targets, t)
    np.testing.assert_array_equal(ds.sim, s)
    np.testing.assert_array_equal(ds.frame, fr)
    assert ds.metadata == read_metadata(tmp_path)
    assert not list(tmp_path.glob("*.tmp"))


def test_shard_is_chunked_compressed_with_attrs(tmp_path):
    f, t, s, fr = samples(50)
    write_shard(tmp_path / "shard-0000.h5", f, t, s, fr, attrs={"scene": "dam", "gravity": 5.0})
    with h5py.File(tmp_path / "shard-0000.h5") as h:
        assert h["features"].chunks is not None and h["features"].compression == "lzf"
        assert h["features"].shape == (50, 18) and h["sim"].shape == (50,)
        assert h.attrs["scene"] == "dam" and h.attrs["gravity"] == 5.0
    assert not (tmp_path / "shard-0000.h5.tmp").exists()


def test_empty_shard_round_trips(tmp_path):
    f, t, s, fr = samples(0)
    write_dataset(tmp_path, f, t, s, fr, SPEC)
    assert len(load_dataset(tmp_path)) == 0


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: {**a, "features": a["features"][:, 0]}, "features"),
        (lambda a: {**a, "targets": a["targets"][:-1]}, "targets"),
        (lambda a: {**a, "sim": a["sim"].astype(float)}, "sim"),
        (lambda a: {**a, "features": np.where(np.eye(10, 18, dtype=bool), np.nan, a["features"])}, "finite"),
    ],
)
def test_write_shard_rejects_bad_arrays(tmp_path, change, message):
    f, t, s, fr = samples(10)
    a = change({"features": f, "targets": t, "sim": s, "frame": fr})
    with pytest.raises(ValueError, match=message):
        write_shard(tmp_path / "x.h5", a["features"], a["targets"], a["sim"], a["frame"])


def test_metadata_missing_file(tmp_path):
    with pytest.raises(DatasetError, match="metadata.json.*not found"):
        read_metadata(tmp_path)


def test_metadata_bad_json(tmp_path):
    (tmp_path / "metadata.json").write_text('{"shards": [,]}')
    with pytest.raises(DatasetError, match=r"metadata.json: invalid JSON at line 1 column"):
        read_metadata(tmp_path)


@pytest.mark.parametrize("key", REQUIRED_KEYS)
def test_metadata_missing_key_is_named(tmp_path, key):
    f, t, s, fr = samples(20)
    meta = write_dataset(tmp_path, f, t, s, fr, SPEC)
    del meta[key]
    (tmp_path / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=rf"metadata.json: missing required key '{key}'"):
        read_metadata(tmp_path)
    with pytest.raises(DatasetError, match=key):
        write_metadata(tmp_path, meta)


def test_metadata_bad_normalization(tmp_path):
    f, t, s, fr = samples(20)
    meta = write_dataset(tmp_path, f, t, s, fr, SPEC)
    meta["normalization"]["force_max"] = 0.0
    (tmp_path / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="force_max"):
        read_metadata(tmp_path)


def _dataset(tmp_path, n=200):
    f, t, s, fr = samples(n)
    write_dataset(tmp_path, f, t, s, fr, SPEC, shard_rows=100)
    return tmp_path / "shard-0001.h5"


def test_missing_shard_is_named(tmp_path):
    _dataset(tmp_path).unlink()
    with pytest.raises(DatasetError, match=r"shard-0001\.h5: shard listed in metadata.json is missing"):
        load_dataset(tmp_path)


def test_truncated_shard_is_named(tmp_path):
    shard = _dataset(tmp_path)
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"shard-0001\.h5: cannot be read as HDF5"):
        load_dataset(tmp_path)


def test_foreign_shard_is_named(tmp_path):
    _dataset(tmp_path).write_text("not hdf5 at all")
    with pytest.raises(DatasetError, match=r"shard-0001\.h5: cannot be read as HDF5"):
        load_dataset(tmp_path)


def _rewrite(shard, name, data):
    with h5py.File(shard, "a") as h:
        del h[name]
        if data is not None:
            h[name] = data


@pytest.mark.parametrize(
    "name, data, message",
    [
        ("targets", None, "missing dataset 'targets'"),
        ("features", np.zeros((100, 17), np.float32),
         r"dataset 'features' has shape \(100, 17\), expected \(N, 18\)"),
        ("features", np.zeros((100, 18), np.float64), "dataset 'features' has dtype float64, expected float32"),
        ("sim", np.zeros(100, np.float32), "dataset 'sim' has dtype float32, expected an integer"),
        ("frame", np.zeros(99, np.int64), "dataset 'frame' has 99 rows, 'features' has 100"),
        ("targets", np.full((100, 2), np.inf, np.float32), "features or targets contain NaN or infinity"),
    ],
)
def test_malformed_shard_is_named(tmp_path, name, data, message):
    shard = _dataset(tmp_path)
    _rewrite(shard, name, data)
    with pytest.raises(DatasetError, match=rf"shard-0001\.h5: {message}"):
        load_dataset(tmp_path)


def test_sample_count_mismatch(tmp_path):
    _dataset(tmp_path)
    meta = read_metadata(tmp_path)
    meta["shards"] = meta["shards"][:1]
    write_metadata(tmp_path, meta)
    with pytest.raises(DatasetError, match="counts.samples is 200 but the shards hold 100"):
        load_dataset(tmp_path)


def test_dataset_hash_tracks_metadata(tmp_path):
    _dataset(tmp_path)
    h = dataset_hash(tmp_path)
    assert h == dataset_hash(tmp_path) and len(h) == 64
    meta = read_metadata(tmp_path)
    meta["p0"] = 2000.0
    write_metadata(tmp_path, meta)
    assert dataset_hash(tmp_path) != h


def test_feature_divisors_and_bounds():
    f, t, _, _ = samples(100)
    bounds = normalization_bounds(f, t, FEATURE_ORDER)
    assert bounds["pressure_max"] == pytest.approx(np.abs(f[:, :9]).max())
    assert bounds["force_max"] == pytest.approx(np.linalg.norm(t.astype(np.float64), axis=1).max())
    div = feature_divisors({"feature_order": list(FEATURE_ORDER), "normalization": bounds})
    np.testing.assert_allclose(div, [bounds["pressure_max"]] * 9 + [1.0] * 9)
    div = feature_divisors({"feature_order": ["pressure[0,0]", "flag[0,0]"], "normalization": bounds})
    np.testing.assert_allclose(div, [bounds["pressure_max"], 1.0])
    with pytest.raises(DatasetError, match="'velocity_max'"):
        feature_divisors({"feature_order": ["velocity[0,0]"], "normalization": bounds})


@pytest.mark.parametrize("n_sims, n_test", [(1, 0), (2, 1), (6, 1), (12, 2), (20, 3)])
def test_default_split_sizes(n_sims, n_test):
    sim = np.repeat(np.arange(n_sims) * 3 + 5, 4)
    train, test = split_by_simulation(sim, {})
    assert len(choose_test_sims(sim, {})) == n_test
    assert set(sim[test]).isdisjoint(sim[train])
    assert train.any()
    assert test.any() == (n_sims >= 2)


def test_explicit_split():
    sim = np.repeat(np.arange(5), 3)
    train, test = split_by_simulation(sim, {"split": {"test_sims": [1, 3]}})
    assert sorted(set(sim[test])) == [1, 3] and sorted(set(sim[train])) == [0, 2, 4]
    assert choose_test_sims(sim, {"split": {"test_sims": None, "test_fraction": 0.4}}) == [1, 3]
    with pytest.raises(DatasetError, match=r"not in the data: \[9\]"):
        split_by_simulation(sim, {"split": {"test_sims": [9]}})
    with pytest.raises(DatasetError, match="no simulation for training"):
        split_by_simulation(sim, {"split": {"test_sims": list(range(5))}})


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 40), min_size=1, max_size=200), st.floats(0.0, 1.0))
def test_split_never_shares_a_simulation(sims, fraction):
    sim = np.array(sims)
    meta = {"split": {"test_fraction": fraction}}
    train, test = split_by_simulation(sim, meta)
    assert np.all(train ^ test)
    assert set(sim[train]).isdisjoint(sim[test])
    if len(set(sims)) >= 2:
        assert train.any() and test.any()
    # Deterministic, and independent of sample order.
    assert choose_test_sims(sim[::-1], meta) == choose_test_sims(sim, meta)
