"""Swing-up suite: our SQP vs CasADi + IPOPT on identical NLPs, over systems, guesses, bounds, N.

The matrix (issue 13): the four bundled systems (``cartpole``, ``furuta``, ``acrobot``,
``double_cartpole``; their *true* Pinocchio models from :mod:`hybridsmm.systems`) x two
transcriptions (Hermite–Simpson, RK4 shooting) x the cases

* ``line``: the paper's swing-up (N = 51, T = 2.5 s, |u| <= 200) from the straight-line guess;
* ``zero``: the same from the all-zero guess;
* ``perturb0`` .. ``perturb9``: start states perturbed by seeded Gaussian noise (0.1 rad or m,
  0.1 rad/s or m/s), straight-line guess;
* ``ulim50`` .. ``ulim1``: a ladder of input bounds down to (typically) infeasibility;
* ``N101``, ``N201``: finer grids over the same horizon.

Each problem is solved by ``hybridsmm.trajopt.solve_nlp`` and by CasADi + IPOPT (exact
Hessian, MUMPS) on a *symbolic copy* of the same NLP: the dynamics are rebuilt from the
Pinocchio model's kinematic tree (joint placements, axes, inertias) by Lagrange's equations
in CasADi, the transcription, cost, bounds and variable layout are the library's. Before a
system is used its symbolic dynamics are checked against the library's model, and before each
problem is solved its objective and constraints against the library's NLP, at random points
(relative error <= 1e-9), or the suite stops.

Per case it prints status, objective, iterations and wall time of both solvers and a plan
check: each segment of each plan is re-integrated with the plan's input (piecewise linear
for Hermite–Simpson, zero-order hold for RK4) by 20 RK4 substeps of the true model
(``TrajectoryTranscription.integration_errors``), and the largest state error at the segment
ends is reported; a converged plan whose error exceeds ``SPURIOUS_ERROR`` (or
``SPURIOUS_RATIO`` times IPOPT's) is flagged ``SPURIOUS``. The last line reads

``converged ours A/N, ipopt B/N, same optimum C, median time ratio R (per iteration P)``

(C: both converged to objectives within ``SAME_OPTIMUM_RTOL``; R, P: medians of ours/IPOPT
over the cases both solved).

Both solvers get the same iteration budget (``--max-iterations``, default 1000). With
``--records run.jsonl`` each case's record is appended as it finishes and a restarted run
skips the cases already there (the full matrix takes about an hour on two cores).

Run: ``python benchmarks/bench_trajopt_suite.py [--records run.jsonl] [--systems cartpole]
[--cases line,ulim] [--quick] [--json out.json]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from hybridsmm import protocol, systems
from hybridsmm.trajopt import SQPOptions, TrajectoryProblem, make_transcription, solve_nlp

SYSTEMS = ("cartpole", "furuta", "acrobot", "double_cartpole")
METHODS = ("hermite_simpson", "rk4_shooting")
U_LADDER = (50.0, 20.0, 10.0, 5.0, 2.0, 1.0)
NUM_PERTURBED = 10
PERTURB_SCALE = 0.1
#: relative tolerance of the symbolic copy against the library (dynamics and NLP)
COPY_RTOL = 1e-9
#: two converged objectives within this relative distance are the same optimum
SAME_OPTIMUM_RTOL = 1e-5
#: a converged plan is physically spurious if its one-segment re-integration error exceeds
#: this (the transcriptions' own discretisation error at dt = 0.05 s is ~1e-3 .. 3e-2 here)
SPURIOUS_ERROR = 0.5
#: ... or this multiple of the error of IPOPT's converged plan of the same problem
SPURIOUS_RATIO = 10.0
#: iteration budget of both solvers: the library's swing-up budget, the same for both (IPOPT
#: needs up to ~500 iterations on some of these problems, and so do we)
MAX_ITERATIONS = protocol.SWINGUP_MAX_ITERATIONS
IPOPT_OPTIONS = {
    "ipopt.print_level": 0,
    "print_time": False,
    "ipopt.tol": 1e-8,
    "ipopt.constr_viol_tol": 1e-8,
    "ipopt.linear_solver": "mumps",
    "ipopt.hessian_approximation": "exact",
}


# -- symbolic copy of a Pinocchio kinematic tree ----------------------------------------------
def _axis_rotation(ca, axis: int, angle):
    c, s = ca.cos(angle), ca.sin(angle)
    R = ca.SX.eye(3)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def casadi_dynamics(system):
    """CasADi ``f(x, u) -> xdot`` of a :class:`hybridsmm.systems.System` (frictionless).

    Forward kinematics of the Pinocchio tree (revolute/prismatic joints about x, y or z,
    bounded or unbounded, one coordinate each), kinetic energy
    :math:`T = \\sum_i \\tfrac12 m_i |\\dot p_i|^2 + \\tfrac12 \\omega_i^\\top I_i \\omega_i`,
    potential :math:`V = -\\sum_i m_i g^\\top p_i`, and Lagrange's equations
    :math:`M \\ddot q = B u + \\partial_q T - \\dot M \\dot q - \\partial_q V`.
    """
    import casadi as ca

    pm = system.pin_model
    if system.has_friction:
        raise SystemExit(f"{system.name}: the symbolic copy models frictionless systems only")
    nq, nu = system.nq, system.nu
    q, v, u = ca.SX.sym("q", nq), ca.SX.sym("v", nq), ca.SX.sym("u", nu)
    frames = {0: (ca.SX.eye(3), ca.SX.zeros(3))}
    T, V = 0, 0
    g = np.asarray(pm.gravity.linear)
    for i in range(1, pm.njoints):
        kind = pm.joints[i].shortname()
        axis = "XYZ".index(kind[-1])
        idx = system.robot.joint_index(pm.names[i])
        Rp, pp = frames[pm.parents[i]]
        M = pm.jointPlacements[i]
        R0, p0 = Rp @ ca.DM(M.rotation), pp + Rp @ ca.DM(M.translation)
        if kind.startswith("JointModelP"):
            e = np.zeros(3)
            e[axis] = 1.0
            R, p = R0, p0 + R0 @ ca.DM(e) * q[idx]
        elif kind.startswith(("JointModelR", "JointModelRUB")):
            R, p = R0 @ _axis_rotation(ca, axis, q[idx]), p0
        else:
            raise SystemExit(f"joint type {kind} not supported by the symbolic copy")
        frames[i] = (R, p)
        inertia = pm.inertias[i]
        pc = p + R @ ca.DM(inertia.lever)
        vc = ca.jtimes(pc, q, v)
        Rdot = ca.jtimes(R, q, v)
        W = R.T @ Rdot  # body angular velocity, skew form
        w = ca.vertcat(W[2, 1], W[0, 2], W[1, 0])
        T += 0.5 * inertia.mass * ca.dot(vc, vc) + 0.5 * ca.bilin(ca.DM(inertia.inertia), w, w)
        V += -inertia.mass * ca.dot(ca.DM(g), pc)
    Mq = ca.hessian(T, v)[0]
    dTdv = ca.gradient(T, v)
    rhs = ca.jtimes(dTdv, q, v)
    Bm = np.zeros((nq, nu))
    for k, j in enumerate(system.actuated_indices):
        Bm[j, k] = 1.0
    tau = ca.DM(Bm) @ u + ca.gradient(T, q) - ca.gradient(V, q) - rhs
    acc = ca.solve(Mq, tau)
    x = ca.vertcat(q, v)
    return ca.Function("f", [x, u], [ca.cse(ca.vertcat(v, acc))])


def check_dynamics(system, f, rng) -> float:
    """Max relative error of the symbolic dynamics against the library at random points."""
    nx, nu = system.nx, system.nu
    x = rng.normal(size=(16, nx)) * 2.0
    u = rng.normal(size=(16, nu)) * 10.0
    with torch.no_grad():
        ref = system.true_model.state_derivative(torch.tensor(x), torch.tensor(u)).numpy()
    got = np.asarray(f.map(16)(x.T, u.T)).T
    err = float(np.max(np.abs(got - ref) / (1.0 + np.abs(ref))))
    if err > COPY_RTOL:
        raise SystemExit(f"{system.name}: symbolic dynamics differ from the library by {err:.2e}")
    return err


def casadi_nlp(nlp, f):
    """The CasADi NLP ``(w, J, g)`` of a library transcription (same layout and ordering)."""
    import casadi as ca

    p = nlp.problem
    N, h = p.num_knots, nlp.h
    w = ca.SX.sym("w", nlp.num_variables)
    X = ca.horzcat(*[w[list(map(int, nlp.x_index[k]))] for k in range(N)])
    U = ca.horzcat(*[w[list(map(int, nlp.u_index[k]))] for k in range(nlp.num_inputs)])
    if nlp.name == "hermite_simpson":
        F = f.map(N)(X, U)
        Xm = 0.5 * (X[:, :-1] + X[:, 1:]) + h / 8 * (F[:, :-1] - F[:, 1:])
        Um = 0.5 * (U[:, :-1] + U[:, 1:])
        Fm = f.map(N - 1)(Xm, Um)
        defects = X[:, 1:] - X[:, :-1] - h / 6 * (F[:, :-1] + 4 * Fm + F[:, 1:])
    else:
        xs, us = ca.SX.sym("x", nlp.nx), ca.SX.sym("u", nlp.nu)
        k1 = f(xs, us)
        k2 = f(xs + 0.5 * h * k1, us)
        k3 = f(xs + 0.5 * h * k2, us)
        k4 = f(xs + h * k3, us)
        step = ca.Function("rk4", [xs, us], [xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        defects = X[:, 1:] - step.map(N - 1)(X[:, :-1], U)
    ends = [X[:, 0] - p.x0] + ([X[:, -1] - p.xg] if p.terminal_constraint else [])
    g = ca.vertcat(ca.vec(defects), *ends)
    E = X - ca.DM(p.xg)
    Q, R, QF = (ca.DM(a) for a in (p.Q, p.R, p.QF))
    J = h * ca.sum2(ca.sum1(E[:, :-1] * (Q @ E[:, :-1]))) + ca.bilin(QF, E[:, -1], E[:, -1])
    J += h * ca.sum2(ca.sum1(U * (R @ U)))
    return w, J, g


def check_nlp(nlp, fg, rng) -> float:
    """Max relative error of the CasADi objective/constraints against the library's NLP."""
    err = 0.0
    for _ in range(2):
        z = rng.normal(size=nlp.num_variables)
        fj, gj = (np.asarray(a).ravel() for a in fg(z))
        f_ref, c_ref = nlp.objective(z), nlp.constraints(z)
        err = max(err, abs(fj[0] - f_ref) / (1.0 + abs(f_ref)))
        err = max(err, float(np.max(np.abs(gj - c_ref) / (1.0 + np.abs(c_ref)))))
    if err > COPY_RTOL:
        raise SystemExit(f"{nlp.name}: the CasADi NLP differs from the library's by {err:.2e}")
    return err


