"""model.pt: round trip, predictions in physical units, spec checks, corrupt and foreign files."""

import json
import math

import numpy as np
import pytest
import torch

from nnsph.grid.features import FEATURE_ORDER
from nnsph.models.mlp import MLP, xavier_init_
from nnsph.models.modelfile import (
    ModelFileError,
    ModelSpecError,
    check_spec,
    load_model,
    save_model,
    spec_from_metadata,
)

SPEC = {"cell_size": 1.0, "kernel": "cubic_spline", "support": 2.0, "pressure_source": "pseudo",
        "rest_density": 1000.0, "p0": 1000.0, "gamma": 7.0, "feature_order": list(FEATURE_ORDER)}
DIVISORS = [250.0] * 9 + [1.0] * 9
FORCE_MAX = 40.0


def meta():
    return {"feature_spec": SPEC, "normalization": {"feature_divisors": DIVISORS, "force_max": FORCE_MAX,
                                                     "pressure_max": 250.0},
            "training": {"epochs": 3}, "nnsph_version": "0.1.0", "dataset_hash": "ab" * 32}


@pytest.fixture
def saved(tmp_path):
    net = MLP(18)
    xavier_init_(net, torch.Generator().manual_seed(0))
    return net, save_model(tmp_path / "m", net, meta())


def features(n=64, seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.random((n, 9)) * 300, rng.random((n, 9)) > 0.3], axis=1)


def test_round_trip_identical_predictions(saved):
    net, path = saved
    assert path.name == "model.pt"
    for where in (path, path.parent):  # MODEL_DIR or the file itself
        model = load_model(where)
        assert not model.net.training
        assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), model.net.state_dict().values()))
        f = features()
        got = model.predict(f)
        with torch.no_grad():
            want = net(torch.tensor(f, dtype=torch.float32) / torch.tensor(DIVISORS)).double().numpy() * FORCE_MAX
        assert got.shape == (64, 2) and got.dtype == np.float64
        np.testing.assert_array_equal(got, want)
    assert model.meta["architecture"] == {"type": "mlp", "layers": [18, 20, 20, 20, 2], "activation": "tanh"}
    assert model.meta["feature_spec"] == SPEC and model.meta["training"] == {"epochs": 3}


def test_predict_rejects_wrong_width(saved):
    with pytest.raises(ValueError, match=r"shape \(n, 18\)"):
        load_model(saved[1]).predict(np.zeros((3, 17)))


def test_file_has_only_plain_data(saved):
    payload = torch.load(saved[1], weights_only=True)
    assert payload["format"] == "nnsph-model" and payload["format_version"] == 2
    json.dumps(payload["meta"])  # plain JSON


def test_check_spec():
    check_spec(meta(), {**SPEC, "cell_size": 1.0 + 1e-12})
    with pytest.raises(ModelSpecError, match=r"pressure_source: model has 'pseudo', expected 'actual'") as err:
        check_spec(meta(), {"pressure_source": "actual", "gamma": 7.0})
    assert [m[0] for m in err.value.mismatches] == ["pressure_source"]
    both = r"cell_size: model has 1.0, expected 0.5.*gamma: model has 7.0, expected 1.0"
    with pytest.raises(ModelSpecError, match=both):
        check_spec(meta(), {"cell_size": 0.5, "gamma": 1.0})
    with pytest.raises(ModelSpecError, match="feature_order"):
        check_spec(meta(), {"feature_order": list(reversed(FEATURE_ORDER))})
    with pytest.raises(ModelSpecError, match="grid_size: model has '<missing>', expected 64"):
        check_spec(meta(), {"grid_size": 64})


def test_spec_from_metadata():
    md = {k: v for k, v in SPEC.items() if k != "support"} | {"cell_size": 0.5, "counts": {}}
    assert spec_from_metadata(md)["support"] == 1.0  # 2 h, h = cell_size
    del md["gamma"]
    with pytest.raises(KeyError, match="'gamma'"):
        spec_from_metadata(md)


def test_save_rejects_incomplete_meta(tmp_path):
    with pytest.raises(ValueError, match="feature_divisors"):
        save_model(tmp_path / "model.pt", MLP(18), {**meta(), "normalization": {"force_max": 1.0}})
    with pytest.raises(ValueError, match="feature_spec"):
        save_model(tmp_path / "model.pt", MLP(18), {k: v for k, v in meta().items() if k != "feature_spec"})


class NotPlainData:
    pass


@pytest.mark.parametrize("kind, message", [
    ("random", "not an nnsph model file"),
    ("json", "not an nnsph model file"),
    ("truncated", "not an nnsph model file"),
    ("no_format_key", "no format 'nnsph-model' marker"),
    ("pickled_class", "unreadable model file"),
    ("wrong_version", "format version 99"),
    ("bad_state", "inconsistent model file"),
    ("bad_arch", "unsupported architecture"),
])
def test_corrupt_or_foreign_files(saved, kind, message):
    path = saved[1]
    good = torch.load(path, weights_only=True)
    if kind == "random":
        path.write_bytes(np.random.default_rng(0).bytes(4096))
    elif kind == "json":
        path.write_text(json.dumps({"format": "nnsph-model"}))
    elif kind == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) * 2 // 3])
    elif kind == "no_format_key":
        torch.save({"state_dict": good["state_dict"]}, path)
    elif kind == "pickled_class":
        torch.save({"format": "nnsph-model", "x": NotPlainData()}, path)
    elif kind == "wrong_version":
        torch.save({**good, "format_version": 99}, path)
    elif kind == "bad_state":
        torch.save({**good, "state_dict": {"linears.0.weight": torch.zeros(3, 3)}}, path)
    elif kind == "bad_arch":
        torch.save({**good, "meta": {**good["meta"], "architecture": {"type": "cnn"}}}, path)
    with pytest.raises(ModelFileError, match=message) as err:
        load_model(path)
    assert str(path) in str(err.value)
    # No torch/unpickler traceback chained onto the message.
    assert err.value.__cause__ is None and (err.value.__context__ is None or err.value.__suppress_context__)


def test_missing_file(tmp_path):
    with pytest.raises(ModelFileError, match="model.pt: model file not found"):
        load_model(tmp_path)


def test_nan_costs_survive_meta(tmp_path):
    path = save_model(tmp_path, MLP(18, (4,)), {**meta(), "training": {"final_test_cost": math.nan}})
    assert math.isnan(load_model(path).meta["training"]["final_test_cost"])
