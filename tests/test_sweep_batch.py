"""The sweep trains a structured model's seeds together with the same results as alone."""

import json

import pytest
import torch

from hybridsmm.exceptions import DataError
from hybridsmm.experiments import generalization, sweep


def test_batched_generalization_equals_one_at_a_time(tmp_path):
    kw = dict(epochs=3, patience=None, n_test=256, keep_history=True, progress=False)
    together = generalization.run_generalization_batch("cartpole", "smmc", 96, [0, 1], **kw)
    for seed, res in zip([0, 1], together, strict=True):
        alone = generalization.run_generalization("cartpole", "smmc", 96, seed, **kw)
        torch.testing.assert_close(
            torch.tensor(res["training"]["history"]["val_loss"]),
            torch.tensor(alone["training"]["history"]["val_loss"]),
            rtol=1e-9,
            atol=0,
        )
        assert res["metrics"]["test_mse"] == pytest.approx(alone["metrics"]["test_mse"], rel=1e-8)
        assert res["training"]["batched_with"] == 2


def test_sweep_groups_seeds_of_structured_models_only(tmp_path):
    cells = [
        sweep.Cell("generalization", {"system": "cartpole", "model": m, "n_train": 64, "seed": s})
        for m in ("smmc", "bbnn")
        for s in (0, 1, 2)
    ]
    units = sweep._units(cells, batch=True)
    sizes = sorted(len(u) for u in units)
    assert sizes == [1, 1, 1, 3]
    assert all(len(u) == 1 for u in sweep._units(cells, batch=False))


def test_batched_sweep_writes_every_cell_and_resumes(tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(
        '[study]\nname = "t"\n[generalization]\nsystems = ["cartpole"]\nmodels = ["smmc"]\n'
        "sizes = [64]\nseeds = [0, 1]\nepochs = 2\nn_test = 128\n"
    )
    st = sweep.load_study(study)
    counts = sweep.run_study(st, tmp_path / "r", workers=1, progress=False)
    assert counts == {"done": 2, "skipped": 0, "failed": 0}
    files = sorted((tmp_path / "r" / "generalization").glob("*.json"))
    assert len(files) == 2
    seeds = {json.loads(f.read_text())["result"]["config"]["seed"] for f in files}
    assert seeds == {0, 1}
    again = sweep.run_study(st, tmp_path / "r", workers=1, progress=False)
    assert again == {"done": 0, "skipped": 2, "failed": 0}


def test_fig2_preset_is_the_committed_study_smallest_sizes_first():
    st = sweep.load_study("fig2")
    gen = [c for c in st.cells if c.kind == "generalization"]
    # systems x models x sizes x seeds x (raw, periodic), then Table 1's extra models:
    # seeds 3 and 4 at N = 8192 on its three systems, and the cart-pole BBNN-32768 x 5
    assert len(gen) == 4 * 2 * 6 * 3 * 2 + 3 * 2 * 2 + 5
    sizes = [c.params["n_train"] for c in sweep._order(gen)]
    assert sizes == sorted(sizes) and sizes[0] == 256 and sizes[-1] == 32768
    assert {c.params.get("periodic", False) for c in gen} == {False, True}
    # Table 1's swing-ups: 3 systems x (SMM-C, BBNN) x 5 seeds, the true model once per
    # system, BBNN-32768 x 5; each loads the weights of a generalization cell of the study
    swing = [c for c in st.cells if c.kind == "swingup"]
    assert len(swing) == 3 * 2 * 5 + 3 + 5
    trained = {
        (c.params["system"], c.params["model"], c.params["n_train"], c.params["seed"])
        for c in gen
        if not c.params.get("periodic", False)
    }
    for c in swing:
        p = c.params
        if p["model"] != "true":
            assert (p["system"], p["model"], p["n_train"], p["seed"]) in trained, p
            assert p["epochs"] == 2000 and p["grid"] == "paper"
    assert [c.kind for c in sweep._order(st.cells)][-len(swing) :] == ["swingup"] * len(swing)


def test_compiled_sweep_trains_cells_alone_with_unchanged_ids(tmp_path, monkeypatch):
    """run_study(compile=True): every generalization cell trains alone with
    TrainingConfig(compile=True) (recorded in its result), under the same id as without, so a
    study started uncompiled resumes compiled. torch.compile is replaced by the identity
    here (the compiled numerics are tested in test_training.py)."""
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: fn)
    study = tmp_path / "s.toml"
    study.write_text(
        '[study]\nname = "t"\n[generalization]\nsystems = ["cartpole"]\nmodels = ["smmc"]\n'
        "sizes = [64]\nseeds = [0, 1, 2]\nepochs = 2\nn_test = 128\n"
    )
    st = sweep.load_study(study)
    plain = sweep.run_study(
        sweep.Study(st.name, st.cells[:1]), tmp_path / "r", workers=1, progress=False
    )
    assert plain["done"] == 1
    counts = sweep.run_study(st, tmp_path / "r", workers=1, progress=False, compile=True)
    assert counts == {"done": 2, "skipped": 1, "failed": 0}
    recs = [json.loads(f.read_text()) for f in (tmp_path / "r" / "generalization").glob("*.json")]
    assert sorted(r["cell"]["id"] for r in recs) == sorted(c.id for c in st.cells)
    flags = {r["result"]["config"]["seed"]: r["result"]["config"]["training"]["compile"] for r in recs}  # fmt: skip
    assert flags == {0: False, 1: True, 2: True}
    assert all(r["result"]["training"]["batched_with"] == 1 for r in recs if r["result"]["config"]["seed"])  # fmt: skip


def test_study_files_take_training_config_fields_but_not_runtime_options(tmp_path):
    base = (
        '[study]\nname = "t"\n[generalization]\nsystems = ["cartpole"]\nmodels = ["bbnn"]\n'
        "sizes = [64]\nseeds = [0]\nepochs = 2\n"
    )
    ok = tmp_path / "ok.toml"
    ok.write_text(base + "lr = 0.002\nbatch_size = 32\n")
    (cell,) = sweep.load_study(ok).cells
    assert cell.params["lr"] == 0.002 and cell.params["batch_size"] == 32
    bad = tmp_path / "bad.toml"
    bad.write_text(base + "compile = true\n")
    with pytest.raises(DataError, match="compile"):
        sweep.load_study(bad)
