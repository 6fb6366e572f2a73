r"""Evaluation of a policy on the *true* system.

The paper's protocol: roll out on ``system.discrete(0.05)`` (RK4, ZOH) for 100 states
(99 steps, 4.95 s), inputs clipped to the system's limit (:math:`\pm 200`,
:data:`hybridsmm.protocol.U_LIMIT`), no noise; report

.. math::  J^\pi = \min_t \lVert x_t \ominus x_g\rVert_2^2, \qquad
    d_T = \lVert x_T \ominus x_g\rVert_2

(angle differences wrapped). The search over TVLQR weights that calls this once per
weight is :func:`hybridsmm.experiments.tvlqr_grid.tvlqr_grid_search`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from ..angles import state_difference
from ..exceptions import HybridSMMError, NonFiniteError, ShapeError
from ..integrators import RK4, rollout
from .policies import Policy

__all__ = ["RolloutResult", "evaluate_policy"]

_log = logging.getLogger(__name__)


def _finite_or_none(v):
    return float(v) if v is not None and math.isfinite(v) else None


@dataclass
class RolloutResult:
    """A closed-loop rollout on the true system and its scores.

    Attributes:
        cost: :math:`J^\\pi = \\min_t \\lVert x_t \\ominus x_g\\rVert^2` (``inf`` if diverged).
        final_distance: :math:`\\lVert x_T \\ominus x_g\\rVert` (``inf`` if diverged).
        t_min: time of the minimum [s].
        time_to_goal: first time after which :math:`\\lVert x_t \\ominus x_g\\rVert <`
            ``goal_tol`` for the rest of the rollout [s] (``None``: never).
        diverged: the rollout produced NaN/Inf (the message is in ``error``).
        clipped_fraction: fraction of steps where the rollout's ``u_limit`` clipped the
            policy's output.
        saturation: the policy's own report.
        max_abs_u: largest applied ``|u|``.
        states: the trajectory's states (lists, for JSON).
        inputs: the trajectory's applied inputs (lists, for JSON).
        times: the trajectory's times [s] (a list, for JSON).
    """

    system: str
    policy: str
    dt: float
    steps: int
    u_limit: float | None
    cost: float
    final_distance: float
    t_min: float | None
    time_to_goal: float | None
    goal_tol: float
    diverged: bool = False
    error: str | None = None
    clipped_fraction: float = 0.0
    max_abs_u: float = 0.0
    saturation: dict = field(default_factory=dict)
    states: list = field(default_factory=list, repr=False)
    inputs: list = field(default_factory=list, repr=False)
    times: list = field(default_factory=list, repr=False)

    def to_dict(self, trajectory: bool = True) -> dict:
        """JSON-serialisable dict (non-finite numbers become ``None``)."""
        d = asdict(self)
        for k in ("cost", "final_distance"):
            d[k] = _finite_or_none(d[k])
        if not trajectory:
            for k in ("states", "inputs", "times"):
                d.pop(k)
        return d


class _Recorder:
    """Wraps a policy to keep its (pre-rollout-clip) outputs."""

    def __init__(self, policy):
        self.policy, self.raw = policy, []

    def __call__(self, x, k):
        u = self.policy(x, k)
        self.raw.append(u.detach().clone())
        return u


def evaluate_policy(
    system,
    policy: Policy,
    x0=None,
    steps: int = 99,
    dt: float = 0.05,
    u_limit: float | None | str = "system",
    plant=None,
    goal_tol: float = 0.1,
    x_goal=None,
    name: str | None = None,
    substeps: int = 1,
) -> RolloutResult:
    """Roll a policy out on the true system (RK4, ZOH) and score it.

    Args:
        system: a :class:`~hybridsmm.systems.System` (start, goal, angle mask, true model).
        policy: ``policy(x, k) -> u``; reset before the rollout.
        x0: initial state (default ``system.x_start``).
        steps: number of steps (99: the paper's 100 states).
        dt: control and integration step [s].
        u_limit: rollout clipping [N or N·m]; ``"system"`` (default): ``system.u_limit``
            (the protocol's 200 for the bundled systems); ``None`` for none.
        plant: a different continuous model to simulate (default ``system.true_model``).
        goal_tol: radius for ``time_to_goal`` of the :class:`RolloutResult`.
        x_goal: goal (default ``system.x_goal``).
        name: label of the policy in the result.
        substeps: RK4 sub-steps of the plant per control period ``dt``.
    """
    x0 = (system.x_start if x0 is None else torch.as_tensor(x0)).to(torch.float64)
    xg = (system.x_goal if x_goal is None else torch.as_tensor(x_goal)).to(torch.float64)
    if x0.shape != (system.nx,) or xg.shape != (system.nx,):
        raise ShapeError(
            f"x0 {tuple(x0.shape)} and x_goal {tuple(xg.shape)} must be ({system.nx},)"
        )
    if u_limit == "system":
        u_limit = system.u_limit
    integ = RK4(plant if plant is not None else system.true_model, dt, substeps=substeps)
    if hasattr(policy, "reset"):
        policy.reset()
    rec = _Recorder(policy)
    label = name or type(policy).__name__
    common = dict(
        system=system.name, policy=label, dt=float(dt), steps=int(steps), goal_tol=goal_tol
    )
    common["u_limit"] = None if u_limit is None else float(u_limit)
    try:
        xs, us = rollout(integ, x0, policy=rec, steps=steps, u_limit=u_limit)
    except (NonFiniteError, HybridSMMError) as err:
        _log.info("rollout of %s failed: %s", label, err)
        return RolloutResult(
            **common,
            cost=math.inf,
            final_distance=math.inf,
            t_min=None,
            time_to_goal=None,
            diverged=True,
            error=str(err),
            saturation=_sat(policy),
        )
    dist = torch.linalg.vector_norm(state_difference(xs, xg, system.angle_mask), dim=-1)
    kmin = int(torch.argmin(dist))
    outside = torch.nonzero(dist >= goal_tol).reshape(-1)
    if len(outside) == 0:
        ttg = 0.0
    elif int(outside[-1]) < len(dist) - 1:
        ttg = (int(outside[-1]) + 1) * dt
    else:
        ttg = None
    raw = torch.stack(rec.raw) if rec.raw else us
    clipped = 0.0
    if u_limit is not None and len(rec.raw):
        clipped = float((raw.abs() > u_limit).any(-1).to(torch.float64).mean())
    return RolloutResult(
        **common,
        cost=float(dist.min() ** 2),
        final_distance=float(dist[-1]),
        t_min=kmin * dt,
        time_to_goal=ttg,
        clipped_fraction=clipped,
        max_abs_u=float(us.abs().max()) if us.numel() else 0.0,
        saturation=_sat(policy),
        states=xs.tolist(),
        inputs=us.tolist(),
        times=(dt * np.arange(steps + 1)).tolist(),
    )


def _sat(policy):
    rep = getattr(policy, "saturation", None)
    return rep.to_dict() if rep is not None else {}
