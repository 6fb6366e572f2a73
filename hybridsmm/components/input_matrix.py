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
        self.net = MLP(nq, nq * nu, hidden, activation, periodic=periodic_inputs(periodic, nq))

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

    def input_matrix(self, q: torch.Tensor) -> torch.Tensor:
        return self.B.to(q.dtype).expand(*q.shape[:-1], self.nq, self.nu)

    def force(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return u @ self.B.to(u.dtype).T


class SelectionInputMatrix(ConstantInputMatrix):
    """Fixed selection matrix: actuator ``j`` drives coordinate ``actuated[j]`` directly.

    Args:
        nq: number of coordinates.
        actuated: coordinate index of each actuator, e.g. ``[0]`` for a cart-pole.
        joint_names: optional names (for display and for controllers).
    """

    def __init__(self, nq: int, actuated: Sequence[int], joint_names: Sequence[str] | None = None):
        actuated = [int(i) for i in actuated]
        for i in actuated:
            if not 0 <= i < nq:
                raise ShapeError(f"actuated coordinate {i} is outside 0..{nq - 1}")
        if len(set(actuated)) != len(actuated):
            raise ShapeError(f"actuated coordinates repeat: {actuated}")
        B = torch.zeros(nq, len(actuated))
        B[actuated, range(len(actuated))] = 1.0
        super().__init__(B)
        self.actuated = tuple(actuated)
        self.joint_names = tuple(joint_names) if joint_names is not None else None


class InputMatrixSum(TermSum, InputMatrix):
    """``B = Σ_i B_i``, e.g. a known selection plus a learned residual (transmission)."""

    contract = InputMatrix
    dims = ("nq", "nu")
    input_matrix = summed("input_matrix")
