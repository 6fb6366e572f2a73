r"""Input-matrix components: the :math:`B(q)\,u` term of the SMM-C.

:math:`B(q)` maps actuator commands :math:`u` (``nu``) to generalised forces
:math:`\tau = B(q) u` (``nq``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import torch
from torch import nn

from ..exceptions import ShapeError
from ._mlp import MLP, periodic_inputs
from ._sum import TermSum, summed

__all__ = [
    "InputMatrix",
    "InputMatrixNet",
    "SelectionInputMatrix",
    "ConstantInputMatrix",
    "InputMatrixSum",
]


class InputMatrix(nn.Module, ABC):
    """Contract: ``B(q)``, ``(..., nq) -> (..., nq, nu)``.

    Attributes:
        nq: number of generalised coordinates.
        nu: number of actuator inputs.
    """

    nq: int
    nu: int

    @abstractmethod
    def input_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """``B(q)``, ``(..., nq, nu)``."""

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.input_matrix(q)

    def force(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        r""":math:`\tau = B(q) u`, ``(..., nq)``."""
        return (self.input_matrix(q) @ u.unsqueeze(-1)).squeeze(-1)


class InputMatrixNet(InputMatrix):
    """Neural ``B(q)``: an MLP on ``q`` reshaped to ``(nq, nu)`` (paper widths ``(32,)*3``).

    Args:
        nq: coordinates.
        nu: inputs.
        hidden: hidden widths.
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
        nu: int,
        hidden: Sequence[int] = (32, 32, 32),
        activation: str = "tanh",
        periodic: Sequence[bool] | None = None,
        first_activation: str | None = None,
        radians: Sequence[bool] | None = None,
        harmonics: int | None = None,
    ):
        super().__init__()
        self.nq, self.nu = nq, nu
        self.net = MLP(
            nq,
            nq * nu,
            hidden,
            activation,
            periodic=periodic_inputs(periodic, nq),
            first_activation=first_activation,
            radians=radians,
            harmonics=harmonics,
        )

    def input_matrix(self, q: torch.Tensor) -> torch.Tensor:
        return self.net(q).reshape(*q.shape[:-1], self.nq, self.nu)


class ConstantInputMatrix(InputMatrix):
    """Configuration-independent ``B`` ``(nq, nu)``, fixed (buffer) or learnable."""

    def __init__(self, B, learnable: bool = False):
        super().__init__()
        B = torch.as_tensor(B, dtype=torch.float64)  # known constants keep full precision
        if B.ndim != 2:
            raise ShapeError(f"input matrix must be (nq, nu), got shape {tuple(B.shape)}")
        if not torch.isfinite(B).all():
            from ..exceptions import NonFiniteError

            raise NonFiniteError("input matrix contains NaN or Inf")
        self.nq, self.nu = B.shape
        if learnable:
            self.B = nn.Parameter(B.clone())
        else:
            self.register_buffer("B", B.clone())

    def matrix(self) -> torch.Tensor:
        """The constant ``B``, ``(nq, nu)`` (differentiable w.r.t. its parameters)."""
        return self.B

    def input_matrix(self, q: torch.Tensor) -> torch.Tensor:
        return self.matrix().to(q.dtype).expand(*q.shape[:-1], self.nq, self.nu)

    def force(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return u @ self.matrix().to(u.dtype).T


class SelectionInputMatrix(ConstantInputMatrix):
    r"""Actuator ``j`` drives coordinate ``actuated[j]`` through a gear of ratio :math:`G_j`:

    .. math::  B_{ij} = G_j\,[i = \text{actuated}_j], \qquad \tau_{\text{actuated}_j} = G_j u_j,

    i.e. :math:`B = S\,\mathrm{diag}(G)` with the 0/1 selection :math:`S`. With ``u`` in
    actuator units (a motor torque [N·m] or a normalised command) and a transmission of
    mechanical reduction :math:`G` (URDF ``<mechanicalReduction>``), the joint torque is
    :math:`G u`. A learnable gear keeps its sign and stays non-zero (:math:`G_j = \sigma_j
    e^{\theta_j}`).

    Args:
        nq: number of coordinates.
        actuated: coordinate index of each actuator, e.g. ``[0]`` for a cart-pole.
        joint_names: optional names (for display and for controllers).
        gear: ``(nu,)`` non-zero ratios :math:`G` (default 1: a direct drive).
        learnable_gear: learn :math:`G` from data (initialised at ``gear``).

    Raises:
        ShapeError: an index outside ``0..nq-1``, repeated indices, or a zero/non-finite
            gear or one of the wrong length.
    """

    def __init__(
        self,
        nq: int,
        actuated: Sequence[int],
        joint_names: Sequence[str] | None = None,
        gear: Sequence[float] | None = None,
        learnable_gear: bool = False,
    ):
        actuated = [int(i) for i in actuated]
        for i in actuated:
            if not 0 <= i < nq:
                raise ShapeError(f"actuated coordinate {i} is outside 0..{nq - 1}")
        if len(set(actuated)) != len(actuated):
            raise ShapeError(f"actuated coordinates repeat: {actuated}")
        g = torch.ones(len(actuated), dtype=torch.float64)
        if gear is not None:
            g = torch.as_tensor(gear, dtype=torch.float64).reshape(-1)
            if g.shape != (len(actuated),) or not bool((torch.isfinite(g) & (g != 0)).all()):
                raise ShapeError(
                    f"gear must be {len(actuated)} finite non-zero ratios (one per actuator), "
                    f"got {g.tolist()}"
                )
        S = torch.zeros(nq, len(actuated), dtype=torch.float64)
        S[actuated, range(len(actuated))] = 1.0
        super().__init__(S * g)
        self.actuated = tuple(actuated)
        self.joint_names = tuple(joint_names) if joint_names is not None else None
        self.learnable_gear = bool(learnable_gear)
        if self.learnable_gear:  # B is S diag(sign e^θ); drop the fixed buffer
            del self.B
            self.register_buffer("selection", S)
            self.register_buffer("gear_sign", torch.sign(g))
            self.log_gear = nn.Parameter(g.abs().log())

    @property
    def gear(self) -> torch.Tensor:
        """Gear ratios :math:`G`, ``(nu,)``."""
        if self.learnable_gear:
            return self.gear_sign * self.log_gear.exp()
        return self.B.sum(0)

    def set_gear(self, gear) -> None:
        """Set a learnable gear's current value (e.g. a data-driven initial guess).

        Raises:
            ShapeError: a fixed gear, or values that change the sign or are zero.
        """
        g = torch.as_tensor(gear, dtype=torch.float64).reshape(-1)
        if not self.learnable_gear:
            raise ShapeError("this input matrix has a fixed gear; build it with learnable_gear")
        if g.shape != self.gear_sign.shape or not bool((torch.sign(g) == self.gear_sign).all()):
            raise ShapeError(f"gear {g.tolist()} must keep the signs {self.gear_sign.tolist()}")
        with torch.no_grad():
            self.log_gear.copy_(g.abs().log().to(self.log_gear.dtype))

    def matrix(self) -> torch.Tensor:
        if self.learnable_gear:
            return self.selection * self.gear.unsqueeze(0)
        return self.B


class InputMatrixSum(TermSum, InputMatrix):
    """``B = Σ_i B_i``, e.g. a known selection plus a learned residual (transmission)."""

    contract = InputMatrix
    dims = ("nq", "nu")
    input_matrix = summed("input_matrix")
