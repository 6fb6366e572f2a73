r"""General force components for the plain SMM: :math:`F(q, \dot q, u)` replaces
:math:`\tilde F(q,\dot q) + B(q) u` when the input enters in an unknown, possibly
non-affine way."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import torch
from torch import nn

from ..exceptions import ShapeError
from ._mlp import MLP, minus_at_rest, periodic_inputs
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
    r"""Neural :math:`F(q, \dot q, u)` (paper widths ``(32,)*3``):
    :math:`F = f([q, \dot q, u])` (the paper's form, default), or with ``vanish_at_rest``

    .. math:: F(q, \dot q, u) = f([q, \dot q, u]) - f([q, 0, 0]), \qquad f = \mathrm{MLP},

    zero at rest and unforced, so that a position-only force (gravity) must be learned by
    the potential (see :class:`~hybridsmm.components.DissipationNet`).

    Args:
        nq: coordinates.
        nu: inputs.
        hidden: hidden widths.
        activation: MLP activation.
        periodic: optional ``(nq,)`` mask of angular coordinates [rad], fed to the network
            as ``(cos q_i, sin q_i)``: smooth and 2π-periodic in them (``None``: raw ``q``, as
            in the paper).
        vanish_at_rest: subtract :math:`f([q, 0, 0])`.
    """

    def __init__(
        self,
        nq: int,
        nu: int,
        hidden: Sequence[int] = (32, 32, 32),
        activation: str = "tanh",
        periodic: Sequence[bool] | None = None,
        vanish_at_rest: bool = False,
    ):
        super().__init__()
        self.nq, self.nu = nq, nu
        self.vanish_at_rest = bool(vanish_at_rest)
        self.net = MLP(
            2 * nq + nu,
            nq,
            hidden,
            activation,
            periodic=periodic_inputs(periodic, nq, nq + nu),
            last_bias=not self.vanish_at_rest,
        )

    def force(self, q, v, u):
        batch = torch.broadcast_shapes(q.shape[:-1], v.shape[:-1], u.shape[:-1])
        parts = [t.expand(*batch, t.shape[-1]) for t in (q, v, u)]
        z = torch.cat(parts, -1)
        if not self.vanish_at_rest:
            return self.net(z)
        rest = torch.cat([parts[0], torch.zeros_like(parts[1]), torch.zeros_like(parts[2])], -1)
        return minus_at_rest(self.net, z, rest)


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
