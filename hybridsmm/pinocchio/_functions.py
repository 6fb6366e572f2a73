r"""The autograd Functions over Pinocchio: one set, with an optional inertial-parameter input.

Every Function takes the robot, its inputs in minimal coordinates and the inertial
parameters :math:`\pi` ``(nb, 10)`` (Pinocchio's order), or ``None`` for the robot's own
fixed values. The forward calls the robot's numpy kernels once per sample; when autograd
will need them, it also computes the per-sample Jacobians of the output with respect to
each input that requires a gradient, flattened to ``J (B, m, d)`` (``m`` output entries,
``d`` input entries per sample). Every backward is then the same contraction,
:func:`_vjp`: for an upstream gradient :math:`\bar y_k` of sample :math:`k`,

.. math::

    \bar w_k = J_k^\top \bar y_k \quad\text{(a per-sample input } w\text{)},\qquad
    \bar\pi = \sum_k J_{\pi,k}^\top \bar y_k \quad\text{(}\pi\text{ is shared by the batch)}.

The inertial-parameter Jacobians come from the linearity of rigid-body dynamics in
:math:`\pi` through Pinocchio's joint torque regressor,
:math:`\mathrm{ID}(q, \dot q, \ddot q) = Y(q, \dot q, \ddot q)\,\pi`; each backward below
states its Jacobians.
"""

from __future__ import annotations

import numpy as np
import torch

from ..exceptions import DifferentiabilityError

__all__ = ["ABA", "CRBA", "Coriolis", "Gravity", "Potential"]


def _to_numpy(t: torch.Tensor, cols: int) -> np.ndarray:
    """Flat float64 ``(B, cols)`` copy of a tensor for the numpy kernels."""
    return np.ascontiguousarray(t.detach().to("cpu", torch.float64).reshape(-1, cols).numpy())


def _back(a: np.ndarray, like: torch.Tensor, shape) -> torch.Tensor:
    """A kernel's result as a tensor of ``like``'s dtype and device, shaped ``shape``."""
    return torch.from_numpy(a).to(device=like.device, dtype=like.dtype).reshape(shape)


def _first_order_only(name: str) -> None:
    """Refuse double backward loudly instead of returning silently incomplete derivatives.

    The backward passes contract constant Jacobians from Pinocchio, so their results are not
    differentiable again; autograd runs a backward with grad mode on exactly when
    ``create_graph=True`` was asked for.
    """
    if torch.is_grad_enabled():
        raise DifferentiabilityError(
            f"{name}: Pinocchio-backed terms have analytic first derivatives only; second "
            "derivatives (create_graph=True, Hessians) are not available. Use finite "
            "differences of first derivatives (hybridsmm.trajopt falls back to them), or "
            "a learned/parametric component if you need them"
        )


class _Jacobian:
    r"""A saved per-sample Jacobian ``J (B, m, d)`` (float64, CPU) and how to return its
    contraction: shaped, typed and placed like its input, and summed over the batch for
    an input shared by every sample (:math:`\pi`, ``d = 10 nb``)."""

    def __init__(self, J: np.ndarray, like: torch.Tensor, shared: bool = False):
        self.J = torch.from_numpy(np.ascontiguousarray(J))
        self.shape, self.dtype, self.device = like.shape, like.dtype, like.device
        self.shared = shared


def _vjp(grad: torch.Tensor, jac: _Jacobian | None) -> torch.Tensor | None:
    r"""The one contraction of every backward: :math:`J_k^\top \bar y_k` per sample, summed
    over the batch for a shared input (:math:`\pi`); ``grad`` is ``(..., m)`` flattened to
    ``(B, m)`` with ``B`` the batch size of ``jac``."""
    if jac is None:
        return None
    g = grad.detach().to("cpu", torch.float64).reshape(jac.J.shape[0], 1, -1)
    out = (g @ jac.J).squeeze(-2)
    if jac.shared:
        out = out.sum(0)
    return out.reshape(jac.shape).to(device=jac.device, dtype=jac.dtype)


def _backward(name: str, ctx, grad: torch.Tensor) -> tuple:
    """Every first-order backward: the shared contraction for each saved Jacobian."""
    _first_order_only(name)
    return (None, *(_vjp(grad, j) for j in ctx.jacobians))


