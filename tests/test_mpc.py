"""MPC: real-time iterations against the full SQP, the receding horizon on the true plant,
fallback, lateness and the errors of a misused controller."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
import torch

import hybridsmm as hs
from hybridsmm import protocol
from hybridsmm.control import MPCController, MPCOptions
from hybridsmm.exceptions import (
    InvalidTypeError,
    InvalidValueError,
    NonFiniteError,
    ShapeError,
    UnknownNameError,
)
from hybridsmm.trajopt import (
    RealTimeIteration,
    SQPOptions,
    TrajectoryProblem,
    make_transcription,
    shift_solution,
    solve_nlp,
)

TASK = protocol.SWINGUP_TASKS["cartpole"]


@pytest.fixture(scope="module")
def cartpole():
    return hs.systems.load("cartpole")


def _near_goal_problem(model, method):
    return TrajectoryProblem(
        model=model,
        x0=np.array([0.1, 0.3, 0.0, -0.2]),
        xg=np.zeros(4),
        horizon=0.5,
        num_knots=11,
        Q=1.0,
        R=0.1,
        QF=10.0,
        u_lower=-200.0,
        u_upper=200.0,
        terminal_constraint=False,
    )


@pytest.mark.parametrize("method", ["rk4_shooting", "hermite_simpson"])
@pytest.mark.parametrize("hessian", ["gauss_newton", "exact"])
def test_repeated_real_time_iterations_converge_to_the_sqp_solution(cartpole, method, hessian):
    """At a fixed initial state, real-time iterations are SQP steps without a line search:
    repeated, they converge to the full SQP's solution of the same NLP (an independent
    solver path: interior point, filter line search, inertia correction)."""
    nlp = make_transcription(_near_goal_problem(cartpole.true_model, method), method)
    ref = solve_nlp(nlp, nlp.initial_guess(), SQPOptions(tolerance=1e-10))
    assert ref.success
    rti = RealTimeIteration(nlp, hessian)
    z, y = nlp.initial_guess(), np.zeros(nlp.num_constraints)
    x0 = nlp.problem.x0
    for _ in range(40):
        rti.prepare(z, y)
        step = rti.feedback(x0)
        assert step.ok
        z, y = step.z, step.y
    np.testing.assert_allclose(z, ref.z, atol=1e-6 * (1 + np.abs(ref.z).max()))


def test_shift_moves_every_knot_and_element_forward(cartpole):
    nlp = make_transcription(
        _near_goal_problem(cartpole.true_model, "rk4_shooting"), "rk4_shooting"
    )
    rng = np.random.default_rng(0)
    z = rng.normal(size=nlp.num_variables)
    y = rng.normal(size=nlp.num_constraints)
    zs, ys = shift_solution(nlp, z, y)
    X, U = nlp.unpack(z)
    Xs, Us = nlp.unpack(zs)
    np.testing.assert_array_equal(Xs[:-1], X[1:])
    np.testing.assert_array_equal(Xs[-1], X[-1])
    np.testing.assert_array_equal(Us[:-1], U[1:])
    B, mr = nlp.num_elements, nlp.element_size
    np.testing.assert_array_equal(ys[: (B - 1) * mr], y[mr : B * mr])
    np.testing.assert_array_equal(ys[B * mr :], y[B * mr :])


def _mpc(model, **kw):
    opts = dict(horizon=0.5, dt=0.05)
    opts.update(kw)
    return MPCController(
        model,
        TASK.goal,
        1.0,
        0.1,
        u_limit=TASK.u_limit,
        angle_mask=TASK.angles,
        options=MPCOptions(**opts),
    )


def _closed_loop(mpc, plant, x, steps):
    xs = [x]
    for k in range(steps):
        x = plant.step(x[None], mpc(x, k)[None])[0]
        xs.append(x)
    return torch.stack(xs)


def test_mpc_stabilises_the_true_cartpole_and_the_cost_to_go_decreases(cartpole):
    """From a perturbed upright state the closed loop on the true plant (finer RK4 than the
    plan's) returns to the goal (Q = I, R = 0.1 I: the 10 kg pole is caught within a
    second, the cart comes back slowly): after 9 s the distance is 10x below where it
    started and still falling, with no failed, fallback or non-finite step."""
    mpc = _mpc(cartpole.true_model)
    plant = hs.RK4(cartpole.true_model, 0.05, substeps=5)
    x0 = torch.tensor([0.2, 0.3, 0.0, 0.5], dtype=torch.float64)
    X = _closed_loop(mpc, plant, x0, 180)
    d = X.norm(dim=-1)
    assert d[-1] < 0.1 * d[0] and d[-1] < 0.8 * d[-40]
    assert X[20:, 1].abs().max() < 0.15  # the pole stays up
    summary = mpc.timing_summary()
    assert summary["failed"] == 0 and summary["fallback"] == 0
    assert summary["startup_success"]
    assert all(math.isfinite(r.solve_s) and r.cpu_s >= 0 for r in mpc.records)


def test_wrapped_measurement_gives_the_same_input(cartpole):
    """A measured angle 2π away from the plan's branch is moved back: two controllers with
    the same history apply the same input to x and to x + 2π on the pole angle."""
    a, b = _mpc(cartpole.true_model), _mpc(cartpole.true_model)
    x = torch.tensor([0.1, 0.2, 0.0, 0.0], dtype=torch.float64)
    assert torch.equal(a(x, 0), b(x, 0))
    x1 = torch.tensor([0.1, 0.15, 0.1, -0.3], dtype=torch.float64)
    x1w = x1.clone()
    x1w[1] += 2 * math.pi
    torch.testing.assert_close(a(x1, 1), b(x1w, 1), rtol=1e-9, atol=1e-9)


def test_failed_qp_applies_the_previous_plan_and_is_counted(cartpole, monkeypatch):
    mpc = _mpc(cartpole.true_model)
    x = torch.tensor([0.1, 0.2, 0.0, 0.0], dtype=torch.float64)
    mpc(x, 0)
    expected = mpc.plan[1][1]
    real = mpc._rti.qp.solve

    def failing(*args, **kw):
        step = real(*args, **kw)
        step.ok = False
        return step

    monkeypatch.setattr(mpc._rti.qp, "solve", failing)
    u = mpc(x, 1)
    np.testing.assert_allclose(u.numpy(), expected)
    assert mpc.records[-1].fallback and not mpc.records[-1].ok
    assert mpc.timing_summary()["fallback"] == 1


def test_late_steps_are_reported(cartpole, caplog):
    mpc = _mpc(cartpole.true_model, time_budget=1e-9)
    x = torch.tensor([0.1, 0.2, 0.0, 0.0], dtype=torch.float64)
    with caplog.at_level(logging.WARNING, logger="hybridsmm.control.mpc"):
        for k in range(3):
            mpc(x, k)
    assert mpc.timing_summary()["late"] == 2  # the start-up is not a step
    warned = [r for r in caplog.records if "over its budget" in r.getMessage()]
    assert len(warned) == 1 and warned[0].levelno == logging.WARNING  # once, then counted
    assert all(r.late for r in mpc.records[1:])


def test_mpc_plans_on_a_learned_model(cartpole):
    """Any model works: an (untrained) SMM-C runs the loop through autograd derivatives."""
    net = hs.build_model("smmc", cartpole)
    mpc = _mpc(net, initial_iterations=20)
    x = torch.tensor([0.1, 0.2, 0.0, 0.0], dtype=torch.float64)
    for k in range(3):
        u = mpc(x, k)
        assert u.shape == (1,) and torch.isfinite(u).all()
        assert abs(float(u)) <= TASK.u_limit


@pytest.mark.parametrize(
    "x, error",
    [
        (torch.tensor([0.1, float("nan"), 0.0, 0.0], dtype=torch.float64), NonFiniteError),
        (torch.zeros(6, dtype=torch.float64), ShapeError),
        (torch.zeros(2, 4, dtype=torch.float64), ShapeError),
        (np.zeros(4), InvalidTypeError),
    ],
)
def test_bad_measurements_are_refused(cartpole, x, error):
    mpc = _mpc(cartpole.true_model)
    with pytest.raises(error):
        mpc(x, 0)


@pytest.mark.parametrize(
    "kw, error",
    [
        (dict(horizon=0.0), InvalidValueError),
        (dict(horizon=0.05), InvalidValueError),
        (dict(dt=-1.0), InvalidValueError),
        (dict(max_iterations=0), InvalidValueError),
        (dict(initial_iterations=2.5), InvalidValueError),
        (dict(mode="fast"), UnknownNameError),
        (dict(time_budget=-1.0), InvalidValueError),
        (dict(terminal_cost="huge"), InvalidValueError),
    ],
)
def test_options_out_of_range_are_refused(kw, error):
    with pytest.raises(error):
        MPCOptions(**kw)


def test_a_goal_of_another_system_is_refused(cartpole):
    with pytest.raises(ShapeError, match="2 nq = 4"):
        MPCController(cartpole.true_model, np.zeros(6), 1.0, 0.1)
