r"""Trajectory-optimisation problems: dynamics, boundary states, bounds and a quadratic cost.

.. math::

    \min_{x, u}\ \sum_{k=0}^{N-2} \left[(x_k - x_g)^\top Q (x_k - x_g)
        + u_k^\top R u_k\right] \Delta t + (x_{N-1} - x_g)^\top Q_F (x_{N-1} - x_g)

subject to the dynamics (a transcription's defects), :math:`x_0 = x_\mathrm{start}`,
optionally :math:`x_{N-1} = x_g`, and box bounds on ``u`` (and ``x``). ``N`` is the number of
*knots*; there are ``N - 1`` segments of :math:`\Delta t = T / (N - 1)` (the paper: T = 2.5 s,
N = 51 knots, Δt = 0.05 s). Goal errors are plain differences (no angle wrapping), so the
optimiser swings to the goal value as given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .. import protocol
from ..exceptions import (
    InvalidValueError,
    NonFiniteError,
    ShapeError,
    StructureError,
    UnknownNameError,
)
from ..weights import weight_matrix

__all__ = ["TrajectoryProblem", "SWINGUP_TASKS"]

#: the swing-up task of each bundled system, owned by :data:`hybridsmm.protocol.SWINGUP_TASKS`
#: (this name is kept for compatibility; :meth:`TrajectoryProblem.swingup` reads the protocol)
SWINGUP_TASKS = protocol.SWINGUP_TASKS


def _vector(value: Any, n: int, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},) (or be a scalar), got {a.shape}")
    return a


@dataclass
class TrajectoryProblem:
    """A fixed-horizon optimal-control problem on a continuous-time model.

    Attributes:
        model: a ``torch.nn.Module`` with int ``nq``, ``nu`` and
            ``state_derivative(x (..., 2nq), u (..., nu)) -> (..., 2nq)`` in float64.
        x0: ``(nx,)`` start state.
        xg: ``(nx,)`` goal state.
        horizon: ``T`` [s].
        num_knots: ``N`` knots, ``N - 1`` segments.
        Q: running state weight; a scalar (times I), a diagonal vector or a full matrix.
        R: running input weight (PD), in the same forms.
        QF: terminal weight, in the same forms.
        u_lower: lower input bounds ``(nu,)`` or a scalar (``None``: unbounded).
        u_upper: upper input bounds ``(nu,)`` or a scalar (``None``: unbounded).
        x_lower: lower state bounds at every knot ``(nx,)`` (``None``: unbounded).
        x_upper: upper state bounds at every knot ``(nx,)`` (``None``: unbounded).
        terminal_constraint: impose :math:`x_{N-1} = x_g` exactly.
        angle_mask: ``(nq,)`` booleans, True for angular coordinates (kept for downstream
            error metrics; the cost uses plain differences).
    """

    model: torch.nn.Module
    x0: Any
    xg: Any
    horizon: float = protocol.SWINGUP_HORIZON
    num_knots: int = protocol.SWINGUP_KNOTS
    Q: Any = 1.0
    R: Any = 1.0
    QF: Any = 0.0
    u_lower: Any = None
    u_upper: Any = None
    x_lower: Any = None
    x_upper: Any = None
    terminal_constraint: bool = True
    angle_mask: Any = None

    def __post_init__(self) -> None:
        for attr in ("nq", "nu"):
            if not isinstance(getattr(self.model, attr, None), int):
                raise StructureError(
                    f"the model must have an int attribute {attr!r} (a dynamics model)"
                )
        if not callable(getattr(self.model, "state_derivative", None)):
            raise StructureError("the model must define state_derivative(x, u)")
        nx, nu = self.nx, self.nu
        self.x0 = _vector(self.x0, nx, "x0")
        self.xg = _vector(self.xg, nx, "xg")
        for name in ("x0", "xg"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise NonFiniteError(f"{name} contains NaN/Inf: {getattr(self, name)}")
        if not (isinstance(self.num_knots, int) and self.num_knots >= 2):
            raise InvalidValueError(f"num_knots must be an int >= 2, got {self.num_knots!r}")
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise InvalidValueError(
                f"horizon must be a positive number of seconds, got {self.horizon}"
            )
        self.Q = weight_matrix(self.Q, nx, "Q")
        self.R = weight_matrix(self.R, nu, "R", definite=True)
        self.QF = weight_matrix(self.QF, nx, "QF")
        for lo, hi, n, what in (("u_lower", "u_upper", nu, "u"), ("x_lower", "x_upper", nx, "x")):
            lov = getattr(self, lo)
            hiv = getattr(self, hi)
            lov = np.full(n, -np.inf) if lov is None else _vector(lov, n, lo)
            hiv = np.full(n, np.inf) if hiv is None else _vector(hiv, n, hi)
            if np.any(np.isnan(lov)) or np.any(np.isnan(hiv)) or np.any(lov > hiv):
                raise InvalidValueError(
                    f"{what} bounds must satisfy {lo} <= {hi}, got {lov}, {hiv}"
                )
            setattr(self, lo, lov)
            setattr(self, hi, hiv)
        if self.angle_mask is not None:
            m = np.asarray(self.angle_mask, dtype=bool)
            if m.shape != (self.nq,):
                raise ShapeError(f"angle_mask must have shape ({self.nq},), got {m.shape}")
            self.angle_mask = m

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def nx(self) -> int:
        return 2 * int(self.model.nq)

    @property
    def nu(self) -> int:
        return int(self.model.nu)

    @property
    def num_segments(self) -> int:
        return self.num_knots - 1

    @property
    def dt(self) -> float:
        """Segment length :math:`\\Delta t = T / (N - 1)` [s]."""
        return self.horizon / self.num_segments

    @property
    def times(self) -> np.ndarray:
        """``(N,)`` knot times [s]."""
        return np.linspace(0.0, self.horizon, self.num_knots)

    def straight_line_guess(self, num_inputs: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """States interpolated linearly from ``x0`` to ``xg`` and zero inputs (clipped to bounds).

        Args:
            num_inputs: rows of ``u`` (default ``N``).

        Returns:
            ``x (N, nx)``, ``u (num_inputs, nu)``.
        """
        s = np.linspace(0.0, 1.0, self.num_knots)[:, None]
        x = (1 - s) * self.x0 + s * self.xg
        u = np.zeros((self.num_knots if num_inputs is None else num_inputs, self.nu))
        return x, np.clip(u, self.u_lower, self.u_upper)

    def cost(self, x: np.ndarray, u: np.ndarray) -> float:
        """The objective of a trajectory ``x (N, nx)``, ``u (N - 1 or N, nu)``.

        Every row of ``u`` is charged :math:`u^\\top R u\\,\\Delta t` (a transcription with an
        input at the last knot charges that one too); states ``0..N-2`` the running cost.
        """
        e = np.asarray(x, dtype=np.float64) - self.xg
        u = np.asarray(u, dtype=np.float64)
        run = np.einsum("ki,ij,kj->", e[:-1], self.Q, e[:-1]) + np.einsum(
            "ki,ij,kj->", u, self.R, u
        )
        return float(run * self.dt + e[-1] @ self.QF @ e[-1])

    @classmethod
    def swingup(
        cls,
        model: torch.nn.Module,
        task: str,
        *,
        horizon: float | None = None,
        num_knots: int | None = None,
        u_limit: float | None | str = "task",
        terminal_constraint: bool = True,
    ) -> TrajectoryProblem:
        r"""The paper's swing-up problem for ``task`` on ``model``.

        Start, goal, angles and the weights :math:`Q = qI,\ R = rI,\ Q_F = q_F I` are the
        task's in :data:`hybridsmm.protocol.SWINGUP_TASKS`, read when this is called.

        Args:
            model: dynamics with the task's ``nq`` (learned or true).
            task: a key of :data:`hybridsmm.protocol.SWINGUP_TASKS` (``"cartpole"``,
                ``"acrobot"``, ``"furuta"``, ``"double_cartpole"``).
            horizon: T [s] (default :data:`hybridsmm.protocol.SWINGUP_HORIZON`, 2.5 s).
            num_knots: N (default :data:`hybridsmm.protocol.SWINGUP_KNOTS`, 51).
            u_limit: symmetric input bound [N or N·m]; ``"task"`` (default): the task's
                limit (200, the rollout's clip); ``None`` for unbounded.
            terminal_constraint: impose ``x_{N-1} = x_g``.

        Raises:
            UnknownNameError: unknown task (lists the valid ones).
            ShapeError: the model's ``nq`` is not the task's.
        """
        tasks = protocol.SWINGUP_TASKS
        spec = tasks.get(task)
        if spec is None:
            raise UnknownNameError(
                f"unknown swing-up task {task!r}; valid tasks are {', '.join(tasks)}"
            )
        if getattr(model, "nq", None) != spec.nq:
            raise ShapeError(
                f"task {task!r} has nq={spec.nq} but the model has nq={getattr(model, 'nq', None)}"
            )
        if u_limit == "task":
            u_limit = spec.u_limit
        lim = None if u_limit is None else abs(float(u_limit))
        return cls(
            model=model,
            x0=spec.start,
            xg=spec.goal,
            horizon=protocol.SWINGUP_HORIZON if horizon is None else horizon,
            num_knots=protocol.SWINGUP_KNOTS if num_knots is None else num_knots,
            Q=spec.Q,
            R=spec.R,
            QF=spec.QF,
            u_lower=None if lim is None else -lim,
            u_upper=lim,
            terminal_constraint=terminal_constraint,
            angle_mask=spec.angles,
        )
