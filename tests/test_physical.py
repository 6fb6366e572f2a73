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


# ------------------------------------------------------------------ the kinematic start
def test_kinematic_guess_reads_the_joint_offsets_not_the_inertias(tmp_path):
    """The guess is the same for a URDF whose every mass and inertia is changed; each body
    is a 1 kg sphere centred on its segment's midpoint (to the child joint, or the farthest
    frame of a leaf) with a positive-definite pseudo-inertia."""
    system = hs.systems.load("ur5")
    robot = system.robot
    guess = robot.kinematic_inertia_guess()
    other = hs.systems.from_urdf(perturb_urdf(system.urdf_path, tmp_path / "w.urdf", 2.7))
    assert not np.allclose(other.robot.dynamic_parameters(), robot.dynamic_parameters())
    np.testing.assert_array_equal(other.robot.kinematic_inertia_guess(), guess)
    model = robot.model
    np.testing.assert_allclose(guess[:, 0], 1.0)
    for k in range(len(guess) - 1):  # a chain: body k's segment ends at joint k+1's origin
        np.testing.assert_allclose(guess[k, 1:4], model.jointPlacements[k + 2].translation / 2)
    tool = max((f.placement.translation for f in model.frames if f.parentJoint == 6),
               key=np.linalg.norm)  # fmt: skip
    np.testing.assert_allclose(guess[-1, 1:4], tool / 2)
    J = ph.pseudo_inertia(torch.from_numpy(guess))
    assert bool((torch.linalg.eigvalsh(J)[:, 0] > 0).all())
    assert np.allclose(robot.kinematic_inertia_guess(3.0), 3.0 * guess)
    with pytest.raises(hs.exceptions.InvalidValueError, match="finite positive"):
        robot.kinematic_inertia_guess(-1.0)


def test_kinematic_start_learns_every_body_and_keeps_the_users_bodies(tmp_path):
    robot = hs.systems.load("panda_arm").robot
    params = ph.InertialParameters(robot, start="kinematic")
    assert all(params.learnable_mask) and params.from_data
    np.testing.assert_allclose(
        params.dynamic_parameters().detach(), robot.kinematic_inertia_guess(), atol=1e-12
    )
    some = ph.InertialParameters(robot, start="kinematic", bodies=["panda_joint7"])
    pi = some.dynamic_parameters().detach().numpy()
    np.testing.assert_allclose(pi[:6], robot.dynamic_parameters()[:6], atol=1e-12)
    np.testing.assert_allclose(pi[6], robot.kinematic_inertia_guess()[6], atol=1e-12)
    with pytest.raises(UnknownNameError, match="valid: \\['urdf', 'kinematic'\\]"):
        ph.InertialParameters(robot, start="cad")


