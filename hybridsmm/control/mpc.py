r"""Model-predictive control: receding-horizon trajectory optimisation on any model.

At every control instant :math:`t_k` the controller solves

.. math::

    \min_{x, u}\ \sum_{i=0}^{N-2} \Delta t\,\big[(x_i - x_g)^\top Q (x_i - x_g)
        + u_i^\top R u_i\big] + (x_{N-1} - x_g)^\top P (x_{N-1} - x_g)
    \quad\text{s.t.}\quad x_0 = \hat x(t_k),\ x_{i+1} = \Phi(x_i, u_i),\
    |u_i| \le \bar u

on the *planning* model (known, hybrid or learned: anything
:func:`~hybridsmm.trajopt.make_transcription` accepts), applies :math:`u_0` for one period
and shifts the solution by one knot to warm-start the next instant. :math:`P` is the
cost-to-go of the discrete LQR at the goal (the DARE of the model's RK4 step with weights
:math:`\Delta t\,Q`, :math:`\Delta t\,R`), which stands in for the cost beyond the horizon.

Two modes (:class:`MPCMode`):

* ``RTI`` (default): one real-time iteration per instant
  (:class:`~hybridsmm.trajopt.RealTimeIteration`; Diehl, Bock & Schlöder 2005) — the
  preparation (linearisation at the shifted solution) and the feedback (one QP with the
  measured state) are timed separately;
* ``SQP``: the full SQP (:func:`~hybridsmm.trajopt.solve_nlp`) warm-started by the shift,
  at most ``max_iterations`` per instant.

The first call solves the problem from the measured state to convergence (at most
``initial_iterations`` SQP iterations, from the straight-line guess or a given plan): the
start-up a controller does before the loop runs, reported apart from the per-step times.

Measured angles are moved by multiples of :math:`2\pi` to the branch nearest the predicted
initial state, so a wrapped measurement (e.g. :math:`-\pi + \epsilon` for
:math:`\pi + \epsilon`) does not send the plan round a full turn. A step whose QP or SQP
fails (or returns non-finite values) applies the previous plan's next input instead (the
*fallback*, counted); a step slower than ``time_budget`` is counted and logged as late.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from ..exceptions import InvalidValueError, NonFiniteError, ShapeError
from ..integrators import RK4
from ..trajopt import (
    RealTimeIteration,
    SQPOptions,
    TrajectoryProblem,
    make_transcription,
    shift_solution,
    solve_nlp,
)
from ..trajopt.nlp import parse_enum
from ..weights import weight_matrix
from .lqr import equilibrium_input, lqr
from .policies import Policy

__all__ = ["MPCMode", "MPCOptions", "MPCStepRecord", "MPCController"]

_log = logging.getLogger(__name__)

#: the ProxQP iteration budget of a real-time iteration's QP. A warm-started QP of a
#: shifted solution takes 1-10 iterations here; one that needs hundreds is failing, and a
#: step that waits for it misses its period anyway (the fallback input is applied instead)
RTI_QP_MAX_ITERATIONS = 200


class MPCMode(enum.Enum):
    """How much optimisation each control instant gets (module docstring)."""

    RTI = "rti"
    SQP = "sqp"


@dataclass(frozen=True)
class MPCOptions:
    """Settings of :class:`MPCController`.

    Attributes:
        horizon: prediction horizon [s] (``num_knots = round(horizon / dt) + 1``).
        dt: control period and knot spacing [s].
        method: transcription, ``"rk4_shooting"`` (default: zero-order hold, as the plant
            receives its input) or ``"hermite_simpson"``.
        mode: :class:`MPCMode` (``"rti"`` or ``"sqp"``).
        hessian: the QP curvature of a real-time iteration, ``"gauss_newton"`` (default) or
            ``"exact"`` (PSD-projected element blocks); the ``SQP`` mode uses exact
            Hessians with the solver's inertia correction.
        max_iterations: SQP iterations per instant in ``SQP`` mode.
        initial_iterations: SQP iterations of the start-up solve.
        time_budget: seconds a step may take before it is reported late (default ``dt``);
            ``None`` with ``dt`` — use ``math.inf`` to never report.
        terminal_cost: ``"lqr"`` (the DARE's :math:`P`, default), or a terminal weight
            :math:`Q_F` (scalar, diagonal or matrix, e.g. a swing-up task's heavy
            :math:`q_F I`), to which :math:`P` is added.
    """

    horizon: float = 1.5
    dt: float = 0.05
    method: str = "rk4_shooting"
    mode: MPCMode | str = MPCMode.RTI
    hessian: str = "gauss_newton"
    max_iterations: int = 10
    initial_iterations: int = 200
    time_budget: float | None = None
    terminal_cost: object = "lqr"

    def __post_init__(self) -> None:
        for name in ("horizon", "dt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidValueError(f"MPCOptions.{name} must be a positive number, got {v!r}")
        if round(self.horizon / self.dt) < 2:
            raise InvalidValueError(
                f"horizon {self.horizon} s holds fewer than 2 periods of dt {self.dt} s; "
                "give a longer horizon"
            )
        for name in ("max_iterations", "initial_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InvalidValueError(f"MPCOptions.{name} must be a positive integer, got {v!r}")
        object.__setattr__(self, "mode", parse_enum(MPCMode, self.mode, "MPC mode"))
        if self.time_budget is not None and not (
            isinstance(self.time_budget, (int, float)) and self.time_budget > 0
        ):
            raise InvalidValueError(
                f"time_budget must be positive seconds, got {self.time_budget!r}"
            )
        if isinstance(self.terminal_cost, str) and self.terminal_cost != "lqr":
            raise InvalidValueError(
                f"terminal_cost must be 'lqr' or a weight (scalar, diagonal or matrix), "
                f"got {self.terminal_cost!r}"
            )

    @property
    def num_knots(self) -> int:
        return int(round(self.horizon / self.dt)) + 1

    @property
    def budget(self) -> float:
        """The time budget of a step [s]."""
        return self.dt if self.time_budget is None else float(self.time_budget)


@dataclass(frozen=True)
class MPCStepRecord:
    """What happened at one control instant.

    Attributes:
        step: the instant's index.
        solve_s: wall time from the measured state to the applied input [s] (preparation
            included: the worst case of a controller that prepares after measuring).
        cpu_s: the process's CPU time over the same interval [s] (what the step costs one
            core, whatever else the machine runs).
        prepare_s: RTI preparation [s] (0 in SQP mode).
        feedback_s: RTI feedback [s] (the whole solve in SQP mode).
        ok: the QP / SQP succeeded.
        fallback: the previous plan's input was applied instead.
        late: ``solve_s`` exceeded the time budget.
        iterations: QP iterations (RTI) or SQP iterations (SQP mode).
        max_defect: dynamics defect at the linearisation point (RTI) or of the result (SQP).
    """

    step: int
    solve_s: float
    cpu_s: float
    prepare_s: float
    feedback_s: float
    ok: bool
    fallback: bool
    late: bool
    iterations: int
    max_defect: float


@dataclass
class _Plan:
    z: np.ndarray
    y: np.ndarray
    w: np.ndarray


class MPCController(Policy):
    r"""Receding-horizon optimal control on a planning model (module docstring).

    Time-invariant (:attr:`~hybridsmm.control.Policy.time_varying` False): the plan moves
    with the measured state, not with the step index.

    Called as every policy: ``u = mpc(x)`` or ``mpc(x, k)`` with the measured state
    ``x (2 nq,)`` (or ``(1, 2 nq)``); ``k`` is ignored (the controller is time-invariant;
    its records count the calls).

    Args:
        model: the planning model (``nq``, ``nu``, ``state_derivative``).
        x_goal: ``(2 nq,)`` goal state.
        Q: running state weight (scalar, diagonal or matrix).
        R: running input weight (positive definite).
        u_limit: input bound :math:`|u_i| \le \bar u_i` (scalar or ``(nu,)``), also the
            policy's saturation; ``None`` for none.
        angle_mask: ``(nq,)`` angular coordinates (default: the model's ``angle_mask``).
        options: :class:`MPCOptions`.
        initial_guess: ``(x (N, 2 nq), u (N_u, nu))`` for the start-up solve (default: the
            straight line from the first measured state to the goal).

    Attributes:
        records: one :class:`MPCStepRecord` per call since :meth:`reset`.
        startup: the start-up solve's :class:`~hybridsmm.trajopt.SQPResult`.
        plan: ``(x (N, 2 nq), u (N_u, nu))`` of the last solve.

    Raises:
        ShapeError: goal, weights or angle mask of the wrong size.
        InvalidTypeError: a model without ``nq``/``nu``/``state_derivative``.
    """

    time_varying = False

    def __init__(
        self,
        model,
        x_goal,
        Q,
        R,
        *,
        u_limit=None,
        angle_mask=None,
        options: MPCOptions | None = None,
        initial_guess=None,
    ) -> None:
        super().__init__(int(model.nu), u_limit)
        self.nx = 2 * int(model.nq)  # the policy convention's state-size check
        self.model = model
        self.options = opts = options or MPCOptions()
        nq, nx = int(model.nq), 2 * int(model.nq)
        self.nq, self.nx = nq, nx
        xg = np.asarray(
            x_goal.detach().numpy() if isinstance(x_goal, torch.Tensor) else x_goal, dtype=float
        ).reshape(-1)
        if xg.shape != (nx,):
            raise ShapeError(f"x_goal has {xg.size} entries; the model's state has 2 nq = {nx}")
        if not np.all(np.isfinite(xg)):
            raise NonFiniteError(f"x_goal contains NaN/Inf: {xg}")
        mask = angle_mask if angle_mask is not None else getattr(model, "angle_mask", None)
        mask = np.zeros(nq, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (nq,):
            raise ShapeError(f"angle_mask has {mask.size} entries, expected nq = {nq}")
        self.angle_mask = mask
        self.x_goal = xg
        Qm = weight_matrix(Q, nx, "Q")
        Rm = weight_matrix(R, self.nu, "R", definite=True)
        ug = equilibrium_input(model, torch.as_tensor(xg))
        QF = lqr(RK4(model, opts.dt), xg, opts.dt * Qm, opts.dt * Rm, u_goal=ug).solution.P
        if not isinstance(opts.terminal_cost, str):
            QF = QF + weight_matrix(opts.terminal_cost, nx, "terminal_cost")
        lim = None if self.u_limit is None else self.u_limit.numpy()
        self.problem = TrajectoryProblem(
            model=model,
            x0=xg,
            xg=xg,
            horizon=(opts.num_knots - 1) * opts.dt,
            num_knots=opts.num_knots,
            Q=Qm,
            R=Rm,
            QF=QF,
            u_lower=None if lim is None else -lim,
            u_upper=lim,
            terminal_constraint=False,
            angle_mask=mask,
        )
        self.nlp = make_transcription(self.problem, opts.method)
        self._rti = (
            RealTimeIteration(
                self.nlp, opts.hessian, SQPOptions(qp_max_iterations=RTI_QP_MAX_ITERATIONS)
            )
            if opts.mode is MPCMode.RTI
            else None
        )
        self._initial_guess = initial_guess
        self.records: list[MPCStepRecord] = []
        self.startup = None
        self._plan: _Plan | None = None
        self._cpu0 = 0.0

    # -- policy interface ------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the plan and the records (the next call solves from scratch)."""
        super().reset()
        self.records = []
        self.startup = None
        self._plan = None

    @property
    def plan(self) -> tuple[np.ndarray, np.ndarray] | None:
        return None if self._plan is None else self.nlp.unpack(self._plan.z)

    def _measured(self, x) -> np.ndarray:
        if not isinstance(x, torch.Tensor):
            raise ShapeError(
                f"MPCController is called as mpc(x) or mpc(x, k) with x a torch.Tensor of "
                f"shape ({self.nx},); got {type(x).__name__}"
            )
        if x.numel() != self.nx or (x.ndim == 2 and x.shape[0] != 1) or x.ndim > 2:
            raise ShapeError(
                f"MPC controls one system: x must have shape ({self.nx},) or (1, {self.nx}) "
                f"(2 nq = {self.nx} for the planning model), got {tuple(x.shape)}"
            )
        xm = x.detach().to(torch.float64).reshape(-1).numpy().copy()
        if not np.all(np.isfinite(xm)):
            raise NonFiniteError(
                f"the measured state contains NaN/Inf: {xm.tolist()}; check the sensor or the "
                "simulation"
            )
        return xm

    def _unwrap(self, xm: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """``xm`` with its angles moved by multiples of 2π to the branch nearest ``ref``."""
        a = np.flatnonzero(self.angle_mask)
        xm[a] += 2 * np.pi * np.round((ref[a] - xm[a]) / (2 * np.pi))
        return xm

    def compute(self, x, k=None):
        xm = self._measured(x)
        t0 = time.perf_counter()
        self._cpu0 = time.process_time()
        opts = self.options
        if self._plan is None:
            u0 = self._startup(xm)
            rec = MPCStepRecord(
                len(self.records),
                0.0,
                0.0,
                0.0,
                0.0,
                self.startup.success,
                False,
                False,
                self.startup.iterations,
                self.startup.max_defect(),
            )
        else:
            x_pred = self.nlp.unpack(self._plan.z)[0][0]
            xm = self._unwrap(xm, x_pred)
            if opts.mode is MPCMode.RTI:
                u0, rec = self._rti_step(xm, t0)
            else:
                u0, rec = self._sqp_step(xm, t0)
        self.records.append(rec)
        if rec.late:  # every late step is in the records; the first is also a warning
            first = sum(r.late for r in self.records) == 1
            _log.log(
                logging.WARNING if first else logging.DEBUG,
                "MPC step %d took %.1f ms, over its budget of %.1f ms%s",
                rec.step,
                1e3 * rec.solve_s,
                1e3 * opts.budget,
                " (later late steps are counted in records / timing_summary())" if first else "",
            )
        dtype = x.dtype if x.is_floating_point() else torch.float64
        return torch.as_tensor(u0, dtype=dtype).reshape(*x.shape[:-1], self.nu)

    # -- the solves ----------------------------------------------------------------------
    def _startup(self, xm: np.ndarray) -> np.ndarray:
        nlp = self.nlp
        nlp.set_initial_state(xm)
        if self._initial_guess is not None:
            z0 = nlp.pack(*self._initial_guess)
        else:
            X = np.linspace(xm, self.x_goal, self.problem.num_knots)
            z0 = nlp.pack(X, np.zeros((nlp.num_inputs, self.nu)))
        opts = SQPOptions(max_iterations=self.options.initial_iterations)
        res = solve_nlp(nlp, z0, opts)
        self.startup = res
        self._plan = _Plan(res.z.copy(), res.multipliers.copy(), res.bound_multipliers.copy())
        if not res.success:
            _log.warning(
                "MPC start-up solve did not converge (%s after %d iterations); the loop "
                "starts from its last iterate",
                res.status.value,
                res.iterations,
            )
        return nlp.unpack(res.z)[1][0]

    def _fallback_input(self) -> np.ndarray:
        """The previous plan's input for this instant (its second knot's)."""
        U = self.nlp.unpack(self._plan.z)[1]
        return U[min(1, len(U) - 1)]

    def _record(self, t0, prep, fb, ok, fallback, iterations, defect) -> MPCStepRecord:
        solve_s = time.perf_counter() - t0
        return MPCStepRecord(
            step=len(self.records),
            solve_s=solve_s,
            cpu_s=time.process_time() - self._cpu0,
            prepare_s=prep,
            feedback_s=fb,
            ok=ok,
            fallback=fallback,
            late=solve_s > self.options.budget,
            iterations=iterations,
            max_defect=defect,
        )

    def _rti_step(self, xm: np.ndarray, t0: float):
        rti, plan = self._rti, self._plan
        z, y = rti.shift(plan.z, plan.y)
        try:
            rti.prepare(z, y)
            step = rti.feedback(xm)
        except NonFiniteError as exc:
            _log.warning("MPC real-time iteration failed (%s); applying the fallback", exc)
            u = self._fallback_input()
            self._plan = _Plan(z, y, plan.w)
            return u, self._record(t0, 0.0, 0.0, False, True, 0, np.inf)
        if not step.ok:
            u = self._fallback_input()
            self._plan = _Plan(z, y, plan.w)  # keep predicting along the shifted plan
            return u, self._record(t0, step.prepare_s, step.feedback_s, False, True, 0, np.inf)
        self._plan = _Plan(step.z, step.y, step.w)
        u = self.nlp.unpack(step.z)[1][0]
        return u, self._record(
            t0, step.prepare_s, step.feedback_s, True, False, step.qp_iterations, step.max_defect
        )

    def _sqp_step(self, xm: np.ndarray, t0: float):
        plan, nlp = self._plan, self.nlp
        z, y = shift_solution(nlp, plan.z, plan.y)
        nlp.set_initial_state(xm)
        z[nlp.x_index[0]] = xm
        opts = SQPOptions(max_iterations=self.options.max_iterations)
        try:
            res = solve_nlp(nlp, z, opts, multipliers=(y, plan.w))
        except NonFiniteError as exc:
            _log.warning("MPC SQP failed (%s); applying the fallback", exc)
            self._plan = _Plan(z, y, plan.w)
            return self._fallback_input(), self._record(t0, 0.0, 0.0, False, True, 0, np.inf)
        fb = time.perf_counter() - t0
        finite = bool(np.all(np.isfinite(res.z)))
        if not finite:
            self._plan = _Plan(z, y, plan.w)
            return self._fallback_input(), self._record(t0, 0.0, fb, False, True, 0, np.inf)
        # an unconverged iterate is still the best plan at hand: apply it (counted not ok)
        self._plan = _Plan(res.z.copy(), res.multipliers.copy(), res.bound_multipliers.copy())
        u = nlp.unpack(res.z)[1][0]
        return u, self._record(t0, 0.0, fb, res.success, False, res.iterations, res.max_defect())

    # -- reporting -----------------------------------------------------------------------
    def timing_summary(self) -> dict:
        """Median, 90th percentile and max of the per-step solve times [s] (start-up
        excluded), the number of late, failed and fallback steps."""
        t = np.array([r.solve_s for r in self.records[1:]])
        c = np.array([r.cpu_s for r in self.records[1:]])
        return {
            "steps": len(self.records),
            "median_s": float(np.median(t)) if t.size else None,
            "p90_s": float(np.percentile(t, 90)) if t.size else None,
            "max_s": float(t.max()) if t.size else None,
            "median_cpu_s": float(np.median(c)) if c.size else None,
            "max_cpu_s": float(c.max()) if c.size else None,
            "late": int(sum(r.late for r in self.records)),
            "failed": int(sum(not r.ok for r in self.records[1:])),
            "fallback": int(sum(r.fallback for r in self.records)),
            "startup_s": None if self.startup is None else float(self.startup.timings.total),
            "startup_iterations": None if self.startup is None else int(self.startup.iterations),
            "startup_success": None if self.startup is None else bool(self.startup.success),
        }
