r"""Batched first and second derivatives of knot-wise functions by reverse-mode autograd.

Knots (and collocation elements) are independent samples of a batch, so the Jacobian row
:math:`i` of *every* sample comes out of one backward pass of the scalar
:math:`\sum_k f_i(w_k)` with respect to the whole batch :math:`(w_k)_k`
("sum over the batch"). A ``(B, m)`` output therefore costs ``m`` backward passes, and a
weighted Hessian of ``(B, d)`` inputs costs one backward pass with ``create_graph`` plus
``d`` more. The passes are first tried as one vmapped backward
(``is_grads_batched=True``, about 2x faster here); models built from custom
:class:`torch.autograd.Function` s without vmap support fall back, once and for good
(:class:`GradMode`), to a loop of plain :func:`torch.autograd.grad` calls. Second
derivatives need a twice-differentiable backward.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from ..exceptions import NonFiniteError, SolverError

__all__: list[str] = []  # private helpers of hybridsmm.trajopt

Dynamics = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def to_tensor(a: np.ndarray, requires_grad: bool = False) -> torch.Tensor:
    """A float64 tensor copy of ``a`` (optionally a leaf that requires grad)."""
    t = torch.tensor(np.asarray(a, dtype=np.float64), dtype=torch.float64)
    return t.requires_grad_(True) if requires_grad else t


def check_finite(values: np.ndarray, what: str) -> None:
    """Raise :class:`NonFiniteError` if ``values`` holds NaN or Inf."""
    if not np.all(np.isfinite(values)):
        bad = np.argwhere(~np.isfinite(values))[:3].tolist()
        raise NonFiniteError(
            f"{what} contains NaN/Inf (first entries at {bad}); check the model and the "
            "iterate (initial guess, bounds) for values outside the model's valid range"
        )


class GradMode:
    """Whether batched backward passes (``is_grads_batched``, i.e. vmap over the backward)
    work for a model; switched off for good after the first failure (custom
    :class:`torch.autograd.Function` s without vmap support), which falls back to a loop."""

    def __init__(self) -> None:
        self.batched = True


def _rows(output, inputs, seeds_count, seed, mode: GradMode, create_graph=False):
    """Backward passes of ``output`` with one-hot seeds ``seed(r)``, batched when possible."""
    if mode.batched:
        V = torch.stack([seed(r) for r in range(seeds_count)])
        try:
            return torch.autograd.grad(
                output,
                list(inputs),
                grad_outputs=V,
                is_grads_batched=True,
                retain_graph=True,
                allow_unused=True,
                create_graph=create_graph,
            )
        except (RuntimeError, NotImplementedError):  # no vmap rule: loop instead
            mode.batched = False
    per = [
        torch.autograd.grad(
            output, list(inputs), grad_outputs=seed(r), retain_graph=True, allow_unused=True
        )
        for r in range(seeds_count)
    ]
    return [
        None if per[0][i] is None else torch.stack([p[i] for p in per]) for i in range(len(inputs))
    ]


def jacobian_rows(
    output: torch.Tensor, inputs: Sequence[torch.Tensor], mode: GradMode | None = None
) -> list[np.ndarray]:
    """Per-sample Jacobians of a batched output w.r.t. batched leaf inputs.

    Args:
        output: ``(B, m)`` tensor built from ``inputs`` by sample-wise operations (sample
            ``k`` of the output depends only on sample ``k`` of each input; several graphs
            may be concatenated along the batch).
        inputs: leaf tensors ``(B_i, d_i)`` with ``requires_grad``.
        mode: :class:`GradMode` (batched backward or a loop of ``m`` passes).

    Returns:
        One array ``(B_i, m, d_i)`` per input: ``J[k, r, j] = d output_r / d input_i[k, j]``
        summed over the output samples that depend on input sample ``k``.
    """
    m = output.shape[-1]
    eye = torch.eye(m, dtype=output.dtype)

    def seed(r):
        return eye[r].expand_as(output)

    grads = _rows(output, inputs, m, seed, mode or GradMode())
    return [
        np.zeros((x.shape[0], m, x.shape[1])) if g is None else g.permute(1, 0, 2).numpy()
        for g, x in zip(grads, inputs, strict=True)
    ]


def weighted_hessian(
    fn: Callable[[torch.Tensor], torch.Tensor],
    points: np.ndarray,
    weights: np.ndarray,
    mode: GradMode | None = None,
) -> np.ndarray:
    r"""Per-sample Hessians :math:`\nabla^2_w (\omega_k^\top f(w))` at ``w = points[k]``.

    Args:
        fn: sample-wise map ``(B, d) -> (B, m)``.
        points: ``(B, d)`` evaluation points.
        weights: ``(B, m)`` weights :math:`\omega_k`.
        mode: :class:`GradMode`.

    Returns:
        ``(B, d, d)`` symmetric Hessians.

    Raises:
        SolverError: if the model's backward is not twice differentiable.
    """
    w = to_tensor(points, requires_grad=True)
    omega = to_tensor(weights)
    B, d = w.shape
    eye = torch.eye(d, dtype=w.dtype)
    try:
        with torch.enable_grad():
            psi = (fn(w) * omega).sum()
            (g,) = torch.autograd.grad(psi, w, create_graph=True)
            if not g.requires_grad:  # fn is affine in w
                return np.zeros((B, d, d))
            (hess,) = _rows(g, [w], d, lambda j: eye[j].expand(B, d), mode or GradMode())
    except RuntimeError as exc:  # e.g. a custom autograd.Function without double backward
        raise SolverError(
            f"second derivatives of the dynamics failed ({exc}); the model's backward is not "
            "twice differentiable: use SQPOptions(hessian='bfgs') or 'gauss_newton'"
        ) from exc
    if hess is None:
        return np.zeros((B, d, d))
    hess = hess.permute(1, 0, 2).numpy()
    return 0.5 * (hess + hess.transpose(0, 2, 1))


def weighted_hessian_fd(
    fn: Callable[[torch.Tensor], torch.Tensor],
    points: np.ndarray,
    weights: np.ndarray,
    mode: GradMode | None = None,
    rel_step: float = 1e-5,
) -> np.ndarray:
    r"""As :func:`weighted_hessian`, by central differences of one vector–Jacobian product.

    Needs first derivatives only (e.g. Pinocchio-backed models whose backward is not
    differentiable). Column ``j`` of the Hessian of :math:`\omega^\top f` is
    :math:`(\nabla(\omega^\top f)(w + h e_j) - \nabla(\omega^\top f)(w - h e_j)) / 2h`
    with :math:`h = 10^{-5} (1 + |w_j|)` per sample (error :math:`O(h^2)`); the gradient
    :math:`\nabla(\omega^\top f) = J^\top \omega` is one backward pass, so all ``2 d``
    shifted copies of the ``B`` points go through a single forward and backward pass of
    ``2 d B`` samples (``mode`` is unused: no per-row passes are needed).
    """
    B, d = points.shape
    h = rel_step * (1.0 + np.abs(points))  # (B, d)
    shifted = np.broadcast_to(points, (2, d, B, d)).copy()
    idx = np.arange(d)
    shifted[0, idx, :, idx] += h.T
    shifted[1, idx, :, idx] -= h.T
    with torch.enable_grad():
        w = to_tensor(shifted.reshape(-1, d), requires_grad=True)
        omega = to_tensor(
            np.broadcast_to(weights, (2, d) + weights.shape).reshape(-1, weights.shape[1])
        )
        (grad,) = torch.autograd.grad((fn(w) * omega).sum(), w, allow_unused=True)
    if grad is None:  # fn does not depend on w
        return np.zeros((B, d, d))
    g = grad.numpy().reshape(2, d, B, d)  # g[s, j, b, i]: d/dw_i at w_b ± h e_j
    hess = ((g[0] - g[1]) / (2.0 * h.T[:, :, None])).transpose(1, 2, 0)  # (B, i, j)
    return 0.5 * (hess + hess.transpose(0, 2, 1))


def rk4_step(f: Dynamics, x: torch.Tensor, u: torch.Tensor, dt: float) -> torch.Tensor:
    r"""One classic Runge–Kutta-4 step with zero-order-hold input.

    .. math::

        k_1 = f(x, u),\ k_2 = f(x + \tfrac{h}{2} k_1, u),\ k_3 = f(x + \tfrac{h}{2} k_2, u),\
        k_4 = f(x + h k_3, u),\quad x^+ = x + \tfrac{h}{6}(k_1 + 2k_2 + 2k_3 + k_4)

    Args:
        f: state derivative ``(..., nx), (..., nu) -> (..., nx)``.
        x: ``(..., nx)`` states; u: ``(..., nu)`` inputs; dt: step ``h`` [s].
    """
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
