"""hybridsmm.metrics: test errors and discrete Jacobian errors.

Truth checks: the true model scores zero on noiseless data; known offsets give the known
error (with wrapping); batched Jacobians match a closed form (a linear system, for which
RK4 is exact) and central finite differences of the true system.
"""

from __future__ import annotations

import math

import pytest
import torch

import hybridsmm as hs
from hybridsmm import data, metrics
from hybridsmm.components import ConstantInputMatrix, ConstantMassMatrix, ZeroPotential
from hybridsmm.exceptions import DataError
from hybridsmm.linearization import discrete_jacobians

torch.set_num_threads(1)
F64 = dict(dtype=torch.float64)


@pytest.fixture(scope="module")
def cartpole():
    return hs.systems.load("cartpole", "friction")


@pytest.fixture(scope="module")
def held_out(cartpole):
    return data.paper_test_set(cartpole, n=512)


def test_true_model_has_zero_error(cartpole, held_out):
    assert metrics.test_mse(cartpole.true_model, held_out) < 1e-24
    assert metrics.test_mse(cartpole.discrete(0.05), held_out) < 1e-24
    with pytest.raises(DataError, match="dt=0.1 s differs"):
        metrics.test_mse(cartpole.discrete(0.1), held_out)


def test_known_offsets_give_known_errors(cartpole, held_out):
    offset = torch.tensor([0.1, 2 * math.pi, -0.2, 0.0], **F64)  # 2pi on the angle: no error
    shifted = data.TransitionDataset(
        held_out.x, held_out.u, held_out.x_next + offset, 0.05, "cartpole", cartpole.angle_mask
    )
    res = metrics.evaluate_model(cartpole.true_model, shifted)
    assert res["mse"] == pytest.approx(0.01 + 0.04, rel=1e-9)
    assert res["per_dim_mse"] == pytest.approx([0.01, 0.0, 0.04, 0.0], abs=1e-12)
    assert sum(res["per_dim_mse"]) == pytest.approx(res["mse"])
    assert res["n"] == 512 and res["mse_std"] == pytest.approx(0.0, abs=1e-9)


def test_jacobians_of_a_linear_system_match_the_closed_form():
    # M q'' = B u (constant M, no potential, no friction): RK4 is exact, so
    # A = [[I, h I], [0, I]] and B_d = [[h^2/2 M^-1 B], [h M^-1 B]].
    M = torch.tensor([[2.0, 0.3], [0.3, 1.0]], **F64)
    B = torch.tensor([[1.0], [0.5]], **F64)
    model = hs.StructuredMechanicalModel(
        ConstantMassMatrix(M), ZeroPotential(2), input_matrix=ConstantInputMatrix(B)
    ).double()
    h = 0.05
    x = torch.randn(7, 4, **F64)
    u = torch.randn(7, 1, **F64)
    A, Bd = discrete_jacobians(hs.RK4(model, h), x, u)
    eye, zero = torch.eye(2, **F64), torch.zeros(2, 2, **F64)
    A_ref = torch.cat([torch.cat([eye, h * eye], 1), torch.cat([zero, eye], 1)])
    MiB = torch.linalg.solve(M, B)
    B_ref = torch.cat([h * h / 2 * MiB, h * MiB])
    assert torch.allclose(A, A_ref.expand(7, 4, 4), atol=1e-13)
    assert torch.allclose(Bd, B_ref.expand(7, 4, 1), atol=1e-13)


def test_jacobians_of_the_true_system_match_finite_differences(cartpole):
    step = cartpole.discrete(0.05)
    x = torch.randn(3, 4, **F64)
    u = 20 * torch.randn(3, 1, **F64)
    A, B = discrete_jacobians(step, x, u, batch_size=2)  # two chunks
    eps = 1e-6
    with torch.no_grad():
        for j in range(4):
            e = torch.zeros(4, **F64)
            e[j] = eps
            fd = (step.step(x + e, u) - step.step(x - e, u)) / (2 * eps)
            assert torch.allclose(A[:, :, j], fd, atol=1e-6)
        fd = (step.step(x, u + eps) - step.step(x, u - eps)) / (2 * eps)
        assert torch.allclose(B[:, :, 0], fd, atol=1e-7)


def test_jacobian_errors(cartpole, held_out):
    small = held_out.subset(slice(0, 64))
    same = metrics.jacobian_errors(cartpole.true_model, cartpole.discrete(0.05), small)
    assert same["A_fro_mean"] < 1e-12 and same["B_fro_mean"] < 1e-12 and same["n"] == 64
    torch.manual_seed(0)
    bb = hs.build_model("bbnn", cartpole)
    err = metrics.jacobian_errors(bb, cartpole.true_model, small)
    A_bb, B_bb = discrete_jacobians(hs.RK4(bb, small.dt), small.x, small.u)
    A_t, B_t = discrete_jacobians(hs.RK4(cartpole.true_model, small.dt), small.x, small.u)
    ref = torch.linalg.matrix_norm(A_bb - A_t).mean()
    assert err["A_fro_mean"] == pytest.approx(float(ref), rel=1e-12) and err["A_fro_mean"] > 0
    assert err["B_fro_mean"] == pytest.approx(float(torch.linalg.matrix_norm(B_bb - B_t).mean()))
