"""Learnable physical (inertial) parameters: hybridsmm.components.physical.

Truth checks: at their initial values the terms reproduce the URDF robot exactly; a scale
reproduces a URDF perturbed by ``perturb_urdf``; every Pinocchio Function passes gradcheck
w.r.t. q, v, tau and the inertial parameters; the parameterizations stay physical for any
parameter values; the fused ABA path agrees with the generic path; the user's model is
never modified; and fitting a 30%-wrong URDF to true data recovers the masses.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import hybridsmm as hs
from hybridsmm import data
from hybridsmm.components import physical as ph
from hybridsmm.exceptions import UnknownNameError
from hybridsmm.pinocchio import _functions as fn
from hybridsmm.training import Trainer, TrainingConfig
from hybridsmm.urdf_tools import perturb_urdf

torch.set_num_threads(1)
F64 = dict(dtype=torch.float64)


def _states(nq, n=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(n, nq, generator=g, **F64) * 2 for _ in range(3)]


@pytest.mark.parametrize("name", ["furuta", "cartpole", "double_cartpole"])
@pytest.mark.parametrize("kind", ph.PARAMETERIZATIONS)
def test_initial_parameters_reproduce_the_urdf(name, kind):
    system = hs.systems.load(name)
    params = ph.InertialParameters(system.robot, kind)
    assert torch.allclose(params.dynamic_parameters(), params.pi0, atol=1e-12)
    q, v, tau = _states(system.nq)
    mine, ref = params.robot, system.robot
    with torch.no_grad():
        assert torch.allclose(mine.mass_matrix(q), ref.mass_matrix(q), atol=1e-11)
        assert torch.allclose(mine.coriolis(q, v), ref.coriolis(q, v), atol=1e-11)
        assert torch.allclose(mine.gravity(q), ref.gravity(q), atol=1e-11)
        assert torch.allclose(mine.potential(q), ref.potential(q), atol=1e-11)
        assert torch.allclose(mine.aba(q, v, tau), ref.aba(q, v, tau), atol=1e-10)


def test_scale_reproduces_a_perturbed_urdf(tmp_path):
    system = hs.systems.load("furuta")
    wrong = hs.systems.from_urdf(
        perturb_urdf(system.urdf_path, tmp_path / "w.urdf", {"pendulum": 1.3, "arm": 0.8})
    )
    params = ph.InertialParameters(system.robot, "scale")
    with torch.no_grad():
        params.log_scale.copy_(torch.log(torch.tensor([0.8, 1.3], **F64)))
    q, v, tau = _states(2)
    with torch.no_grad():
        assert torch.allclose(params.robot.mass_matrix(q), wrong.robot.mass_matrix(q), atol=1e-12)
        assert torch.allclose(params.robot.gravity(q), wrong.robot.gravity(q), atol=1e-12)
        assert torch.allclose(params.robot.aba(q, v, tau), wrong.robot.aba(q, v, tau), atol=1e-11)
    assert params.summary()["pendulum"]["mass"] == pytest.approx(1.3)
    assert params.summary()["arm"]["com"] == pytest.approx([0.0, 0.5, 0.0])


def test_users_model_is_never_modified():
    system = hs.systems.load("furuta")
    before = [system.robot.model.inertias[j].toDynamicParameters().copy() for j in (1, 2)]
    params = ph.InertialParameters(system.robot)
    with torch.no_grad():
        params.theta.add_(0.3)
    q, v, tau = _states(2)
    params.robot.aba(q, v, tau)
    assert params.robot.model is not system.robot.model
    after = [system.robot.model.inertias[j].toDynamicParameters() for j in (1, 2)]
    assert all(np.array_equal(a, b) for a, b in zip(before, after, strict=True))


@pytest.mark.parametrize("name", ["furuta", "cartpole"])
def test_gradcheck_every_function(name):
    system = hs.systems.load(name)
    params = ph.InertialParameters(system.robot)
    with torch.no_grad():
        params.theta.add_(0.05 * torch.randn_like(params.theta))
    robot = params.robot
    pi = params.dynamic_parameters().detach().clone().requires_grad_(True)
    q, v, tau = (t[:3].clone().requires_grad_(True) for t in _states(system.nq, seed=1))
    gc = torch.autograd.gradcheck
    assert gc(lambda a, b, c, p: fn.ABA.apply(robot, a, b, c, p), (q, v, tau, pi))
    assert gc(lambda a, p: fn.CRBA.apply(robot, a, p), (q, pi))
    assert gc(lambda a, b, p: fn.Coriolis.apply(robot, a, b, p), (q, v, pi))
    assert gc(lambda a, p: fn.Gravity.apply(robot, a, p), (q, pi))
    assert gc(lambda a, p: fn.Potential.apply(robot, a, p), (q, pi))
    # the potential is twice differentiable in q (energy-based controllers need it)
    assert torch.autograd.gradgradcheck(lambda a: fn.Potential.apply(robot, a, pi.detach()), (q,))


@pytest.mark.parametrize("kind", ph.PARAMETERIZATIONS)
def test_gradcheck_parameterization(kind):
    params = ph.InertialParameters(hs.systems.load("acrobot").robot, kind)
    (name, p0), *_ = list(params.named_parameters())
    arg = (p0.detach() + 0.1).requires_grad_(True)
    f = lambda t: torch.func.functional_call(params, {name: t}, ())  # noqa: E731
    assert torch.autograd.gradcheck(f, (arg,))


def test_log_cholesky_is_always_physical():
    params = ph.InertialParameters(hs.systems.load("furuta").robot)
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        with torch.no_grad():
            params.theta.copy_(3 * torch.randn(params.theta.shape, generator=g, **F64))
        pi = params.dynamic_parameters().detach()
        assert bool((pi[:, 0] > 0).all())
        assert bool((torch.linalg.eigvalsh(params.pseudo_inertias()) > 0).all())
        # rotational inertia about the COM: positive definite, triangle inequalities
        m, c = pi[:, 0], pi[:, 1:4] / pi[:, :1]
        inertia = ph.pseudo_inertia(pi)  # recover I from J: I = tr(S) 1 - S
        S = inertia[:, :3, :3]
        I_o = S.diagonal(dim1=-2, dim2=-1).sum(-1)[:, None, None] * torch.eye(3, **F64) - S
        I_c = I_o - m[:, None, None] * (
            (c * c).sum(-1)[:, None, None] * torch.eye(3, **F64) - c[:, :, None] * c[:, None, :]
        )
        e = torch.linalg.eigvalsh(I_c)
        assert bool((e > 0).all()) and bool((e[:, 0] + e[:, 1] >= e[:, 2] * (1 - 1e-9)).all())


def test_fused_and_generic_paths_agree():
    system = hs.systems.load("furuta", "friction")
    model = hs.from_urdf(system, mass="physical", potential="physical", dissipation="friction")
    assert model.fused and isinstance(model.mass, ph.PhysicalMassMatrix)
    assert model.mass.inertial is model.potential.inertial  # one shared parameter set
    names = [n for n, _ in model.named_parameters()]
    assert names == [
        "mass.inertial.theta",
        "dissipation_term.raw_viscous",
        "dissipation_term.raw_coulomb",
    ]
    with torch.no_grad():
        model.mass.inertial.theta.add_(0.1)
    q, v, u = _states(2)
    u = u[:, :1]
    a1 = model.acceleration(q, v, u)
    a2 = model.generic_acceleration(q, v, u)
    assert torch.allclose(a1, a2, atol=1e-11)
    theta = model.mass.inertial.theta
    g1 = torch.autograd.grad(a1.square().sum(), theta)[0]
    g2 = torch.autograd.grad(a2.square().sum(), theta)[0]
    assert torch.allclose(g1, g2, atol=1e-9)
    assert "prior_physical" in hs.MODEL_KINDS
    assert hs.build_model("prior_physical", system).fused


def test_errors_name_the_remedy():
    robot = hs.systems.load("furuta").robot
    with pytest.raises(UnknownNameError, match="valid: \\['log_cholesky', 'scale'\\]"):
        ph.InertialParameters(robot, "cholesky")
    with pytest.raises(UnknownNameError, match="links \\['arm', 'pendulum'\\]"):
        ph.InertialParameters(robot, bodies=["forearm"])
    only = ph.InertialParameters(robot, "scale", bodies=["pendulum"])
    assert only.learnable_mask == (False, True) and only.log_scale.shape == (1,)


def test_fitting_a_wrong_urdf_recovers_the_masses(tmp_path):
    """Data from the true Furuta pendulum; prior from a URDF whose masses are 30% too high."""
    true = hs.systems.load("furuta")
    wrong = hs.systems.from_urdf(perturb_urdf(true.urdf_path, tmp_path / "w.urdf", 1.3))
    model = hs.from_urdf(wrong, mass="physical", potential="physical", physical="scale")
    train = data.sample_transitions(true, 256, seed=0)
    cfg = TrainingConfig(epochs=150, batch_size=256, lr=2e-2, patience=None, progress=False)
    Trainer(model, cfg).fit(train)
    masses = model.mass.inertial.masses().detach()
    assert torch.allclose(masses, torch.ones(2, **F64), rtol=0.01), masses