def _forward(ctx, robot, kernel, inputs, pi, pi_jacobian) -> torch.Tensor:
    """Forward of a Function whose kernel returns its value and, with ``derivatives``, the
    Jacobians w.r.t. each of ``inputs`` (``(B, n, n)`` each): the plain kernel when no
    gradient is needed, else the value and the Jacobians autograd will contract, with
    ``pi_jacobian(args, value, jacobians) -> (B, n, 10 nb)`` when :math:`\\pi` needs one."""
    robot._sync(pi)
    q = inputs[0]
    args = [_to_numpy(t, robot.nq) for t in inputs]
    need = ctx.needs_input_grad[1:]
    ctx.jacobians = ()
    if not any(need):
        return _back(kernel(*args, derivatives=False), q, q.shape)
    value, *jacs = kernel(*args, derivatives=True)
    ctx.jacobians = (
        *(_Jacobian(J, t) if n else None for J, t, n in zip(jacs, inputs, need, strict=False)),
        _Jacobian(pi_jacobian(args, value, jacs), pi, shared=True) if need[-1] else None,
    )
    return _back(value, q, q.shape)


class ABA(torch.autograd.Function):
    r""":math:`\ddot q = \mathrm{ABA}(q, \dot q, \tau; \pi, a) = M^{-1}(\tau - C\dot q - g)`,
    with :math:`M = M_{\text{links}}(q; \pi) + \mathrm{diag}(a)` (``a``: the armature, or
    ``None`` for the model's own)."""

    @staticmethod
    def forward(ctx, robot, q, v, tau, pi, arm=None):
        robot._sync(pi, arm)
        n = robot.nq
        args = [_to_numpy(t, n) for t in (q, v, tau)]
        need = ctx.needs_input_grad[1:]
        ctx.jacobians = ()
        if not any(need):
            return _back(robot._np_aba(*args, derivatives=False), q, q.shape)
        a, dq, dv, minv = robot._np_aba(*args, derivatives=True)
        jpi = jarm = None
        if need[3]:  # −M⁻¹ Y(q, q̇, q̈), M⁻¹ = ∂q̈/∂τ
            jpi = _Jacobian(-minv @ robot._np_regressors(args[0], args[1], a), pi, shared=True)
        if len(need) > 4 and need[4]:  # −M⁻¹ diag(q̈)
            jarm = _Jacobian(-minv * a[:, None, :], arm, shared=True)
        ctx.jacobians = (
            *(
                _Jacobian(J, t) if nd else None
                for J, t, nd in zip((dq, dv, minv), (q, v, tau), need, strict=False)
            ),
            jpi,
            jarm,
        )
        return _back(a, q, q.shape)

    # Jacobians (per sample): ∂q̈/∂q and ∂q̈/∂q̇ from computeABADerivatives, ∂q̈/∂τ = M⁻¹.
    # π: at fixed (q, q̇, τ), τ = ID(q, q̇, q̈; π) = Y(q, q̇, q̈) π + diag(a) q̈; differentiating,
    # 0 = M dq̈ + Y dπ, so ∂q̈/∂π = −M⁻¹ Y(q, q̇, q̈). Armature: 0 = M dq̈ + e_i q̈_i da_i, so
    # ∂q̈/∂a_i = −M⁻¹ e_i q̈_i, i.e. ∂q̈/∂a = −M⁻¹ diag(q̈). Backward: q̄ = (∂q̈/∂q)ᵀ ȳ, ...,
    # π̄ = Σ_k (−M⁻¹Y)_kᵀ ȳ_k, ā = Σ_k (−M⁻¹ diag(q̈))_kᵀ ȳ_k.
    @staticmethod
    def backward(ctx, grad):
        return _backward("ABA", ctx, grad)


