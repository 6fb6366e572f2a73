r"""A sparse SQP for structured NLPs: ProxQP subproblems, ℓ1 merit line search, elastic mode.

Each iteration at :math:`(z, y, w)`:

1. derivatives: :math:`c(z)`, element Jacobians, :math:`\nabla f`; KKT residuals
   :math:`\|\nabla f + J^\top y + w\|_\infty` (stationarity), complementarity and
   :math:`\|c\|_\infty`; stop when both are below tolerance;
2. Hessian: exact cost Hessian + constraint curvature (:class:`HessianApproximation`); an
   exact one is shifted by :math:`\delta I` per element until it is positive definite on
   the constraints' null space (IPOPT-style inertia correction, tested by Finsler's lemma),
   or projected onto the PSD cone;
3. the QP of ``hybridsmm.trajopt._qp`` (plain; elastic when the plain one is
   infeasible), warm-started;
4. penalty ν of the ℓ1 merit by the Byrd–Nocedal predicted-reduction rule (on plain-QP
   steps ν may also fall, by at most ``penalty_decrease`` per iteration, towards that value);
5. backtracking on :math:`\phi_\nu(z) = f(z) + \nu \|c(z)\|_1` with the model decrease
   :math:`D = \nabla f^\top d + \nu (\|c + J d\|_1 - \|c\|_1)`, one second-order correction
   when the full step is rejected; multipliers move by the same step length.

An elastic step that cannot reduce the linearised infeasibility, however stiff the elastic
QP is made, marks a stationary point of the infeasibility: status ``INFEASIBLE``.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from ..exceptions import ShapeError, SolverError
from ._curvature import ElementBFGS, psd_projection
from ._derivatives import check_finite
from ._qp import QPStep, SubproblemQP
from .nlp import (
    ElasticMode,
    HessianApproximation,
    IterationRecord,
    SQPOptions,
    SQPResult,
    SQPStatus,
    SQPTimings,
    StructuredNLP,
)

__all__ = ["solve_nlp"]

logger = logging.getLogger(__name__)

_EPS = np.finfo(float).eps


def _kkt(nlp, z, g, J, y, w) -> tuple[float, float]:
    stat = float(np.max(np.abs(g + J.T @ y + w), initial=0.0))
    gap_hi = np.where(np.isfinite(nlp.upper), nlp.upper - z, 1.0)
    gap_lo = np.where(np.isfinite(nlp.lower), z - nlp.lower, 1.0)
    comp = np.where(w > 0, w * np.minimum(gap_hi, 1.0), -w * np.minimum(gap_lo, 1.0))
    return stat, float(np.max(comp, initial=0.0))


def _merit(nlp: StructuredNLP, z: np.ndarray, penalty: float) -> tuple[float, float, np.ndarray]:
    c = nlp.constraints(z)
    f = nlp.objective(z)
    phi = f + penalty * float(np.abs(c).sum())
    return (phi if np.isfinite(phi) else np.inf), f, c


def solve_nlp(
    nlp: StructuredNLP,
    z0: np.ndarray,
    options: SQPOptions | None = None,
    multipliers: tuple[np.ndarray, np.ndarray] | None = None,
) -> SQPResult:
    """Solve a :class:`StructuredNLP` from ``z0`` by SQP (module docstring).

    Args:
        nlp: the problem.
        z0: ``(n,)`` initial guess (clipped into the bounds).
        options: :class:`SQPOptions` (defaults if ``None``).
        multipliers: optional warm start ``(y (m,), w (n,))`` for the equality and bound
            multipliers (e.g. from a previous :class:`SQPResult` of the same NLP).

    Returns:
        :class:`SQPResult`; check ``result.success``.

    Raises:
        SolverError: if ``options.raise_on_failure`` and the solve did not converge.
        ShapeError, NonFiniteError: for a malformed ``z0``.
    """
    opts = options or SQPOptions()
    z = np.asarray(z0, dtype=np.float64).copy()
    if z.shape != (nlp.num_variables,):
        raise ShapeError(f"initial guess must have shape ({nlp.num_variables},), got {z.shape}")
    check_finite(z, "initial guess")
    solver = _SQP(nlp, np.clip(z, nlp.lower, nlp.upper), opts)
    if multipliers is not None:
        y0, w0 = (np.asarray(a, dtype=np.float64) for a in multipliers)
        if y0.shape != solver.y.shape or w0.shape != solver.w.shape:
            raise ShapeError(
                f"multipliers must have shapes {solver.y.shape} and {solver.w.shape}, "
                f"got {y0.shape} and {w0.shape}"
            )
        solver.y, solver.w = y0.copy(), w0.copy()
    result = solver.run()
    logger.info(
        "sqp %s after %d iterations: f=%.8e kkt=%.2e max defect=%.2e (%.3f s)",
        result.status.value,
        result.iterations,
        result.objective,
        result.kkt_residual,
        result.max_defect(),
        result.timings.total,
    )
    if opts.raise_on_failure and not result.success:
        err = SolverError(
            f"SQP failed with status {result.status.value} after {result.iterations} "
            f"iterations ({result.message}; kkt={result.kkt_residual:.2e}, max defect="
            f"{result.max_defect():.2e}). Try a better initial guess, more iterations "
            "(SQPOptions(max_iterations=...)) or looser bounds."
        )
        err.result = result
        raise err
    return result


class _SQP:
    """State of one SQP run: iterate, multipliers, penalty, QP workspace, BFGS blocks."""

    def __init__(self, nlp: StructuredNLP, z: np.ndarray, opts: SQPOptions) -> None:
        self.nlp, self.opts, self.z = nlp, opts, z
        self.y = np.zeros(nlp.num_constraints)
        self.w = np.zeros(nlp.num_variables)
        self.penalty = opts.penalty_init
        self.elastic = opts.elastic is ElasticMode.ALWAYS
        self.qp = SubproblemQP(nlp, z, opts)
        self.timings = SQPTimings()
        self.history: list[IterationRecord] = []
        curv = nlp.curvature_index
        self.bfgs = (
            ElementBFGS(nlp.num_elements, curv.size)
            if opts.hessian is HessianApproximation.BFGS
            else None
        )
        self.previous: tuple[np.ndarray, np.ndarray] | None = None
        self.last_shift = 0.0
        self.stuck = 0
        self.infeasible_hint = self.plain_infeasible = False
        self.active = np.zeros(0, dtype=np.int64)

    def run(self) -> SQPResult:
        nlp, opts, T = self.nlp, self.opts, self.timings
        t_start = time.perf_counter()
        status, message, kkt = SQPStatus.MAX_ITERATIONS, "", np.inf
        for it in range(opts.max_iterations + 1):
            t0 = time.perf_counter()
            ce, Je = nlp.element_jacobians(self.z)
            g = nlp.gradient(self.z)
            c = np.r_[ce.ravel(), nlp.linear_matrix @ self.z - nlp.linear_rhs]
            f = nlp.objective(self.z)
            t1 = time.perf_counter()
            blocks = self._curvature(Je)
            J = self.qp.assemble(self.z, Je, blocks)
            t2 = time.perf_counter()
            T.derivatives += t1 - t0
            T.hessian += t2 - t1
            stat, comp = _kkt(nlp, self.z, g, J, self.y, self.w)
            kkt, primal = max(stat, comp), float(np.max(np.abs(c), initial=0.0))
            if kkt <= opts.tolerance and primal <= opts.feasibility_tolerance:
                status, message = SQPStatus.CONVERGED, "KKT conditions satisfied"
                break
            if it == opts.max_iterations:
                message = f"no convergence in {it} iterations"
                break
            self.infeasible_hint = self.plain_infeasible = False
            step, modified, c_lin_l1 = self._subproblem(g, c, J, Je, blocks)
            T.qp += time.perf_counter() - t2
            if not step.ok:
                if self.elastic and self.penalty >= opts.penalty_max:
                    status = SQPStatus.INFEASIBLE
                    message = "even the elastic QP failed at the largest penalty"
                else:
                    status = SQPStatus.QP_FAILURE
                    message = "the QP subproblem could not be solved"
                break
            slack = c_lin_l1 if self.elastic else 0.0
            t3 = time.perf_counter()
            phi0 = f + self.penalty * float(np.abs(c).sum())
            found = self._line_search(phi0, g, c, J, step, c_lin_l1)
            T.line_search += time.perf_counter() - t3
            z_new, used, alpha, phi_t = found if found else (self.z, step, 0.0, phi0)
            step_norm = float(np.max(np.abs(z_new - self.z), initial=0.0))
            self.history.append(
                IterationRecord(
                    iteration=it,
                    objective=float(f),
                    max_defect=primal,
                    kkt=kkt,
                    step_norm=step_norm,
                    merit=float(phi0),
                    merit_trial=float(phi_t),
                    alpha=alpha,
                    penalty=self.penalty,
                    elastic=self.elastic,
                    slack=slack,
                    qp_iterations=used.iterations,
                    hessian_modification=modified,
                )
            )
            logger.debug(
                "sqp %3d f=%.6e |c|=%.2e kkt=%.2e |dz|=%.2e alpha=%.3f nu=%.1e%s%s",
                it,
                f,
                primal,
                kkt,
                step_norm,
                alpha,
                self.penalty,
                " elastic" if self.elastic else "",
                f" hessian {modified}" if modified else "",
            )
            # elastic steps that hardly reduce the linearised infeasibility: raise nu; at the
            # largest nu, a step that stalls (or keeps failing) means infeasible constraints
            c_l1 = float(np.abs(c).sum())
            poor = self.elastic and c_lin_l1 > 0.5 * c_l1 and primal > opts.feasibility_tolerance
            at_max = self.penalty >= opts.penalty_max
            self.stuck = self.stuck + 1 if (poor and at_max) else 0
            stalled = step_norm <= 1e-10 * (1.0 + float(np.max(np.abs(self.z))))
            hint = self.infeasible_hint or at_max
            if poor and hint and (found is None or stalled or self.stuck >= 5):
                status = SQPStatus.INFEASIBLE
                message = (
                    "no step reduces the infeasibility of the linearised constraints "
                    f"(|c|_inf = {primal:.2e}): the constraints are likely infeasible"
                )
                break
            if found is None:
                status = SQPStatus.LINE_SEARCH_FAILURE
                message = f"no sufficient merit decrease for steps down to {opts.min_step:g}"
                break
            self.previous = (self.z, Je)
            self.z = z_new
            self.y += alpha * (used.y - self.y)
            self.w += alpha * (used.w - self.w)
            if poor:
                self.penalty = min(opts.penalty_max, self.penalty * opts.penalty_growth)
            if opts.elastic is ElasticMode.AUTO:
                self.elastic = False  # the next iteration tries the plain QP again
        T.total = time.perf_counter() - t_start
        if status is not SQPStatus.CONVERGED and self.history and self.history[-1].alpha > 0:
            c = nlp.constraints(self.z)  # report the residuals of the final iterate
        return SQPResult(
            status=status,
            z=self.z,
            objective=nlp.objective(self.z),
            kkt_residual=kkt,
            constraint_violation=c,
            multipliers=self.y,
            bound_multipliers=self.w,
            iterations=len(self.history),
            history=self.history,
            timings=T,
            message=message,
        )

    def _curvature(self, Je: np.ndarray) -> np.ndarray | None:
        """Constraint-curvature blocks ``(B, nh, nh)`` for the QP Hessian (or ``None``)."""
        nlp, z = self.nlp, self.z
        y_el = self.y[: nlp.num_elements * nlp.element_size].reshape(nlp.num_elements, -1)
        if self.opts.hessian is HessianApproximation.EXACT:
            return nlp.element_hessians(z, y_el)
        if self.bfgs is None:
            return None
        if self.previous is not None:
            curv = nlp.curvature_index
            z_old, Je_old = self.previous
            dg = np.einsum("kr,krj->kj", y_el, Je - Je_old)[:, curv]
            self.bfgs.update((z - z_old)[nlp.element_cols[:, curv]], dg)
        return self.bfgs.B

    def _subproblem(self, g, c, J, Je, blocks) -> tuple[QPStep, str, float]:
        """Solve the QP and update the penalty; return the step, how the Hessian was
        modified (``""``, ``"shift"`` or ``"projection"``) and :math:`\\|c + Jd\\|_1`.

        With the exact Hessian the QP may be nonconvex. As in IPOPT's inertia correction,
        the element blocks are shifted by :math:`\\delta I` until the Hessian is positive
        definite on the null space of the constraints and the bounds active at the last
        step (:meth:`SubproblemQP.reduced_hessian_is_pd`); δ starts from a third of the last
        one used. If that fails, the QP fails for another reason than infeasibility, or its
        step is no descent direction of the merit, the QP is re-solved with the blocks
        projected onto the PSD cone (convex). A primal-infeasible plain QP switches to the
        elastic QP (AUTO), which is stiffened (ν grows) until its step descends.
        """
        qp, opts = self.qp, self.opts
        how = self._convexify(J, Je, blocks)
        good = None  # last solved elastic step, kept if stiffening the QP breaks it
        while True:
            # a Hessian not known to be convex gets a short budget before it is convexified
            capped = (
                opts.hessian is HessianApproximation.EXACT
                and blocks is not None
                and how != "projection"
            )
            cap = opts.qp_nonconvex_iterations if capped else None
            step = qp.solve(g, c, self.z, self.penalty, self.elastic, cap)
            if not step.ok and not step.infeasible and blocks is not None and how != "projection":
                how = "projection"  # not an infeasibility: a numerically hard QP, convexify
                qp.assemble(self.z, Je, psd_projection(blocks))
                continue
            if not step.ok and not self.elastic and opts.elastic is ElasticMode.AUTO:
                self.elastic = True  # infeasible linearisation: the elastic QP is feasible
                self.plain_infeasible = step.infeasible
                if blocks is not None and how != "projection":
                    # its slacks are free, so it is convex only for a convex Hessian
                    how = "projection"
                    qp.assemble(self.z, Je, psd_projection(blocks))
                step = qp.solve(g, c, self.z, self.penalty, self.elastic)
            if not step.ok and good is not None:
                step, nu, c_lin_l1 = good
                self.infeasible_hint = self.plain_infeasible
                break
            c_lin_l1 = float(np.abs(c + J @ step.d).sum()) if step.ok else 0.0
            # plain steps: nu may fall towards what the step needs (SQPOptions.penalty_decrease)
            floor = self.penalty * (1.0 if self.elastic else opts.penalty_decrease)
            nu = max(floor, self._penalty_needed(g, c, step, c_lin_l1))
            if step.ok and not self.elastic and opts.penalty_multiplier_fraction > 0:
                # keep nu within a fraction of the multipliers (exactness needs nu > |y|)
                y_max = float(np.max(np.abs(step.y), initial=0.0))
                nu = max(nu, opts.penalty_multiplier_fraction * y_max)
            nu = min(opts.penalty_max, nu)
            D = float(g @ step.d) + nu * (c_lin_l1 - float(np.abs(c).sum()))
            if not step.ok or D < 0.0:
                break
            if self.elastic:
                if self.penalty >= opts.penalty_max:
                    self.infeasible_hint = self.plain_infeasible
                    break
                # the quadratic-slack QP is no model of the l1 merit: stiffen it until its
                # step descends (at an infeasible stationary point it never will)
                good = (step, nu, c_lin_l1)
                self.penalty = min(opts.penalty_max, max(nu, self.penalty) * opts.penalty_growth)
                continue
            if how == "projection" or blocks is None:
                break
            how = "projection"  # not a descent direction: convexify
            qp.assemble(self.z, Je, psd_projection(blocks))
        if step.ok:
            self.penalty = nu
            z_new, lo, hi = self.z + step.d, self.nlp.lower, self.nlp.upper
            with np.errstate(invalid="ignore"):
                at = (np.isfinite(lo) & (z_new - lo <= 1e-9 * (1 + np.abs(lo)))) | (
                    np.isfinite(hi) & (hi - z_new <= 1e-9 * (1 + np.abs(hi)))
                )
            self.active = np.flatnonzero(at)
        return step, how, c_lin_l1

    def _convexify(self, J, Je, blocks) -> str:
        """Shift (or project) the exact element blocks so the QP is convex (see above)."""
        if self.opts.hessian is not HessianApproximation.EXACT or blocks is None:
            return ""
        qp, eye = self.qp, np.eye(blocks.shape[1])
        delta, grow = 0.0, 100.0
        while not qp.reduced_hessian_is_pd(self.z, blocks + delta * eye, Je, self.active):
            if delta == 0.0:
                delta = max(1e-4, self.last_shift / 3.0) if self.last_shift else 1e-4
                grow = 10.0 if self.last_shift else 100.0
            else:
                delta *= grow
            if delta > 1e12:
                qp.assemble(self.z, Je, psd_projection(blocks))
                return "projection"
        self.last_shift = delta
        if delta == 0.0:
            return ""
        qp.assemble(self.z, Je, blocks + delta * eye)
        return "shift"

    def _penalty_needed(self, g, c, step: QPStep, c_lin_l1: float) -> float:
        r"""Smallest ν for which ``d`` descends on the merit with margin (Byrd–Nocedal):

        .. math::

            \nu \ge \frac{g^\top d + \tfrac12 \max(d^\top H d, 0)}
            {(1 - \rho)(\|c\|_1 - \|c + Jd\|_1)}, \qquad \rho = 0.1.

        (Measured against the classic :math:`\nu \ge 1.1 \|y\|_\infty` on 18 cartpole
        variants, it converged in 10 of the 12 feasible ones vs 8, in fewer iterations.)
        """
        reduction = float(np.abs(c).sum()) - c_lin_l1
        if reduction <= 1e-14 * (1.0 + float(np.abs(c).sum())):
            return 0.0
        model = float(g @ step.d) + 0.5 * max(step.curvature, 0.0)
        return max(model, 0.0) / (0.9 * reduction)

    def _line_search(self, phi0, g, c, J, step: QPStep, c_lin_l1: float):
        """Backtracking on the ℓ1 merit, with one second-order correction at ``alpha = 1``."""
        nlp, opts, z, nu = self.nlp, self.opts, self.z, self.penalty
        d = step.d
        D = min(float(g @ d) + nu * (c_lin_l1 - float(np.abs(c).sum())), 0.0)
        slop = 10 * _EPS * (abs(phi0) + 1.0)
        alpha = 1.0
        while alpha >= opts.min_step:
            z_t = np.clip(z + alpha * d, nlp.lower, nlp.upper)
            phi_t, _, c_t = _merit(nlp, z_t, nu)
            if phi_t <= phi0 + opts.armijo * alpha * D + slop:
                return z_t, step, alpha, phi_t
            if alpha == 1.0 and opts.second_order_correction and np.all(np.isfinite(c_t)):
                t = time.perf_counter()
                soc = self.qp.resolve(J @ d - c_t)
                self.timings.qp += time.perf_counter() - t
                if soc.ok:
                    z_s = np.clip(z + soc.d, nlp.lower, nlp.upper)
                    phi_s, _, _ = _merit(nlp, z_s, nu)
                    if phi_s <= phi0 + opts.armijo * D + slop:
                        return z_s, soc, 1.0, phi_s
            alpha *= opts.backtrack
        return None