@pytest.mark.parametrize("kind", ph.PARAMETERIZATIONS)
def test_scale_bodies_scales_mass_and_inertia_about_the_centre_of_mass(kind):
    """Closed form: m -> a m, c unchanged, I_c -> b I_c (b = a for the whole-body scale)."""
    robot = hs.systems.load("ur5").robot
    params = ph.InertialParameters(robot, kind)
    before = params.dynamic_parameters().detach().clone()
    a = torch.linspace(0.5, 3.0, 6, **F64)
    b = a if kind == "scale" else torch.linspace(4.0, 0.2, 6, **F64)
    params.from_data = True
    params.scale_bodies(a, None if kind == "scale" else b)
    assert not params.from_data
    after = params.dynamic_parameters().detach()

    def split(pi):
        m, c = pi[:, 0], pi[:, 1:4] / pi[:, :1]
        inertia = torch.zeros(len(pi), 3, 3, **F64)
        inertia[:, ph._I_ROWS, ph._I_COLS] = pi[:, 4:]
        inertia[:, ph._I_COLS, ph._I_ROWS] = pi[:, 4:]
        par = m[:, None, None] * (c.pow(2).sum(-1)[:, None, None] * torch.eye(3, **F64)
                                  - c[:, :, None] * c[:, None, :])  # fmt: skip
        return m, c, inertia - par

    m0, c0, ic0 = split(before)
    m1, c1, ic1 = split(after)
    torch.testing.assert_close(m1, a * m0, rtol=1e-10, atol=0)
    torch.testing.assert_close(c1, c0, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(ic1, b[:, None, None] * ic0, rtol=1e-8, atol=1e-12)
    with pytest.raises(hs.exceptions.ShapeError, match="6 finite positive"):
        params.scale_bodies(-a)
    if kind == "scale":
        with pytest.raises(hs.exceptions.ShapeError, match="whole bodies"):
            params.scale_bodies(a, 2 * a)


def test_nnls_matches_scipy():
    from scipy.optimize import nnls

    from hybridsmm.scaling import _nnls

    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        A = torch.randn(40, 8, generator=g, **F64)
        b = torch.randn(40, generator=g, **F64)
        ref, _ = nnls(A.numpy(), b.numpy())
        np.testing.assert_allclose(_nnls(A, b).numpy(), ref, atol=1e-10)


def _fine_ur5_data(n=400, dt=1e-3, seed=1):
    """Noiseless transitions of the true UR5 at a fine step (finite differences accurate)."""
    system = hs.systems.load("ur5")
    g = torch.Generator().manual_seed(seed)
    x = torch.cat([torch.rand(n, 6, generator=g, **F64) * 4 - 2,
                   torch.rand(n, 6, generator=g, **F64) * 4 - 2], -1)  # fmt: skip
    u = (torch.rand(n, 6, generator=g, **F64) * 2 - 1) * torch.tensor(system.robot.effort_limit)
    step = hs.integrators.make_integrator("rk4", system.true_model, dt, substeps=4)
    with torch.no_grad():
        xn = step(x, u)
    return system, data.TransitionDataset(x, u, xn, dt, "ur5", system.angle_mask)


def test_a_kinematic_start_fitted_to_data_has_the_true_dynamics():
    """From the 1 kg-sphere guess, the two fits (body scales, then every parameter over
    consistent bodies) give the true UR5's M(q) and g(q), every body consistent; the
    regression's residual torque falls by orders of magnitude."""
    system, ds = _fine_ur5_data()
    model = hs.build_model("kinematic", system)
    fit = hs.scaling.fit_physical_terms(model, ds)
    assert fit["body_scale"]["rms_torque_after"] < 1e-2 * fit["body_scale"]["rms_torque_before"]
    params = model.mass.inertial
    assert not params.from_data
    eig = torch.linalg.eigvalsh(params.pseudo_inertias().detach())
    assert bool((eig[:, 0] > 0).all())
    q = torch.rand(16, 6, generator=torch.Generator().manual_seed(5), **F64) * 4 - 2
    with torch.no_grad():
        M, M0 = model.mass_matrix(q), system.true_model.mass_matrix(q)
        g, g0 = model.potential_gradient(q), system.true_model.potential_gradient(q)
    assert float((M - M0).norm() / M0.norm()) < 5e-4
    assert float((g - g0).norm() / g0.norm()) < 5e-4


def test_the_body_scale_fit_recovers_wrong_masses_and_inertias():
    """Noiseless transitions of the true UR5 at dt = 1 ms (the finite-difference
    acceleration is then accurate); a start whose masses are a_k and rotational inertias b_k
    times the true ones: the fit returns 1/a_k and 1/b_k, and the model the true dynamics."""
    system, ds = _fine_ur5_data()
    params = ph.InertialParameters(system.robot)
    a = torch.tensor([0.5, 2.0, 1.5, 0.7, 3.0, 1.2], **F64)
    b = torch.tensor([2.0, 0.6, 1.1, 4.0, 0.5, 2.5], **F64)
    params.scale_bodies(a, b)
    params.from_data = True
    model = hs.from_urdf(system, mass=ph.PhysicalMassMatrix(params),
                         potential=ph.PhysicalPotential(params))  # fmt: skip
    x = ds.x
    fit = hs.scaling.fit_physical_terms(model, ds)
    # (the shoulder's centre of mass is on its vertical axis: its mass moves nothing, the
    # data do not determine it, and the fit floors it)
    mass = torch.tensor(fit["body_scale"]["mass"], **F64)
    torch.testing.assert_close(mass[1:], 1 / a[1:], rtol=2e-3, atol=0)
    assert 0 < mass[0] < 0.05 * mass[1:].median()
    # the wrist's rotational inertia about its axis is the one part a wrist's data see least
    torch.testing.assert_close(
        torch.tensor(fit["body_scale"]["inertia"], **F64), 1 / b, rtol=2e-2, atol=0
    )
    q = x[:8, :6]
    with torch.no_grad():
        torch.testing.assert_close(
            model.mass_matrix(q), system.true_model.mass_matrix(q), rtol=2e-2, atol=1e-4
        )
    assert not params.from_data


@pytest.mark.parametrize("terms", [("physical", "known"), ("known", "physical")])
def test_a_kinematic_start_of_one_term_beside_a_known_one(terms):
    """Only M (or only V) from the kinematic start, the other from the URDF: the fit uses
    the regressor's part those parameters own and moves the known term to the right; the
    fitted term matches the true one."""
    system, ds = _fine_ur5_data()
    mass, potential = terms
    model = hs.from_urdf(system, mass=mass, potential=potential, inertia_start="kinematic")
    hs.scaling.fit_physical_terms(model, ds)
    q = torch.rand(16, 6, generator=torch.Generator().manual_seed(5), **F64) * 4 - 2
    with torch.no_grad():
        if mass == "physical":
            M, M0 = model.mass_matrix(q), system.true_model.mass_matrix(q)
            assert float((M - M0).norm() / M0.norm()) < 5e-3
        else:
            g, g0 = model.potential_gradient(q), system.true_model.potential_gradient(q)
            assert float((g - g0).norm() / g0.norm()) < 5e-3
