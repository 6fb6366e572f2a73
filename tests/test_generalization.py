"""Generalisation experiment (paper Fig. 2): run, JSON results, plot and CLI subcommand."""

from __future__ import annotations

import json
import math

import pytest
import torch

from hybridsmm.cli import build_parser
from hybridsmm.exceptions import DataError
from hybridsmm.experiments import generalization as gen
from hybridsmm.experiments.artifacts import save_result

torch.set_num_threads(1)
TINY = dict(epochs=3, n_test=256, hidden=(8, 8), progress=False)


def test_run_returns_a_complete_json_result(tmp_path):
    res = gen.run_generalization("cartpole", "smmc", n_train=64, seed=1, **TINY)
    c, m = res["config"], res["metrics"]
    assert (c["system"], c["model"], c["n_train"], c["n_fit"], c["n_val"]) == (
        "cartpole",
        "smmc",
        64,
        58,
        6,
    )
    assert c["n_test"] == 256 and c["training"]["epochs"] == 3 and c["training"]["seed"] == 1
    assert math.isfinite(m["test_mse"]) and m["test_mse"] == m["mse"] and len(m["per_dim_mse"]) == 4
    assert len(res["training"]["history"]["val_loss"]) == 3
    assert res["timings"]["train_s"] > 0 and res["timings"]["threads"] >= 1
    path = save_result(res, tmp_path / "r.json")
    assert json.loads(path.read_text()) == json.loads(json.dumps(res))
    again = gen.run_generalization("cartpole", "smmc", n_train=64, seed=1, **TINY)
    assert again["metrics"]["test_mse"] == res["metrics"]["test_mse"]  # seeded end to end


def test_plot_from_result_files(tmp_path):
    paths = []
    for model in ("smmc", "bbnn"):
        for n in (32, 64):
            for seed in (0, 1):
                r = gen.run_generalization("furuta", model, n_train=n, seed=seed, **TINY)
                paths.append(save_result(r, tmp_path / f"{model}_{n}_{seed}.json"))
    out = gen.plot_generalization(paths, tmp_path / "fig.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(DataError, match="not a generalization result"):
        gen.plot_generalization([bad], tmp_path / "x.png")


def test_cli_subcommand(tmp_path, capsys):
    parser = build_parser()
    out = tmp_path / "cli.json"
    args = parser.parse_args(
        [
            "generalization",
            "--system",
            "furuta",
            "--model",
            "bbnn",
            "--n-train",
            "40",
            "--epochs",
            "2",
            "--n-test",
            "100",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    assert args.func(args) == 0
    res = json.loads(out.read_text())
    assert res["config"]["model"] == "bbnn" and res["config"]["epochs"] == 2
    assert "test MSE" in capsys.readouterr().out
    args = parser.parse_args(
        ["generalization", "--plot", str(out), "--png", str(tmp_path / "p.png")]
    )
    assert args.func(args) == 0 and (tmp_path / "p.png").is_file()
    with pytest.raises(SystemExit):
        parser.parse_args(["generalization", "--model", "nonsense"])


def test_true_model_needs_no_training():
    res = gen.run_generalization("furuta", "true", n_train=32, epochs=5, n_test=128, progress=False)
    assert res["metrics"]["test_mse"] < 1e-20 and res["training"]["epochs_run"] == 0
