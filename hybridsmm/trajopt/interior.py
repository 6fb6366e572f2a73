r"""The SQP's interior-point treatment of the bounds (IPOPT's primal-dual barrier method).

Used by :func:`hybridsmm.trajopt.solve_nlp` when ``SQPOptions.bounds`` is
``"interior_point"`` (the default). The bounds :math:`\ell \le z \le u` leave the QP and enter
a logarithmic barrier (Wächter & Biegler, Math. Prog. 106 (2006) 25-57, "W&B" below):

.. math::

    \min_z\ \varphi_\mu(z) = \sigma_f f(z) - \mu \sum_i \ln(z_i - \ell_i)
        - \mu \sum_i \ln(u_i - z_i) \quad\text{s.t.}\quad c(z) = 0,

solved approximately for a decreasing sequence of barrier parameters :math:`\mu`. Each
iteration is one primal-dual Newton step: the equality-constrained QP

.. math::

    \min_d\ \tfrac12 d^\top (W + \Sigma + \delta I) d + \nabla\varphi_\mu^\top d
    \quad\text{s.t.}\quad J d = -c,

with :math:`\Sigma = \mathrm{diag}(v_L / (z - \ell) + v_U / (u - z))` (W&B eq. (13)): its KKT
system is solved by one sparse LU, with ProxQP (no inequality rows) as the fallback
(``SubproblemQP.solve_equality``). With the dynamics' Jacobian of full row rank this QP is
feasible at *every* iterate, which an active-set linearisation with bounds is not (the
double cart-pole's straight-line guess has an infeasible linearised swing-up under
:math:`|u| \le 200`): bounds can no more make a subproblem infeasible, they only shorten
the step through the fraction-to-the-boundary rule (W&B eq. (15)). The bound multipliers
follow from the step (eq. (12)), the same filter line search as the active-set SQP accepts
trial points on the pair :math:`(\theta, \varphi_\mu)`, the inertia correction keeps
:math:`W + \Sigma` positive definite on the null space of :math:`J`, and the restoration
phase of :mod:`hybridsmm.trajopt.sqp` takes over when no step length is acceptable.

The restoration is a barrier method too, as IPOPT's (W&B §3.3): its Levenberg–Marquardt
steps minimise :math:`\psi - \mu_R \sum_i \ln s_i`, :math:`\psi = \tfrac12\|c\|^2` (the
slacks :math:`s` to the relaxed bounds; the primal barrier Hessian :math:`\mu_R / s^2` in its QP; each step within
the fraction-to-the-boundary rule), with IPOPT's :math:`\mu_R = \max(\mu, \|c\|_\infty)` at
its start. (IPOPT weighs the violation as :math:`\rho \|c\|_1`, :math:`\rho = 1000`; against
our :math:`\tfrac12\|c\|^2` the barrier holds points further from their bounds while
:math:`\|c\|` is large.) When the restoration stalls, :math:`\mu_R` decreases by the rule of
eq. (7) down to :math:`\mu_{\min}`; only there is a stall evidence of infeasibility: the
projected gradient of :math:`\psi` vanishes, or the barrier problem's stationarity
:math:`J^\top c - \mu_R/s_L + \mu_R/s_U \approx 0` holds with complementarity
:math:`\mu_R`. Back from restoration the multipliers restart by IPOPT's rules
(``_reset_multipliers``). Without the barrier and those rules a restored point sat on a
bound, at the relaxation's slack (2e-6 for :math:`|u| \le 200`), with :math:`v = \mu/s`
freezing it: the double cart-pole's RK4 swing-up from a perturbed start
(``bench_trajopt_suite.py``, ``perturb0``) ended INFEASIBLE after 789 iterations where IPOPT
converges; now it converges, to the optimum IPOPT reaches with the same multiplier
initialisation.

The objective is scaled by :math:`\sigma_f = \min(1, g_{\max} / \|\nabla f(z_0)\|_\infty)`
(IPOPT's gradient-based scaling, ``nlp_scaling_max_gradient`` = 100), so that :math:`\mu`
and the tolerances mean the same on a cost of 1e5 as on one of 1; results (objective,
multipliers) are reported unscaled. Convergence is IPOPT's: the scaled optimality error
:math:`E_0 \le` ``tolerance`` (W&B eq. (5): stationarity divided by :math:`s_d`,
complementarity by :math:`s_c`) and :math:`\|c\|_\infty \le` ``feasibility_tolerance``.
The bounds are relaxed by ``BOUND_RELAX_FACTOR`` relative (IPOPT's ``bound_relax_factor``)
so that points on a bound stay strictly interior: the returned point may exceed a bound by
that much (IPOPT's default too; projecting it back would reopen the defects).
"""

