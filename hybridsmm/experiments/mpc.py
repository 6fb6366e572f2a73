r"""Closed-loop MPC on the true plant while planning on a (learned) model.

For a bundled system's swing-up task, :func:`run_mpc` runs the
:class:`~hybridsmm.control.MPCController` (real-time iterations on the planning model)
against the *true* system from perturbed starts and scores each episode:

* **plant**: the true Pinocchio model of the variant, integrated by :data:`PLANT_SUBSTEPS`
  classic RK4 steps per control period with the input held (zero-order hold) and clipped
  to the task's limit;
* **starts**: the task's start plus seeded Gaussian noise of :data:`START_NOISE` (rad or m,
  rad/s or m/s), the perturbation of the solver suite (``benchmarks/bench_trajopt_suite.py``);
* **success** (swing up and hold): the wrapped distance
  :math:`\|x \ominus x_g\|_2` stays below :data:`GOAL_RADIUS` over the last
  :data:`HOLD_TIME` seconds of an episode of :data:`EPISODE_TIME` seconds;
* **timing**: wall and CPU time of every control step (the controller's work from the
  measured state to the applied input; the start-up solve reported apart).

The MPC settings are :data:`MPC_HORIZON` (the paper's swing-up horizon), real-time
iterations with Gauss–Newton QPs, the task's :math:`Q, R` and the terminal weight
:data:`MPC_TERMINAL_WEIGHT` :math:`\cdot I` plus the goal LQR's cost-to-go.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from .. import protocol
from ..angles import state_difference
from ..control.mpc import MPCController, MPCOptions
from ..exceptions import InvalidValueError, UnknownNameError
from ..integrators import RK4
from ..systems import load as load_system
from .artifacts import load_trained_model

__all__ = [
    "run_mpc",
    "plot_mpc_episode",
    "MPC_HORIZON",
    "MPC_TERMINAL_WEIGHT",
    "PLANT_SUBSTEPS",
    "START_NOISE",
    "EPISODE_TIME",
    "HOLD_TIME",
    "GOAL_RADIUS",
]

_log = logging.getLogger(__name__)

#: RK4 steps of the plant per control period (0.005 s steps at dt = 0.05 s)
PLANT_SUBSTEPS = 10
#: standard deviation of the start perturbation, in rad or m and rad/s or m/s
START_NOISE = 0.1
#: episode length in seconds (the 2.5 s swing-up, settling, and the 2 s hold at the end)
EPISODE_TIME = 8.0
#: length of the hold window at the end of the episode, in seconds
HOLD_TIME = 2.0
#: radius of the goal region in the wrapped state distance (units mixed, unweighted)
GOAL_RADIUS = 0.1
#: the MPC's prediction horizon in seconds (the paper's swing-up horizon)
MPC_HORIZON = 2.5
#: terminal weight :math:`q_F` of the MPC, added to the goal LQR's cost-to-go. The plans of
#: the paper's tasks end *at* the goal (a terminal equality); a receding horizon needs a
#: soft terminal term that stays feasible from any measured state. The tasks' own
#: :math:`q_F = 10^3` is too weak for that against :math:`r = 10` (cart-poles): the
#: double cart-pole's start-up plan then ends 0.84 m from the goal cart position and the
#: closed loop fails on 3 of 3 perturbed starts; with :math:`10^5` the plan ends within
#: 0.08 of the goal
MPC_TERMINAL_WEIGHT = 1e5


def _plant(system):
    """``step(x (nx,), u (nu,)) -> x_next`` of the true system (numpy; analytic path)."""
    model = system.true_model
    dt = protocol.DT
    h = dt / PLANT_SUBSTEPS
    if getattr(model, "has_analytic_jacobians", False):

        def f(x, u):
            return model.analytic_state_derivative(x[None], u[None])[0]

        def step(x, u):
            for _ in range(PLANT_SUBSTEPS):
                k1 = f(x, u)
                k2 = f(x + 0.5 * h * k1, u)
                k3 = f(x + 0.5 * h * k2, u)
                k4 = f(x + h * k3, u)
                x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            return x

        return step
    integ = RK4(model, dt, substeps=PLANT_SUBSTEPS)

    def step_torch(x, u):
        with torch.no_grad():
            return integ.step(torch.as_tensor(x)[None], torch.as_tensor(u)[None])[0].numpy()

    return step_torch


def _design_model(system, model: str, checkpoint):
    if model == "true":
        if checkpoint is not None:
            raise InvalidValueError("model 'true' takes no checkpoint")
        return system.true_model
    if checkpoint is None:
        raise InvalidValueError(f"model {model!r} needs a checkpoint (trained weights)")
    return load_trained_model(kind=model, system=system, path=checkpoint)


def run_mpc(
    system: str = "cartpole",
    model: str = "true",
    checkpoint: str | os.PathLike | None = None,
    *,
    starts: int = 10,
    seed: int = 0,
    options: MPCOptions | None = None,
    keep_trajectories: bool = False,
    progress: bool | None = None,
    episode_time: float = EPISODE_TIME,
    hold_time: float = HOLD_TIME,
) -> dict[str, Any]:
    """MPC swing-up and hold on the true plant from perturbed starts (module docstring).

    Args:
        system: a bundled system with a swing-up task.
        model: ``"true"`` or a trained kind (``"smmc"``, ``"bbnn"``, ...).
        checkpoint: the trained model's weights (not for ``"true"``).
        starts: number of perturbed starts.
        seed: seed of the perturbations.
        options: :class:`~hybridsmm.control.MPCOptions` (default: :data:`MPC_HORIZON`,
            real-time iterations, the task's terminal weight).
        keep_trajectories: include states, inputs and step times of every episode.
        progress: tqdm bar over the starts (``None``: on a terminal only).
        episode_time: episode length [s] (:data:`EPISODE_TIME`).
        hold_time: the window at its end that must stay in the goal region [s].

    Returns:
        JSON-serialisable dict: ``config``, ``episodes`` (per start: success, final and
        last-window distances, time of entering the goal region, step-time summary, start-up
        solve), ``summary`` (success count, median and max step times, late / failed /
        fallback steps).
    """
    tasks = protocol.SWINGUP_TASKS
    if system not in tasks:
        raise UnknownNameError(f"unknown swing-up task {system!r}; valid: {sorted(tasks)}")
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise InvalidValueError(f"starts must be a positive integer, got {starts!r}")
    task = tasks[system]
    sys_ = load_system(system)
    net = _design_model(sys_, model, checkpoint)
    opts = options or MPCOptions(
        horizon=MPC_HORIZON, dt=protocol.DT, terminal_cost=MPC_TERMINAL_WEIGHT
    )
    plant = _plant(sys_)
    nx = 2 * task.nq
    if not 0 < hold_time <= episode_time:
        raise InvalidValueError(
            f"need 0 < hold_time <= episode_time, got {hold_time} and {episode_time}"
        )
    steps = int(round(episode_time / opts.dt))
    hold = int(round(hold_time / opts.dt))
    goal = torch.as_tensor(task.goal, dtype=torch.float64)
    lim = float(task.u_limit)
    rng = np.random.default_rng(seed)
    noise = rng.normal(scale=START_NOISE, size=(starts, nx))
    episodes = []
    show = _tty() if progress is None else bool(progress)
    for i in tqdm(range(starts), disable=not show, desc=f"mpc {system}/{model}"):
        mpc = MPCController(
            net,
            task.goal,
            task.Q,
            task.R,
            u_limit=task.u_limit,
            angle_mask=task.angles,
            options=opts,
        )
        x = np.asarray(task.start, dtype=float) + noise[i]
        xs, us = [x], []
        t0 = time.perf_counter()
        for k in range(steps):
            u = mpc(torch.as_tensor(x), k).numpy().reshape(-1)
            u = np.clip(u, -lim, lim)
            x = plant(x, u)
            if not np.all(np.isfinite(x)):
                _log.warning("plant diverged at step %d of start %d", k, i)
                break
            xs.append(x)
            us.append(u)
        X = np.array(xs)
        d = state_difference(torch.as_tensor(X), goal, task.angles).norm(dim=-1).numpy()
        inside = d <= GOAL_RADIUS
        success = bool(len(d) == steps + 1 and inside[-hold:].all())
        entered = np.flatnonzero(inside)
        ep = {
            "start": X[0].tolist(),
            "success": success,
            "final_distance": float(d[-1]),
            "max_distance_last_window": float(d[-hold:].max()),
            "first_in_goal_s": float(entered[0] * opts.dt) if entered.size else None,
            "steps": timing_summary_json(mpc.timing_summary()),
            "episode_wall_s": time.perf_counter() - t0,
        }
        if keep_trajectories:
            ep["x"] = X.tolist()
            ep["u"] = np.array(us).tolist()
            ep["step_s"] = [r.solve_s for r in mpc.records]
            ep["step_cpu_s"] = [r.cpu_s for r in mpc.records]
        episodes.append(ep)
    step_wall = [e["steps"]["median_s"] for e in episodes]
    summary = {
        "success": int(sum(e["success"] for e in episodes)),
        "starts": starts,
        "median_step_s": float(np.median(step_wall)),
        "median_step_cpu_s": float(np.median([e["steps"]["median_cpu_s"] for e in episodes])),
        "max_step_s": float(max(e["steps"]["max_s"] for e in episodes)),
        "max_step_cpu_s": float(max(e["steps"]["max_cpu_s"] for e in episodes)),
        "late_steps": int(sum(e["steps"]["late"] for e in episodes)),
        "failed_steps": int(sum(e["steps"]["failed"] for e in episodes)),
        "fallback_steps": int(sum(e["steps"]["fallback"] for e in episodes)),
        "startup_converged": int(sum(bool(e["steps"]["startup_success"]) for e in episodes)),
    }
    config = {
        "system": system,
        "model": model,
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "starts": starts,
        "seed": seed,
        "horizon_s": opts.horizon,
        "dt": opts.dt,
        "mode": opts.mode.value,
        "hessian": opts.hessian,
        "method": opts.method,
        "plant_substeps": PLANT_SUBSTEPS,
        "episode_s": episode_time,
        "hold_s": hold_time,
        "goal_radius": GOAL_RADIUS,
        "start_noise": START_NOISE,
        "threads": torch.get_num_threads(),
    }
    return {"experiment": "mpc", "config": config, "summary": summary, "episodes": episodes}


def timing_summary_json(s: dict) -> dict:
    """A controller's timing summary with plain floats (JSON)."""
    return {k: (float(v) if isinstance(v, np.floating) else v) for k, v in s.items()}


def _tty() -> bool:
    return sys.stderr.isatty()


def plot_mpc_episode(result: dict, path: str | os.PathLike, episode: int = 0) -> Path:
    """States, inputs and solve time per step of one kept episode of :func:`run_mpc`.

    Raises:
        InvalidValueError: the result kept no trajectories.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = result["episodes"][episode]
    if "x" not in ep:
        raise InvalidValueError("run_mpc(..., keep_trajectories=True) keeps what this plots")
    cfg = result["config"]
    sys_ = load_system(cfg["system"])
    X, U = np.array(ep["x"]), np.array(ep["u"])
    t = np.arange(len(X)) * cfg["dt"]
    nq = X.shape[1] // 2
    names = list(sys_.robot.joint_names)
    units = ["rad" if a else "m" for a in protocol.SWINGUP_TASKS[cfg["system"]].angles]
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i in range(nq):
        ax[0].plot(t, X[:, i], label=f"{names[i]} [{units[i]}]")
    ax[0].set_ylabel("position")
    ax[0].legend(loc="best", fontsize=8)
    ax[0].set_title(
        f"MPC on the true {cfg['system']}, planning on {cfg['model']} "
        f"({'success' if ep['success'] else 'failure'})"
    )
    for j in range(U.shape[1]):
        ax[1].step(t[:-1], U[:, j], where="post", label=f"u{j} [N or N·m]")
    ax[1].set_ylabel("input")
    ax[1].legend(loc="best", fontsize=8)
    ts = 1e3 * np.array(ep["step_cpu_s"][1:])
    ax[2].plot(t[1 : len(ts) + 1], ts, ".", label="CPU time per step [ms]")
    ax[2].axhline(1e3 * cfg["dt"], color="k", ls="--", lw=0.8, label="control period")
    ax[2].set_ylabel("solve time [ms]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
