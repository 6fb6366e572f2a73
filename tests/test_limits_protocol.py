"""The limits protocol for robots beyond the paper's, and the samplers' resolution check."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import hybridsmm as hs
from hybridsmm import protocol
from hybridsmm.builders import resolve_qnet
from hybridsmm.cli import main
from hybridsmm.data import (
    FLAG_UNRESOLVED,
    limits_substeps,
    limits_test_set,
    resolution_errors,
    sample_limits_transitions,
    sample_trajectories,
    sample_transitions,
)
from hybridsmm.exceptions import DataError
from hybridsmm.experiments.sweep import _order, load_study


@pytest.fixture(scope="module")
def ur5():
    return hs.systems.load("ur5")


def test_the_papers_sampler_refuses_the_pandas_unresolved_transitions():
    """The issue's case: one RK4 step of 0.05 s of the Panda (light fingers, the paper's
    input range) blows up on some transitions; the sampler now refuses them, and with
    ``unresolved="flag"`` marks every one of them."""
    panda = hs.systems.load("panda")
    with pytest.raises(DataError, match="not resolved by rk4 with 1 sub-step"):
        sample_transitions(panda, 1024, seed=3)
    ds = sample_transitions(panda, 1024, seed=3, unresolved="flag")
    huge = ds.x_next.abs().amax(-1) > 1e3
    assert int(huge.sum()) == 98  # as the issue counted them
    flagged = (ds.flags & FLAG_UNRESOLVED) != 0
    assert bool(flagged[huge].all())
    assert len(ds.unflagged()) == int((~flagged).sum())
    assert float(ds.unflagged().x_next.abs().max()) < 1e3


@pytest.mark.parametrize("name", hs.systems.SYSTEMS)
def test_the_papers_systems_pass_the_check_unchanged(name):
    """The paper's own data are resolved (below the tolerance, no flags) and unchanged by
    the check: the same transitions as one plain RK4 step of the true system."""
    s = hs.systems.load(name)
    ds = sample_transitions(s, 4096, seed=1, noise_std=0.0)
    assert ds.flags is None
    assert ds.meta["resolution_error"] <= protocol.RESOLUTION_TOL
    with torch.no_grad():
        step = s.discrete(0.05).step(ds.x, ds.u)
    torch.testing.assert_close(ds.x_next, hs.angles.wrap_state(step, s.angle_mask))


def test_resolution_error_falls_at_rk4s_order():
    """Step doubling of a fourth-order method: the estimate falls by about 2^4 = 16 per
    doubling of the sub-steps once the step resolves the dynamics."""
    s = hs.systems.load("acrobot")
    ds = sample_transitions(s, 512, seed=0, noise_std=0.0)
    e = [resolution_errors(s, ds.x, ds.u, 0.05, substeps=k).median() for k in (2, 4, 8)]
    for coarse, fine in zip(e, e[1:], strict=False):
        assert 10.0 < float(coarse / fine) < 24.0


def test_limits_sampler_stays_inside_the_urdfs_limits(ur5):
    ds = sample_limits_transitions(ur5, 2048, seed=0, noise_std=0.0)
    lo, hi = ur5.robot.position_limits
    q, v = ds.x[:, :6].numpy(), ds.x[:, 6:].numpy()
    assert (q >= lo).all() and (q <= hi).all()
    assert (np.abs(v) <= ur5.robot.velocity_limit).all()
    assert (np.abs(ds.u.numpy()) <= ur5.robot.effort_limit).all()
    # the whole box is used (uniform): each coordinate reaches within 2 % of both ends
    span = np.concatenate([hi - lo, 2 * ur5.robot.velocity_limit])
    x = ds.x.numpy()
    assert ((x.max(0) - x.min(0)) > 0.96 * span).all()
    k = ds.meta["substeps"]
    assert ds.meta["sampler"] == "limits" and k == limits_substeps(ur5)
    with torch.no_grad():
        step = ur5.discrete(0.05, substeps=k).step(ds.x, ds.u)
    torch.testing.assert_close(ds.x_next, hs.angles.wrap_state(step, ur5.angle_mask))
    # a training set has the protocol's noise; the test set is another stream
    noisy = sample_limits_transitions(ur5, 16, seed=0)
    assert 0 < float((noisy.x - ds.x[:16]).abs().max()) < 10 * protocol.LIMITS_NOISE_STD
    assert not torch.equal(limits_test_set(ur5, 16).x, ds.x[:16])


def test_limits_substeps_are_the_fewest_that_resolve(ur5):
    """The sub-steps come from the robot: the fewest powers of two that meet the target on
    the reference set (half as many do not), and more when the same arm is driven harder
    (faster time scales)."""
    k = limits_substeps(ur5)
    ref = sample_limits_transitions(
        ur5, protocol.RESOLUTION_REFERENCE_SIZE, 0, noise_std=0.0, substeps=k, _stream=1
    )
    tol = protocol.LIMITS_RESOLUTION_TOL
    assert float(resolution_errors(ur5, ref.x, ref.u, 0.05, substeps=k).max()) <= tol
    assert k == 1 or float(resolution_errors(ur5, ref.x, ref.u, 0.05, substeps=k // 2).max()) > tol
    assert limits_substeps(ur5, effort_fraction=4.0) > k


def test_limits_protocol_needs_limits():
    """A URDF without finite velocity limits (the acrobot's shoulder) is refused by name."""
    with pytest.raises(DataError, match="velocity limits.*shoulder"):
        sample_limits_transitions(hs.systems.load("acrobot"), 8)


def test_limits_sampler_refuses_too_few_substeps():
    with pytest.raises(DataError, match="not resolved"):
        sample_limits_transitions(hs.systems.load("panda_arm"), 1024, seed=0, substeps=1)


def test_trajectories_are_checked_too():
    panda = hs.systems.load("panda")
    with pytest.raises(DataError, match="trajectories"):
        sample_trajectories(panda, 64, 1, seed=3)
    ok = sample_trajectories(hs.systems.load("cartpole"), 4, 3, seed=0)
    assert ok.flags is None


def test_panda_arm_is_the_panda_with_its_fingers_locked():
    """``panda_arm``'s mass matrix is the arm block of the Panda's with the fingers closed
    (the fingers ride rigidly on the hand), and its gravity the arm rows of the Panda's."""
    arm, full = hs.systems.load("panda_arm"), hs.systems.load("panda")
    assert arm.nq == 7 and arm.actuated_joints == full.robot.joint_names[:7]
    q = torch.rand(5, 7, dtype=torch.float64)
    qf = torch.cat([q, torch.zeros(5, 2, dtype=torch.float64)], -1)
    torch.testing.assert_close(
        arm.robot.mass_matrix(q), full.robot.mass_matrix(qf)[:, :7, :7], rtol=1e-10, atol=1e-12
    )
    torch.testing.assert_close(
        arm.robot.gravity(q), full.robot.gravity(qf)[:, :7], rtol=1e-10, atol=1e-12
    )
    assert limits_substeps(arm) >= 4  # its light wrist: one step of 0.05 s is not enough


def test_auto_qnet_follows_the_tree():
    """``qnet="auto"``: the joint-tree factor on chains of at least TREE_MIN_DEPTH joints,
    the paper's systems keep the default, whatever the names."""
    for name in hs.systems.SYSTEMS:
        assert resolve_qnet("auto", hs.systems.load(name).joint_parents) == "gram_small"
    assert resolve_qnet("auto", (-1, 0, 1, 2)) == "tree"
    assert resolve_qnet("auto", (-1, 0, 1, -1, 3, 4)) == "gram_small"  # two chains of 3
    assert resolve_qnet("auto", None) == "gram_small"
    assert resolve_qnet("fourier", (-1, 0, 1, 2)) == "fourier"


def test_cli_generalization_on_an_arm_and_a_urdf_path(tmp_path, capsys):
    out = tmp_path / "ur5.json"
    args = ["generalization", "--model", "bbnn", "--n-train", "32", "--epochs", "1"]
    args += ["--n-test", "32", "--no-progress"]
    assert main([*args, "--system", "ur5", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["config"]["sampler"] == "limits"
    assert r["config"]["data_substeps"] == r["config"]["training"]["substeps"] == 2
    path = hs.systems.example_robot_urdf("ur_description/urdf/ur5_robot.urdf")
    assert main([*args, "--system", str(path), "--json", str(tmp_path / "p.json")]) == 0
    assert main([*args, "--system", "nowhere"]) == 1
    assert "unknown system 'nowhere'" in capsys.readouterr().err


def test_arms_preset_runs_the_cheapest_informative_cells_first():
    cells = _order(load_study("arms").cells)
    assert len(cells) == 2 * 5 * 2 * 3
    # the kinematic-tree SMM-C's N = 1024 cells first (seed 0 of both robots, then 1-2),
    # then seed 0 of the other four models
    kin = cells[:6]
    assert {c.params["model"] for c in kin} == {"kinematic"}
    assert [c.params["seed"] for c in kin[:2]] == [0, 0]
    assert {c.params["n_train"] for c in kin} == {1024}
    first = cells[6:14]
    assert {c.params["seed"] for c in first} == {0} and {c.params["n_train"] for c in first} == {
        1024
    }
    assert {c.params["model"] for c in first} == {"bbnn", "smmc", "smm", "prior"}
    assert {c.params["system"] for c in cells} == {"ur5", "panda_arm"}
    assert all(c.params["n_train"] == 4096 for c in cells[30:])
    assert {c.params["model"] for c in cells[30:]} == {"bbnn", "smmc", "kinematic", "smm", "prior"}
    assert all(c.params["qnet"] == "auto" for c in cells)


def test_a_step_that_overflows_is_unresolved_not_an_exception():
    """The SO-101 (example-robot-data; 10 N·m on links of ~0.1 kg) under its limits at one
    RK4 step of 0.05 s: some steps overflow to Inf inside the integrator. The resolution
    check reports those as unresolved (e = inf) instead of raising the model's finiteness
    error, and the resolved ones keep their finite errors."""
    from hybridsmm.data.sampling import _limits_draw, resolution_errors

    so101 = hs.systems.load(hs.systems.example_robot_urdf("so_arm_description/urdf/so101.urdf"))
    x, u = _limits_draw(so101, 16, 0, 1, 1.0, 1.0)
    err = resolution_errors(so101, x, u, 0.05, "rk4", 1)
    assert err.shape == (16,)
    assert bool(torch.isinf(err).any())
    fine = resolution_errors(so101, x, u, 1e-4, "rk4", 1)
    assert bool(torch.isfinite(fine).all()) and float(fine.max()) < 1e-6
