r"""A sparse SQP for structured NLPs: ProxQP subproblems, a filter line search, restoration.

This module is the active-set SQP (``SQPOptions(bounds="active_set")``, the bounds being rows
of each QP) and the machinery both treatments share (curvature, inertia correction, filter,
restoration); the default interior-point treatment of the bounds is
:mod:`hybridsmm.trajopt.interior`. Each active-set iteration at :math:`(z, y, w)`:

1. derivatives: :math:`c(z)`, element Jacobians, :math:`\nabla f`; KKT residuals
   :math:`\|\nabla f + J^\top y + w\|_\infty` (stationarity), complementarity and
   :math:`\|c\|_\infty`; stop when both are below tolerance (status ``CONVERGED``);
2. Hessian: exact cost Hessian + constraint curvature
   (:class:`~hybridsmm.trajopt.HessianApproximation`); an exact one gets the inertia
   correction of IPOPT (Wächter & Biegler 2006, §3.1): the
   element blocks are shifted by :math:`\delta I` until the Hessian is positive definite on
   the null space of the constraints and active bounds (a scale-invariant Finsler test,
   ``SubproblemQP.reduced_hessian_is_pd``); past ``SHIFT_MAX`` the blocks are projected
   onto the PSD cone;
3. the plain QP of ``hybridsmm.trajopt._qp``, warm-started; if it is infeasible or fails
   even on a convexified Hessian, the *restoration phase* (below) runs;
4. a *filter line search* (Wächter & Biegler 2006, §2.3; Fletcher & Leyffer 2002) on the pair
   :math:`(\theta, f)`, :math:`\theta = \|c\|_1`: a trial point is accepted if the filter does
   not dominate it and it reduces :math:`\theta` or :math:`f` enough (an Armijo decrease of
   :math:`f` when the step is an "f-type" step, eq. (19)-(20)); one second-order
   correction when the full step raises :math:`\theta`; multipliers move by the same step
   length. No penalty parameter: nothing to collapse or explode. When no step length down
   to :math:`\alpha_\min` (eq. (23)) is acceptable, the restoration phase runs.

**Restoration** (W&B §3.3): Levenberg–Marquardt steps on :math:`\psi = \tfrac12 \|c\|_2^2`
within the bounds (the restoration QP of ``_qp``, proximal weight :math:`\zeta`
started at :math:`\propto \|c\|_2`, Fan & Yuan 2005, and adapted by the ratio of actual to
predicted decrease of :math:`\psi`), until
:math:`\theta \le \kappa_R \theta_R` and the point is acceptable to the filter. Only when the
restoration stalls *and* the projected gradient of :math:`\psi` vanishes relative to its size
(a stationary point of the constraint violation with :math:`\|c\|_\infty` above tolerance) is
the status ``INFEASIBLE``. The interior point's restoration adds the barrier
:math:`-\mu_R \sum \ln s` to :math:`\psi` (its hooks ``_restoration_barrier``,
``_restoration_barrier_value`` and ``_relax_restoration``), so that restored points stay inside the bounds.

Statuses (:class:`~hybridsmm.trajopt.SQPStatus`): ``CONVERGED``; ``MAX_ITERATIONS`` (SQP and
restoration iterations together); ``INFEASIBLE`` (above); ``LINE_SEARCH_FAILURE``
(restoration made no progress away from a stationary point of ψ: numerical trouble);
``QP_FAILURE`` (ProxQP failed on a convex QP).
"""

from __future__ import annotations

import logging
import time
from contextlib import contextmanager

import numpy as np

from ._curvature import ElementBFGS, psd_projection
from ._qp import QPStep, SubproblemQP
from .nlp import (
    HessianApproximation,
    IterationRecord,
    SQPOptions,
    SQPResult,
    SQPStatus,
    SQPTimings,
    StructuredNLP,
)

__all__: list[str] = []

logger = logging.getLogger(__name__)

_EPS = np.finfo(float).eps