# -- cases -------------------------------------------------------------------------------
def make_cases(selected: set[str] | None, quick: bool) -> list[dict]:
    cases = [dict(name="line"), dict(name="zero", guess="zero")]
    for i in range(2 if quick else NUM_PERTURBED):
        cases.append(dict(name=f"perturb{i}", seed=i))
    for lim in (10.0, 2.0) if quick else U_LADDER:
        cases.append(dict(name=f"ulim{lim:g}", u_limit=lim))
    for n in (101,) if quick else (101, 201):
        cases.append(dict(name=f"N{n}", num_knots=n))
    if selected:
        cases = [c for c in cases if any(c["name"].startswith(s) for s in selected)]
    return cases


def make_problem(system, case: dict) -> TrajectoryProblem:
    problem = TrajectoryProblem.swingup(
        system.true_model,
        system.name,
        num_knots=case.get("num_knots", 51),
        u_limit=case.get("u_limit", 200.0),
    )
    if "seed" in case:
        rng = np.random.default_rng(1000 + case["seed"])
        x0 = problem.x0 + PERTURB_SCALE * rng.normal(size=problem.nx)
        problem = dataclasses.replace(problem, x0=x0)
    return problem


def run_ours(nlp, z0, max_iterations: int = MAX_ITERATIONS) -> dict:
    t = time.perf_counter()
    res = solve_nlp(nlp, z0, SQPOptions(max_iterations=max_iterations))
    wall = time.perf_counter() - t
    tm = res.timings
    parts = {
        k: getattr(tm, k)
        for k in ("derivatives", "hessian", "qp", "line_search", "restoration", "other")
        if hasattr(tm, k)
    }
    return dict(
        status=res.status.value,
        converged=res.success,
        objective=float(res.objective),
        max_defect=float(res.max_defect()),
        kkt=float(res.kkt_residual),
        iterations=int(res.iterations),
        wall_s=wall,
        timings=dict(parts, total=tm.total),
        timings_exceed_total=bool(sum(parts.values()) > tm.total * (1 + 1e-9) + 1e-6),
        z=res.z,
    )


