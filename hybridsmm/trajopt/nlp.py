r"""The nonlinear program the SQP solves, its options and its result.

A :class:`StructuredNLP` is

.. math::

    \min_z f(z) \quad\text{s.t.}\quad c_b(z_{[I_b]}) = 0\ (b = 1..B),\quad
    A z = a,\quad \ell \le z \le u,

with ``B`` *elements* (e.g. one collocation defect per segment), each a small dense
function of the variables ``I_b = element_cols[b]``. That structure gives the constraint
Jacobian and the Lagrangian Hessian a fixed sparsity pattern (each element contributes a
dense block, structural zeros included), which is what warm-started ProxQP ``update()``
needs, and it lets the curvature be approximated element by element.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
import scipy.sparse as sp

from ..exceptions import InvalidValueError, UnknownNameError

__all__ = [
    "StructuredNLP",
    "SQPStatus",
    "HessianApproximation",
    "ElasticMode",
    "SQPOptions",
    "IterationRecord",
    "SQPTimings",
    "SQPResult",
]

E = TypeVar("E", bound=enum.Enum)


def parse_enum(kind: type[E], value: E | str, what: str) -> E:
    """Map a string (case-insensitive enum value) or a member to a member of ``kind``."""
    if isinstance(value, kind):
        return value
    if isinstance(value, str):
        for member in kind:
            if member.value == value.lower():
                return member
    valid = ", ".join(repr(m.value) for m in kind)
    raise UnknownNameError(f"unknown {what} {value!r}; valid values are {valid}")


class StructuredNLP(ABC):
    """Contract of an element-structured NLP (see the module docstring).

    Attributes:
        num_variables: ``n``.
        lower, upper: ``(n,)`` variable bounds, ``±inf`` where unbounded.
        element_cols: ``(B, nb)`` int, variables of each element.
        element_size: ``mr``, constraints per element; element ``b`` owns rows
            ``b*mr .. b*mr+mr-1`` of the constraint vector ``[c_1; ..; c_B; A z - a]``.
        curvature_index: ``(nh,)`` positions within ``element_cols`` of the variables in
            which the element is nonlinear (its Hessian lives there). Default: all.
        linear_matrix: ``(m_lin, n)`` sparse ``A``.
        linear_rhs: ``(m_lin,)`` ``a``.
        elastic_rows: rows the elastic QP relaxes with ℓ1 slacks (default all; an NLP
            whose other rows are always linearly feasible may list fewer).
    """

    num_variables: int
    lower: np.ndarray
    upper: np.ndarray
    element_cols: np.ndarray
    element_size: int
    linear_matrix: sp.csc_matrix
    linear_rhs: np.ndarray

    @property
    def curvature_index(self) -> np.ndarray:
        return np.arange(self.element_cols.shape[1])

    @property
    def elastic_rows(self) -> np.ndarray:
        """Rows of the constraint vector that the elastic QP may relax (default: all)."""
        return np.arange(self.num_constraints)

    @property
    def num_elements(self) -> int:
        return int(self.element_cols.shape[0])

    @property
    def num_constraints(self) -> int:
        return self.num_elements * self.element_size + int(self.linear_matrix.shape[0])

    @abstractmethod
    def objective(self, z: np.ndarray) -> float:
        """:math:`f(z)`."""

    @abstractmethod
    def gradient(self, z: np.ndarray) -> np.ndarray:
        r""":math:`\nabla f(z)`, ``(n,)``."""

    @abstractmethod
    def cost_hessian(self, z: np.ndarray) -> sp.csc_matrix:
        r""":math:`\nabla^2 f(z)`, ``(n, n)`` symmetric PSD, with a pattern fixed over calls."""

    @abstractmethod
    def element_constraints(self, z: np.ndarray) -> np.ndarray:
        """Element constraint values ``(B, mr)`` (no derivatives)."""

    @abstractmethod
    def element_jacobians(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values ``(B, mr)`` and Jacobians ``(B, mr, nb)`` w.r.t. ``z[element_cols]``."""

    def element_hessians(self, z: np.ndarray, weights: np.ndarray) -> np.ndarray:
        r"""Hessians :math:`\nabla^2 (y_b^\top c_b)` ``(B, nh, nh)`` on ``curvature_index``.

        Args:
            z: ``(n,)`` point.
            weights: ``(B, mr)`` multipliers :math:`y_b`.
        """
        raise NotImplementedError(
            f"{type(self).__name__} has no exact second derivatives; "
            "use SQPOptions(hessian='bfgs') or 'gauss_newton'"
        )

    def constraints(self, z: np.ndarray) -> np.ndarray:
        """The full constraint vector ``[c_1; ..; c_B; A z - a]``, ``(m,)``."""
        return np.concatenate(
            [self.element_constraints(z).ravel(), self.linear_matrix @ z - self.linear_rhs]
        )


