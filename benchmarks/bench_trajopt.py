"""Cartpole swing-up by Hermite–Simpson collocation: our SQP vs CasADi+IPOPT vs SciPy.

The same transcription (paper cartpole, N = 51 knots, T = 2.5 s, compressed Hermite–Simpson
with piecewise-linear input, Q = 1e-2 I, R = 10, Q_F = 1e3 I, terminal equality,
|u| <= 200 N, straight-line initial guess) is solved side by side in one run by

(a) ``hybridsmm.trajopt.solve_trajectory`` (sparse SQP on ProxQP, torch derivatives),
(b) CasADi + IPOPT with the exact Hessian on a symbolic copy of the closed-form dynamics,
(c) SciPy (SLSQP or trust-constr) with our objective/constraint derivatives.

It prints objective, max defect, iterations and wall time per solver, the ratios
ours/IPOPT and ours/SciPy, and where our time goes. ``--json PATH`` writes the figures.

``--model closed_form`` (default) uses the closed-form torch cartpole of
:mod:`hybridsmm.trajopt._reference_models`; ``--model library`` loads the package's true
cartpole lazily (``hybridsmm.systems.load("cartpole")``); ``--model module:factory`` calls any
zero-argument factory returning a model. IPOPT always runs on the closed form, which the
library's URDF cartpole must reproduce (docs/protocol.rst, the systems).

Run: ``python benchmarks/bench_trajopt.py --json results/bench_trajopt.json``
"""

from __future__ import annotations

import argparse
import importlib
import json
import time
from pathlib import Path

import numpy as np
import torch

from hybridsmm.trajopt import (
    SQPOptions,
    TrajectoryProblem,
    make_transcription,
    solve_nlp,
)
from hybridsmm.trajopt._reference_models import CartpoleClosedForm


def load_model(spec: str) -> torch.nn.Module:
    """The dynamics model named by ``--model`` (see the module docstring)."""
    if spec == "closed_form":
        return CartpoleClosedForm()
    if spec == "library":
        try:
            systems = importlib.import_module("hybridsmm.systems")
        except ImportError as exc:
            raise SystemExit(f"--model library needs hybridsmm.systems ({exc})") from exc
        system = systems.load("cartpole")
        for attr in ("model", "true_model", "dynamics"):
            model = getattr(system, attr, None)
            if model is not None:
                return (
                    model() if callable(model) and not isinstance(model, torch.nn.Module) else model
                )
        raise SystemExit("hybridsmm.systems.load('cartpole') has no model/true_model attribute")
    module, _, factory = spec.partition(":")
    return getattr(importlib.import_module(module), factory)()


def make_problem(model: torch.nn.Module) -> TrajectoryProblem:
    return TrajectoryProblem.swingup(model, "cartpole", horizon=2.5, num_knots=51, u_limit=200.0)


def run_ours(
    problem: TrajectoryProblem, hessian: str, repeats: int, z0: np.ndarray | None = None
) -> dict:
    nlp = make_transcription(problem, "hermite_simpson")
    z0 = nlp.initial_guess() if z0 is None else z0
    best = None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        res = solve_nlp(nlp, z0, SQPOptions(hessian=hessian, max_iterations=300))
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if best is None or wall < best[0]:
            best = (wall, cpu, res)
    wall, cpu, res = best
    tm = res.timings
    return dict(
        solver=f"ours (SQP/ProxQP, hessian={hessian})",
        status=res.status.value,
        objective=res.objective,
        max_defect=res.max_defect(),
        kkt=res.kkt_residual,
        iterations=res.iterations,
        wall_s=wall,
        cpu_s=cpu,
        breakdown_s=dict(
            derivatives=tm.derivatives,
            hessian=tm.hessian,
            qp=tm.qp,
            line_search=tm.line_search,
            restoration=tm.restoration,
            other=tm.other,
        ),
        qp_iterations=int(sum(r.qp_iterations for r in res.history)),
        z=res.z,
    )


def _casadi_cartpole(x, u):
    import casadi as ca

    th, xd, thd = x[1], x[2], x[3]
    c, s = ca.cos(th), ca.sin(th)
    r1 = u[0] + 5.0 * s * thd * thd
    r2 = 49.05 * s
    det = 11.0 * 3.5 - 25.0 * c * c
    return ca.vertcat(xd, thd, (3.5 * r1 - 5.0 * c * r2) / det, (-5.0 * c * r1 + 11.0 * r2) / det)


