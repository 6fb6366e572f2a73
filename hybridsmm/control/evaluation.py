r"""Evaluation of policies on the *true* system, and the TVLQR weight grid search.

Protocol (``PAPER_PROTOCOL.md`` §5): roll out on ``system.discrete(0.05)`` (RK4, ZOH) for
100 states (99 steps, 4.95 s), inputs clipped to :math:`\pm 200`, no noise; report

.. math::  J^\pi = \min_t \lVert x_t \ominus x_g\rVert_2^2, \qquad
    d_T = \lVert x_T \ominus x_g\rVert_2

(angle differences wrapped). The grid search tries :math:`Q = qI, R = rI, Q_F = q_F I`
over :data:`TVLQR_GRID` (486 combinations) with the nominal trajectory and all Jacobians
computed once on the design model; the rollouts on the true system run in a
:class:`concurrent.futures.ProcessPoolExecutor`.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from ..angles import state_difference
from ..exceptions import HybridSMMError, NonFiniteError, ShapeError, UnknownNameError
from ..integrators import RK4, rollout
from ..linearization import discrete_jacobians
from .lqr import LQRPolicy, solve_dare
from .policies import Policy
from .tvlqr import TVLQRPolicy, tvlqr_gains

__all__ = [
    "RolloutResult",
    "evaluate_policy",
    "TVLQR_GRID",
    "GridPoint",
    "GridSearchResult",
    "tvlqr_grid_search",
]

_log = logging.getLogger(__name__)

_W = (1e-3, 1e-2, 0.1, 0.5, 1.0, 10.0, 100.0, 1e3, 1e4)
#: the paper's TVLQR weight grid: Q = q I, R = r I, Q_F = qf I (9 x 9 x 6 = 486 combinations)
TVLQR_GRID: dict[str, tuple[float, ...]] = {
    "q": _W,
    "r": _W,
    "qf": (1.0, 10.0, 100.0, 1e3, 1e4, 1e6),
}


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
            policy's output; saturation: the policy's own report.
        max_abs_u: largest applied ``|u|``.
        states, inputs, times: the trajectory (lists, for JSON).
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
    u_limit: float | None = 200.0,
    plant=None,
    goal_tol: float = 0.1,
    x_goal=None,
    name: str | None = None,
) -> RolloutResult:
    """Roll a policy out on the true system (RK4, ZOH) and score it.

    Args:
        system: a :class:`~hybridsmm.systems.System` (start, goal, angle mask, true model).
        policy: ``policy(x, k) -> u``; reset before the rollout.
        x0: initial state (default ``system.x_start``).
        steps: number of steps (99: the paper's 100 states).
        dt: control and integration step [s].
        u_limit: rollout clipping (paper: 200); ``None`` for none.
        plant: a different continuous model to simulate (default ``system.true_model``).
        goal_tol: radius for :attr:`RolloutResult.time_to_goal`.
        x_goal: goal (default ``system.x_goal``).
        name: label of the policy in the result.
    """
    x0 = (system.x_start if x0 is None else torch.as_tensor(x0)).to(torch.float64)
    xg = (system.x_goal if x_goal is None else torch.as_tensor(x_goal)).to(torch.float64)
    if x0.shape != (system.nx,) or xg.shape != (system.nx,):
        raise ShapeError(
            f"x0 {tuple(x0.shape)} and x_goal {tuple(xg.shape)} must be ({system.nx},)"
        )
    integ = RK4(plant if plant is not None else system.true_model, dt)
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


# ---------------------------------------------------------------------- grid search
@dataclass
class GridPoint:
    """One weight combination of the grid search and its scores on the true system."""

    q: float
    r: float
    qf: float
    cost: float
    final_distance: float
    time_to_goal: float | None = None
    clipped_fraction: float = 0.0
    error: str | None = None

    def score(self, metric: str) -> float:
        v = getattr(self, metric)
        return v if v is not None and math.isfinite(v) else math.inf


@dataclass
class GridSearchResult:
    """All grid points, the best one under ``metric``, and timings (JSON-serialisable)."""

    system: str
    metric: str
    points: list[GridPoint]
    best: GridPoint | None
    n_workers: int
    elapsed_s: float
    nominal_final_distance: float

    def to_dict(self) -> dict:
        def pt(p):
            d = asdict(p)
            d["cost"], d["final_distance"] = (
                _finite_or_none(p.cost),
                _finite_or_none(p.final_distance),
            )
            return d

        return {
            "system": self.system,
            "metric": self.metric,
            "n_points": len(self.points),
            "n_failed": sum(p.error is not None for p in self.points),
            "best": pt(self.best) if self.best is not None else None,
            "n_workers": self.n_workers,
            "elapsed_s": self.elapsed_s,
            "nominal_final_distance": self.nominal_final_distance,
            "points": [pt(p) for p in self.points],
        }

    def save_json(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_dict` as JSON; returns the path."""
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=2))
        return p


def _system_spec(system) -> dict:
    from ..systems import SYSTEMS

    spec = dict(
        name=system.name,
        variant=system.variant,
        path=str(system.urdf_path),
        actuated=list(system.actuated_joints),
        x_start=system.x_start.tolist(),
        x_goal=system.x_goal.tolist(),
        u_limit=system.u_limit,
    )
    spec["bundled"] = system.name in SYSTEMS and system.variant in ("paper", "friction")
    return spec


def _load_spec(spec):
    from .. import systems

    if spec["bundled"]:
        return systems.load(spec["name"], spec["variant"], actuated=spec["actuated"])
    return systems.from_urdf(
        spec["path"], spec["actuated"], spec["x_start"], spec["x_goal"], spec["u_limit"]
    )