class CRBA(torch.autograd.Function):
    r""":math:`M(q; \pi, a) = M_{\text{links}}(q; \pi) + \mathrm{diag}(a)` (CRBA), ``(..., n, n)``."""

    @staticmethod
    def forward(ctx, robot, q, pi, arm=None):
        n = robot.nq
        robot._sync(pi, arm)
        qn = _to_numpy(q, n)
        need = ctx.needs_input_grad
        jq = jpi = jarm = None
        if need[1]:
            jq = _Jacobian(robot._np_crba_jacobian(qn).reshape(-1, n * n, n), q)
        if need[2]:
            zero = np.zeros_like(qn)
            y0 = robot._np_regressors(qn, zero, zero)
            cols = []
            for j in range(n):
                e = np.zeros_like(qn)
                e[:, j] = 1.0
                cols.append(robot._np_regressors(qn, zero, e) - y0)
            jpi = _Jacobian(np.stack(cols, 2).reshape(qn.shape[0], n * n, -1), pi, shared=True)
        if len(need) > 3 and need[3]:  # ∂M_ij/∂a_k = δ_ij δ_ik
            J = np.zeros((qn.shape[0], n * n, n))
            J[:, np.arange(n) * (n + 1), np.arange(n)] = 1.0
            jarm = _Jacobian(J, arm, shared=True)
        ctx.jacobians = (jq, jpi, jarm)
        return _back(robot._np_crba(qn), q, (*q.shape, n))

    # Column j of M is inverse dynamics at zero velocity and unit acceleration e_j, minus
    # gravity: M e_j = ID(q, 0, e_j) − g(q). So ∂M_ij/∂q_k = ∂ID(q, 0, e_j)_i/∂q_k −
    # ∂g_i/∂q_k (computeRNEADerivatives, computeGeneralizedGravityDerivatives; the armature
    # term diag(a) e_j is constant in q) and ∂M_ij/∂π = (Y(q, 0, e_j) − Y(q, 0, 0))_i,
    # ∂M_ij/∂a_k = δ_ij δ_ik. With (i, j) flattened to one output index the backward is the
    # shared contraction: q̄_k = Σ_ij Ḡ_ij ∂M_ij/∂q_k, π̄ and ā likewise summed over the batch.
    @staticmethod
    def backward(ctx, grad):
        return _backward("CRBA", ctx, grad)


class Coriolis(torch.autograd.Function):
    r""":math:`C(q, \dot q; \pi)\dot q = \mathrm{ID}(q, \dot q, 0) - g(q)`."""

    @staticmethod
    def forward(ctx, robot, q, v, pi):
        def pi_jacobian(args, c, jacs):  # Y(q, q̇, 0) − Y(q, 0, 0)
            zero = np.zeros_like(args[0])
            Y = robot._np_regressors
            return Y(args[0], args[1], zero) - Y(args[0], zero, zero)

        return _forward(ctx, robot, robot._np_coriolis, (q, v), pi, pi_jacobian)

    # ∂(Cq̇)/∂q = ∂ID(q, q̇, 0)/∂q − ∂g/∂q, ∂(Cq̇)/∂q̇ = ∂ID(q, q̇, 0)/∂q̇ (RNEA derivatives at
    # zero acceleration); Cq̇ = (Y(q, q̇, 0) − Y(q, 0, 0)) π, so ∂(Cq̇)/∂π is that regressor
    # difference.
    @staticmethod
    def backward(ctx, grad):
        return _backward("Coriolis", ctx, grad)


class Gravity(torch.autograd.Function):
    r""":math:`g(q; \pi) = \nabla V(q) = \mathrm{ID}(q, 0, 0)`."""

    @staticmethod
    def forward(ctx, robot, q, pi):
        def pi_jacobian(args, g, jacs):  # Y(q, 0, 0)
            zero = np.zeros_like(args[0])
            return robot._np_regressors(args[0], zero, zero)

        return _forward(ctx, robot, robot._np_gravity, (q,), pi, pi_jacobian)

    # ∂g/∂q from computeGeneralizedGravityDerivatives; g = Y(q, 0, 0) π, so ∂g/∂π = Y(q, 0, 0).
    @staticmethod
    def backward(ctx, grad):
        return _backward("Gravity", ctx, grad)


class Potential(torch.autograd.Function):
    r""":math:`V(q; \pi) = r(q)^\top \pi` [J], ``(...)``."""

    @staticmethod
    def forward(ctx, robot, q, pi):
        robot._sync(pi)
        qn = _to_numpy(q, robot.nq)
        ctx.robot = robot
        ctx.save_for_backward(q, pi)
        ctx.jacobians = (None, None)
        if ctx.needs_input_grad[2]:
            reg = robot._np_potential_regressor(qn)
            ctx.jacobians = (None, _Jacobian(reg[:, None, :], pi, shared=True))
        return _back(robot._np_potential(qn), q, q.shape[:-1])

    # ∂V/∂q = g(q), computed by the Gravity Function so that this backward is itself
    # differentiable in q (energy-based controllers differentiate V twice); ∂V/∂π = r(q)
    # (computePotentialEnergyRegressor), the shared contraction with m = 1.
    @staticmethod
    def backward(ctx, grad):
        q, pi = ctx.saved_tensors
        gq = None
        if ctx.needs_input_grad[1]:
            gq = grad.unsqueeze(-1) * Gravity.apply(ctx.robot, q, pi)
        return None, gq, _vjp(grad, ctx.jacobians[1])