def run_ipopt(solver, nlp, z0) -> dict:
    t = time.perf_counter()
    sol = solver(x0=z0, lbx=nlp.lower, ubx=nlp.upper, lbg=0.0, ubg=0.0)
    wall = time.perf_counter() - t
    stats = solver.stats()
    z = np.asarray(sol["x"]).ravel()
    return dict(
        status=stats["return_status"],
        converged=stats["return_status"] == "Solve_Succeeded",
        objective=float(sol["f"]),
        max_defect=float(np.max(np.abs(nlp.constraints(z)))),
        iterations=int(stats["iter_count"]),
        wall_s=wall,
        z=z,
    )


def initial_guess(nlp, case: dict) -> np.ndarray:
    if case.get("guess") == "zero":
        return np.zeros(nlp.num_variables)
    return nlp.initial_guess()


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", default=",".join(SYSTEMS), help="comma-separated systems")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated transcriptions")
    ap.add_argument("--cases", default="", help="comma-separated case-name prefixes (e.g. ulim)")
    ap.add_argument("--quick", action="store_true", help="a reduced matrix (2 perturbed, ...)")
    ap.add_argument("--no-ipopt", action="store_true", help="run ours only")
    ap.add_argument("--json", type=Path, default=None, help="write all figures here")
    ap.add_argument(
        "--records",
        type=Path,
        default=None,
        help="append each case's record to this JSON-lines file as it finishes; cases already "
        "in it are not solved again (a resumable run)",
    )
    ap.add_argument(
        "--max-iterations",
        type=int,
        default=MAX_ITERATIONS,
        help="iteration budget of both solvers (default: %(default)s)",
    )
    ap.add_argument(
        "--reuse-ipopt",
        type=Path,
        default=None,
        help="take IPOPT's results from this earlier --json (same NLPs) instead of re-solving",
    )
    ap.add_argument(
        "--combine",
        nargs=2,
        type=Path,
        metavar=("OURS_JSON", "IPOPT_JSON"),
        help="no solving: summarise OURS_JSON's records with IPOPT's from IPOPT_JSON",
    )
    args = ap.parse_args(argv)
    if args.combine:
        out = combine(*args.combine)
        for r in out["records"]:
            if r["note"]:
                print(f"{r['system']:16s} {r['method']:16s} {r['case']:9s} {r['note']}")
        print(out["summary"]["line"])
        if args.json is not None:
            args.json.write_text(json.dumps(out, indent=1))
        return out["summary"]
    import casadi as ca

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    selected = {s for s in args.cases.split(",") if s}
    cases = make_cases(selected, args.quick)
    records = []
    done = {}
    if args.records is not None and args.records.exists():
        for line in args.records.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[r["system"], r["method"], r["case"]] = r
    ipopt_options = dict(IPOPT_OPTIONS, **{"ipopt.max_iter": args.max_iterations})
    cached = {}
    if args.reuse_ipopt is not None:
        for r in json.loads(args.reuse_ipopt.read_text())["records"]:
            if "ipopt" in r:
                cached[r["system"], r["method"], r["case"]] = r["ipopt"]
    head = (
        f"{'system':16s} {'method':16s} {'case':9s} | {'ours':>20s} {'f':>12s} {'it':>4s} "
        f"{'time':>7s} {'err':>8s} | {'ipopt':>16s} {'f':>12s} {'it':>4s} {'time':>7s} "
        f"{'err':>8s} | note"
    )
    print(head, flush=True)
    for name in args.systems.split(","):
        system = systems.load(name)
        f = casadi_dynamics(system)
        check_dynamics(system, f, rng)
        for method in args.methods.split(","):
            for case in cases:
                if (name, method, case["name"]) in done:
                    records.append(done[name, method, case["name"]])
                    continue
                problem = make_problem(system, case)
                nlp = make_transcription(problem, method)
                z0 = initial_guess(nlp, case)
                rec = dict(system=name, method=method, case=case["name"])
                if (name, method, case["name"]) in cached:
                    rec["ipopt"] = dict(cached[name, method, case["name"]], reused=True)
                elif not args.no_ipopt:
                    w, J, g = casadi_nlp(nlp, f)
                    rec["copy_error"] = check_nlp(nlp, ca.Function("fg", [w], [J, g]), rng)
                    solver = ca.nlpsol("s", "ipopt", {"x": w, "f": J, "g": g}, ipopt_options)
                    rec["ipopt"] = run_ipopt(solver, nlp, z0)
                rec["ours"] = run_ours(nlp, z0, args.max_iterations)
                for who in ("ours", "ipopt"):
                    r = rec.get(who)
                    if r is not None and "z" in r:
                        x, u = nlp.unpack(r.pop("z"))
                        r["plan_error"] = float(np.max(nlp.integration_errors(x, u)))
                annotate(rec)
                records.append(rec)
                if args.records is not None:
                    with args.records.open("a") as fh:
                        fh.write(json.dumps(rec) + "\n")
                o, p = rec["ours"], rec.get("ipopt")
                ip = (
                    f"{p['status'][:16]:>16s} {p['objective']:12.5g} {p['iterations']:4d} "
                    f"{p['wall_s']:7.3f} {p['plan_error']:8.1e}"
                    if p
                    else " " * 52
                )
                print(
                    f"{name:16s} {method:16s} {case['name']:9s} | {o['status'][:20]:>20s} "
                    f"{o['objective']:12.5g} {o['iterations']:4d} {o['wall_s']:7.3f} "
                    f"{o['plan_error']:8.1e} | {ip} | {rec['note']}",
                    flush=True,
                )
    summary = summarise(records)
    print(summary["line"])
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        out = dict(
            summary=summary,
            records=records,
            argv=sys.argv[1:],
            torch_threads=torch.get_num_threads(),
            omp_num_threads=os.environ.get("OMP_NUM_THREADS"),
        )
        args.json.write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json}")
    return summary


