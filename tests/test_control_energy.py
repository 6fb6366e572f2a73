"""Energy-based swing-up: the pumping law's monotone property, its energy-rate formula, and
swing-up plus LQR balance of the true Furuta pendulum and cart-pole from rest."""

import math

import numpy as np
import pytest
import torch

import hybridsmm as hs
from hybridsmm.control import (
    EnergySwingUp,
    closed_loop_rk4,
    evaluate_policy,
    swing_up_policy,
)
from hybridsmm.exceptions import ShapeError, StructureError
from hybridsmm.protocol import SWING_UP_PRESETS

torch.set_num_threads(1)


@pytest.mark.parametrize("law", ["linear", "sign"])
def test_energy_error_decreases_monotonically_cartpole(law):
    """Frictionless cart-pole, no regulation: d/dt (E - E_g)^2 = -2 k (E - E_g)^2 c1 s(c1) <= 0."""
    s = hs.systems.load("cartpole")
    ctl = EnergySwingUp(s.true_model, s.x_goal, k_energy=2.0, a_max=20.0, law=law)
    x0 = torch.tensor([0.0, -math.pi + 0.3, 0.0, 0.0], dtype=torch.float64)
    _, xs, _ = closed_loop_rk4(s.true_model, ctl, x0, dt=5e-3, steps=240)
    err = ctl.energy_error(xs).abs().numpy()
    assert err[-1] < 0.5 * err[0]  # it does pump
    tol = 1e-9 if law == "linear" else 1e-6  # the sign law's switches cost RK4 accuracy
    assert np.all(np.diff(err) <= tol * err[0]), np.diff(err).max()


def test_energy_rate_formula_and_region_of_validity_furuta():
    """Ė = c0 + c1·a under PFL; with the arm at rest (θ̇ = 0) the drift c0 vanishes and the
    commanded acceleration never increases the energy error."""
    s = hs.systems.load("furuta")
    ctl = EnergySwingUp(s.true_model, s.x_goal, k_energy=3.0, law="linear")
    g = torch.Generator().manual_seed(0)
    x = (torch.rand(64, 4, generator=g, dtype=torch.float64) * 2 - 1) * 3
    x[:, 2] = 0.0  # arm at rest
    a = ctl.commanded_acceleration(x)
    rate = ctl.energy_rate(x, a)
    err = ctl.energy_error(x)
    assert torch.all(err * rate <= 1e-12)
    # the rate agrees with a finite difference of E along the closed-loop flow
    x1 = x[:4]
    h = 1e-6
    _, xs, _ = closed_loop_rk4(s.true_model, ctl, x1, dt=h, steps=2)
    fd = (ctl.energy(xs[2]) - ctl.energy(xs[0])) / (2 * h)
    np.testing.assert_allclose(fd.numpy(), ctl.energy_rate(x1, a[:4]).numpy(), rtol=1e-4, atol=1e-6)


def test_energy_uses_the_models_energies():
    s = hs.systems.load("cartpole")
    ctl = EnergySwingUp(s.true_model, s.x_goal, normalize=False)
    x = torch.tensor([0.7, 0.4, 1.0, -2.0], dtype=torch.float64)
    closed = 0.5 * 3.5 * (-2.0) ** 2 + 49.05 * math.cos(0.4)  # ½ J θ̇² + m g l cos θ
    assert float(ctl.energy(x)) == pytest.approx(closed, rel=1e-9)
    assert ctl.energy_goal == pytest.approx(49.05, rel=1e-9)
    normed = EnergySwingUp(s.true_model, s.x_goal)
    assert float(normed.energy(x)) == pytest.approx(closed / 3.5, rel=1e-9)


@pytest.mark.parametrize("name", ["furuta", "cartpole"])
def test_swing_up_and_balance_true_system_from_rest(name):
    s = hs.systems.load(name)
    pol = swing_up_policy(s.true_model, s.x_goal, u_limit=s.u_limit, **SWING_UP_PRESETS[name])
    res = evaluate_policy(s, pol, steps=200, dt=0.05, goal_tol=0.1)  # 10 s
    enters = [k for k, e in pol.switches if e == "enter"]
    assert enters and pol.switches[-1][1] == "enter"  # caught and kept
    assert res.time_to_goal is not None and res.time_to_goal < 8.0
    assert res.final_distance < 1e-3
    assert res.saturation["limit"] == [200.0]
    at_limit = np.mean(np.abs(np.array(res.inputs)) >= 200.0 - 1e-9)
    assert res.saturation["fraction"] == pytest.approx(at_limit)  # every clipped step counted


def test_acrobot_total_energy_swing_up_preset():
    """The (fragile) acrobot preset: total energy pumped through the elbow, then LQR."""
    s = hs.systems.load("acrobot")
    pol = swing_up_policy(s.true_model, s.x_goal, u_limit=s.u_limit, **SWING_UP_PRESETS["acrobot"])
    res = evaluate_policy(s, pol, steps=240, dt=0.05, goal_tol=0.1)  # 12 s
    assert pol.switches[-1][1] == "enter"
    assert res.time_to_goal is not None and res.time_to_goal < 10.0
    assert res.final_distance < 1e-3


def test_energy_errors():
    s = hs.systems.load("furuta")
    with pytest.raises(StructureError, match="no mechanical structure"):
        EnergySwingUp(hs.bbnn(2, 1), s.x_goal, actuated=[0])
    with pytest.raises(ShapeError, match="law"):
        EnergySwingUp(s.true_model, s.x_goal, law="bang")
    with pytest.raises(ShapeError, match="x_goal"):
        EnergySwingUp(s.true_model, torch.zeros(3))
    with pytest.raises(ShapeError, match="k_energy"):
        EnergySwingUp(s.true_model, s.x_goal, k_energy=0.0)