_WORKER: dict = {}  # per-process cache of the worker's system (filled by _init_worker)


def _init_worker(spec, job):
    torch.set_num_threads(1)
    _WORKER["system"] = _load_spec(spec)
    _WORKER["job"] = job


def _run_point(system, job, q, r, qf) -> GridPoint:
    try:
        K, _ = tvlqr_gains(job["A"], job["B"], q, r, qf)
        sol = solve_dare(job["A_goal"], job["B_goal"], q, r)
        final = LQRPolicy(sol.K, job["x_goal"], job["u_goal"], job["mask"], solution=sol)
        pol = TVLQRPolicy(
            job["xs"], job["us"], K, final, job["mask"], job["x_goal"], job["switch_radius"]
        )
        res = evaluate_policy(
            system, pol, job["x0"], job["steps"], job["dt"], job["u_limit"], x_goal=job["x_goal"]
        )
    except HybridSMMError as err:
        return GridPoint(q, r, qf, math.inf, math.inf, error=f"{type(err).__name__}: {err}")
    return GridPoint(
        q, r, qf, res.cost, res.final_distance, res.time_to_goal, res.clipped_fraction, res.error
    )


def _worker_point(args):
    return _run_point(_WORKER["system"], _WORKER["job"], *args)


def tvlqr_grid_search(
    system,
    model,
    xs_nom,
    us_nom,
    dt: float = 0.05,
    q_values=TVLQR_GRID["q"],
    r_values=TVLQR_GRID["r"],
    qf_values=TVLQR_GRID["qf"],
    steps: int = 99,
    u_limit: float | None = 200.0,
    switch_radius: float | None = None,
    metric: str = "cost",
    max_workers: int | None = None,
    progress: bool | None = None,
) -> GridSearchResult:
    """Grid search over TVLQR (and final-LQR) weights, evaluated on the true system.

    The design model's Jacobians along the nominal and at the goal are computed once;
    each worker process loads the system, runs the Riccati recursion, the DARE and a
    rollout per combination. A combination whose DARE/recursion fails or whose rollout
    diverges scores ``inf`` (with its error message).

    Args:
        system: the :class:`~hybridsmm.systems.System` (plant, start, goal).
        model: the design model (learned or true) whose RK4 Jacobians define the gains.
        xs_nom: ``(N+1, 2 nq)``; us_nom: ``(N, nu)`` nominal from trajectory optimisation.
        dt: step [s]; q_values, r_values, qf_values: the grid (restrict it for speed).
        steps, u_limit: evaluation rollout (protocol: 99 steps, 200).
        switch_radius: hand over to the final LQR once within it (protocol option: 1.0).
        metric: ``"cost"`` (:math:`J^\\pi`) or ``"final_distance"`` to pick the best.
        max_workers: processes (default: ``os.cpu_count()``); 1 runs in this process.
        progress: tqdm bar (default: only on a TTY).
    """
    if metric not in ("cost", "final_distance"):
        raise UnknownNameError(f"unknown metric {metric!r}; valid: ['cost', 'final_distance']")
    xs = torch.as_tensor(xs_nom, dtype=torch.float64)
    us = torch.as_tensor(us_nom, dtype=torch.float64)
    if xs.ndim != 2 or us.ndim != 2 or xs.shape[0] != us.shape[0] + 1:
        raise ShapeError(
            f"need xs_nom (N+1, nx), us_nom (N, nu); got {tuple(xs.shape)}, {tuple(us.shape)}"
        )
    t0 = time.perf_counter()
    integ = RK4(model, dt)
    A, B = discrete_jacobians(integ, xs[:-1], us)
    xg = system.x_goal.to(torch.float64)
    ug = torch.zeros(system.nu, dtype=torch.float64)
    Ag, Bg = discrete_jacobians(integ, xg, ug)
    mask = tuple(system.angle_mask)
    nominal_final = float(torch.linalg.vector_norm(state_difference(xs[-1], xg, mask)))
    job = dict(
        A=A.numpy(),
        B=B.numpy(),
        A_goal=Ag.numpy(),
        B_goal=Bg.numpy(),
        xs=xs.numpy(),
        us=us.numpy(),
        x_goal=xg.numpy(),
        u_goal=ug.numpy(),
        mask=mask,
        x0=xs[0].numpy(),
        steps=steps,
        dt=dt,
        u_limit=u_limit,
        switch_radius=switch_radius,
    )
    combos = list(itertools.product(q_values, r_values, qf_values))
    workers = max_workers or os.cpu_count() or 1
    workers = max(1, min(workers, len(combos)))
    show = sys.stderr.isatty() if progress is None else progress
    points: list[GridPoint] = []
    bar = tqdm(total=len(combos), disable=not show, desc=f"TVLQR grid ({system.name})")
    if workers == 1:
        for c in combos:
            points.append(_run_point(system, job, *c))
            bar.update()
    else:
        with ProcessPoolExecutor(
            workers, initializer=_init_worker, initargs=(_system_spec(system), job)
        ) as pool:
            futs = {pool.submit(_worker_point, c): c for c in combos}
            for f in as_completed(futs):
                points.append(f.result())
                bar.update()
    bar.close()
    order = {c: i for i, c in enumerate(combos)}
    points.sort(key=lambda p: order[(p.q, p.r, p.qf)])
    ok = [p for p in points if math.isfinite(p.score(metric))]
    best = min(ok, key=lambda p: p.score(metric)) if ok else None
    elapsed = time.perf_counter() - t0
    _log.info(
        "grid search on %s: %d combos, %d workers, %.1f s, best %s",
        system.name,
        len(combos),
        workers,
        elapsed,
        best,
    )
    return GridSearchResult(system.name, metric, points, best, workers, elapsed, nominal_final)
