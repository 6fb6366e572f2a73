"""Integrators: convergence order by log-error slope, rollouts, clipping, divergence.

Convergence is measured on the bundled cart-pole's true model over 1 s with a constant
input: the largest state error on a shared time grid, against RK4 with a step 8–64 times
finer than the tested ones; the slope of log(error) against log(dt) is the order.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch

import hybridsmm as hs
from hybridsmm.exceptions import NonFiniteError, ShapeError, UnknownNameError
from hybridsmm.models import DynamicsModel
from hybridsmm.testing import check_jacobian

torch.set_num_threads(1)
D = torch.float64
T_END = 1.0


@functools.cache
def _system(name: str, variant: str = "paper") -> hs.System:
    return hs.systems.load(name, variant)


def _x0():
    """Swinging states around the hanging position θ = π (the pole does not fall through
    the upright, where the error curve of a falling pole is not yet in its asymptotic regime)."""
    return torch.tensor(
        [[0.1, 3.0, 0.2, -0.1], [-0.3, -2.5, -0.2, 1.0], [0.0, math.pi, 1.0, 0.0]], dtype=D
    )


def _trajectory(cls, dt, every=0.04):
    """States at t = 0.04, 0.08, ..., 1 s (a grid shared by all the step sizes)."""
    model = _system("cartpole").true_model
    n = round(T_END / dt)
    u = torch.tensor([[5.0], [-3.0], [0.0]], dtype=D)
    with torch.no_grad():
        xs, _ = hs.rollout(cls(model, dt), _x0(), controls=u.expand(n, 3, 1))
    return xs[:: round(every / dt)][1:]


@functools.cache
def _reference():
    return _trajectory(hs.RK4, 1 / 1600)


def _slope(cls, dts):
    """Least-squares slope of log(max error over the trajectory) against log(dt)."""
    ref = _reference()
    errs = [float((_trajectory(cls, dt) - ref).abs().max()) for dt in dts]
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    return slope, errs


def test_rk4_is_fourth_order():
    slope, errs = _slope(hs.RK4, [0.04, 0.02, 0.01, 0.005])
    assert abs(slope - 4.0) <= 0.3, (slope, errs)
    assert errs[-1] < 1e-6


@pytest.mark.parametrize("cls", [hs.Euler, hs.SemiImplicitEuler])
def test_euler_methods_are_first_order(cls):
    slope, errs = _slope(cls, [0.01, 0.005, 0.0025, 0.00125])
    assert abs(slope - 1.0) <= 0.3, (slope, errs)


def test_order_attributes_and_registry():
    assert (hs.Euler.order, hs.SemiImplicitEuler.order, hs.RK4.order) == (1, 1, 4)
    model = _system("cartpole").true_model
    for name, cls in (
        ("euler", hs.Euler),
        ("semi_implicit_euler", hs.SemiImplicitEuler),
        ("rk4", hs.RK4),
    ):
        integ = hs.make_integrator(name, model, 0.05)
        assert type(integ) is cls and integ.dt == 0.05 and integ.model is model
        assert (integ.nq, integ.nu) == (2, 1)
    with pytest.raises(UnknownNameError, match="rk4"):
        hs.make_integrator("rk45", model, 0.05)
    with pytest.raises(hs.exceptions.InvalidValueError, match="positive"):
        hs.RK4(model, 0.0)


def test_one_step_formulas():
    """Each step is its textbook formula applied to the model's state derivative."""
    model = _system("acrobot").true_model
    x, u, h = _x0()[:, :4], torch.tensor([[1.0], [0.0], [-2.0]], dtype=D), 0.05
    f = model.state_derivative
    with torch.no_grad():
        torch.testing.assert_close(hs.Euler(model, h).step(x, u), x + h * f(x, u))
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        torch.testing.assert_close(
            hs.RK4(model, h).step(x, u), x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        )
        v1 = x[:, 2:] + h * model.acceleration(x[:, :2], x[:, 2:], u)
        torch.testing.assert_close(
            hs.SemiImplicitEuler(model, h).step(x, u), torch.cat([x[:, :2] + h * v1, v1], -1)
        )
    torch.testing.assert_close(
        _system("acrobot").discrete().step(x, u), hs.RK4(model, 0.05).step(x, u)
    )


def test_rollout_with_controls():
    integ = hs.RK4(_system("cartpole").true_model, 0.05)
    controls = torch.linspace(-10, 10, 12, dtype=D).reshape(4, 3, 1)
    with torch.no_grad():
        xs, us = hs.rollout(integ, _x0(), controls=controls)
        assert xs.shape == (5, 3, 4) and us.shape == (4, 3, 1)
        torch.testing.assert_close(xs[0], _x0(), rtol=0, atol=0)
        torch.testing.assert_close(us, controls, rtol=0, atol=0)
        for k in range(4):
            torch.testing.assert_close(xs[k + 1], integ.step(xs[k], controls[k]), rtol=0, atol=0)
        xs2, us2 = hs.rollout(integ, _x0(), controls=controls, steps=2)
    assert xs2.shape == (3, 3, 4) and us2.shape == (2, 3, 1)
    torch.testing.assert_close(xs2, xs[:3], rtol=0, atol=0)


def test_rollout_with_a_policy():
    integ = hs.RK4(_system("cartpole").true_model, 0.05)
    K = torch.tensor([[1.0, -30.0, 2.0, -5.0]], dtype=D)
    seen = []

    def policy(x, k):
        seen.append((k, x.clone()))
        return -(x @ K.T)

    with torch.no_grad():
        xs, us = hs.rollout(integ, _x0(), policy=policy, steps=6)
    assert [k for k, _ in seen] == list(range(6))
    for k, x in seen:
        torch.testing.assert_close(x, xs[k], rtol=0, atol=0)
        torch.testing.assert_close(us[k], -(xs[k] @ K.T), rtol=0, atol=0)


