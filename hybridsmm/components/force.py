r"""General force components for the plain SMM: :math:`F(q, \dot q, u)` replaces
:math:`\tilde F(q,\dot q) + B(q) u` when the input enters in an unknown, possibly
non-affine way."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import torch
from torch import nn

from ..exceptions import ShapeError
from ._mlp import MLP, periodic_inputs
from .dissipation import Dissipation
from .input_matrix import InputMatrix

__all__ = ["GeneralizedForce", "ForceNet", "ControlAffineForce"]


class GeneralizedForce(nn.Module, ABC):
    r"""Contract: :math:`F(q, \dot q, u)`, ``(..., nq), (..., nq), (..., nu) -> (..., nq)``."""

    nq: int
    nu: int

    @abstractmethod
    def force(self, q: torch.Tensor, v: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Generalised force [N·m or N], ``(..., nq)``."""

    def forward(self, q, v, u):
        return self.force(q, v, u)


class ForceNet(GeneralizedForce):
    r"""Neural :math:`F(q, \dot q, u) = \mathrm{MLP}([q, \dot q, u])` (paper widths ``(32,)*3``).

    Args:
        nq: coordinates.
        nu: inputs.
        hidden: hidden widths.
        activation: MLP activation.
        periodic: optional ``(nq,)`` mask of angular coordinates [rad], fed to the network
            as ``(cos q_i, sin q_i)``: smooth and 2π-periodic in them (``None``: raw ``q``, as
            in the paper).
    """

    def __init__(
        self,
        nq: int,
        nu: int,
        hidden: Sequence[int] = (32, 32, 32),
        activation: str = "tanh",
        periodic: Sequence[bool] | None = None,
    ):
        super().__init__()
        self.nq, self.nu = nq, nu
        self.net = MLP(
            2 * nq + nu, nq, hidden, activation, periodic=periodic_inputs(periodic, nq, nq + nu)
        )

    def force(self, q, v, u):
        batch = torch.broadcast_shapes(q.shape[:-1], v.shape[:-1], u.shape[:-1])
        parts = [t.expand(*batch, t.shape[-1]) for t in (q, v, u)]
        return self.net(torch.cat(parts, -1))


class ControlAffineForce(GeneralizedForce):
    r""":math:`F = \tilde F(q, \dot q) + B(q) u` from a dissipation and an input matrix."""

    def __init__(self, input_matrix: InputMatrix, dissipation: Dissipation):
        super().__init__()
        if input_matrix.nq != dissipation.nq:
            raise ShapeError(
                f"input matrix nq={input_matrix.nq} != dissipation nq={dissipation.nq}"
            )
        self.input_matrix, self.dissipation = input_matrix, dissipation
        self.nq, self.nu = input_matrix.nq, input_matrix.nu

    def force(self, q, v, u):
        return self.dissipation.force(q, v) + self.input_matrix.force(q, u)
