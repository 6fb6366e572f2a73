"""The experiments' files: trained models record what they were trained on; the results
store keeps one record per cell and reads each quantity under one key."""

from __future__ import annotations

import json

import pytest
import torch

from hybridsmm.builders import build_model
from hybridsmm.exceptions import CheckpointError, DataError, HybridSMMError
from hybridsmm.experiments import artifacts
from hybridsmm.experiments.sweep import Cell
from hybridsmm.systems import load

torch.set_num_threads(1)


def test_trained_model_round_trips_and_refuses_another_system_or_variant(tmp_path):
    cartpole = load("cartpole")
    torch.manual_seed(0)
    net = build_model("bbnn", cartpole, hidden=(8,)).double()
    path = artifacts.save_trained_model(
        net, tmp_path / "m.pt", kind="bbnn", system=cartpole, hidden=(8,)
    )
    blob = torch.load(path, weights_only=True)
    assert blob["format"] == artifacts.MODEL_FORMAT
    assert blob["trained_on"] == {
        "system": "cartpole",
        "variant": "paper",
        "nq": 2,
        "nu": 1,
        "angle_mask": [False, True],
    }
    back = artifacts.load_trained_model("bbnn", cartpole, path)
    x = torch.randn(5, 4, dtype=torch.float64)
    u = torch.randn(5, 1, dtype=torch.float64)
    torch.testing.assert_close(back.acceleration(x[:, :2], x[:, 2:], u),
                               net.acceleration(x[:, :2], x[:, 2:], u), rtol=0, atol=0)  # fmt: skip
    with pytest.raises(CheckpointError, match="variant 'paper' \\(asked: 'friction'\\)"):
        artifacts.load_trained_model("bbnn", load("cartpole", "friction"), path)
    with pytest.raises(CheckpointError, match="system 'cartpole' \\(asked: 'acrobot'\\)"):
        artifacts.load_trained_model("bbnn", load("acrobot"), path)
    # a file from before the training record (weights and build only) is refused: it would
    # load as well for the Furuta pendulum (same nq, nu), and nothing could tell
    old = tmp_path / "old.pt"
    torch.save({"model_state": blob["model_state"], "build": blob["build"]}, old)
    with pytest.raises(CheckpointError, match="do not record the system"):
        artifacts.load_trained_model("bbnn", load("furuta"), old)


def test_result_store_has_put_records(tmp_path, caplog):
    store = artifacts.ResultStore(tmp_path / "res")
    a = Cell("swingup", {"system": "cartpole", "model": "true", "seed": 0, "n_train": 0})
    b = Cell("swingup", {"system": "furuta", "model": "true", "seed": 0, "n_train": 0})
    assert not store.has(a) and store.records("swingup") == []
    record = {"cell": {"kind": a.kind, "id": a.id, "params": dict(a.params)},
              "result": {"J": 1e-3, "final_distance": 0.5}}  # fmt: skip
    path = store.put(a, record)
    assert path == tmp_path / "res" / "swingup" / f"{a.id}.json"
    assert store.has(a) and not store.has(b)
    store.path(b).write_text("{ truncated")  # a killed writer of another tool
    assert not store.has(b)
    assert store.records("swingup") == [json.loads(path.read_text())]
    assert "unreadable" in caplog.text
    (rec,) = store.records("swingup")
    assert artifacts.record_value(rec, "J") == 1e-3
    assert artifacts.record_value(rec, "cost") is None  # one key name per quantity
    assert artifacts.record_params(rec)["system"] == "cartpole"


def test_save_and_load_results(tmp_path):
    res = {"experiment": "swingup", "config": {"system": "cartpole"}, "J": None}
    p = artifacts.save_result(res, tmp_path / "r.json")
    assert artifacts.load_results([p], "swingup") == [res]
    with pytest.raises(HybridSMMError, match="exists"):
        artifacts.save_result(res, p, overwrite=False)
    with pytest.raises(DataError, match="not a generalization result"):
        artifacts.load_results([p])
    with pytest.raises(DataError, match="cannot read"):
        artifacts.load_results([tmp_path / "missing.json"])
    assert artifacts.record_value(res, "J") is None