def run_ipopt(problem: TrajectoryProblem, z0: np.ndarray, repeats: int) -> dict:
    """The same NLP (same variables, ordering, cost and constraints) in CasADi + IPOPT."""
    import casadi as ca

    N, nx, nu, h = problem.num_knots, problem.nx, problem.nu, problem.dt
    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    f = ca.Function("f", [xs, us], [_casadi_cartpole(xs, us)])
    w = ca.SX.sym("w", N * (nx + nu))
    W = ca.reshape(w, nx + nu, N)
    X, U = W[:nx, :], W[nx:, :]
    F = f.map(N)(X, U)
    Xm = 0.5 * (X[:, :-1] + X[:, 1:]) + h / 8 * (F[:, :-1] - F[:, 1:])
    Um = 0.5 * (U[:, :-1] + U[:, 1:])
    Fm = f.map(N - 1)(Xm, Um)
    defects = X[:, 1:] - X[:, :-1] - h / 6 * (F[:, :-1] + 4 * Fm + F[:, 1:])
    g = ca.vertcat(ca.vec(defects), X[:, 0] - problem.x0, X[:, -1] - problem.xg)
    E = X - ca.DM(problem.xg)
    Q, R, QF = (ca.DM(a) for a in (problem.Q, problem.R, problem.QF))
    J = sum(ca.bilin(Q, E[:, k], E[:, k]) * h for k in range(N - 1)) + ca.bilin(
        QF, E[:, -1], E[:, -1]
    )
    J += sum(ca.bilin(R, U[:, k], U[:, k]) * h for k in range(N))
    lbw = np.tile(np.r_[problem.x_lower, problem.u_lower], N)
    ubw = np.tile(np.r_[problem.x_upper, problem.u_upper], N)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-8}
    opts["ipopt.constr_viol_tol"] = 1e-8
    t = time.perf_counter()
    solver = ca.nlpsol("hs", "ipopt", {"x": w, "f": J, "g": g}, opts)
    build = time.perf_counter() - t
    best = None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        sol = solver(x0=z0, lbx=lbw, ubx=ubw, lbg=0, ubg=0)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if best is None or wall < best[0]:
            best = (wall, cpu, sol, solver.stats())
    wall, cpu, sol, stats = best
    return dict(
        solver="CasADi + IPOPT (exact Hessian, MUMPS)",
        status=stats["return_status"],
        objective=float(sol["f"]),
        max_defect=float(np.max(np.abs(np.asarray(sol["g"])))),
        iterations=int(stats["iter_count"]),
        wall_s=wall,
        cpu_s=cpu,
        build_s=build,
        z=np.asarray(sol["x"]).ravel(),
    )


def run_scipy(problem: TrajectoryProblem, method: str, max_iter: int) -> dict:
    from scipy.optimize import Bounds, NonlinearConstraint, minimize

    nlp = make_transcription(problem, "hermite_simpson")
    z0 = nlp.initial_guess()
    lin = nlp.linear_matrix.toarray()

    def jac(z):
        _, Je = nlp.element_jacobians(z)
        B, mr, nb = Je.shape
        Jd = np.zeros((B * mr, nlp.num_variables))
        rows = np.arange(B * mr).reshape(B, mr)
        Jd[rows[:, :, None], nlp.element_cols[:, None, :]] = Je
        return np.vstack([Jd, lin])

    bounds = Bounds(nlp.lower, nlp.upper)
    t, c0 = time.perf_counter(), time.process_time()
    if method == "slsqp":
        cons = [{"type": "eq", "fun": nlp.constraints, "jac": jac}]
        res = minimize(
            nlp.objective,
            z0,
            jac=nlp.gradient,
            bounds=bounds,
            constraints=cons,
            method="SLSQP",
            options=dict(maxiter=max_iter, ftol=1e-12),
        )
    else:
        cons = NonlinearConstraint(nlp.constraints, 0.0, 0.0, jac=jac)
        res = minimize(
            nlp.objective,
            z0,
            jac=nlp.gradient,
            hess=lambda z: nlp.cost_hessian(z).toarray(),
            bounds=bounds,
            constraints=[cons],
            method="trust-constr",
            options=dict(maxiter=max_iter, gtol=1e-8, xtol=1e-12),
        )
    wall, cpu = time.perf_counter() - t, time.process_time() - c0
    return dict(
        solver=f"SciPy {method} (our derivatives)",
        status=("converged" if res.success else "failed") + f": {res.message}",
        objective=float(res.fun),
        max_defect=float(np.max(np.abs(nlp.constraints(res.x)))),
        iterations=int(getattr(res, "nit", 0) or getattr(res, "niter", 0)),
        wall_s=wall,
        cpu_s=cpu,
        z=res.x,
    )