# -- filter line search: Wächter & Biegler, Math. Prog. 106 (2006) 25-57, §2.3 and §3.2 ----
#: γ_θ, γ_φ of eq. (18): a trial point must reduce θ to (1 - γ_θ) θ_k or f to f_k - γ_φ θ_k
FILTER_GAMMA_THETA = 1e-5
FILTER_GAMMA_PHI = 1e-5
#: δ, s_θ, s_φ of the switching condition (19): α (-∇fᵀd)^{s_φ} > δ θ_k^{s_θ} makes an f-type
#: step, which must satisfy the Armijo condition (20) on f instead of (18)
SWITCH_DELTA = 1.0
SWITCH_S_THETA = 1.1
SWITCH_S_PHI = 2.3
#: θ_max = THETA_MAX_FACTOR max(1, θ_0) bounds the violation of any accepted point and
#: θ_min = THETA_MIN_FACTOR max(1, θ_0) is below which f-type steps are taken (W&B §3.2,
#: IPOPT's theta_max_fact, theta_min_fact)
THETA_MAX_FACTOR = 1e4
THETA_MIN_FACTOR = 1e-4
#: γ_α of eq. (23): α_min = γ_α min(γ_θ, γ_φ θ/(-∇fᵀd), δ θ^{s_θ}/(-∇fᵀd)^{s_φ})
ALPHA_MIN_FRACTION = 0.05

# -- inertia correction: W&B 2006 §3.1 (IPOPT's perturb_* options) --------------------------
#: δ̄_w^0, first shift; δ̄_w^min, smallest (a smaller last shift restarts at SHIFT_INIT);
#: δ̄_w^max, beyond which the blocks are projected onto the PSD cone instead
SHIFT_INIT = 1e-4
SHIFT_MIN = 1e-20
SHIFT_MAX = 1e10
#: κ_w^-: the next iteration starts at this fraction of the last shift
SHIFT_DECREASE = 1.0 / 3.0
#: κ̄_w^+ (no shift in the last iteration) and κ_w^+ (otherwise): growth of δ per failed test
SHIFT_GROWTH_FIRST = 100.0
SHIFT_GROWTH = 8.0
#: relative distance to a bound below which it counts as active in the inertia test
ACTIVE_BOUND_RTOL = 1e-9

# -- elastic mode: Gill, Murray & Saunders, SIAM Review 47 (2005) §6.3 (SNOPT) -------------
#: weight ρ / (1 + max|H|) of the elastic QP's slack penalty ½ρ‖s‖², used only when the plain
#: QP is infeasible; fixed (never raised), so the QP stays well conditioned
ELASTIC_WEIGHT = 1e4

# -- restoration: W&B 2006 §3.3; Levenberg–Marquardt weight of Fan & Yuan, Computing 74 (2005)
#: κ_R: leave restoration once θ ≤ κ_R θ_R (θ_R: at its start) and the filter accepts the
#: point (IPOPT's required_infeasibility_reduction)
RESTORATION_REDUCTION = 0.9
#: initial proximal weight ζ = ZETA_FACTOR ‖c‖₂ (Fan–Yuan: μ̄ ‖F‖^δ with δ = 1); μ̄ = 1e-4 is
#: about IPOPT's restoration ratio of proximal weight to violation weight, √μ / ρ = 0.1 / 1000.
#: ζ then adapts as in Levenberg–Marquardt (Nocedal & Wright §10.3, trust-region ratio test
#: on ρ_k = actual / predicted decrease of ψ): ×LM_DECREASE when ρ_k > LM_GOOD_RATIO,
#: ×LM_INCREASE when ρ_k < LM_POOR_RATIO, ×LM_REJECT_INCREASE and re-solve when ρ_k < η;
#: ζ stays in [ZETA_MIN, ZETA_MAX] (at ZETA_MAX the step is a tiny steepest-descent step)
ZETA_FACTOR = 1e-4
ZETA_MIN = 1e-12
ZETA_MAX = 1e8
LM_GOOD_RATIO = 0.75
LM_POOR_RATIO = 0.25
LM_DECREASE = 1.0 / 3.0
LM_INCREASE = 2.0
LM_REJECT_INCREASE = 10.0
#: a restoration step that predicts a decrease of ψ = ½‖c‖² below this fraction of ψ stalls
RESTORATION_STALL = 1e-10
#: stationarity of ψ on the box: ‖P(Jᵀc)‖_∞ ≤ this · max|J| ‖c‖_∞ (relative first-order
#: condition, scale-free) is the evidence INFEASIBLE requires
INFEASIBILITY_STATIONARITY = 1e-6
#: slow-progress evidence: if ψ fell by less than RESTORATION_SLOW_DECREASE (relative) over
#: the last RESTORATION_WINDOW restoration iterations and the relative projected gradient is
#: below RESTORATION_SLOW_STATIONARITY, the point is taken as stationary too (LM creeping
#: towards a least-squares minimum with ‖c‖ > 0 would otherwise use every iteration)
RESTORATION_WINDOW = 10
RESTORATION_SLOW_DECREASE = 1e-2
RESTORATION_SLOW_STATIONARITY = 1e-3


