"""Scale-free learning: data-derived normalisation (hybridsmm.scaling)."""

import math

import pytest
import torch

import hybridsmm as hs
from hybridsmm.components import MLP
from hybridsmm.data import TransitionDataset, sample_transitions
from hybridsmm.exceptions import DataError, NonFiniteError, ShapeError
from hybridsmm.scaling import DataScales, calibrate, is_calibrated


@pytest.fixture(autouse=True)
def _float64_tensors():
    """Literal tensors of these tests in float64, restored after each test (a global
    default would leak into other test modules)."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def _scaled(ds: TransitionDataset, factor: float) -> TransitionDataset:
    return TransitionDataset(
        ds.x, ds.u * factor, ds.x_next, dt=ds.dt, system=ds.system, angle_mask=ds.angle_mask
    )


@pytest.mark.parametrize("periodic", [None, [True, False, True, False]])
def test_normalized_mlp_derivatives_match_autograd(periodic):
    torch.manual_seed(0)
    net = MLP(4, 3, (8, 8), periodic=periodic).double()
    net.set_normalization(
        torch.tensor([0.3, -0.2, 0.1, 0.5]),
        torch.tensor([2.0, 0.5, 3.0, 0.1]),
        torch.tensor([4.0, 0.2, 1.0]),
    )
    assert net.is_normalized
    x = torch.randn(5, 4, requires_grad=True)
    y, Jt = net.forward_jacobian_t(x)
    torch.testing.assert_close(y, net(x))
    J = torch.autograd.functional.jacobian(lambda z: net(z).sum(0), x).permute(1, 0, 2)
    torch.testing.assert_close(Jt, J.transpose(-1, -2))
    scalar = MLP(4, 1, (8,), periodic=periodic).double()
    scalar.set_normalization(torch.ones(4), torch.full((4,), 2.0), torch.tensor([3.0]))
    val, g = scalar.forward_gradient(x)
    (ref,) = torch.autograd.grad(scalar(x).sum(), x)
    torch.testing.assert_close(g, ref)
    # periodic inputs are never shifted or scaled
    if periodic is not None:
        assert net.in_shift[0] == 0 and net.in_scale[0] == 1 and net.in_scale[1] == 0.5


def test_identity_normalization_is_exactly_the_plain_network_and_old_weights_load():
    torch.manual_seed(1)
    net = MLP(3, 2, (6,)).double()
    x = torch.randn(4, 3)
    before = net(x)
    state = {
        k: v for k, v in net.state_dict().items() if k not in ("in_shift", "in_scale", "out_scale")
    }
    other = MLP(3, 2, (6,)).double()
    other.set_normalization(out_scale=torch.tensor([2.0, 2.0]))
    other.load_state_dict(state)  # a file saved before the buffers existed
    assert not other.is_normalized
    assert torch.equal(other(x), before)


def test_bad_normalization_values_raise():
    net = MLP(2, 1, (4,))
    with pytest.raises(ShapeError):
        net.set_normalization(in_scale=torch.ones(3))
    with pytest.raises(NonFiniteError):
        net.set_normalization(in_scale=torch.tensor([1.0, 0.0]))
    with pytest.raises(NonFiniteError):
        net.set_normalization(in_shift=torch.tensor([float("nan"), 0.0]))


def test_data_scales_floor_a_coordinate_that_never_moves():
    x = torch.zeros(10, 4)
    x[:, 0] = torch.linspace(-1, 1, 10)
    s = DataScales.from_arrays(x, torch.ones(10, 1), x, 0.1)
    assert torch.isfinite(s.q_scale).all() and (s.q_scale > 0).all()
    assert s.q_scale[1] == s.q_scale[0]  # the unmoving coordinate takes the largest scale
    with pytest.raises(DataError):
        DataScales.from_arrays(x[:1], torch.ones(1, 1), x[:1], 0.1)


@pytest.mark.parametrize("kind", ["smmc", "smm", "bbnn"])
def test_calibrated_initial_model_matches_the_data_scales(kind):
    """After calibration the initial accelerations and input gains are of the data's size,
    whatever it is (acrobot: q̈ ~ 50-90 rad/s², ∂q̈/∂u ~ 1-2)."""
    sys_ = hs.systems.load("acrobot")
    ds = sample_transitions(sys_, 512, 0)
    torch.manual_seed(0)
    model = hs.build_model(kind, sys_)
    assert not is_calibrated(model)
    s = calibrate(model, ds)
    assert is_calibrated(model) and calibrate(model, ds) is None  # idempotent
    nq = sys_.nq
    a = model.acceleration(ds.x[:, :nq], ds.x[:, nq:], ds.u)
    ratio = a.std(0) / s.a_scale
    assert ((ratio > 0.01) & (ratio < 100)).all(), ratio


@pytest.mark.parametrize("kind", ["smmc", "bbnn"])
def test_training_is_invariant_to_the_units_of_u(kind):
    """u logged in other units (×500): the calibrated model trains to the same predictions."""
    sys_ = hs.systems.load("cartpole")
    ds = sample_transitions(sys_, 256, 0)
    preds = []
    for factor in (1.0, 500.0):
        data = _scaled(ds, factor)
        torch.manual_seed(0)
        model = hs.build_model(kind, sys_)
        calibrate(model, data)
        hs.Trainer(model, hs.TrainingConfig(epochs=3, seed=0, progress=False)).fit(data)
        with torch.no_grad():
            preds.append(model.state_derivative(data.x[:64], data.u[:64]))
    torch.testing.assert_close(preds[0], preds[1], rtol=1e-8, atol=1e-8)


def test_calibration_refuses_data_of_another_system():
    model = hs.build_model("smmc", hs.systems.load("acrobot"))
    ds = sample_transitions(hs.systems.load("double_cartpole"), 16, 0)
    with pytest.raises(DataError):
        calibrate(model, ds)


def test_known_terms_are_left_alone_and_a_learned_residual_gets_the_unexplained_force():
    """A URDF prior with a learned friction: M, V, B are untouched, and the friction net is
    scaled to what they leave unexplained (the friction), not to the whole generalised
    force, which is some 40x larger on the Furuta pendulum."""
    sys_ = hs.systems.load("furuta", "friction")
    ds = sample_transitions(sys_, 256, 0)
    model = hs.from_urdf(sys_, dissipation="learned", dissipation_form="passive")
    q = ds.x[:, :2]
    before = model.mass_matrix(q[:8])
    calibrate(model, ds)
    torch.testing.assert_close(model.mass_matrix(q[:8]), before)
    # the passive friction net -L Lᵀ q̇ scales row i of L by sqrt(τ_i / s_v,i): recover τ
    rows, cols = torch.tril_indices(2, 2)
    r = model.dissipation_term.net.out_scale[rows == cols]
    out = r.pow(2) * ds.x[:, 2:].std(0)
    a = (ds.x_next[:, 2:] - ds.x[:, 2:]) / ds.dt
    full = (model.mass_matrix(q) @ a.unsqueeze(-1)).squeeze(-1).pow(2).mean(0).sqrt()
    friction = sys_.true_model.dissipation(q, ds.x[:, 2:]).pow(2).mean(0).sqrt()
    assert (out < 0.1 * full).all(), (out, full)
    assert ((out > 0.3 * friction) & (out < 5 * friction)).all(), (out, friction)


def test_fully_learned_force_terms_get_the_whole_force_scale():
    sys_ = hs.systems.load("acrobot")
    ds = sample_transitions(sys_, 256, 0)
    torch.manual_seed(0)
    model = hs.build_model("smmc", sys_)
    calibrate(model, ds)
    q = ds.x[:, :2]
    a = (ds.x_next[:, 2:] - ds.x[:, 2:]) / ds.dt
    full = (model.mass_matrix(q) @ a.unsqueeze(-1)).squeeze(-1).pow(2).mean(0).sqrt()
    torch.testing.assert_close(model.dissipation_term.net.out_scale, full, rtol=1e-6, atol=0)
    # passive F̃ = -L Lᵀ q̇: row i of L scaled by sqrt(τ_i / s_v,i), s_v the velocity std
    torch.manual_seed(0)
    passive = hs.build_model("smmc", sys_, dissipation_form="passive")
    calibrate(passive, ds)
    rows, _ = torch.tril_indices(2, 2)
    want = (full / ds.x[:, 2:].std(0)).sqrt()[rows]
    torch.testing.assert_close(passive.dissipation_term.net.out_scale, want, rtol=1e-6, atol=0)
    torch.manual_seed(0)  # "rest": a force network, scaled to the force itself
    rest = hs.build_model("smmc", sys_, dissipation_form="rest")
    calibrate(rest, ds)
    torch.testing.assert_close(rest.dissipation_term.net.out_scale, full, rtol=1e-6, atol=0)


# ------------------------------------------- a learned mass matrix beside known force terms
@pytest.mark.parametrize("kind", ["cholesky", "gram"])
def test_learned_mass_beside_a_known_input_starts_at_the_true_mass_in_closed_form(kind):
    """1-DoF, q̈ = u / m with a known unit input: a constant learned mass matrix (network
    weights zero) is rescaled to exactly m, whatever its data-derived start."""
    from hybridsmm.components import (
        CholeskyMassMatrixNet,
        GramMassMatrixNet,
        SelectionInputMatrix,
        ZeroPotential,
    )

    m_true, dt = 3.7, 0.05
    g = torch.Generator().manual_seed(0)
    q, v, u = (torch.randn(200, 1, generator=g) for _ in range(3))
    u = 20.0 * u
    a = u / m_true  # exact under a zero-order hold: constant acceleration over the step
    x = torch.cat([q, v], -1)
    xn = torch.cat([q + v * dt + 0.5 * a * dt**2, v + a * dt], -1)
    ds = TransitionDataset.from_arrays(x, u, xn, dt, angle_mask=[False])
    if kind == "cholesky":
        mass = CholeskyMassMatrixNet(1, (8,))
        params = list(mass.net.parameters())
    else:
        mass = GramMassMatrixNet(1, 8, radians=(True,))
        params = [mass.net.layers[0].weight]  # constant harmonics sin(b): A(q) constant
    with torch.no_grad():
        for p in params:
            p.zero_()  # M(q) constant: M0 q̈ ∝ u exactly
    model = hs.models.StructuredMechanicalModel(
        mass, ZeroPotential(1), input_matrix=SelectionInputMatrix(1, [0])
    ).double()
    calibrate(model, ds)
    M0 = model.mass.mass_matrix(q[:5])
    torch.testing.assert_close(M0, torch.full_like(M0, m_true), rtol=1e-10, atol=0)
    torch.testing.assert_close(model(x, u)[:, 1:], a, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("system", ["cartpole", "furuta", "acrobot", "double_cartpole"])
@pytest.mark.parametrize("learned", [(), ("input",), ("potential",), ("dissipation",)])
def test_learned_mass_beside_known_urdf_terms_starts_in_the_data_units(system, learned):
    """A URDF model whose mass matrix is learned and whose gravity or input is known starts
    within 10x of the loss of predicting no motion (it started 6e3-2.5e5x above it when the
    mass matrix kept the fully learned model's arbitrary energy unit)."""
    from hybridsmm.angles import state_difference
    from hybridsmm.metrics import test_mse

    sys_ = hs.systems.load(system)
    ds = sample_transitions(sys_, 512, seed=0)
    torch.manual_seed(0)
    model = hs.from_urdf(sys_, mass="learned", **{k: "learned" for k in learned})
    calibrate(model, ds)
    still = state_difference(ds.x_next, ds.x, ds.angle_mask).pow(2).sum(-1).mean()
    assert test_mse(model, ds) < 10 * float(still)


def test_radian_inputs_keep_the_function_of_the_raw_angle_through_normalisation():
    """``MLP(radians=...)``: set_normalization rescales those first-layer columns (and
    shifts the bias) so that the network of the raw input is unchanged; other inputs do
    change it."""
    torch.manual_seed(5)
    net = MLP(2, 3, (8, 8), first_activation="sin", radians=(True, False)).double()
    W0 = net.layers[0].weight.detach().clone()
    x = torch.randn(20, 2, dtype=torch.float64) * 4
    y0 = net(x)
    net.set_normalization(torch.tensor([0.4, 0.0]), torch.tensor([3.6, 1.0]))
    torch.testing.assert_close(net(x), y0, rtol=0, atol=1e-12)
    torch.testing.assert_close(net.layers[0].weight[:, 0], W0[:, 0] * 3.6, rtol=1e-15, atol=0)
    net.set_normalization(torch.tensor([-1.0, 0.0]), torch.tensor([0.5, 1.0]))  # again
    torch.testing.assert_close(net(x), y0, rtol=0, atol=1e-12)
    net.set_normalization(in_scale=torch.tensor([0.5, 2.0]))  # a non-radian input: changes
    assert (net(x) - y0).abs().max() > 1e-3


@pytest.mark.parametrize("qnet", ["gram", "fourier"])
def test_default_smmc_starts_at_integer_frequencies_per_radian_and_ignores_the_base_joints(qnet):
    """``build_model("smmc", system)`` (``qnet="gram"``, and ``"fourier"``): after
    calibration the sinusoidal first layers of M, V, B still have their angle weights at
    integers in {-1, 0, 1} per radian (the biases started on [-pi, pi)), and M does not depend on the
    joints attached to the world (the double cart-pole's cart). ``qnet="sin"`` starts at
    PyTorch's initialisation per radian instead."""
    sys_ = hs.systems.load("double_cartpole")
    ds = sample_transitions(sys_, 256, 0)
    torch.manual_seed(0)
    model = hs.build_model(
        "smmc", sys_, **({} if qnet == hs.builders.DEFAULT_QNET else {"qnet": qnet})
    )
    want = (
        hs.components.GramMassMatrixNet if qnet == "gram" else hs.components.CholeskyMassMatrixNet
    )
    assert type(model.mass) is want
    nets = [model.mass.net, model.potential.net, model.input.net]
    before = [n.layers[0].weight.detach().clone() for n in nets]
    for net in nets:
        b = net.layers[0].bias.detach()
        assert bool((b >= -math.pi).all() and (b < math.pi).all()) and float(b.std()) > 1.0
    s = calibrate(model, ds)
    for net, W in zip(nets, before, strict=True):
        assert net.first_activation == "sin" and net.radians == sys_.angle_mask
        assert net.harmonics == 1
        cols = [i for i in range(sys_.nq) if not net.ignore[i]]
        for j, i in enumerate(cols):
            want = W[:, j] * (s.q_scale[i] if sys_.angle_mask[i] else 1.0)
            torch.testing.assert_close(net.layers[0].weight[:, j], want, rtol=1e-13, atol=0)
            if sys_.angle_mask[i]:  # the frequency per radian
                f = net.layers[0].weight[:, j] / s.q_scale[i]
                torch.testing.assert_close(f, f.round(), rtol=0, atol=1e-12)
                assert set(f.round().tolist()) == {-1.0, 0.0, 1.0}
    assert model.mass.net.ignore == sys_.base_joint_mask == (True, False, False)
    q = ds.x[:16, :3]
    moved = q + torch.tensor([2.5, 0.0, 0.0], dtype=q.dtype)
    torch.testing.assert_close(model.mass.mass_matrix(moved), model.mass.mass_matrix(q),
                               rtol=0, atol=0)  # fmt: skip
    sin = hs.build_model("smmc", sys_, qnet="sin")
    W = sin.mass.net.layers[0].weight.detach()  # fan-in 2 (the cart left out)
    assert sin.mass.net.harmonics is None and sin.mass.net.ignore == sys_.base_joint_mask
    assert float((W - W.round()).abs().max()) > 0.1 and float(W.abs().max()) <= 2**-0.5
    paper = hs.build_model("smmc", sys_, qnet="paper")
    assert paper.mass.net.layers[0].in_features == 3 and paper.mass.net.first_activation == "tanh"
    with pytest.raises(hs.exceptions.UnknownNameError, match="unknown qnet"):
        hs.build_model("smmc", sys_, qnet="cosine")