from __future__ import annotations

import time

import numpy as np

from ._curvature import psd_projection
from ._qp import QPStep
from .nlp import HessianApproximation, SQPResult, SQPStatus
from .sqp import SQPBase

__all__: list[str] = []

_EPS = np.finfo(float).eps

# -- IPOPT's constants (W&B 2006 §3.2, §3.6 and the IPOPT options of the same name) -------
#: μ_0 (``mu_init``)
MU_INIT = 0.1
#: κ_μ, θ_μ of the monotone (Fiacco–McCormick) update μ ← min(κ_μ μ, μ^θ_μ), eq. (7)
MU_LINEAR_DECREASE = 0.2
MU_SUPERLINEAR_POWER = 1.5
#: κ_ε: the barrier problem counts as solved when E_μ ≤ κ_ε μ (``barrier_tol_factor``)
BARRIER_TOL_FACTOR = 10.0
#: τ_min of the fraction-to-the-boundary rule τ = max(τ_min, 1 - μ), eq. (8)
TAU_MIN = 0.99
#: κ_Σ: the bound multipliers stay within [μ / (κ_Σ s), κ_Σ μ / s], eq. (16)
KAPPA_SIGMA = 1e10
#: κ_1 = κ_2 of the initial push into the interior (``bound_push``, ``bound_frac``), §3.6
BOUND_PUSH = 1e-2
#: relative relaxation of the bounds (``bound_relax_factor``)
BOUND_RELAX_FACTOR = 1e-8
#: s_max of the scaled optimality error, eq. (5)
S_MAX = 100.0
#: g_max of the gradient-based objective scaling (``nlp_scaling_max_gradient``)
SCALING_MAX_GRADIENT = 100.0
#: a step with max_i |d_i| / (1 + |z_i|) below this multiple of the machine epsilon is
#: "tiny" and taken in full without a line search (W&B §3.9)
TINY_STEP_FACTOR = 10.0
#: bound multipliers above this after restoration all restart at 1
#: (``bound_mult_reset_threshold``)
BOUND_MULT_RESET_THRESHOLD = 1000.0
#: consecutive multiplier-only iterations (a failed line search at a feasible point)
#: without a decrease of the optimality error before the run stops
MULTIPLIER_STALL_LIMIT = 2