def annotate(rec: dict) -> None:
    """Set ``rec["note"]`` (spurious plans, different optima, wrong INFEASIBLE, timings)."""
    note = []
    o, p = rec["ours"], rec.get("ipopt")
    ref_err = p["plan_error"] if p and p["converged"] else np.inf
    if o["converged"] and (
        o["plan_error"] > SPURIOUS_ERROR or o["plan_error"] > SPURIOUS_RATIO * max(ref_err, 1e-3)
    ):
        note.append("SPURIOUS")
    if p and p["converged"] and p["plan_error"] > SPURIOUS_ERROR:
        note.append("ipopt-SPURIOUS")
    rec.pop("same_optimum", None)
    if p and o["converged"] and p["converged"]:
        tol = SAME_OPTIMUM_RTOL * (1.0 + abs(p["objective"]))
        rec["same_optimum"] = bool(abs(o["objective"] - p["objective"]) <= tol)
        if not rec["same_optimum"]:
            note.append(f"df={o['objective'] - p['objective']:+.3g}")
    if p and p["converged"] and o["status"] == "infeasible":
        note.append("INFEASIBLE-BUT-IPOPT-SOLVED")
    if o["timings_exceed_total"]:
        note.append("timings>total")
    rec["note"] = " ".join(note)


def combine(ours_json: Path, ipopt_json: Path) -> dict:
    """Summary of the records of ``ours_json`` with IPOPT's results from ``ipopt_json``."""
    cached = {
        (r["system"], r["method"], r["case"]): r["ipopt"]
        for r in json.loads(ipopt_json.read_text())["records"]
        if "ipopt" in r
    }
    records = json.loads(ours_json.read_text())["records"]
    for rec in records:
        key = (rec["system"], rec["method"], rec["case"])
        if key in cached:
            rec["ipopt"] = dict(cached[key], reused=True)
        annotate(rec)
    return dict(summary=summarise(records), records=records)


