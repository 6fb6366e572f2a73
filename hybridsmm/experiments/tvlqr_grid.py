r"""The paper's TVLQR weight grid search, evaluated on the true system.

For a nominal swing-up planned on a design model, try every TVLQR (and final-LQR) weight
:math:`Q = qI,\ R = rI,\ Q_F = q_F I` of a grid (:data:`hybridsmm.protocol.TVLQR_GRID`:
486 combinations) and score each with one rollout on the *true* system
(:func:`~hybridsmm.control.evaluate_policy`). The design model's Jacobians along the
nominal and at the goal are computed once (:class:`~hybridsmm.control.TVLQRLinearization`);
the rollouts run in a :class:`concurrent.futures.ProcessPoolExecutor` whose workers each
load the system once.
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
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tqdm.auto import tqdm

from .. import protocol
from ..angles import state_difference
from ..control import TVLQRLinearization, evaluate_policy
from ..exceptions import HybridSMMError, UnknownNameError
from ..integrators import RK4

__all__ = ["GridPoint", "GridSearchResult", "tvlqr_grid_search"]

_log = logging.getLogger(__name__)


def _json_number(v):
    return float(v) if v is not None and math.isfinite(v) else None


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
        """The value of ``metric`` (``inf`` if missing or not finite)."""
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
        """JSON-serialisable dict (non-finite scores become ``None``)."""

        def pt(p):
            d = asdict(p)
            d["cost"], d["final_distance"] = _json_number(p.cost), _json_number(p.final_distance)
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
    lin: TVLQRLinearization = job["linearization"]
    try:
        pol = lin.policy(q, r, qf, switch_radius=job["switch_radius"])
        res = evaluate_policy(
            system, pol, lin.xs[0], job["steps"], job["dt"], job["u_limit"], x_goal=lin.x_goal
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
    q_values=protocol.TVLQR_GRID["q"],
    r_values=protocol.TVLQR_GRID["r"],
    qf_values=protocol.TVLQR_GRID["qf"],
    steps: int = 99,
    u_limit: float | None | str = "system",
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
        xs_nom: ``(N+1, 2 nq)``.
        us_nom: ``(N, nu)`` nominal from trajectory optimisation.
        dt: step [s].
        q_values: the grid's values of ``q`` (default: the paper's
            :data:`hybridsmm.protocol.TVLQR_GRID`; restrict it for speed).
        r_values: the grid's values of ``r`` (default: the paper's).
        qf_values: the grid's values of ``qf`` (default: the paper's).
        steps: evaluation rollout length (protocol: 99 steps).
        u_limit: rollout clipping; ``"system"`` (default): ``system.u_limit`` (200).
        switch_radius: hand over to the final LQR once within it (protocol option: 1.0).
        metric: ``"cost"`` (:math:`J^\\pi`) or ``"final_distance"`` to pick the best.
        max_workers: processes (default: ``os.cpu_count()``); 1 runs in this process.
        progress: tqdm bar (default: only on a TTY).

    Raises:
        UnknownNameError: unknown ``metric``.
        ShapeError: inconsistent nominal shapes.
    """
    if metric not in ("cost", "final_distance"):
        raise UnknownNameError(f"unknown metric {metric!r}; valid: ['cost', 'final_distance']")
    t0 = time.perf_counter()
    mask = tuple(system.angle_mask)
    lin = TVLQRLinearization.compute(RK4(model, dt), xs_nom, us_nom, system.x_goal, mask)
    xs, xg = torch.as_tensor(lin.xs), torch.as_tensor(lin.x_goal)
    nominal_final = float(torch.linalg.vector_norm(state_difference(xs[-1], xg, mask)))
    job = dict(
        linearization=lin,
        steps=steps,
        dt=dt,
        u_limit=system.u_limit if u_limit == "system" else u_limit,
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