def test_rollout_clips_inputs_to_u_limit():
    s = _system("double_pendulum")
    integ = hs.RK4(s.true_model, 0.01)
    x0 = torch.zeros(2, 4, dtype=D)
    controls = torch.tensor([[[5.0, -0.5], [-7.0, 3.0]]] * 3, dtype=D)
    lim = torch.tensor([1.0, 2.0], dtype=D)
    with torch.no_grad():
        xs, us = hs.rollout(integ, x0, controls=controls, u_limit=lim)
        clipped = torch.tensor([[[1.0, -0.5], [-1.0, 2.0]]] * 3, dtype=D)
        torch.testing.assert_close(us, clipped, rtol=0, atol=0)
        xs_ref, _ = hs.rollout(integ, x0, controls=clipped)
        torch.testing.assert_close(xs, xs_ref, rtol=0, atol=0)
        _, us_scalar = hs.rollout(
            integ,
            x0,
            policy=lambda x, k: torch.full((2, 2), -500.0, dtype=D),
            steps=2,
            u_limit=s.u_limit,
        )
    assert bool((us_scalar == -200.0).all())


def test_rollout_argument_errors():
    integ = hs.RK4(_system("cartpole").true_model, 0.05)
    u = torch.zeros(3, 1, dtype=D)
    with pytest.raises(ShapeError, match="exactly one"):
        hs.rollout(integ, _x0()[0], controls=u, policy=lambda x, k: u[0])
    with pytest.raises(ShapeError, match="exactly one"):
        hs.rollout(integ, _x0()[0])
    with pytest.raises(ShapeError, match="steps"):
        hs.rollout(integ, _x0()[0], policy=lambda x, k: u[0])
    with pytest.raises(ShapeError, match="exceeds"):
        hs.rollout(integ, _x0()[0], controls=u, steps=4)
    with pytest.raises(ShapeError, match=r"\(\.\.\., 4\)"):
        hs.rollout(integ, torch.zeros(3, dtype=D), controls=u)


class _Explosive(DynamicsModel):
    """:math:`\\ddot q = 10^3 q^3`: blows up in finite time."""

    nq, nu = 1, 1

    def acceleration_unchecked(self, q, v, u):
        return 1e3 * q**3 + u


def test_divergence_raises_non_finite_error():
    integ = hs.RK4(_Explosive(), 0.1)
    with pytest.raises(NonFiniteError, match=r"diverged at step \d+.*reduce dt"):
        hs.rollout(integ, torch.tensor([3.0, 0.0], dtype=D), controls=torch.zeros(50, 1, dtype=D))
    with pytest.raises(NonFiniteError):
        integ.step(torch.tensor([math.nan, 0.0], dtype=D), torch.zeros(1, dtype=D))


def test_gradients_through_a_rollout_match_finite_differences():
    """∂x_T/∂(x_0, u) through RK4 stages and Pinocchio's analytic derivatives."""
    integ = hs.RK4(_system("furuta", "friction").true_model, 0.05)

    def final(x0, controls):
        return hs.rollout(integ, x0, controls=controls)[0][-1]

    x0 = torch.tensor([0.3, 2.8, 0.5, -0.4], dtype=D)
    controls = torch.tensor([[1.0], [-2.0], [0.5], [3.0], [0.0]], dtype=D)
    assert check_jacobian(final, (x0, controls), atol=1e-6, rtol=1e-5) < 1e-5


def test_integrator_is_an_abc_that_needs_step_unchecked():
    """A subclass without the unchecked step cannot be instantiated; with it, ``step``
    checks the inputs and then calls it."""

    class NoStep(hs.Integrator):
        order = 1

    with pytest.raises(TypeError, match="step_unchecked"):
        NoStep(_Explosive(), 0.1)
    with pytest.raises(TypeError):
        hs.Integrator(_Explosive(), 0.1)

    class Identity(hs.Integrator):
        order = 1

        def step_unchecked(self, x, u):
            return x

    integ = Identity(_Explosive(), 0.1)
    x = torch.tensor([0.5, -1.0], dtype=D)
    assert torch.equal(integ.step(x, torch.zeros(1, dtype=D)), x)
    with pytest.raises(ShapeError):
        integ.step(torch.zeros(3, dtype=D), torch.zeros(1, dtype=D))


def test_rk4_step_is_exact_for_a_cubic_in_time():
    """RK4 integrates ẋ = p(t) exactly for a polynomial p of degree 3 (Simpson's rule):
    x(t + h) - x(t) = ∫ p, whatever t and h."""
    p = lambda x, t: torch.full_like(x, 1.0 - 2.0 * t + 3.0 * t**2 - 4.0 * t**3)  # noqa: E731
    prim = lambda t: t - t**2 + t**3 - t**4  # noqa: E731
    x0 = torch.tensor([0.25], dtype=D)
    for t, h in ((0.0, 0.5), (0.3, 0.7), (-1.0, 0.1)):
        x1 = hs.integrators.rk4_step(p, x0, h, t)
        assert float(x1 - x0) == pytest.approx(prim(t + h) - prim(t), abs=1e-14)


def test_rk4_class_uses_the_shared_rk4_step():
    model = _system("cartpole").true_model
    x, u = _x0(), torch.tensor([[1.0], [-2.0], [0.5]], dtype=D)
    ref = hs.integrators.rk4_step(lambda y, _t: model.state_derivative(y, u), x, 0.05)
    assert torch.equal(hs.RK4(model, 0.05).step(x, u), ref)
