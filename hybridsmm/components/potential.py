r"""Potential components: the :math:`\nabla V(q)` term of the SMM.

A component implements
:meth:`Potential.potential() <hybridsmm.components.Potential.potential>` (:math:`V(q)` [J]);
the gradient :math:`\nabla V(q)` (a generalised force [N·m or N]) is derived by autograd on
the base class and overridden with a closed form where an implementation has one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import torch
from torch import nn

from ..pinocchio import PinocchioRobot
from ._mlp import MLP, periodic_inputs
from ._sum import TermSum, summed

__all__ = ["Potential", "PotentialNet", "PinocchioPotential", "ZeroPotential", "PotentialSum"]


class Potential(nn.Module, ABC):
    """Contract: a scalar potential ``V(q)``, ``(..., nq) -> (...)``.

    Attributes:
        nq: number of generalised coordinates.
    """

    nq: int

    @abstractmethod
    def potential(self, q: torch.Tensor) -> torch.Tensor:
        """``V(q)`` [J], ``(...)``."""

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.potential(q)

    def gradient(self, q: torch.Tensor) -> torch.Tensor:
        r""":math:`\nabla V(q)`, ``(..., nq)`` (default: autograd with ``create_graph``)."""
        with torch.enable_grad():
            qg = q if q.requires_grad else q.detach().requires_grad_(True)
            V = self.potential(qg).sum()
            if not V.requires_grad:  # V does not depend on q
                return torch.zeros_like(q)
            (g,) = torch.autograd.grad(V, qg, create_graph=True, allow_unused=True)
        return torch.zeros_like(q) if g is None else g


class PotentialNet(Potential):
    r"""Neural potential :math:`V(q) = \mathrm{MLP}(q)`; :math:`\nabla V` from the
    forward-propagated input Jacobian (no second-order autograd).

    Args:
        nq: number of coordinates.
        hidden: hidden widths (paper: ``(32, 32, 32)``).
        activation: MLP activation.
        periodic: optional ``(nq,)`` mask of angular coordinates [rad], fed to the network
            as ``(cos q_i, sin q_i)``: smooth and 2π-periodic in them (``None``: raw ``q``, as
            in the paper).
        first_activation: activation of the first hidden layer (default ``activation``;
            ``"sin"``: sinusoidal features, see :class:`~hybridsmm.components.MLP`).
        radians: optional ``(nq,)`` mask of raw angles whose first-layer weights are kept per
            radian by the normalisation (see :class:`~hybridsmm.components.MLP`).
        harmonics: optional integer frequencies of a sinusoidal first layer on the
            ``radians`` inputs at initialisation (see :class:`~hybridsmm.components.MLP`).
    """

    def __init__(
        self,
        nq: int,
        hidden: Sequence[int] = (32, 32, 32),
        activation: str = "tanh",
        periodic: Sequence[bool] | None = None,
        first_activation: str | None = None,
        radians: Sequence[bool] | None = None,
        harmonics: int | None = None,
    ):
        super().__init__()
        self.nq = nq
        self.net = MLP(
            nq,
            1,
            hidden,
            activation,
            periodic=periodic_inputs(periodic, nq),
            first_activation=first_activation,
            radians=radians,
            harmonics=harmonics,
        )

    def potential(self, q: torch.Tensor) -> torch.Tensor:
        return self.net(q).squeeze(-1)

    def gradient(self, q: torch.Tensor) -> torch.Tensor:
        return self.net.forward_gradient(q)[1]


class PinocchioPotential(Potential):
    r"""Known gravitational potential from a URDF: :math:`V(q) = -\sum_i m_i\, g^\top p_i(q)`
    and :math:`\nabla V = g(q)` (Pinocchio's generalised gravity, analytic derivatives)."""

    def __init__(self, robot: PinocchioRobot):
        super().__init__()
        self.robot = robot
        self.nq = robot.nq

    def potential(self, q: torch.Tensor) -> torch.Tensor:
        return self.robot.potential(q)

    def gradient(self, q: torch.Tensor) -> torch.Tensor:
        return self.robot.gravity(q)


class ZeroPotential(Potential):
    """:math:`V = 0` (e.g. a horizontal mechanism, or gravity folded into another term)."""

    def __init__(self, nq: int):
        super().__init__()
        self.nq = nq

    def potential(self, q: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(q[..., 0])

    def gradient(self, q: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(q)


class PotentialSum(TermSum, Potential):
    r""":math:`V = \sum_i V_i`, e.g. known gravity plus a learned residual (spring)."""

    contract = Potential
    potential = summed("potential")
    gradient = summed("gradient")
