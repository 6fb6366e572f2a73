"""Evaluation on the true system (paper protocol), the TVLQR linearisation computed once,
and the TVLQR weight grid search over it (hybridsmm.experiments.tvlqr_grid)."""

import json
import math

import numpy as np
import pytest
import torch

import hybridsmm as hs
from hybridsmm.control import (
    ConstantPolicy,
    Policy,
    TVLQRLinearization,
    evaluate_policy,
    swing_up_policy,
    tvlqr,
)
from hybridsmm.exceptions import NonFiniteError, ShapeError, UnknownNameError
from hybridsmm.experiments.tvlqr_grid import tvlqr_grid_search
from hybridsmm.protocol import SWING_UP_PRESETS

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cartpole_nominal():
    """A 2.5 s nominal (N = 50) into the upright, from the energy swing-up on the true model,
    started where the swing-up has the pole nearly up."""
    s = hs.systems.load("cartpole")
    pol = swing_up_policy(s.true_model, s.x_goal, u_limit=200.0, **SWING_UP_PRESETS["cartpole"])
    xs, us = hs.rollout(s.discrete(0.05), s.x_start, policy=pol, steps=80, u_limit=200.0)
    return s, xs[30:], us[30:]


def test_evaluate_policy_scores():
    s = hs.systems.load("cartpole")
    res = evaluate_policy(s, ConstantPolicy([0.0]), x0=s.x_goal, steps=99)
    assert res.cost == 0.0 and res.final_distance == 0.0 and res.time_to_goal == 0.0
    assert len(res.states) == 100 and res.times[-1] == pytest.approx(4.95)
    # hanging at rest: the distance to the upright is π throughout (angle wrapped)
    res = evaluate_policy(s, ConstantPolicy([0.0]), steps=99)
    assert res.cost == pytest.approx(math.pi**2) and res.time_to_goal is None
    # the rollout's clipping is reported
    res = evaluate_policy(s, ConstantPolicy([300.0]), steps=10, u_limit=200.0)
    assert res.clipped_fraction == 1.0 and res.max_abs_u == 200.0
    json.dumps(res.to_dict())


class _Exploding(Policy):
    def compute(self, x, k):
        return x[..., :1] * 1e200


def test_evaluate_policy_reports_divergence():
    s = hs.systems.load("cartpole")
    x0 = s.x_start + torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    res = evaluate_policy(s, _Exploding(1), x0=x0, steps=20, u_limit=None)
    assert res.diverged and res.cost == math.inf
    d = res.to_dict()
    assert d["cost"] is None and "NaN" in d["error"]
    json.dumps(d)
    with pytest.raises(ShapeError):
        evaluate_policy(s, ConstantPolicy([0.0]), x0=torch.zeros(3))


def test_policy_saturation_is_explicit():
    pol = ConstantPolicy([5.0, -7.0], u_limit=[1.0, 10.0])
    u = pol(torch.zeros(4), 0)
    np.testing.assert_allclose(u.numpy(), [1.0, -7.0])
    assert pol.saturation.saturated == 1 and pol.saturation.max_requested == 7.0
    with pytest.raises(ShapeError, match="u_limit"):
        ConstantPolicy([0.0], u_limit=[1.0, 2.0])
    with pytest.raises(NonFiniteError):
        ConstantPolicy([math.nan])(torch.zeros(4), 0)


def test_tvlqr_tracks_nominal_on_true_system(cartpole_nominal):
    s, xs, us = cartpole_nominal
    pol = tvlqr(
        s.discrete(0.05), xs, us, Q=[10.0, 100.0, 1.0, 1.0], R=0.01, Q_F=100.0, x_goal=s.x_goal
    )
    # start off the nominal: TVLQR pulls back onto it, then the final LQR holds the goal
    x0 = xs[0] + torch.tensor([0.05, 0.05, 0.0, 0.0], dtype=torch.float64)
    res = evaluate_policy(s, pol, x0=x0, steps=99)
    print("TVLQR on the true cartpole:", res.cost, res.final_distance)
    assert res.final_distance < 1e-2
    assert pol.handover_step == len(us)
    open_loop = evaluate_policy(s, _Replay(us), x0=x0, steps=len(us))
    assert res.cost < open_loop.cost


def test_linearization_policy_equals_tvlqr(cartpole_nominal):
    """Jacobians computed once give the gains and final LQR that tvlqr() computes afresh."""
    s, xs, us = cartpole_nominal
    integ = s.discrete(0.05)
    lin = TVLQRLinearization.compute(integ, xs, us, s.x_goal, s.angle_mask)
    for q, r, qf in ((0.1, 0.1, 1.0), (10.0, 1e-3, 1e6)):
        ref = tvlqr(integ, xs, us, q, r, qf, x_goal=s.x_goal, switch_radius=1.0)
        pol = lin.policy(q, r, qf, switch_radius=1.0, u_limit=50.0)
        torch.testing.assert_close(pol.K, ref.K, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(pol.final.K, ref.final.K, rtol=1e-12, atol=1e-12)
        assert pol.switch_radius == 1.0 and pol.u_limit.tolist() == [50.0]
    with pytest.raises(ShapeError, match="xs_nom"):
        TVLQRLinearization.compute(integ, xs, us[:-2], s.x_goal, s.angle_mask)


class _Replay(Policy):
    def __init__(self, us):
        super().__init__(us.shape[1])
        self.us = us

    def compute(self, x, k):
        return self.us[k]


def test_grid_search_parallel_equals_serial(cartpole_nominal):
    s, xs, us = cartpole_nominal
    kw = dict(q_values=(0.1, 10.0), r_values=(0.1,), qf_values=(1.0, 1e6), metric="final_distance")
    serial = tvlqr_grid_search(s, s.true_model, xs, us, max_workers=1, **kw)
    parallel = tvlqr_grid_search(s, s.true_model, xs, us, max_workers=2, **kw)
    assert len(serial.points) == 4 and parallel.n_workers == 2
    for a, b in zip(serial.points, parallel.points, strict=True):
        assert (a.q, a.r, a.qf) == (b.q, b.r, b.qf)
        assert a.final_distance == pytest.approx(b.final_distance, rel=1e-12, abs=1e-15)
    best = serial.best
    assert best.final_distance == min(p.final_distance for p in serial.points)
    assert best.final_distance < 0.05 and best.cost < 1e-3
    d = json.loads(json.dumps(serial.to_dict()))
    assert d["n_points"] == 4 and d["best"]["q"] == best.q
    with pytest.raises(UnknownNameError, match="metric"):
        tvlqr_grid_search(s, s.true_model, xs, us, metric="energy")