def summarise(records: list[dict]) -> dict:
    n = len(records)
    ours = sum(r["ours"]["converged"] for r in records)
    has_ipopt = [r for r in records if "ipopt" in r]
    ipopt = sum(r["ipopt"]["converged"] for r in has_ipopt)
    same = sum(bool(r.get("same_optimum")) for r in records)
    both = [r for r in has_ipopt if r["ours"]["converged"] and r["ipopt"]["converged"]]
    ratio = [r["ours"]["wall_s"] / r["ipopt"]["wall_s"] for r in both]
    per_it = [
        (r["ours"]["wall_s"] / max(r["ours"]["iterations"], 1))
        / (r["ipopt"]["wall_s"] / max(r["ipopt"]["iterations"], 1))
        for r in both
    ]
    missed = [
        f"{r['system']}/{r['method']}/{r['case']}"
        for r in has_ipopt
        if r["ipopt"]["converged"] and not r["ours"]["converged"]
    ]
    infeasible_wrong = sum("INFEASIBLE-BUT" in r["note"] for r in records)
    spurious = sum("SPURIOUS" in r["note"].split() for r in records)
    med = float(np.median(ratio)) if ratio else float("nan")
    med_it = float(np.median(per_it)) if per_it else float("nan")
    line = (
        f"converged ours {ours}/{n}, ipopt {ipopt}/{len(has_ipopt)}, same optimum {same}, "
        f"median time ratio {med:.2f} (per iteration {med_it:.2f}); ours INFEASIBLE where "
        f"IPOPT solved: {infeasible_wrong}; spurious plans (ours): {spurious}"
    )
    return dict(
        line=line,
        ours=ours,
        ipopt=ipopt,
        total=n,
        same_optimum=same,
        median_time_ratio=med,
        median_per_iteration_ratio=med_it,
        ipopt_only=missed,
        infeasible_where_ipopt_solved=infeasible_wrong,
        spurious=spurious,
    )


if __name__ == "__main__":
    main()