class _PhaseClock:
    """Wall time per phase, each second counted once: in the innermost open phase."""

    def __init__(self, timings: SQPTimings) -> None:
        self.timings = timings
        self.stack: list[str] = []
        self.mark = time.perf_counter()

    def _charge(self) -> None:
        now = time.perf_counter()
        if self.stack:
            name = self.stack[-1]
            setattr(self.timings, name, getattr(self.timings, name) + now - self.mark)
        self.mark = now

    @contextmanager
    def phase(self, name: str):
        self._charge()
        self.stack.append(name)
        try:
            yield
        finally:
            self._charge()
            self.stack.pop()


def _kkt(nlp, z, g, J, y, w) -> tuple[float, float]:
    stat = float(np.max(np.abs(g + J.T @ y + w), initial=0.0))
    gap_hi = np.where(np.isfinite(nlp.upper), nlp.upper - z, 1.0)
    gap_lo = np.where(np.isfinite(nlp.lower), z - nlp.lower, 1.0)
    comp = np.where(w > 0, w * np.minimum(gap_hi, 1.0), -w * np.minimum(gap_lo, 1.0))
    return stat, float(np.max(comp, initial=0.0))


class SQPBase:
    """State of one SQP run: iterate, multipliers, filter, QP workspace, BFGS blocks; its
    :meth:`run` is the active-set SQP (module docstring), :class:`~hybridsmm.trajopt.interior.
    InteriorPointSQP` the barrier variant."""

    def __init__(self, nlp: StructuredNLP, z: np.ndarray, opts: SQPOptions) -> None:
        self.nlp, self.opts, self.z = nlp, opts, z
        self.y = np.zeros(nlp.num_constraints)
        self.w = np.zeros(nlp.num_variables)
        self.qp = SubproblemQP(nlp, z, opts)
        self.timings = SQPTimings()
        self.clock = _PhaseClock(self.timings)
        self.history: list[IterationRecord] = []
        curv = nlp.curvature_index
        self.bfgs = (
            ElementBFGS(nlp.num_elements, curv.size)
            if opts.hessian is HessianApproximation.BFGS
            else None
        )
        self.previous: tuple[np.ndarray, np.ndarray] | None = None
        self.last_shift = 0.0
        self.active = np.zeros(0, dtype=np.int64)
        self.filter: list[tuple[float, float]] = []
        self.theta_max = self.theta_min = np.inf

    def _reset_filter(self, theta0: float) -> None:
        """An empty filter and the bounds θ_max, θ_min from the initial violation θ_0."""
        self.filter = []
        self.theta_max = THETA_MAX_FACTOR * max(1.0, theta0)
        self.theta_min = THETA_MIN_FACTOR * max(1.0, theta0)

    def warm_start(self, y: np.ndarray, w: np.ndarray) -> None:
        """Start from the multipliers ``y (m,)``, ``w (n,)`` (e.g. a previous result's)."""
        self.y, self.w = y, w

    # -- main loop ---------------------------------------------------------------------
    def run(self) -> SQPResult:
        nlp, opts, clock = self.nlp, self.opts, self.clock
        t_start = time.perf_counter()
        status, message, kkt = SQPStatus.MAX_ITERATIONS, "", np.inf
        with clock.phase("other"):
            ce, Je, g, c, f = self._start()
            while True:
                with clock.phase("hessian"):
                    blocks = self._curvature(Je)
                    J = self.qp.assemble(self.z, Je, blocks)
                stat, comp = _kkt(nlp, self.z, g, J, self.y, self.w)
                kkt, primal = max(stat, comp), float(np.max(np.abs(c), initial=0.0))
                if kkt <= opts.tolerance and primal <= opts.feasibility_tolerance:
                    status, message = SQPStatus.CONVERGED, "KKT conditions satisfied"
                    break
                if len(self.history) >= opts.max_iterations:
                    message = f"no convergence in {len(self.history)} iterations"
                    break
                with clock.phase("hessian"):
                    how, shift = self._convexify(Je, blocks)
                step, how = self._plain_step(g, c, Je, blocks, how)
                if not step.ok:  # infeasible linearisation: the elastic QP (SNOPT's mode)
                    step, how = self._elastic_step(g, c, Je, blocks, how)
                found = None
                if step.ok:
                    with clock.phase("line_search"):
                        found = self._filter_search(f, c, g, J, step)
                if found is None:  # infeasible/failed QP or no acceptable step: restore
                    reason = "qp" if not step.ok else "line search"
                    with clock.phase("restoration"):
                        outcome = self._restoration(c, Je, f, kkt, reason)
                    if outcome is not None:
                        status, message = outcome
                        break
                else:
                    z_new, used, alpha, kind, f_t, theta_t = found
                    self._record(
                        f, c, kkt, z_new, alpha, kind, f_t, theta_t, used.iterations, how, shift
                    )
                    self.previous = (self.z, Je)
                    self.z = z_new
                    self.y += alpha * (used.y - self.y)
                    self.w += alpha * (used.w - self.w)
                    self._mark_active(z_new)
                with clock.phase("derivatives"):
                    ce, Je, g, c, f = self._evaluate(self.z)
        return self._result(status, message, f, kkt, c, self.y, self.w, t_start)

    def _start(self):
        """Evaluate at the initial point and reset the filter from its violation θ_0
        (kept as ``theta0``: a new barrier problem's filter starts from it too)."""
        with self.clock.phase("derivatives"):
            ce, Je, g, c, f = self._evaluate(self.z)
        self.theta0 = float(np.abs(c).sum())
        self._reset_filter(self.theta0)
        return ce, Je, g, c, f

    def _result(self, status, message, f, kkt, c, y, w, t_start) -> SQPResult:
        """The run's result, with its total time (the rest of the timings are exclusive
        phases; what they leave, result building and the clock itself, is ``other``)."""
        T = self.timings
        T.total = time.perf_counter() - t_start
        T.other += max(0.0, T.total - T.parts_sum())
        return SQPResult(
            status=status,
            z=self.z,
            objective=float(f),
            kkt_residual=kkt,
            constraint_violation=c,
            multipliers=y,
            bound_multipliers=w,
            iterations=len(self.history),
            history=self.history,
            timings=T,
            message=message,
        )

    def _evaluate(self, z):
        nlp = self.nlp
        ce, Je = nlp.element_jacobians(z)
        g = nlp.gradient(z)
        c = np.r_[ce.ravel(), nlp.linear_matrix @ z - nlp.linear_rhs]
        return ce, Je, g, c, nlp.objective(z)

    def _record(self, f, c, kkt, z_new, alpha, kind, f_t, theta_t, qp_it, how, shift) -> None:
        step_norm = float(np.max(np.abs(z_new - self.z), initial=0.0))
        rec = IterationRecord(
            iteration=len(self.history),
            objective=float(f),
            max_defect=float(np.max(np.abs(c), initial=0.0)),
            kkt=float(kkt),
            step_norm=step_norm,
            violation=float(np.abs(c).sum()),
            objective_trial=float(f_t),
            violation_trial=float(theta_t),
            alpha=float(alpha),
            step_kind=kind,
            qp_iterations=int(qp_it),
            hessian_modification=how,
            hessian_shift=float(shift),
        )
        self.history.append(rec)
        logger.debug(
            "sqp %3d %-11s f=%.6e |c|=%.2e kkt=%.2e |dz|=%.2e alpha=%.3g%s",
            rec.iteration,
            kind,
            f,
            rec.max_defect,
            kkt,
            step_norm,
            alpha,
            f" hessian {how} {shift:.1e}" if how else "",
        )

    def _mark_active(self, z: np.ndarray) -> None:
        lo, hi = self.nlp.lower, self.nlp.upper
        with np.errstate(invalid="ignore"):
            at = (np.isfinite(lo) & (z - lo <= ACTIVE_BOUND_RTOL * (1 + np.abs(lo)))) | (
                np.isfinite(hi) & (hi - z <= ACTIVE_BOUND_RTOL * (1 + np.abs(hi)))
            )
        self.active = np.flatnonzero(at)

    # -- curvature ---------------------------------------------------------------------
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

    def _convexify(self, Je, blocks) -> tuple[str, float]:
        """Inertia correction of the exact blocks (W&B 2006 §3.1, Algorithm IC): the shift δ
        starts from 0, then from max(δ_min, κ_w^- δ_last) (or δ̄_w^0 after an unshifted
        iteration) and grows by κ_w^+ (κ̄_w^+) until the reduced Hessian is positive definite;
        past δ_max the blocks are projected onto the PSD cone."""
        if self.opts.hessian is not HessianApproximation.EXACT or blocks is None:
            return "", 0.0
        qp, eye = self.qp, np.eye(blocks.shape[1])
        if qp.reduced_hessian_is_pd(self.z, blocks, Je, self.active):
            self.last_shift = 0.0
            return "", 0.0
        if self.last_shift == 0.0:
            delta, grow = SHIFT_INIT, SHIFT_GROWTH_FIRST
        else:
            delta, grow = max(SHIFT_MIN, SHIFT_DECREASE * self.last_shift), SHIFT_GROWTH
        while not qp.reduced_hessian_is_pd(self.z, blocks + delta * eye, Je, self.active):
            delta *= grow
            if delta > SHIFT_MAX:
                qp.assemble(self.z, Je, psd_projection(blocks))
                self.last_shift = 0.0
                return "projection", 0.0
        self.last_shift = delta
        qp.assemble(self.z, Je, blocks + delta * eye)
        return "shift", delta

    # -- the QP step -------------------------------------------------------------------
    def _plain_step(self, g, c, Je, blocks, how) -> tuple[QPStep, str]:
        """The plain QP step; a QP on a Hessian not known to be convex gets a short budget
        (``qp_nonconvex_iterations``) and is re-solved on PSD-projected blocks if it fails
        for another reason than infeasibility."""
        opts, qp = self.opts, self.qp
        exact = opts.hessian is HessianApproximation.EXACT and blocks is not None
        cap = opts.qp_nonconvex_iterations if exact and how != "projection" else None
        with self.clock.phase("qp"):
            step = qp.solve(g, c, self.z, cap)
        if not step.ok and not step.infeasible and exact and how != "projection":
            with self.clock.phase("hessian"):
                qp.assemble(self.z, Je, psd_projection(blocks))
            how = "projection"
            with self.clock.phase("qp"):
                step = qp.solve(g, c, self.z)
        return step, how

    def _elastic_step(self, g, c, Je, blocks, how) -> tuple[QPStep, str]:
        """The elastic QP step (weight ``ELASTIC_WEIGHT`` (1 + max|H|), convex curvature:
        with free slacks the QP is convex only for a PSD Hessian)."""
        qp = self.qp
        if self.opts.hessian is HessianApproximation.EXACT and blocks is not None:
            if how != "projection":
                with self.clock.phase("hessian"):
                    qp.assemble(self.z, Je, psd_projection(blocks))
                how = "projection"
        rho = ELASTIC_WEIGHT * (1.0 + qp.hessian_scale())
        with self.clock.phase("qp"):
            step = qp.solve_elastic(g, c, self.z, rho)
        return step, how + " elastic" if how else "elastic"

    # -- filter line search --------------------------------------------------------------
    def _alpha_min(self, theta: float, gd: float) -> float:
        """α_min of W&B eq. (23)."""
        if gd < 0.0:
            return ALPHA_MIN_FRACTION * min(
                FILTER_GAMMA_THETA,
                FILTER_GAMMA_PHI * theta / -gd,
                SWITCH_DELTA * theta**SWITCH_S_THETA / (-gd) ** SWITCH_S_PHI,
            )
        return ALPHA_MIN_FRACTION * FILTER_GAMMA_THETA

    def _acceptable(self, alpha, f, theta, gd, f_t, theta_t) -> str:
        """``"f-type"``/``"h-type"`` if the trial point is accepted (W&B eqs. (18)-(21)),
        else ``""``."""
        slop = 10.0 * _EPS * (1.0 + abs(f))
        if not (np.isfinite(f_t) and np.isfinite(theta_t)) or theta_t > self.theta_max:
            return ""
        if any(theta_t >= th and f_t >= ph for th, ph in self.filter):
            return ""
        switching = gd < 0.0 and alpha * (-gd) ** SWITCH_S_PHI > SWITCH_DELTA * (
            theta**SWITCH_S_THETA
        )
        if switching and theta <= self.theta_min:
            return "f-type" if f_t <= f + self.opts.armijo * alpha * gd + slop else ""
        if theta_t <= (1.0 - FILTER_GAMMA_THETA) * theta or f_t <= f - FILTER_GAMMA_PHI * theta:
            return "h-type"
        return ""

    def _add_to_filter(self, f: float, theta: float) -> None:
        th, ph = (1.0 - FILTER_GAMMA_THETA) * theta, f - FILTER_GAMMA_PHI * theta
        self.filter = [(a, b) for a, b in self.filter if not (a >= th and b >= ph)]
        self.filter.append((th, ph))

    def _trial(self, z_t):
        nlp = self.nlp
        c_t = nlp.constraints(z_t)
        f_t = nlp.objective(z_t)
        theta_t = float(np.abs(c_t).sum())
        return f_t, c_t, theta_t if np.isfinite(theta_t) else np.inf

    def _filter_search(self, f, c, g, J, step: QPStep):
        """Backtracking filter line search with one second-order correction at α = 1."""
        nlp, opts, z = self.nlp, self.opts, self.z
        d = step.d
        theta = float(np.abs(c).sum())
        gd = float(g @ d)
        alpha_min = max(self._alpha_min(theta, gd), opts.min_step)
        alpha = 1.0
        while alpha >= alpha_min:
            z_t = np.clip(z + alpha * d, nlp.lower, nlp.upper)
            f_t, c_t, theta_t = self._trial(z_t)
            kind = self._acceptable(alpha, f, theta, gd, f_t, theta_t)
            if not kind and alpha == 1.0 and opts.second_order_correction:
                if theta_t >= theta and np.all(np.isfinite(c_t)):
                    with self.clock.phase("qp"):
                        soc = self.qp.resolve(J @ d - c_t)
                    if soc.ok:
                        z_s = np.clip(z + soc.d, nlp.lower, nlp.upper)
                        f_s, _, theta_s = self._trial(z_s)
                        kind_s = self._acceptable(1.0, f, theta, gd, f_s, theta_s)
                        if kind_s:
                            if kind_s == "h-type":
                                self._add_to_filter(f, theta)
                            return z_s, soc, 1.0, kind_s + " soc", f_s, theta_s
            if kind:
                if kind == "h-type":
                    self._add_to_filter(f, theta)
                return z_t, step, alpha, kind, f_t, theta_t
            alpha *= opts.backtrack
        return None

    # -- restoration -------------------------------------------------------------------
    # hooks of the restoration phase; the interior point adds a barrier term
    def _restoration_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds ``(lower, upper)`` the restoration phase keeps: the NLP's."""
        return self.nlp.lower, self.nlp.upper

    def _enter_restoration(self, c: np.ndarray) -> None:
        """Called once as the restoration phase starts, with the violation ``c``."""

    def _restoration_barrier(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``(gradient, diagonal Hessian)`` at ``z`` of a barrier term the restoration adds to
        ψ; none here (the QP's box holds the bounds)."""
        return None

    def _restoration_barrier_value(self, z: np.ndarray) -> float:
        """The value of that barrier term at ``z`` (inf outside its domain); 0 here."""
        return 0.0

    def _restoration_step_length(self, d: np.ndarray) -> float:
        """The share of a restoration step ``d`` that is tried: all of it here."""
        return 1.0

    def _relax_restoration(self) -> bool:
        """Weaken the restoration's barrier when its subproblem is solved; ``False`` when
        there is nothing to weaken (the stall is then evidence about ψ itself)."""
        return False

    def _stationarity_of_violation(self, c: np.ndarray, J, box) -> float:
        """Relative projected gradient of ψ = ½‖c‖² on ``box`` (0 at a stationary point)."""
        r = J.T @ c
        lo, hi = box
        with np.errstate(invalid="ignore"):
            at_lo = np.isfinite(lo) & (self.z - lo <= ACTIVE_BOUND_RTOL * (1 + np.abs(lo)))
            at_hi = np.isfinite(hi) & (hi - self.z <= ACTIVE_BOUND_RTOL * (1 + np.abs(hi)))
        r = np.where((at_lo & (r > 0)) | (at_hi & (r < 0)), 0.0, r)
        scale = float(np.max(np.abs(J.data), initial=1.0)) * float(np.max(np.abs(c)))
        return float(np.max(np.abs(r), initial=0.0)) / max(scale, 1e-300)

    def _restoration(self, c, Je, f, kkt, reason: str):
        """Feasibility restoration (module docstring). Returns ``None`` once back in the
        SQP (``self.z`` updated), else ``(status, message)``."""
        nlp, opts, qp, clock = self.nlp, self.opts, self.qp, self.clock
        theta_start = float(np.abs(c).sum())
        self._add_to_filter(f, theta_start)
        self.previous = None  # no BFGS update across restoration steps
        with clock.phase("hessian"):
            J = qp.assemble(self.z, Je, None)

        def initial_zeta(c):
            return float(np.clip(ZETA_FACTOR * np.linalg.norm(c), ZETA_MIN, ZETA_MAX))

        zeta = initial_zeta(c)
        psis: list[float] = []
        self._enter_restoration(c)
        while len(self.history) < opts.max_iterations:
            box = self._restoration_box()
            barrier = self._restoration_barrier(self.z)
            psi = 0.5 * float(c @ c)
            merit = psi + self._restoration_barrier_value(self.z)
            psis.append(psi)
            if (
                len(psis) > RESTORATION_WINDOW
                and psi >= (1 - RESTORATION_SLOW_DECREASE) * (psis[-1 - RESTORATION_WINDOW])
            ):
                if self._relax_restoration():
                    psis.clear()
                    continue
                chi = self._stationarity_of_violation(c, J, box)
                primal = float(np.max(np.abs(c)))
                if chi <= RESTORATION_SLOW_STATIONARITY and primal > opts.feasibility_tolerance:
                    return SQPStatus.INFEASIBLE, (
                        f"the restoration phase stalls at |c|_inf = {primal:.2e} (ψ fell by "
                        f"< {RESTORATION_SLOW_DECREASE:.0%} in {RESTORATION_WINDOW} iterations) "
                        f"near a stationary point of the violation (relative projected "
                        f"gradient {chi:.1e}): the constraints are likely infeasible"
                    )
            accepted = None
            while zeta <= ZETA_MAX:  # Levenberg–Marquardt: raise ζ until the step is accepted
                with clock.phase("qp"):
                    step = qp.solve_restoration(c, self.z, zeta, box, barrier)
                if not step.ok:  # a stiffer proximal term conditions the QP better
                    zeta *= LM_REJECT_INCREASE
                    if zeta > ZETA_MAX:
                        return SQPStatus.QP_FAILURE, (
                            "the restoration QP could not be solved (entered after a failed "
                            f"{reason})"
                        )
                    continue
                # Levenberg–Marquardt ratio test on the merit ψ (+ the barrier term, if any)
                d = self._restoration_step_length(step.d) * step.d
                r_lin = c + J @ d
                pred = psi - 0.5 * float(r_lin @ r_lin)
                if barrier is not None:  # the barrier's quadratic model
                    pred -= float(barrier[0] @ d) + 0.5 * float(d @ (barrier[1] * d))
                if pred <= RESTORATION_STALL * psi:
                    break
                z_t = np.clip(self.z + d, *box)
                f_t, c_t, theta_t = self._trial(z_t)
                merit_t = 0.5 * float(c_t @ c_t) + self._restoration_barrier_value(z_t)
                ratio = (merit - merit_t) / pred if np.isfinite(merit_t) else -1.0
                if ratio >= opts.armijo:
                    accepted = (z_t, f_t, c_t, theta_t)
                    if ratio > LM_GOOD_RATIO:
                        zeta = max(ZETA_MIN, zeta * LM_DECREASE)
                    elif ratio < LM_POOR_RATIO:
                        zeta *= LM_INCREASE
                    break
                zeta *= LM_REJECT_INCREASE
            alpha = 1.0
            if accepted is None:
                if self._relax_restoration():  # a new barrier problem: ζ starts afresh
                    psis.clear()
                    zeta = initial_zeta(c)
                    continue
                chi = self._stationarity_of_violation(c, J, box)
                primal = float(np.max(np.abs(c)))
                if chi <= INFEASIBILITY_STATIONARITY and primal > opts.feasibility_tolerance:
                    return SQPStatus.INFEASIBLE, (
                        "the restoration phase converged to a stationary point of the "
                        f"constraint violation (|c|_inf = {primal:.2e}, relative projected "
                        f"gradient {chi:.1e}): the constraints are locally infeasible"
                    )
                return SQPStatus.LINE_SEARCH_FAILURE, (
                    f"the restoration phase made no progress (|c|_inf = {primal:.2e}, "
                    f"relative projected gradient {chi:.1e}, entered after a failed {reason})"
                )
            z_t, f_t, c_t, theta_t = accepted
            self._record(f, c, kkt, z_t, alpha, "restoration", f_t, theta_t, step.iterations, "", 0)
            self.z = z_t
            self._mark_active(z_t)
            f, c = f_t, c_t
            with clock.phase("derivatives"):
                _, Je = nlp.element_jacobians(self.z)
            with clock.phase("hessian"):
                J = qp.assemble(self.z, Je, None)
            back = theta_t <= RESTORATION_REDUCTION * theta_start and not any(
                theta_t >= th and f_t >= ph for th, ph in self.filter
            )
            if back or float(np.max(np.abs(c_t))) <= opts.feasibility_tolerance:
                return None
        return SQPStatus.MAX_ITERATIONS, f"no convergence in {len(self.history)} iterations"