class SQPStatus(enum.Enum):
    """How an SQP run ended; only ``CONVERGED`` is a success."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    INFEASIBLE = "infeasible"
    LINE_SEARCH_FAILURE = "line_search_failure"
    QP_FAILURE = "qp_failure"


class HessianApproximation(enum.Enum):
    """Curvature of the constraints in the QP Hessian (the cost Hessian is always exact).

    * ``EXACT``: exact element Hessians of :math:`y^\\top c` (torch second derivatives),
      shifted by :math:`\\delta I` per element (IPOPT-style inertia correction) until the
      Hessian is positive definite on the null space of the constraints and active bounds;
      projected onto the PSD cone when the QP fails, its step does not descend, or the
      elastic QP is needed. Quadratic local convergence.
    * ``BFGS``: damped (Powell) BFGS per element on the element Lagrangian gradients
      (partitioned quasi-Newton); needs first derivatives only.
    * ``GAUSS_NEWTON``: no constraint curvature (linear convergence).
    """

    EXACT = "exact"
    BFGS = "bfgs"
    GAUSS_NEWTON = "gauss_newton"


class ElasticMode(enum.Enum):
    r"""When to solve the elastic QP, whose linearised equalities carry free slacks
    :math:`J d + c = s` penalised by :math:`\tfrac{\rho}{2}\|s\|^2` (always feasible; see
    ``hybridsmm.trajopt._qp`` for why not an ℓ1 slack penalty).

    * ``AUTO``: every iteration tries the plain QP first and solves the elastic one when the
      plain one fails (infeasible linearisation); the elastic QP is stiffened (ν times
      ``penalty_growth``) until its step descends on the merit.
    * ``ALWAYS``: elastic QP every iteration. ``NEVER``: plain QP only.
    """

    AUTO = "auto"
    ALWAYS = "always"
    NEVER = "never"


@dataclass
class SQPOptions:
    """Options of :func:`hybridsmm.trajopt.solve_nlp`.

    Attributes:
        max_iterations: SQP iterations.
        tolerance: on the KKT residual (max of stationarity and complementarity, ∞-norm).
        feasibility_tolerance: on the constraint violation (∞-norm).
        hessian: a :class:`HessianApproximation` or its string value.
        elastic: an :class:`ElasticMode` or its string value.
        penalty_init, penalty_max, penalty_growth: ℓ1 merit penalty ν; its start, cap, and
            the factor it grows by while elastic steps do not descend or hardly reduce the
            linearised infeasibility.
        penalty_decrease: on a plain-QP step ν is reset to the Byrd–Nocedal value the step
            needs, but may fall by at most this factor per iteration (``1`` keeps ν
            monotone, the classic rule). A ν far above the multipliers weights constraint
            curvature that the QP (weighted by the multipliers) does not model; on the true
            Furuta swing-up (cost ~0.2, ``|y| ~ 0.1``) the monotone ν = 10 accepted only
            steps of length ~1e-4 for 150 iterations, and even ν ≥ ``|y|`` stalled, while
            0.01 converges in ~20 iterations. Elastic steps keep ν monotone.
        penalty_multiplier_fraction: κ; on plain-QP steps ν is kept at or above
            κ·‖y‖∞ of the QP's multipliers (0: no such floor, the default). With no floor
            ν can fall far below the multipliers and accept steps that raise the
            infeasibility. Measured (true models, straight-line guess, iterations for
            cartpole/furuta/acrobot RK4 shooting; Hermite–Simpson): κ = 0: 12/21/13;
            15/21/12. κ = 0.01: 10/22/13; 8/26/32. κ = 0.1: 7/44/22; 8/54/94. No value wins
            everywhere, so the default keeps the floor off.
        armijo: sufficient-decrease constant.
        backtrack: step shrink factor.
        min_step: smallest step length before ``LINE_SEARCH_FAILURE``.
        second_order_correction: try one SOC step when the full step is rejected.
        hessian_regularization: added to the QP Hessian diagonal.
        qp_tolerance: ProxQP ``eps_abs``.
        qp_max_iterations: ProxQP ``max_iter`` and
            ``max_iter_in`` (bounds the work of one QP).
        qp_mu_eq: ProxQP's initial equality proximal parameter ``default_mu_eq`` (its
            default 1e-3 cost 2-4x more ProxQP iterations on collocation QPs than 1e-7).
        qp_cold_retry: re-solve a failed warm-started QP from a cold start.
        qp_nonconvex_iterations: ProxQP outer-iteration cap (``max_iter`` and
            ``max_iter_in``; the reported inner-iteration count can be higher) for a QP on the
            exact or shifted Hessian, which is not known to be convex on its whole feasible
            set; past it the QP is re-solved with PSD-projected blocks (BFGS and
            Gauss–Newton QPs are convex and get ``qp_max_iterations``). On the cartpole swing-up one such QP ran
            538 iterations (166 ms, 70 % of the solve) to fail; with 20 it fails in 29 ms.
        raise_on_failure: raise :class:`~hybridsmm.exceptions.SolverError` unless converged.
    """

    max_iterations: int = 100
    tolerance: float = 1e-6
    feasibility_tolerance: float = 1e-8
    hessian: HessianApproximation | str = HessianApproximation.EXACT
    elastic: ElasticMode | str = ElasticMode.AUTO
    penalty_init: float = 10.0
    penalty_max: float = 1e8
    penalty_growth: float = 10.0
    penalty_decrease: float = 0.01
    penalty_multiplier_fraction: float = 0.0
    armijo: float = 1e-4
    backtrack: float = 0.5
    min_step: float = 1e-8
    second_order_correction: bool = True
    hessian_regularization: float = 1e-9
    qp_tolerance: float = 1e-10
    qp_max_iterations: int = 200
    qp_mu_eq: float = 1e-7
    qp_cold_retry: bool = False
    qp_nonconvex_iterations: int = 20
    raise_on_failure: bool = False

    def __post_init__(self) -> None:
        self.hessian = parse_enum(HessianApproximation, self.hessian, "hessian approximation")
        self.elastic = parse_enum(ElasticMode, self.elastic, "elastic mode")
        _check_options(self)


def _check_options(o: SQPOptions) -> None:
    """Refuse option values the SQP cannot honour (each would fail late, loop forever or be
    ignored): positive integers, positive finite numbers, ranges, booleans."""

    def bad(name: str, why: str) -> None:
        raise InvalidValueError(f"SQPOptions.{name}={getattr(o, name)!r}: {why}")

    def real(v) -> bool:
        return isinstance(v, int | float | np.integer | np.floating) and not isinstance(
            v, bool | np.bool_
        )

    for name in ("max_iterations", "qp_max_iterations", "qp_nonconvex_iterations"):
        v = getattr(o, name)
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 1:
            bad(name, "must be a positive integer")
    for name in (
        "tolerance",
        "feasibility_tolerance",
        "penalty_init",
        "penalty_max",
        "qp_tolerance",
        "qp_mu_eq",
        "min_step",
    ):
        v = getattr(o, name)
        if not real(v) or not 0 < v < np.inf:
            bad(name, "must be a positive finite number")
    if not real(o.penalty_growth) or not 1 < o.penalty_growth < np.inf:
        bad("penalty_growth", "must be a finite number > 1 (the penalty must grow)")
    if o.penalty_max < o.penalty_init:
        bad("penalty_max", f"must be >= penalty_init={o.penalty_init!r}")
    if not real(o.penalty_decrease) or not 0 < o.penalty_decrease <= 1:
        bad("penalty_decrease", "need 0 < penalty_decrease <= 1")
    if not real(o.penalty_multiplier_fraction) or not 0 <= o.penalty_multiplier_fraction < np.inf:
        bad("penalty_multiplier_fraction", "need a finite value >= 0")
    if not real(o.hessian_regularization) or not 0 <= o.hessian_regularization < np.inf:
        bad("hessian_regularization", "need a finite value >= 0")
    if not real(o.backtrack) or not 0 < o.backtrack < 1:
        bad("backtrack", "need 0 < backtrack < 1")
    if not real(o.armijo) or not 0 < o.armijo < 0.5:
        bad("armijo", "need 0 < armijo < 0.5")
    if o.min_step > 1:
        bad("min_step", "need 0 < min_step <= 1 (a step length)")
    for name in ("second_order_correction", "qp_cold_retry", "raise_on_failure"):
        if not isinstance(getattr(o, name), bool):
            bad(name, "must be True or False")


@dataclass(frozen=True)
class IterationRecord:
    """One SQP iteration, measured at its start point ``z_k`` and its accepted step.

    Attributes:
        objective: :math:`f(z_k)`.
        max_defect: :math:`\\|c(z_k)\\|_\\infty`.
        kkt: KKT residual at ``z_k``.
        step_norm: :math:`\\|\\alpha d\\|_\\infty`.
        merit, merit_trial: :math:`\\phi_\\nu` at ``z_k`` and at the accepted point (same ν);
        alpha: accepted step length.
        penalty: ν.
        elastic: the elastic QP was used.
        slack: ℓ1 norm of the elastic slacks.
        qp_iterations: ProxQP iterations.
        hessian_modification: ``""`` (exact Hessian used as is), ``"shift"`` (element
            blocks shifted by δI) or ``"projection"`` (blocks projected onto the PSD cone),
            see :class:`HessianApproximation`.
    """

    iteration: int
    objective: float
    max_defect: float
    kkt: float
    step_norm: float
    merit: float
    merit_trial: float
    alpha: float
    penalty: float
    elastic: bool
    slack: float
    qp_iterations: int
    hessian_modification: str = ""


@dataclass
class SQPTimings:
    """Wall-clock seconds spent in each part of the solve."""

    derivatives: float = 0.0
    hessian: float = 0.0
    qp: float = 0.0
    line_search: float = 0.0
    total: float = 0.0


@dataclass
class SQPResult:
    """Outcome of an SQP solve. Failure is reported here, never disguised as success.

    Attributes:
        status: :class:`SQPStatus`.
        z: ``(n,)`` final iterate.
        objective: :math:`f(z)`.
        kkt_residual: max of stationarity and complementarity (∞-norm) at ``z``.
        constraint_violation: ``(m,)`` equality residuals :math:`[c(z); Az - a]` at ``z``.
        multipliers: ``(m,)`` equality multipliers.
        bound_multipliers: ``(n,)`` (positive
            at active upper bounds).
        iterations: SQP iterations taken.
        history: one :class:`IterationRecord` per iteration.
        timings: :class:`SQPTimings`.
        message: human-readable reason for the status.
        x: ``(N, nx)`` states and u: ``(N_u, nu)`` inputs for trajectory problems.
        method: the transcription, for trajectory problems.
    """

    status: SQPStatus
    z: np.ndarray
    objective: float
    kkt_residual: float
    constraint_violation: np.ndarray
    multipliers: np.ndarray
    bound_multipliers: np.ndarray
    iterations: int
    history: list[IterationRecord] = field(default_factory=list)
    timings: SQPTimings = field(default_factory=SQPTimings)
    message: str = ""
    x: np.ndarray | None = None
    u: np.ndarray | None = None
    method: str | None = None

    @property
    def success(self) -> bool:
        return self.status is SQPStatus.CONVERGED

    def max_defect(self) -> float:
        """:math:`\\|[c(z); Az - a]\\|_\\infty` (dynamics defects and boundary conditions)."""
        v = self.constraint_violation
        return float(np.max(np.abs(v))) if v.size else 0.0

    def is_feasible(self, tol: float = 1e-8) -> bool:
        return self.max_defect() <= tol

    def history_array(self, name: str) -> np.ndarray:
        """One :class:`IterationRecord` field over the iterations, e.g. ``"merit"``."""
        return np.array([getattr(r, name) for r in self.history], dtype=float)