class InteriorPointSQP(SQPBase):
    """State of one interior-point run (module docstring)."""

    def __init__(self, nlp, z, opts) -> None:
        super().__init__(nlp, z, opts)
        lo, hi = nlp.lower, nlp.upper
        self.z_given = z.copy()
        self.has_lo, self.has_hi = np.isfinite(lo), np.isfinite(hi)
        self.lo = np.where(self.has_lo, lo - BOUND_RELAX_FACTOR * np.maximum(1.0, np.abs(lo)), 0)
        self.hi = np.where(self.has_hi, hi + BOUND_RELAX_FACTOR * np.maximum(1.0, np.abs(hi)), 0)
        # push into the interior (§3.6): p = min(κ_1 max(1, |bound|), κ_2 (u - l))
        width = np.where(self.has_lo & self.has_hi, hi - lo, np.inf)
        p_lo = np.minimum(BOUND_PUSH * np.maximum(1.0, np.abs(lo)), BOUND_PUSH * width)
        p_hi = np.minimum(BOUND_PUSH * np.maximum(1.0, np.abs(hi)), BOUND_PUSH * width)
        z = z.copy()
        with np.errstate(invalid="ignore"):  # inf - inf where a bound is absent
            z = np.where(self.has_lo, np.maximum(z, lo + p_lo), z)
            z = np.where(self.has_hi, np.minimum(z, hi - p_hi), z)
        fixed = self.has_lo & self.has_hi & (width <= 0)
        z[fixed] = lo[fixed]
        self.z = z
        self.mu = MU_INIT
        # bound multipliers on the central path, v s = μ_0 (IPOPT's bound_mult_init_method
        # "mu-based"); the "constant" 1 gives Σ = 1/s, which on a cost as small as the
        # acrobot's (Q = R = 1e-3) damps the input steps and costs ~10x the iterations
        sL, sU = self._slacks(z)
        self.vL = np.where(self.has_lo, MU_INIT / sL, 0.0)
        self.vU = np.where(self.has_hi, MU_INIT / sU, 0.0)
        self.mu_min = opts.tolerance / (BARRIER_TOL_FACTOR + 1.0)  # IPOPT's mu_min rule
        g0 = nlp.gradient(z)
        gmax = float(np.max(np.abs(g0), initial=0.0))
        self.f_scale = min(1.0, SCALING_MAX_GRADIENT / gmax) if gmax > 0 else 1.0
        self.qp.cost_scale = self.f_scale
        self.stalls = 0
        self.last_kkt = np.inf

    def warm_start(self, y: np.ndarray, w: np.ndarray) -> None:
        """Start from multipliers of the unscaled NLP (a previous result's): the primal point
        is kept as given (no push into the interior: it is inside the relaxed bounds) and the
        barrier starts at μ_min, as a solve from a converged point should end at once
        (IPOPT's warm-start options do the same with a small push and μ)."""
        s = self.f_scale
        self.z = self.z_given
        self.mu = self.mu_min
        self.y = s * y
        sL, sU = self._slacks(self.z)  # inactive bounds: on the central path, v s = μ
        self.vL = np.where(self.has_lo, np.maximum(s * -w, self.mu / sL), 0.0)
        self.vU = np.where(self.has_hi, np.maximum(s * w, self.mu / sU), 0.0)

    # -- barrier quantities -------------------------------------------------------------
    def _slacks(self, z):
        sL = np.where(self.has_lo, z - self.lo, 1.0)
        sU = np.where(self.has_hi, self.hi - z, 1.0)
        return sL, sU

    def _log_barrier(self, z, mu: float) -> float:
        """-μ Σ ln s over the bounds (inf outside the relaxed bounds)."""
        sL, sU = self._slacks(z)
        if np.any(sL <= 0.0) or np.any(sU <= 0.0):
            return np.inf
        return -mu * float(np.log(sL[self.has_lo]).sum() + np.log(sU[self.has_hi]).sum())

    def _phi(self, z, f) -> float:
        """Scaled barrier objective φ_μ (inf outside the relaxed bounds)."""
        barrier = self._log_barrier(z, self.mu)
        return np.inf if barrier == np.inf else self.f_scale * f + barrier

    def _trial(self, z_t):  # the filter's second coordinate is φ_μ
        c_t = self.nlp.constraints(z_t)
        theta_t = float(np.abs(c_t).sum())
        return (
            self._phi(z_t, self.nlp.objective(z_t)),
            c_t,
            (theta_t if np.isfinite(theta_t) else np.inf),
        )

    def _errors(self, g, J, c, mu: float) -> tuple[float, float, float]:
        """Scaled stationarity, complementarity (of the μ-perturbed conditions) and
        ‖c‖∞ at the current iterate (W&B eq. (5))."""
        n, m = self.nlp.num_variables, self.nlp.num_constraints
        sL, sU = self._slacks(self.z)
        vsum = float(np.abs(self.vL).sum() + np.abs(self.vU).sum())
        s_d = max(S_MAX, (float(np.abs(self.y).sum()) + vsum) / max(1, m + 2 * n)) / S_MAX
        s_c = max(S_MAX, vsum / max(1, 2 * n)) / S_MAX
        r = self.f_scale * g + J.T @ self.y - self.vL + self.vU
        stat = float(np.max(np.abs(r), initial=0.0)) / s_d
        compL = np.where(self.has_lo, self.vL * sL - mu, 0.0)
        compU = np.where(self.has_hi, self.vU * sU - mu, 0.0)
        comp = max(np.max(np.abs(compL), initial=0.0), np.max(np.abs(compU), initial=0.0)) / s_c
        return stat, float(comp), float(np.max(np.abs(c), initial=0.0))

    def _fraction_to_boundary(self, x, dx, mask, tau) -> float:
        """Largest α ∈ (0, 1] with x + α dx ≥ (1 - τ) x on ``mask`` (x > 0), eq. (15)."""
        neg = mask & (dx < 0.0)
        if not np.any(neg):
            return 1.0
        return float(min(1.0, np.min(-tau * x[neg] / dx[neg])))

    def _primal_alpha(self, z, d, tau) -> float:
        sL, sU = self._slacks(z)
        return min(
            self._fraction_to_boundary(sL, d, self.has_lo, tau),
            self._fraction_to_boundary(sU, -d, self.has_hi, tau),
        )

    # -- main loop ---------------------------------------------------------------------
    def run(self) -> SQPResult:
        nlp, opts, clock, qp = self.nlp, self.opts, self.clock, self.qp
        t_start = time.perf_counter()
        status, message, kkt = SQPStatus.MAX_ITERATIONS, "", np.inf
        mu_min = self.mu_min
        with clock.phase("other"):
            ce, Je, g, c, f = self._start()
            while True:
                sL, sU = self._slacks(self.z)
                # the barrier Hessian Σ = v/s (eq. (13)) does not depend on μ: set before assembly
                qp.extra_diagonal = np.where(self.has_lo, self.vL / sL, 0.0) + np.where(
                    self.has_hi, self.vU / sU, 0.0
                )
                with clock.phase("hessian"):
                    blocks = self._curvature(Je)
                    J = qp.assemble(self.z, Je, blocks)
                stat, comp, primal = self._errors(g, J, c, 0.0)
                kkt = max(stat, comp)
                if kkt <= opts.tolerance and primal <= opts.feasibility_tolerance:
                    status, message = SQPStatus.CONVERGED, "KKT conditions satisfied"
                    break
                if len(self.history) >= opts.max_iterations:
                    message = f"no convergence in {len(self.history)} iterations"
                    break
                # barrier update (W&B §3.1, Algorithm A step A.3): possibly several at once
                while self.mu > mu_min and max(self._errors(g, J, c, self.mu)) <= (
                    BARRIER_TOL_FACTOR * self.mu
                ):
                    self._decrease_mu(mu_min)
                gphi = (
                    self.f_scale * g
                    - np.where(self.has_lo, self.mu / sL, 0.0)
                    + np.where(self.has_hi, self.mu / sU, 0.0)
                )
                with clock.phase("hessian"):
                    how, shift = self._convexify(Je, blocks)
                step, how = self._newton_step(gphi, c, Je, blocks, how)
                phi = self._phi(self.z, f)
                found = None
                if step.ok:
                    with clock.phase("line_search"):
                        found = self._barrier_search(phi, c, gphi, J, step)
                if found is None and step.ok and primal <= opts.feasibility_tolerance:
                    # a feasible point where no step length is acceptable: the primal step is
                    # round-off; restoration has nothing to restore. Move the multipliers only.
                    self.stalls = self.stalls + 1 if kkt >= self.last_kkt else 0
                    if self.stalls >= MULTIPLIER_STALL_LIMIT:
                        status, message = (
                            SQPStatus.LINE_SEARCH_FAILURE,
                            (
                                f"at a feasible point (|c|_inf = {primal:.1e}) no step is "
                                f"acceptable and the optimality error stalls at {kkt:.2e} "
                                f"(tolerance {opts.tolerance:.0e}): round-off limits the solve"
                            ),
                        )
                        break
                    self.last_kkt = kkt
                    self._record(f, c, kkt, self.z, 0.0, "multipliers", phi, 0.0, 0, how, shift)
                    self._bound_multiplier_step(self.z, step.d, sL, sU)
                    self.y = step.y.copy()
                    self._decrease_mu(mu_min)
                elif found is None:
                    reason = "qp" if not step.ok else "line search"
                    qp.extra_diagonal = np.zeros(nlp.num_variables)
                    with clock.phase("restoration"):
                        outcome = self._restoration(c, Je, phi, kkt, reason)
                    if outcome is not None:
                        status, message = outcome
                        break
                    self._reset_multipliers(sL, sU)
                else:
                    z_new, used, alpha, kind, phi_t, theta_t = found
                    self._record(
                        f, c, kkt, z_new, alpha, kind, phi_t, theta_t, used.iterations, how, shift
                    )
                    self._bound_multiplier_step(z_new, used.d, sL, sU)
                    self.previous = (self.z, Je)
                    self.z = z_new
                    self.y += alpha * (used.y - self.y)
                with clock.phase("derivatives"):
                    ce, Je, g, c, f = self._evaluate(self.z)
        s = self.f_scale
        return self._result(
            status, message, f, kkt, c, self.y / s, (self.vU - self.vL) / s, t_start
        )

    def _decrease_mu(self, mu_min: float) -> None:
        """μ ← max(μ_min, min(κ_μ μ, μ^θ_μ)) (W&B eq. (7)); a new barrier problem gets a
        new filter."""
        self.mu = max(mu_min, min(MU_LINEAR_DECREASE * self.mu, self.mu**MU_SUPERLINEAR_POWER))
        self._reset_filter(self.theta0)

    # -- restoration with a barrier (module docstring): the hooks of SQPBase._restoration
    def _enter_restoration(self, c: np.ndarray) -> None:
        cmax = float(np.max(np.abs(c), initial=0.0))
        self.mu_restoration = max(self.mu, cmax)  # IPOPT's μ_R

    def _restoration_box(self) -> tuple[np.ndarray, np.ndarray]:
        return np.where(self.has_lo, self.lo, -np.inf), np.where(self.has_hi, self.hi, np.inf)

    def _restoration_barrier(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mu = self.mu_restoration
        sL, sU = self._slacks(z)  # z is an accepted (interior) point
        grad = np.where(self.has_lo, -mu / sL, 0.0) + np.where(self.has_hi, mu / sU, 0.0)
        diag = np.where(self.has_lo, mu / sL**2, 0.0) + np.where(self.has_hi, mu / sU**2, 0.0)
        return grad, diag

    def _restoration_barrier_value(self, z: np.ndarray) -> float:
        return self._log_barrier(z, self.mu_restoration)

    def _restoration_step_length(self, d: np.ndarray) -> float:
        return self._primal_alpha(self.z, d, max(TAU_MIN, 1.0 - self.mu_restoration))

    def _stationarity_of_violation(self, c: np.ndarray, J, box) -> float:
        """The smaller of the projected gradient of ψ on the bounds (the active set's test,
        for variables within ``ACTIVE_BOUND_RTOL`` of a bound) and the relative stationarity
        of the restoration's barrier problem, ‖Jᵀc + ∇B‖∞ / (max|J| ‖c‖∞). With μ_R at its
        floor μ_min the barrier's multipliers μ_R/s make the latter the first-order
        condition of ψ on the bounds (complementarity μ_R); it is needed because the
        barrier keeps a point about μ_R/‖Jᵀc‖ off its bounds, more than the active-bound
        test accepts."""
        r = J.T @ c + self._restoration_barrier(self.z)[0]
        scale = float(np.max(np.abs(J.data), initial=1.0)) * float(np.max(np.abs(c)))
        barrier = float(np.max(np.abs(r), initial=0.0)) / max(scale, 1e-300)
        return min(super()._stationarity_of_violation(c, J, box), barrier)

    def _relax_restoration(self) -> bool:
        if self.mu_restoration <= self.mu_min:
            return False
        self.mu_restoration = max(
            self.mu_min,
            min(
                MU_LINEAR_DECREASE * self.mu_restoration, self.mu_restoration**MU_SUPERLINEAR_POWER
            ),
        )
        return True

    def _mark_active(self, z: np.ndarray) -> None:  # no active set: the barrier holds bounds
        self.active = np.zeros(0, dtype=np.int64)

    def _reset_multipliers(self, sL: np.ndarray, sU: np.ndarray) -> None:
        """After restoration, which moved z without multipliers (IPOPT's rules, its
        ``IpRestoMinC_1Nrm``): the bound multipliers take one primal-dual step (eq. (12)) as
        if the whole restoration had been one Newton step from the slacks ``sL``, ``sU`` it
        started at, with their fraction-to-the-boundary rule; if one of them then exceeds
        ``BOUND_MULT_RESET_THRESHOLD`` all restart at 1. The equality multipliers restart at
        zero (IPOPT's default ``constr_mult_reset_threshold`` = 0 keeps no least-squares
        estimate), so the Lagrangian's Hessian restarts from the cost's: the steps after
        restoration need no inertia correction for the stale curvature of the old
        multipliers (double cart-pole: shifts of 1e3-6e6 before). The reset to 1 matters
        where the restoration left a variable next to its bound: the central-path value
        v = μ/s there (5e4 at the relaxation's slack 2e-6 of |u| ≤ 200) gives Σ = v/s ~ 1e10
        and freezes it (double cart-pole, RK4, perturbed start: four restorations, then
        INFEASIBLE after 789 iterations where IPOPT converges)."""
        nL, nU = self._slacks(self.z)
        self.vL, self.vU = self._dual_step(sL, sU, nL - sL, nU - sU)
        if max(np.max(self.vL, initial=0.0), np.max(self.vU, initial=0.0)) > (
            BOUND_MULT_RESET_THRESHOLD
        ):
            self.vL = np.where(self.has_lo, 1.0, 0.0)
            self.vU = np.where(self.has_hi, 1.0, 0.0)
        self.y = np.zeros_like(self.y)
        self.previous = None

    def _dual_step(self, sL, sU, dsL, dsU) -> tuple[np.ndarray, np.ndarray]:
        """Bound multipliers after the primal-dual step (W&B eq. (12)) for the slack changes
        ``dsL``, ``dsU`` from ``sL``, ``sU``, with their own fraction-to-the-boundary step."""
        tau = max(TAU_MIN, 1.0 - self.mu)
        dvL = np.where(self.has_lo, self.mu / sL - self.vL - self.vL / sL * dsL, 0.0)
        dvU = np.where(self.has_hi, self.mu / sU - self.vU - self.vU / sU * dsU, 0.0)
        a = min(
            self._fraction_to_boundary(self.vL, dvL, self.has_lo, tau),
            self._fraction_to_boundary(self.vU, dvU, self.has_hi, tau),
        )
        return self.vL + a * dvL, self.vU + a * dvU

    def _bound_multiplier_step(self, z_new, d, sL, sU) -> None:
        """Bound multipliers along the primal-dual step of ``d`` (:meth:`_dual_step`), then
        the κ_Σ safeguard (eq. (16))."""
        vL, vU = self._dual_step(sL, sU, d, -d)
        nL, nU = self._slacks(z_new)
        mu = self.mu
        self.vL = np.where(
            self.has_lo, np.clip(vL, mu / (KAPPA_SIGMA * nL), KAPPA_SIGMA * mu / nL), 0.0
        )
        self.vU = np.where(
            self.has_hi, np.clip(vU, mu / (KAPPA_SIGMA * nU), KAPPA_SIGMA * mu / nU), 0.0
        )

    def _newton_step(self, gphi, c, Je, blocks, how) -> tuple[QPStep, str]:
        """The equality-constrained QP (convex on the null space of J after the inertia
        correction, so with the full budget); re-solved on PSD-projected blocks if it fails."""
        opts, qp = self.opts, self.qp
        exact = opts.hessian is HessianApproximation.EXACT and blocks is not None
        with self.clock.phase("qp"):
            step = qp.solve_equality(gphi, c)
        if not step.ok and exact and how != "projection":
            with self.clock.phase("hessian"):
                qp.assemble(self.z, Je, psd_projection(blocks))
            how = "projection"
            with self.clock.phase("qp"):
                step = qp.solve_equality(gphi, c)
        return step, how

    def _barrier_search(self, phi, c, gphi, J, step: QPStep):
        """Filter line search on (θ, φ_μ) from the fraction-to-the-boundary step length,
        with one second-order correction at the first trial (W&B §2.3, §3.4)."""
        opts, z, d = self.opts, self.z, step.d
        tau = max(TAU_MIN, 1.0 - self.mu)
        theta = float(np.abs(c).sum())
        gd = float(gphi @ d)
        alpha_min = max(self._alpha_min(theta, gd), opts.min_step)
        alpha_max = self._primal_alpha(z, d, tau)
        if np.max(np.abs(d) / (1.0 + np.abs(z))) < TINY_STEP_FACTOR * _EPS:
            phi_t, _, theta_t = self._trial(z + alpha_max * d)
            if np.isfinite(phi_t):
                return z + alpha_max * d, step, alpha_max, "tiny", phi_t, theta_t
        alpha = alpha_max
        while alpha >= alpha_min:
            z_t = z + alpha * d
            phi_t, c_t, theta_t = self._trial(z_t)
            kind = self._acceptable(alpha, phi, theta, gd, phi_t, theta_t)
            if not kind and alpha == alpha_max and opts.second_order_correction:
                if theta_t >= theta and np.all(np.isfinite(c_t)):
                    with self.clock.phase("qp"):
                        soc = self.qp.resolve(alpha * (J @ d) - c_t)
                    if soc.ok:
                        a_s = self._primal_alpha(z, soc.d, tau)
                        z_s = z + a_s * soc.d
                        phi_s, _, theta_s = self._trial(z_s)
                        kind_s = self._acceptable(alpha, phi, theta, gd, phi_s, theta_s)
                        if kind_s:
                            if kind_s == "h-type":
                                self._add_to_filter(phi, theta)
                            return z_s, soc, a_s, kind_s + " soc", phi_s, theta_s
            if kind:
                if kind == "h-type":
                    self._add_to_filter(phi, theta)
                return z_t, step, alpha, kind, phi_t, theta_t
            alpha *= opts.backtrack
        return None
