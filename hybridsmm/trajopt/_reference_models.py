r"""Small closed-form torch models with the dynamics interface, for tests and benchmarks.

They implement the contract trajectory optimisation relies on (``nq``, ``nu``,
``state_derivative(x, u)``, batched, float64, autograd-differentiable) without depending on
the rest of the package.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

__all__ = ["CartpoleClosedForm", "LinearModel"]


class CartpoleClosedForm(nn.Module):
    r"""The paper's cartpole in closed form, θ = 0 upright (the Paper protocol page of the docs).

    .. math::

        M(q) = \begin{bmatrix} 11 & 5\cos\theta \\ 5\cos\theta & 3.5 \end{bmatrix},\quad
        V = 49.05 \cos\theta,\quad B = [1, 0]^\top,

    so :math:`C(q, \dot q)\dot q = [-5 \sin\theta\, \dot\theta^2, 0]` and
    :math:`M \ddot q = [u + 5\sin\theta\,\dot\theta^2,\ 49.05 \sin\theta]`.
    ``q = [x [m], θ [rad]]``, ``u`` = cart force [N].
    """

    nq = 2
    nu = 1

    def state_derivative(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``x (..., 4)``, ``u (..., 1)`` -> ``(..., 4)``."""
        th, xd, thd = x[..., 1], x[..., 2], x[..., 3]
        c, s = torch.cos(th), torch.sin(th)
        r1 = u[..., 0] + 5.0 * s * thd * thd
        r2 = 49.05 * s
        det = 11.0 * 3.5 - 25.0 * c * c
        xdd = (3.5 * r1 - 5.0 * c * r2) / det
        thdd = (-5.0 * c * r1 + 11.0 * r2) / det
        return torch.stack([xd, thd, xdd, thdd], dim=-1)


class LinearModel(nn.Module):
    r"""A linear system :math:`\dot x = A x + B u` with ``x = [q, v]``.

    Args:
        A: ``(2nq, 2nq)``.
        B: ``(2nq, nu)``.
    """

    def __init__(self, A, B) -> None:
        super().__init__()
        A = torch.as_tensor(np.asarray(A, dtype=np.float64))
        B = torch.as_tensor(np.asarray(B, dtype=np.float64))
        self.nq = A.shape[0] // 2
        self.nu = B.shape[1]
        self.register_buffer("A", A)
        self.register_buffer("B", B)

    def state_derivative(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return x @ self.A.T + u @ self.B.T
