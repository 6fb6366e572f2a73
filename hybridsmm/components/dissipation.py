r"""Dissipation components: the non-conservative, non-actuated force :math:`\tilde F(q, \dot q)`
on the right-hand side of the SMM-C (friction, damping, unmodelled effects).

Sign convention: :math:`\tilde F` is a generalised force that *acts on* the system, so
viscous friction is :math:`\tilde F = -b \dot q`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import torch
from torch import nn

from ..exceptions import NonFiniteError, ShapeError
from ._mlp import MLP, periodic_inputs
from ._sum import TermSum, summed

__all__ = ["Dissipation", "DissipationNet", "JointFriction", "ZeroDissipation", "DissipationSum"]


class Dissipation(nn.Module, ABC):
    r"""Contract: :math:`\tilde F(q, \dot q)`, ``(..., nq), (..., nq) -> (..., nq)``."""

    nq: int

    @abstractmethod
    def force(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Generalised force [N·m or N], ``(..., nq)``."""

    def forward(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return self.force(q, v)


class DissipationNet(Dissipation):
    """Neural :math:`\\tilde F(q, \\dot q) = \\mathrm{MLP}([q, \\dot q])` (paper widths ``(32,)*3``).

    Args:
        zero_init: start from :math:`\\tilde F = 0` (for a residual on a known term).
        periodic: optional ``(nq,)`` mask of angular coordinates [rad], fed to the network
            as ``(cos q_i, sin q_i)``: smooth and 2π-periodic in them (``None``: raw ``q``, as
            in the paper).
    """

    def __init__(
        self,
        nq: int,
        hidden: Sequence[int] = (32, 32, 32),
        activation: str = "tanh",
        zero_init: bool = False,
        periodic: Sequence[bool] | None = None,
    ):
        super().__init__()
        self.nq = nq
        self.net = MLP(
            2 * nq,
            nq,
            hidden,
            activation,
            zero_last=zero_init,
            periodic=periodic_inputs(periodic, nq, extra=nq),
        )

    def force(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        q, v = torch.broadcast_tensors(q, v)
        return self.net(torch.cat([q, v], -1))


def _inv_softplus(x: torch.Tensor) -> torch.Tensor:
    x = x.clamp_min(1e-8)
    return x + torch.log(-torch.expm1(-x))


class JointFriction(Dissipation):
    r"""Viscous plus smooth Coulomb joint friction,

    .. math::

        \tilde F_i = -b_i \dot q_i - c_i \tanh(\dot q_i / s),

    with :math:`b_i, c_i \ge 0` [N·m·s/rad, N·m (N·s/m, N for prismatic joints)] and
    smoothing velocity :math:`s` [rad/s]. Learnable coefficients stay non-negative through
    a softplus parameterisation.

    Args:
        viscous: ``(nq,)`` coefficients :math:`b`.
        coulomb: ``(nq,)`` coefficients :math:`c`.
        smoothing: :math:`s` (the protocol uses 0.01).
        learnable: learn :math:`b, c` from data (initialised at the given values).
    """

    def __init__(self, viscous, coulomb, smoothing: float = 0.01, learnable: bool = False):
        super().__init__()
        # float64 so that URDF coefficients (e.g. 0.1) are not rounded to float32
        b = torch.as_tensor(viscous, dtype=torch.float64).reshape(-1)
        c = torch.as_tensor(coulomb, dtype=torch.float64).reshape(-1)
        if b.shape != c.shape:
            raise ShapeError(
                f"viscous {tuple(b.shape)} and coulomb {tuple(c.shape)} differ in shape"
            )
        if not (torch.isfinite(b).all() and torch.isfinite(c).all()):
            raise NonFiniteError("friction coefficients contain NaN or Inf")
        if (b < 0).any() or (c < 0).any():
            raise ShapeError(
                f"friction coefficients must be non-negative, got viscous={b.tolist()} "
                f"coulomb={c.tolist()} (negative friction would add energy); pass b, c >= 0"
            )
        if smoothing <= 0:
            raise ShapeError(f"smoothing must be positive, got {smoothing}")
        self.nq = b.shape[0]
        self.smoothing = float(smoothing)
        self.learnable = learnable
        if learnable:
            self.raw_viscous = nn.Parameter(_inv_softplus(b))
            self.raw_coulomb = nn.Parameter(_inv_softplus(c))
        else:
            self.register_buffer("_viscous", b.clone())
            self.register_buffer("_coulomb", c.clone())

    @classmethod
    def from_robot(cls, robot, learnable: bool = False, smoothing: float = 0.01) -> JointFriction:
        """Coefficients from the URDF's ``<dynamics damping=… friction=…>`` via Pinocchio."""
        return cls(robot.damping, robot.coulomb_friction, smoothing, learnable)

    def set_coefficients(self, viscous, coulomb) -> None:
        """Set learnable coefficients (e.g. a data-driven start); clamped to stay >= 0.

        Raises:
            ShapeError: fixed coefficients, or values of the wrong shape.
        """
        if not self.learnable:
            raise ShapeError("these friction coefficients are fixed; build with learnable=True")
        b = torch.as_tensor(viscous, dtype=torch.float64).reshape(-1)
        c = torch.as_tensor(coulomb, dtype=torch.float64).reshape(-1)
        if b.shape != (self.nq,) or c.shape != (self.nq,):
            raise ShapeError(f"need {self.nq} viscous and coulomb coefficients")
        with torch.no_grad():
            self.raw_viscous.copy_(_inv_softplus(b).to(self.raw_viscous.dtype))
            self.raw_coulomb.copy_(_inv_softplus(c).to(self.raw_coulomb.dtype))

    @property
    def viscous(self) -> torch.Tensor:
        """:math:`b`, ``(nq,)``."""
        return nn.functional.softplus(self.raw_viscous) if self.learnable else self._viscous

    @property
    def coulomb(self) -> torch.Tensor:
        """:math:`c`, ``(nq,)``."""
        return nn.functional.softplus(self.raw_coulomb) if self.learnable else self._coulomb

    def force(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        b, c = self.viscous.to(v.dtype), self.coulomb.to(v.dtype)
        return -b * v - c * torch.tanh(v / self.smoothing)


class ZeroDissipation(Dissipation):
    r""":math:`\tilde F = 0` (a frictionless system)."""

    def __init__(self, nq: int):
        super().__init__()
        self.nq = nq

    def force(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(torch.broadcast_tensors(q, v)[1])


class DissipationSum(TermSum, Dissipation):
    r""":math:`\tilde F = \sum_i \tilde F_i`, e.g. URDF friction plus a learned residual."""

    contract = Dissipation
    force = summed("force")
