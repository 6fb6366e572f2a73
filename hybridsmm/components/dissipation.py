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

from ..exceptions import NonFiniteError, ShapeError, StructureError, UnknownNameError
from ._mlp import MLP, minus_at_rest, periodic_inputs
from ._sum import TermSum, summed

__all__ = [
    "DISSIPATION_FORMS",
    "DEFAULT_DISSIPATION_FORM",
    "PASSIVE_ZERO_INIT",
    "check_dissipation_form",
    "Dissipation",
    "DissipationNet",
    "JointFriction",
    "ZeroDissipation",
    "DissipationSum",
]


class Dissipation(nn.Module, ABC):
    r"""Contract: :math:`\tilde F(q, \dot q)`, ``(..., nq), (..., nq) -> (..., nq)``."""

    nq: int

    @abstractmethod
    def force(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Generalised force [N·m or N], ``(..., nq)``."""

    def forward(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return self.force(q, v)


#: the last-layer scale of a passive :class:`DissipationNet` built with ``zero_init``, so
#: that its damping starts at about 1e-4 of its calibrated size, small but off the
#: stationary point L = 0
PASSIVE_ZERO_INIT = 1e-2

#: forms of :class:`DissipationNet`
DISSIPATION_FORMS = ("passive", "rest", "free")
#: the form every builder uses unless told otherwise
DEFAULT_DISSIPATION_FORM = "free"


def check_dissipation_form(form: str) -> None:
    """Refuse a name that is not one of :data:`DISSIPATION_FORMS`.

    Raises:
        UnknownNameError: an unknown ``form``, listing the valid ones.
    """
    if form not in DISSIPATION_FORMS:
        raise UnknownNameError(
            f"unknown dissipation form {form!r}; valid: {list(DISSIPATION_FORMS)}"
        )


class DissipationNet(Dissipation):
    r"""Neural :math:`\tilde F(q, \dot q)` (paper widths ``(32,)*3``), in one of three forms.

    With :math:`f = \mathrm{MLP}([q, \dot q])`:

    * ``"free"`` (default, the paper's form): :math:`\tilde F = f([q, \dot q])`.
    * ``"rest"``: :math:`\tilde F = f([q, \dot q]) - f([q, 0])`, any force that vanishes at
      rest (the last layer has no bias: it would cancel).
    * ``"passive"``: a learned damping matrix,

      .. math:: \tilde F = -D(q, \dot q)\, \dot q, \qquad D = L L^\top \succeq 0,

      with :math:`L` lower-triangular, its :math:`n_q(n_q+1)/2` entries the outputs of
      :math:`f`. The force never does positive work, :math:`\dot q^\top \tilde F =
      -\lVert L^\top \dot q \rVert^2 \le 0`, and vanishes at rest: viscous and (smooth)
      Coulomb friction, coupled or not, are of this form; energy injected by mistake is not.

    What the free form does on frictionless data: in the fully learned SMM-C with raw
    angles, trained at the paper's protocol (N = 8192), its network learned gravity in place
    of the potential on the cart-pole, acrobot and Furuta pendulum, every seed
    (:math:`M^{-1}\tilde F` and :math:`M^{-1}\nabla V` each wrong by :math:`10^{1}`–
    :math:`10^{4}` (rad/s²)² in mean square, their sum right to :math:`10^{-2}`–:math:`5`),
    so the learned :math:`V` is not the potential energy; use ``"rest"`` or ``"passive"``
    where :math:`V` itself matters (energy-based control). The constrained forms did not
    lower the one-step test error on every system (see the measured-results page), which
    is why the paper's form stays the default.

    Args:
        nq: coordinates.
        hidden: hidden widths.
        activation: MLP activation.
        zero_init: start near :math:`\tilde F = 0` (for a residual on a known term): the last
            layer is zero (``"passive"``: scaled by :data:`PASSIVE_ZERO_INIT`, as
            :math:`L = 0` is a stationary point of the loss).
        periodic: optional ``(nq,)`` mask of angular coordinates [rad], fed to the network
            as ``(cos q_i, sin q_i)``: smooth and 2π-periodic in them (``None``: raw ``q``, as
            in the paper).
        form: ``"passive"``, ``"rest"`` or ``"free"`` (see above).

    Raises:
        UnknownNameError: an unknown ``form``.
    """

    def __init__(
        self,
        nq: int,
        hidden: Sequence[int] = (32, 32, 32),
        activation: str = "tanh",
        zero_init: bool = False,
        periodic: Sequence[bool] | None = None,
        form: str = DEFAULT_DISSIPATION_FORM,
    ):
        super().__init__()
        check_dissipation_form(form)
        self.nq, self.form = nq, form
        passive = form == "passive"
        n_out = nq * (nq + 1) // 2 if passive else nq
        self.net = MLP(
            2 * nq,
            n_out,
            hidden,
            activation,
            zero_last=zero_init and not passive,
            periodic=periodic_inputs(periodic, nq, extra=nq),
            last_bias=form != "rest",  # "rest": the bias cancels in the difference
        )
        if passive:
            rows, cols = torch.tril_indices(nq, nq)
            self.register_buffer("_rows", rows, persistent=False)
            place = torch.zeros(nq * nq, n_out)  # row-major entries -> (nq, nq), a matmul
            place[rows * nq + cols, torch.arange(n_out)] = 1.0  # (vmap- and compile-friendly)
            self.register_buffer("_place", place, persistent=False)
            if zero_init:
                with torch.no_grad():
                    self.net.layers[-1].weight.mul_(PASSIVE_ZERO_INIT)
                    self.net.layers[-1].bias.mul_(PASSIVE_ZERO_INIT)

    @property
    def out_rows(self) -> torch.Tensor:
        """Which coordinate (row of :math:`\tilde F`) each network output belongs to,
        ``(n_out,)``: the row of its :math:`L` entry (``"passive"``), else the identity."""
        return self._rows if self.form == "passive" else torch.arange(self.nq)

    def damping_factor(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        r""":math:`L(q, \dot q)` of the ``"passive"`` form, ``(..., nq, nq)`` lower-triangular.

        Raises:
            StructureError: for the other forms, which have no damping matrix.
        """
        if self.form != "passive":
            raise StructureError(f"a {self.form!r} DissipationNet has no damping matrix")
        return self._factor(torch.cat(torch.broadcast_tensors(q, v), -1))

    def _factor(self, z: torch.Tensor) -> torch.Tensor:
        """:math:`L` from the network's inputs ``z = [q, q̇]``."""
        e = self.net(z)
        return (e @ self._place.to(e.dtype).T).reshape(*e.shape[:-1], self.nq, self.nq)

    def force(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        q, v = torch.broadcast_tensors(q, v)
        z = torch.cat([q, v], -1)
        if self.form == "passive":
            L = self._factor(z)
            w = L.transpose(-1, -2) @ v.unsqueeze(-1)  # L^T q̇
            return -(L @ w).squeeze(-1)
        if self.form == "free":
            return self.net(z)
        return minus_at_rest(self.net, z, torch.cat([q, torch.zeros_like(v)], -1))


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