def _table(runs: dict) -> None:
    head = f"{'solver':44s} {'status':>20s} {'objective':>16s} {'max defect':>10s}"
    print(head + f" {'iters':>6s} {'wall [s]':>9s} {'cpu [s]':>8s}")
    for r in runs.values():
        print(
            f"{r['solver'][:44]:44s} {r['status'][:20]:>20s} {r['objective']:16.8f} "
            f"{r['max_defect']:10.2e} {r['iterations']:6d} {r['wall_s']:9.4f} {r['cpu_s']:8.4f}"
        )


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="closed_form", help="closed_form | library | module:factory")
    ap.add_argument("--hessian", default="exact", help="exact | bfgs | gauss_newton (ours)")
    ap.add_argument("--compare-hessians", action="store_true", help="also run bfgs, gauss_newton")
    ap.add_argument("--scipy", default="slsqp", choices=["slsqp", "trust-constr", "none"])
    ap.add_argument("--scipy-max-iter", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3, help="best-of repeats for ours and IPOPT")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    problem = make_problem(load_model(args.model))
    z0 = make_transcription(problem, "hermite_simpson").initial_guess()
    solve_nlp(make_transcription(problem, "hermite_simpson"), z0)  # warm-up: torch's vmap init
    runs = {"ours": run_ours(problem, args.hessian, args.repeats)}
    runs["ipopt"] = run_ipopt(make_problem(CartpoleClosedForm()), z0, args.repeats)
    if args.scipy != "none":
        runs["scipy"] = run_scipy(problem, args.scipy, args.scipy_max_iter)
    if args.compare_hessians:
        for h in ("bfgs", "gauss_newton"):
            if h != args.hessian:
                runs[f"ours_{h}"] = run_ours(problem, h, 1)
    _table(runs)
    ours = runs["ours"]
    ratios = {}
    for k, r in runs.items():
        if k.startswith("ours"):
            continue
        ratios[f"ours/{k}"] = ours["wall_s"] / r["wall_s"]
        ratios[f"ours/{k} (cpu)"] = ours["cpu_s"] / r["cpu_s"]
        print(
            f"{k}: time ratio ours/{k} = {ratios[f'ours/{k}']:.2f} wall, "
            f"{ratios[f'ours/{k} (cpu)']:.2f} cpu; objective difference "
            f"{ours['objective'] - r['objective']:+.3e}; max |z_ours - z_{k}| = "
            f"{np.max(np.abs(ours['z'] - r['z'])):.2e}"
        )
    # same optimum? each solver started from the other's solution
    cross = dict(
        ipopt_from_ours=run_ipopt(make_problem(CartpoleClosedForm()), ours["z"], 1),
        ours_from_ipopt=run_ours(problem, args.hessian, 1, z0=runs["ipopt"]["z"]),
    )
    for k, r in cross.items():
        ref = ours if k == "ipopt_from_ours" else runs["ipopt"]
        print(
            f"{k}: {r['status']}, {r['iterations']} iterations, objective {r['objective']:.8f}, "
            f"max |z - z_start| = {np.max(np.abs(r['z'] - ref['z'])):.2e}"
        )
    parts = ours["breakdown_s"]
    print(
        "our time: "
        + ", ".join(
            f"{k} {v * 1e3:.1f} ms ({100 * v / ours['wall_s']:.0f}%)" for k, v in parts.items()
        )
        + f"; {ours['qp_iterations']} ProxQP iterations in all"
    )
    out = dict(
        problem=dict(
            task="cartpole", num_knots=51, horizon=2.5, method="hermite_simpson", model=args.model
        ),
        runs={k: {kk: vv for kk, vv in r.items() if kk != "z"} for k, r in runs.items()},
        cross_check={k: {kk: vv for kk, vv in r.items() if kk != "z"} for k, r in cross.items()},
        ratios=ratios,
        torch_threads=torch.get_num_threads(),
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2))
        print(f"wrote {args.json}")
    return out


if __name__ == "__main__":
    main()
