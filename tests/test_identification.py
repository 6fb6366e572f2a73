"""Trainer diagnostics, identified physical parameters and the identified URDF."""

from __future__ import annotations

import logging

import pytest
import torch

import hybridsmm as hs
from hybridsmm import data
from hybridsmm.exceptions import URDFError
from hybridsmm.identification import identified_parameters, write_identified_urdf
from hybridsmm.urdf_tools import read_transmissions


@pytest.fixture(scope="module")
def cartpole():
    return hs.systems.load("cartpole", "friction")


@pytest.fixture(scope="module")
def train(cartpole):
    return data.sample_transitions(cartpole, 256, seed=0, dt=0.02, noise_std=0.0)


def _fit(model, train, **kw):
    cfg = hs.TrainingConfig(epochs=2, batch_size=128, progress=False, **kw)
    return hs.Trainer(model, cfg).fit(train)


def test_a_badly_scaled_start_warns_with_cause_and_remedy(cartpole, train, caplog):
    """A prior that believes in a 1000:1 gear the data does not have starts ~1e6x above the
    data's scale: the trainer says so before training."""
    wrong = hs.systems.load("cartpole", "friction", gear=[1000.0])
    model = hs.from_urdf(wrong, dissipation="friction")
    with caplog.at_level(logging.WARNING, logger="hybridsmm.training.trainer"):
        res = _fit(model, train)
    msgs = [r.getMessage() for r in caplog.records if "initial loss" in r.getMessage()]
    assert msgs and "gear" in msgs[0] and "calibrate" in msgs[0]
    assert res.diagnostics["initial_loss"] > 1e3 * res.diagnostics["data_scale"]


def test_a_normal_start_does_not_warn(cartpole, train, caplog):
    model = hs.from_urdf(cartpole, dissipation="friction")
    with caplog.at_level(logging.WARNING, logger="hybridsmm.training.trainer"):
        res = _fit(model, train)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert res.diagnostics["warnings"] == []
    assert res.diagnostics["initial_loss"] < res.diagnostics["data_scale"]


def test_a_diverging_loss_warns_once(cartpole, caplog):
    trainer = hs.Trainer(cartpole.true_model)
    diag = {"data_scale": 1.0, "warnings": []}
    with caplog.at_level(logging.WARNING, logger="hybridsmm.training.trainer"):
        trainer._diagnose_epoch(3, 1e40, 0, diag)
        trainer._diagnose_epoch(4, 1e41, 0, diag)
        trainer._diagnose_epoch(5, 0.5, 0, {"data_scale": 1.0, "warnings": []})
    assert len(diag["warnings"]) == 1 and diag["diverged"] == 3
    assert "diverging" in caplog.records[0].getMessage()


def test_result_reports_and_urdf_carries_the_identified_parameters(cartpole, train, tmp_path):
    model = hs.from_urdf(
        cartpole, input="gear", armature="learnable", dissipation="friction_from_data"
    )
    res = _fit(model, train, lr=1e-4)
    p = res.physical_parameters
    assert set(p) == {"gear", "armature", "viscous", "coulomb"}
    assert p == identified_parameters(model)
    assert p["gear"]["cart_slider"] == pytest.approx(1.0, rel=0.05)  # the true plant's
    assert p["viscous"]["cart_slider"] == pytest.approx(float(cartpole.robot.damping[0]), rel=0.2)
    assert identified_parameters(hs.build_model("bbnn", cartpole)) == {}
    out = write_identified_urdf(model, cartpole.urdf_path, tmp_path / "id.urdf")
    assert read_transmissions(out) == [("cart_slider", pytest.approx(p["gear"]["cart_slider"]))]
    again = hs.systems.from_urdf(out)
    assert again.robot.damping.tolist() == pytest.approx(list(p["viscous"].values()))
    assert "armature" in out.read_text()
    with pytest.raises(URDFError, match="overwrite"):
        write_identified_urdf(model, cartpole.urdf_path, out)
    write_identified_urdf(model, cartpole.urdf_path, out, overwrite=True)
    assert torch.isfinite(torch.tensor(list(p["armature"].values()))).all()
