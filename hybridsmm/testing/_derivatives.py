"""Finite-difference and autograd Jacobians, and the Euler–Lagrange oracle."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

Tensors = torch.Tensor | Sequence[torch.Tensor]


def _as_tuple(inputs: Tensors) -> tuple[torch.Tensor, ...]:
    return (inputs,) if isinstance(inputs, torch.Tensor) else tuple(inputs)


def numerical_jacobian(
    fn: Callable, inputs: Tensors, eps: float = 1e-6
) -> tuple[torch.Tensor, ...]:
    r"""Central-difference Jacobians of ``fn(*inputs)`` with respect to each input.

    Args:
        fn: callable of tensors returning one tensor ``y``.
        inputs: a tensor or a sequence of tensors (float64 recommended).
        eps: step :math:`\epsilon`.

    Returns:
        one Jacobian per input, shape ``(*y.shape, *input.shape)``.
    """
    xs = [x.detach().clone() for x in _as_tuple(inputs)]
    jacs = []
    with torch.no_grad():
        y_shape = fn(*xs).shape
        for x in xs:
            J = torch.empty(x.numel(), *y_shape, dtype=x.dtype)
            flat = x.view(-1)
            for j in range(x.numel()):
                old = flat[j].item()
                flat[j] = old + eps
                yp = fn(*xs)
                flat[j] = old - eps
                ym = fn(*xs)
                flat[j] = old
                J[j] = (yp - ym) / (2 * eps)
            jacs.append(J.reshape(x.numel(), -1).T.reshape(*y_shape, *x.shape))
    return tuple(jacs)


def autograd_jacobian(fn: Callable, inputs: Tensors) -> tuple[torch.Tensor, ...]:
    """Reverse-mode Jacobians (one backward pass per output entry), same layout as
    :func:`numerical_jacobian`; an input the output does not depend on gets zeros."""
    xs = tuple(x.detach().clone() for x in _as_tuple(inputs))
    J = torch.autograd.functional.jacobian(fn, xs, strict=False, vectorize=False)
    return tuple(J)


def check_jacobian(
    fn: Callable,
    inputs: Tensors,
    atol: float = 1e-6,
    rtol: float = 1e-5,
    eps: float = 1e-6,
    name: str = "fn",
) -> float:
    r"""Assert that autograd's Jacobian of ``fn`` matches central finite differences.

    An entry passes when :math:`|J^{ad} - J^{fd}| \le atol + rtol\,|J^{fd}|`.

    Args:
        fn: callable of tensors returning one tensor.
        inputs: a tensor or a sequence of tensors (float64).
        atol: absolute tolerance.
        rtol: relative tolerance.
        eps: finite-difference step.
        name: shown in the error message.

    Returns:
        the largest absolute difference over all inputs and entries.

    Raises:
        AssertionError: naming the input, the worst entry, both values and the tolerance.
    """
    xs = _as_tuple(inputs)
    ad = autograd_jacobian(fn, xs)
    fd = numerical_jacobian(fn, xs, eps)
    worst = 0.0
    for i, (a, f) in enumerate(zip(ad, fd, strict=True)):
        a = a.to(f.dtype)
        if not torch.isfinite(a).all():
            raise AssertionError(f"{name}: autograd Jacobian w.r.t. input {i} is not finite")
        err = (a - f).abs()
        bad = err > atol + rtol * f.abs()
        if bool(bad.any()):
            k = int(torch.argmax(torch.where(bad, err, torch.zeros_like(err))))
            idx = tuple(int(t) for t in torch.unravel_index(torch.tensor(k), err.shape))
            raise AssertionError(
                f"{name}: Jacobian w.r.t. input {i} disagrees with central differences at entry "
                f"{idx}: autograd {a.reshape(-1)[k].item():.10g}, finite differences "
                f"{f.reshape(-1)[k].item():.10g} (|diff| {err.reshape(-1)[k].item():.3g} > "
                f"atol {atol:g} + rtol {rtol:g}·|fd|); the backward or a hand-written "
                "derivative is wrong"
            )
        worst = max(worst, float(err.max()) if err.numel() else 0.0)
    return worst


def euler_lagrange_torque(
    mass_matrix: Callable,
    potential: Callable,
    q: torch.Tensor,
    v: torch.Tensor,
    a: torch.Tensor,
    h: float = 1e-5,
) -> torch.Tensor:
    r"""Generalised force that the Euler–Lagrange equations demand, by finite differences.

    With :math:`L = T - V`, :math:`T = \tfrac12 \dot q^\top M(q) \dot q`,

    .. math::

        \tau_{EL} = \frac{d}{dt}\frac{\partial L}{\partial \dot q}
        - \frac{\partial L}{\partial q} \;(= M\ddot q + C\dot q + \nabla V),

    where :math:`\tfrac{d}{dt}(M(q)\dot q)` is a central difference in time along
    :math:`q(t) = q + v t + \tfrac12 a t^2` and :math:`\partial L/\partial q` a central
    difference per coordinate. Only evaluations of :math:`M` and :math:`V` are used, so it
    is an independent oracle for Coriolis and gravity code.

    Args:
        mass_matrix: ``q (..., nq) -> M (..., nq, nq)``.
        potential: ``q (..., nq) -> V (...)``.
        q: ``(..., nq)`` positions (float64).
        v: ``(..., nq)`` velocities (float64).
        a: ``(..., nq)`` accelerations (float64).
        h: finite-difference step.

    Returns:
        :math:`\tau_{EL}` ``(..., nq)``.
    """
    with torch.no_grad():

        def momentum(t):
            qt = q + v * t + 0.5 * a * t * t
            return (mass_matrix(qt) @ (v + a * t).unsqueeze(-1)).squeeze(-1)

        def lagrangian(qq):
            T = 0.5 * (v.unsqueeze(-2) @ mass_matrix(qq) @ v.unsqueeze(-1))[..., 0, 0]
            return T - potential(qq)

        dL_dq = torch.zeros_like(q)
        for i in range(q.shape[-1]):
            e = torch.zeros_like(q)
            e[..., i] = h
            dL_dq[..., i] = (lagrangian(q + e) - lagrangian(q - e)) / (2 * h)
        return (momentum(h) - momentum(-h)) / (2 * h) - dL_dq
