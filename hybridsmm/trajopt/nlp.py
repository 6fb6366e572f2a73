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

from ..exceptions import DifferentiabilityError, InvalidValueError, UnknownNameError

__all__ = [
    "StructuredNLP",
    "SQPStatus",
    "HessianApproximation",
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
        lower: ``(n,)`` lower variable bounds, ``-inf`` where unbounded.
        upper: ``(n,)`` upper variable bounds, ``+inf`` where unbounded.
        element_cols: ``(B, nb)`` int, variables of each element.
        element_size: ``mr``, constraints per element; element ``b`` owns rows
            ``b*mr .. b*mr+mr-1`` of the constraint vector ``[c_1; ..; c_B; A z - a]``.
        curvature_index: ``(nh,)`` positions within ``element_cols`` of the variables in
            which the element is nonlinear (its Hessian lives there). Default: all.
        linear_matrix: ``(m_lin, n)`` sparse ``A``.
        linear_rhs: ``(m_lin,)`` ``a``.
        elastic_rows: rows the restoration QP relaxes with slacks (default all; an NLP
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
        """Rows of the constraint vector that the restoration QP may relax (all by default)."""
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

        Raises:
            DifferentiabilityError: an NLP without exact second derivatives (the default;
                the SQP then needs ``hessian="bfgs"`` or ``"gauss_newton"``).
        """
        raise DifferentiabilityError(
            f"{type(self).__name__} has no exact second derivatives; "
            "use SQPOptions(hessian='bfgs') or 'gauss_newton'"
        )

    def constraints(self, z: np.ndarray) -> np.ndarray:
        """The full constraint vector ``[c_1; ..; c_B; A z - a]``, ``(m,)``."""
        return np.concatenate(
            [self.element_constraints(z).ravel(), self.linear_matrix @ z - self.linear_rhs]
        )


class SQPStatus(enum.Enum):
    r"""How an SQP run ended; only ``CONVERGED`` is a success.

    * ``CONVERGED``: KKT residual ≤ ``tolerance`` and max defect ≤ ``feasibility_tolerance``
      (interior point: IPOPT's scaled optimality error, :mod:`hybridsmm.trajopt.interior`).
    * ``MAX_ITERATIONS``: ``max_iterations`` (SQP and restoration iterations) reached.
    * ``INFEASIBLE``: the restoration phase stopped at a stationary point of the constraint
      violation :math:`\tfrac12\|c\|^2` on the bounds with :math:`\|c\|_\infty` above
      tolerance: the constraints are (locally) infeasible. Never reported at a feasible point.
    * ``LINE_SEARCH_FAILURE``: the restoration phase could not reduce the violation although
      the point is not stationary for it (numerical trouble: bad scaling, NaN regions), or
      (interior point) at a feasible point no step is acceptable and the optimality error
      stalls above ``tolerance`` (round-off).
    * ``QP_FAILURE``: ProxQP failed on a convex subproblem (the restoration QP or a plain QP
      on PSD-projected curvature).
    """

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    INFEASIBLE = "infeasible"
    LINE_SEARCH_FAILURE = "line_search_failure"
    QP_FAILURE = "qp_failure"


class HessianApproximation(enum.Enum):
    """Curvature of the constraints in the QP Hessian (the cost Hessian is always exact).

    * ``EXACT``: exact element Hessians of :math:`y^\\top c` (torch second derivatives),
      shifted by :math:`\\delta I` per element (IPOPT's inertia correction) until the
      Hessian is positive definite on the null space of the constraints and active bounds;
      projected onto the PSD cone when the shift would exceed ``SHIFT_MAX`` or the QP fails.
      Quadratic local convergence.
    * ``BFGS``: damped (Powell) BFGS per element on the element Lagrangian gradients
      (partitioned quasi-Newton); needs first derivatives only.
    * ``GAUSS_NEWTON``: no constraint curvature (linear convergence).
    """

    EXACT = "exact"
    BFGS = "bfgs"
    GAUSS_NEWTON = "gauss_newton"


class BoundTreatment(enum.Enum):
    r"""How the SQP handles the variable bounds :math:`\ell \le z \le u`.

    * ``INTERIOR_POINT``: a logarithmic barrier with primal-dual bound multipliers (IPOPT's
      method, :mod:`hybridsmm.trajopt.interior`); each subproblem is an equality-constrained
      QP, feasible whenever the constraint Jacobian has full row rank.
    * ``ACTIVE_SET``: the bounds are inequality rows of each QP (:mod:`hybridsmm.trajopt.sqp`);
      a linearisation that cannot meet the bounds sends the solver to restoration.
    * ``AUTO`` (the default): the interior point; if it does not converge, the active set from
      the same start (each with ``max_iterations``; the result is the active set's if it
      converged, else the interior point's, with both runs' iterations, history and time).
      The two fail on different problems: on the 160-problem suite the interior point
      converges on 116 (the active set on 90), on 90 learned Table 1 models the active set
      converges on three where the interior point does not and the interior point on one.
    """

    INTERIOR_POINT = "interior_point"
    ACTIVE_SET = "active_set"
    AUTO = "auto"


@dataclass
class SQPOptions:
    """Options of :func:`hybridsmm.trajopt.solve_nlp`.

    Attributes:
        max_iterations: SQP iterations, restoration iterations included.
        tolerance: on the KKT residual (max of stationarity and complementarity, ∞-norm).
        feasibility_tolerance: on the constraint violation (∞-norm).
        hessian: a :class:`HessianApproximation` or its string value.
        bounds: a :class:`BoundTreatment` or its string value (default: ``"auto"``, the
            interior point with the active set as fallback).
        armijo: η, the sufficient-decrease constant of the filter's f-type steps (W&B eq.
            (20)) and of the restoration line search.
        backtrack: step shrink factor.
        min_step: smallest step length tried (the filter's own α_min may be larger).
        second_order_correction: try one SOC step when the full step raises the violation.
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
            Gauss–Newton QPs are convex and get ``qp_max_iterations``). On the cartpole
            swing-up one such QP ran 538 iterations (166 ms, 70 % of the solve) to fail;
            with 20 it fails in 29 ms.
        raise_on_failure: raise :class:`~hybridsmm.exceptions.SolverError` unless converged.

    The globalisation's own constants (filter, inertia correction, restoration) are named
    and cited in :mod:`hybridsmm.trajopt.sqp`.

    Raises:
        InvalidValueError: for a value out of its range.
    """

    max_iterations: int = 100
    tolerance: float = 1e-6
    feasibility_tolerance: float = 1e-8
    hessian: HessianApproximation | str = HessianApproximation.EXACT
    bounds: BoundTreatment | str = BoundTreatment.AUTO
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
        self.hessian = parse_enum(HessianApproximation, self.hessian, "Hessian approximation")
        self.bounds = parse_enum(BoundTreatment, self.bounds, "bound treatment")
        _check_options(self)


def _check_options(o: SQPOptions) -> None:
    """Refuse option values the SQP cannot honour (each would fail late, loop forever or be
    ignored): integers, positive finite numbers, ranges, booleans."""

    def bad(name: str, why: str) -> None:
        raise InvalidValueError(f"SQPOptions.{name}={getattr(o, name)!r}: {why}")

    def real(v) -> bool:
        return isinstance(v, int | float | np.integer | np.floating) and not isinstance(
            v, bool | np.bool_
        )

    def integer(v) -> bool:
        return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)

    if not integer(o.max_iterations) or o.max_iterations < 1:
        bad("max_iterations", "must be a positive integer")
    for name in ("qp_max_iterations", "qp_nonconvex_iterations"):
        if not integer(getattr(o, name)) or getattr(o, name) < 1:
            bad(name, "must be a positive integer")
    for name in ("tolerance", "feasibility_tolerance", "qp_tolerance", "qp_mu_eq", "min_step"):
        v = getattr(o, name)
        if not real(v) or not 0 < v < np.inf:
            bad(name, "must be a positive finite number")
    if not o.min_step < 1:
        bad("min_step", "must be below 1 (the full step)")
    if not real(o.hessian_regularization) or not 0 <= o.hessian_regularization < np.inf:
        bad("hessian_regularization", "must be a non-negative finite number")
    if not real(o.backtrack) or not 0 < o.backtrack < 1:
        bad("backtrack", "must lie in (0, 1)")
    if not real(o.armijo) or not 0 < o.armijo < 0.5:
        bad("armijo", "must lie in (0, 0.5)")
    for name in ("second_order_correction", "qp_cold_retry", "raise_on_failure"):
        if not isinstance(getattr(o, name), bool | np.bool_):
            bad(name, "must be True or False")


@dataclass(frozen=True)
class IterationRecord:
    r"""One SQP or restoration iteration, measured at its start point ``z_k`` and its step.

    Attributes:
        iteration: index (SQP and restoration iterations share one count).
        objective: :math:`f(z_k)`.
        max_defect: :math:`\|c(z_k)\|_\infty`.
        kkt: KKT residual at ``z_k`` (for restoration steps: at the last SQP point).
        step_norm: :math:`\|z_{k+1} - z_k\|_\infty`.
        violation: :math:`\theta_k = \|c(z_k)\|_1`.
        objective_trial: :math:`f` at the accepted point.
        violation_trial: :math:`\theta` at the accepted point.
        alpha: accepted step length.
        step_kind: ``"f-type"`` (Armijo decrease of f) or ``"h-type"`` (filter acceptance by
            θ or f), either with ``" soc"`` (second-order correction), or ``"restoration"``.
        qp_iterations: ProxQP iterations.
        hessian_modification: ``""`` (exact Hessian used as is), ``"shift"`` (element blocks
            shifted by δI), ``"projection"`` (blocks projected onto the PSD cone), with
            ``" elastic"`` when the elastic QP gave the step; see
            :class:`HessianApproximation`.
        hessian_shift: δ of a ``"shift"``.
    """

    iteration: int
    objective: float
    max_defect: float
    kkt: float
    step_norm: float
    violation: float
    objective_trial: float
    violation_trial: float
    alpha: float
    step_kind: str
    qp_iterations: int
    hessian_modification: str = ""
    hessian_shift: float = 0.0


@dataclass
class SQPTimings:
    """Wall-clock seconds per phase of the solve; each second is counted in exactly one
    phase (the innermost running one), so the phases add up to ``total``.

    Attributes:
        derivatives: constraint values, Jacobians, gradient (incl. re-evaluations after
            restoration steps).
        hessian: curvature blocks, QP matrix assembly, the inertia test and
            convexification.
        qp: ProxQP solves (plain, second-order correction and restoration QPs).
        line_search: trial-point evaluations of the filter line search.
        restoration: trial points and bookkeeping of the restoration phase.
        other: the rest (KKT test, records, result).
        total: the whole solve.
    """

    derivatives: float = 0.0
    hessian: float = 0.0
    qp: float = 0.0
    line_search: float = 0.0
    restoration: float = 0.0
    other: float = 0.0
    total: float = 0.0

    def parts_sum(self) -> float:
        """Sum of the phases (equals ``total`` up to rounding)."""
        return (
            self.derivatives
            + self.hessian
            + self.qp
            + self.line_search
            + self.restoration
            + self.other
        )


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

    Trajectory problems wrap it in a :class:`~hybridsmm.trajopt.TrajectorySolution` (states,
    inputs, transcription).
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
