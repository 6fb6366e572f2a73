r"""Transition samplers (the paper's, and the limits protocol for any robot), trajectory
rollouts and train/validation splits.

Every sampler checks that its integrator resolved each transition it returns
(:func:`resolution_errors`, :data:`hybridsmm.protocol.RESOLUTION_TOL`): the same step with
twice the sub-steps must agree to the tolerance. Unresolved transitions raise
:class:`~hybridsmm.exceptions.DataError` (``unresolved="error"``, the default) or are marked
with :data:`~hybridsmm.data.FLAG_UNRESOLVED` (``unresolved="flag"``); they are never
returned silently.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import torch

from .. import protocol
from ..angles import wrap_state
from ..exceptions import DataError, NonFiniteError
from ..protocol import DT, STATE_RANGE, U_CLIP, U_STD, paper_noise_std, paper_test_size
from ..systems import System
from ..systems import load as load_system
from .datasets import FLAG_UNRESOLVED, TrajectoryDataset, TransitionDataset, _check_dt

__all__ = [
    "sample_transitions",
    "paper_test_set",
    "sample_limits_transitions",
    "limits_test_set",
    "limits_substeps",
    "resolution_errors",
    "UNRESOLVED",
    "sample_trajectories",
    "train_val_split",
    "paper_noise_std",
    "paper_test_size",
    "DEFAULT_DT",
]

_log = logging.getLogger(__name__)

#: the paper's time step [s] (:data:`hybridsmm.protocol.DT`)
DEFAULT_DT = DT
# sub-stream ids: the seed entropy is (seed, stream, quantity)
_TRAIN, _TEST, _TRAJ, _SPLIT = 0, 1, 2, 3


def _rng(seed: int, stream: int, quantity: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream, quantity])


def _as_system(system: System | str, variant: str) -> System:
    return system if isinstance(system, System) else load_system(system, variant=variant)


#: what a sampler does with transitions its integrator did not resolve
UNRESOLVED = ("error", "flag")


def _true_step(system: System, x, u, dt: float, integrator: str, substeps: int = 1):
    """One step of the true system; a sample whose step overflows (a step too coarse for
    its dynamics: an RK4 stage reaches Inf) comes back as Inf, never as an exception
    (the model's own finiteness check raises for the whole batch, so those samples are
    stepped one by one)."""
    step = system.discrete(dt, integrator, substeps)
    with torch.no_grad():  # no derivatives: the Pinocchio bridge runs its plain kernels
        try:
            return step.step_unchecked(x, u)
        except NonFiniteError:
            out = torch.full_like(x, math.inf)
            for i in range(x.shape[0]):
                try:
                    out[i] = step.step_unchecked(x[i : i + 1], u[i : i + 1])[0]
                except NonFiniteError:
                    pass
            return out


def resolution_errors(
    system: System,
    x: torch.Tensor,
    u: torch.Tensor,
    dt: float,
    integrator: str = "rk4",
    substeps: int = 1,
    x_next: torch.Tensor | None = None,
) -> torch.Tensor:
    r"""Estimate of how well the true system's integrator resolves each transition, ``(N,)``,
    against the same step refined:

    .. math:: e_i = \frac{\|x'_{h}(x_i, u_i) - x'_{h/4}(x_i, u_i)\|_\infty}
                        {1 + \|x'_{h/4}(x_i, u_i) - x_i\|_\infty},

    :math:`x'_h` the step of ``dt`` in ``substeps`` sub-steps, :math:`x'_{h/4}` in
    :data:`~hybridsmm.protocol.RESOLUTION_REFINEMENT` (4) times as many (unwrapped states).
    The refined step is 256 times more accurate for RK4, so :math:`e_i` is the step's own
    relative error; a refinement of only 2 can be fooled where both steps are wrong alike. A transition is resolved when :math:`e_i \le`
    :data:`~hybridsmm.protocol.RESOLUTION_TOL`. Non-finite steps give :math:`e_i = \infty`.

    Args:
        system: the true system.
        x: ``(N, 2 nq)`` states.
        u: ``(N, nu)`` inputs.
        dt: time step [s].
        integrator: the true system's integrator.
        substeps: its sub-steps per step.
        x_next: the step already computed with ``substeps`` (saves one integration).
    """
    if x_next is None:
        x_next = _true_step(system, x, u, dt, integrator, substeps)
    fine = _true_step(system, x, u, dt, integrator, protocol.RESOLUTION_REFINEMENT * substeps)
    err = (x_next - fine).abs().amax(-1) / (1.0 + (fine - x).abs().amax(-1))
    return torch.where(torch.isfinite(err), err, torch.full_like(err, math.inf))


def _resolve(system, x, u, x_next, dt, integrator, substeps, unresolved, what):
    """Check a sample's resolution; returns the flags (or None) or raises DataError."""
    if unresolved not in UNRESOLVED:
        raise DataError(f"unresolved must be one of {list(UNRESOLVED)}, got {unresolved!r}")
    err = resolution_errors(system, x, u, dt, integrator, substeps, x_next)
    bad = err > protocol.RESOLUTION_TOL
    if not bool(bad.any()):
        return None, float(err.max())
    count, worst = int(bad.sum()), float(err.max())
    if unresolved == "error":
        raise DataError(
            f"{count} of {len(err)} transitions of {system.name} ({what}) are not resolved "
            f"by {integrator} with {substeps} sub-step(s) of {dt / substeps:g} s: "
            f"{protocol.RESOLUTION_REFINEMENT} times the sub-steps moves them by up to "
            f"{worst:.3g} x (1 + |x' - x|), above the "
            f"tolerance {protocol.RESOLUTION_TOL} (hybridsmm.protocol.RESOLUTION_TOL); the "
            "step is longer than the system's fastest time scale there. Remedies: more "
            "substeps (hybridsmm.data.limits_substeps chooses them from the system), a "
            "smaller dt or input range, the limits protocol "
            "(hybridsmm.data.sample_limits_transitions), or unresolved='flag' to keep them "
            "marked with FLAG_UNRESOLVED"
        )
    _log.warning(
        "%d of %d transitions of %s are not resolved by %s with %d sub-step(s) (worst %.3g); "
        "flagged FLAG_UNRESOLVED",
        count, len(err), system.name, integrator, substeps, worst,
    )  # fmt: skip
    return bad.to(torch.int64) * FLAG_UNRESOLVED, worst


def _noise(rng: np.random.Generator, shape, std: float) -> torch.Tensor:
    return torch.from_numpy(rng.normal(0.0, std, size=shape)) if std > 0 else torch.zeros(shape)


#: the name each sampler gives itself in a resolution error
_SAMPLER_NAMES = {"paper": "the paper's sampler", "limits": "the limits protocol"}


def _labelled_transitions(
    system, x, u, dt, integrator, substeps, unresolved, seed, stream, std, sampler, box
) -> TransitionDataset:
    """The samplers' common tail: one true step from the drawn ``(x, u)``, the resolution
    check, the noise (streams 2 and 3 of ``seed``), wrapped next states and the metadata
    (the sampler's own ranges ``box`` among the shared entries)."""
    x_next = _true_step(system, x, u, dt, integrator, substeps)
    flags, worst = _resolve(
        system, x, u, x_next, dt, integrator, substeps, unresolved, _SAMPLER_NAMES[sampler]
    )
    if std > 0:
        x = x + _noise(_rng(seed, stream, 2), tuple(x.shape), std)
        x_next = x_next + _noise(_rng(seed, stream, 3), tuple(x.shape), std)
    x_next = wrap_state(x_next, system.angle_mask)
    meta = {
        "sampler": sampler,
        "seed": int(seed),
        "stream": "test" if stream == _TEST else "train",
        "variant": system.variant,
        **box,
        "noise_std": std,
        "integrator": integrator,
        "substeps": int(substeps),
        "resolution_error": worst,
    }
    return TransitionDataset(x, u, x_next, dt, system.name, system.angle_mask, meta, flags)


def sample_transitions(
    system: System | str,
    n: int,
    seed: int = 0,
    *,
    dt: float = DEFAULT_DT,
    noise_std: float | None = None,
    state_range: float = STATE_RANGE,
    u_std: float = U_STD,
    u_clip: float = U_CLIP,
    variant: str = "paper",
    integrator: str = "rk4",
    substeps: int = 1,
    unresolved: str = "error",
    _stream: int = _TRAIN,
) -> TransitionDataset:
    r"""Draw ``n`` transitions with the paper's sampler: states uniform on
    :math:`[-r, r]^{2 n_q}` (:data:`~hybridsmm.protocol.STATE_RANGE`), inputs
    :math:`\mathrm{clip}(\mathcal N(0, \sigma_u^2), \pm u_{clip})`, one step of the true
    system (noise added after).

    Args:
        system: a :class:`~hybridsmm.systems.System` or a bundled name.
        n: number of transitions.
        seed: random seed (reproducible; sets of one seed are nested in ``n``).
        dt: time step [s].
        noise_std: σ of the noise added to ``x`` and ``x'``; default the paper's training
            noise (:func:`paper_noise_std`); ``0`` for noiseless data.
        state_range: states uniform on ``[-state_range, state_range]`` in every dimension.
        u_std: :math:`\sigma_u` of the inputs
            :math:`\mathrm{clip}(\mathcal N(0, \sigma_u^2), \pm u_{clip})`.
        u_clip: their clip :math:`u_{clip}`.
        variant: variant when ``system`` is a name.
        integrator: true-system integrator (``"rk4"`` in the paper).
        substeps: its sub-steps per step of ``dt`` (1 in the paper).
        unresolved: ``"error"`` (default) refuses transitions the integrator does not
            resolve (:func:`resolution_errors`); ``"flag"`` keeps them, marked with
            :data:`~hybridsmm.data.FLAG_UNRESOLVED`.

    Returns:
        a float64 :class:`TransitionDataset`.

    Raises:
        DataError: ``n < 1``, negative scales, or transitions the integrator does not
            resolve (with ``unresolved="error"``).
    """
    system = _as_system(system, variant)
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise DataError(f"number of transitions must be an integer, at least 1, got {n!r}")
    for label, val in (("noise_std", noise_std or 0.0), ("u_std", u_std), ("u_clip", u_clip)):
        if not val >= 0:
            raise DataError(f"{label} must be non-negative, got {val}")
    if not state_range > 0:
        raise DataError(f"state_range must be positive, got {state_range}")
    n = int(n)
    dt = _check_dt(dt)
    std = paper_noise_std(system.name) if noise_std is None else float(noise_std)
    nx, nu = system.nx, system.nu
    x = torch.from_numpy(_rng(seed, _stream, 0).uniform(-state_range, state_range, (n, nx)))
    u = torch.from_numpy(
        np.clip(_rng(seed, _stream, 1).normal(0.0, u_std, (n, nu)), -u_clip, u_clip)
    )
    box = {"state_range": float(state_range), "u_std": float(u_std), "u_clip": float(u_clip)}
    data = _labelled_transitions(
        system, x, u, dt, integrator, substeps, unresolved, seed, _stream, std, "paper", box
    )
    _log.debug("sampled %d transitions of %s (seed %d, noise %g)", n, system.name, seed, std)
    return data


def paper_test_set(
    system: System | str,
    n: int | None = None,
    seed: int = 0,
    *,
    dt: float = DEFAULT_DT,
    variant: str = "paper",
) -> TransitionDataset:
    """The paper's noiseless test set, drawn from a stream independent of every training set.

    Args:
        system: a :class:`~hybridsmm.systems.System` or a bundled name.
        n: size; default :func:`paper_test_size` (32768, double cart-pole 65536). Fewer
            samples give a faster, noisier estimate; sets are nested in ``n``.
        seed: test seed (the paper used one test set per system: keep the default).
        dt: time step [s].
        variant: variant when ``system`` is a name.
    """
    system = _as_system(system, variant)
    n = paper_test_size(system.name) if n is None else n
    return sample_transitions(system, n, seed, dt=dt, noise_std=0.0, _stream=_TEST)


def _limits_box(system: System, velocity_fraction: float, effort_fraction: float):
    """``(q_lo, q_hi, v_max, u_max)`` of the limits protocol, checked finite and positive."""
    lo, hi = system.robot.position_limits
    v = system.robot.velocity_limit * float(velocity_fraction)
    idx = list(system.actuated_indices)
    gear = np.abs(np.asarray(system.gear_ratios, dtype=float))
    u = system.robot.effort_limit[idx] * float(effort_fraction) / gear
    names = system.robot.joint_names
    for label, vals, joints, ok in (
        ("position limits", hi - lo, names, np.isfinite(lo) & np.isfinite(hi) & (hi > lo)),
        ("velocity limits", v, names, np.isfinite(v) & (v > 0)),
        ("effort limits", u, [names[i] for i in idx], np.isfinite(u) & (u > 0)),
    ):
        if not ok.all():
            bad = [j for j, good in zip(joints, ok, strict=True) if not good]
            raise DataError(
                f"the limits protocol needs finite, positive {label} in the URDF of "
                f"{system.name}; joints {bad} have none ({vals[~ok].tolist()}); add "
                "<limit lower upper velocity effort> to them, or use the paper's sampler "
                "(sample_transitions) with explicit ranges"
            )
    return lo, hi, v, u


def _limits_draw(system, n, seed, stream, velocity_fraction, effort_fraction):
    lo, hi, v, umax = _limits_box(system, velocity_fraction, effort_fraction)
    q = _rng(seed, stream, 0).uniform(lo, hi, (n, system.nq))
    qd = _rng(seed, stream, 4).uniform(-v, v, (n, system.nq))
    u = _rng(seed, stream, 1).uniform(-umax, umax, (n, system.nu))
    return torch.from_numpy(np.concatenate([q, qd], -1)), torch.from_numpy(u)


_SUBSTEPS: dict = {}


def limits_substeps(
    system: System,
    dt: float = DEFAULT_DT,
    *,
    integrator: str = "rk4",
    velocity_fraction: float = protocol.LIMITS_VELOCITY_FRACTION,
    effort_fraction: float = protocol.LIMITS_EFFORT_FRACTION,
) -> int:
    r"""Sub-steps of the true system's integrator per step of ``dt`` under the limits
    protocol, chosen from the system's own time scales.

    On the reference states :math:`(x_i, u_i)` (the limits protocol's test stream, seed 0,
    :data:`~hybridsmm.protocol.RESOLUTION_REFERENCE_SIZE` transitions):

    1. the fastest rate of the linearisation, :math:`\rho = \max_i \rho(\partial f /
       \partial x\,(x_i, u_i))` (spectral radius), gives the first candidate
       :math:`k = 2^{\lceil \log_2(\Delta t\,\rho / 2\sqrt 2)\rceil}` (at least 1): a
       shorter sub-step than RK4's stability radius
       (:data:`~hybridsmm.protocol.RK4_STABILITY_RADIUS`) on the fastest mode;
    2. ``k`` doubles until every reference transition is resolved to the protocol's target
       (:func:`resolution_errors` at most
       :data:`~hybridsmm.protocol.LIMITS_RESOLUTION_TOL`), which
       also covers the states a step reaches (faster than where it starts, under large
       inputs).

    The result depends on the system (its URDF, gear and armature), ``dt``, the integrator
    and the ranges, and is cached for the process: every training and test set of a robot
    shares it.

    Raises:
        DataError: the system lacks limits, or no ``k`` up to
            :data:`~hybridsmm.protocol.MAX_SUBSTEPS` resolves the step.
    """
    from ..linearization import batch_jacobians

    dt = _check_dt(dt)
    key = (
        system.name,
        str(system.urdf_path),
        system.variant,
        system.gear_ratios,
        tuple(system.armature.tolist()),
        dt,
        integrator,
        float(velocity_fraction),
        float(effort_fraction),
    )
    if key in _SUBSTEPS:
        return _SUBSTEPS[key]
    x, u = _limits_draw(
        system, protocol.RESOLUTION_REFERENCE_SIZE, 0, _TEST, velocity_fraction, effort_fraction
    )
    xr = x.clone().requires_grad_(True)
    jac = batch_jacobians(system.true_model.state_derivative(xr, u), [xr])[0].detach()
    rho = float(torch.linalg.eigvals(jac).abs().amax())
    k = 2 ** max(0, math.ceil(math.log2(max(dt * rho / protocol.RK4_STABILITY_RADIUS, 1.0))))
    while True:
        err = float(resolution_errors(system, x, u, dt, integrator, k).max())
        _log.info(
            "%s: dt*rho = %.3g, %d sub-step(s): resolution error %.3g",
            system.name,
            dt * rho,
            k,
            err,
        )
        if err <= protocol.LIMITS_RESOLUTION_TOL:
            break
        if 2 * k > protocol.MAX_SUBSTEPS:
            raise DataError(
                f"{integrator} does not resolve steps of {dt} s of {system.name} with up to "
                f"{protocol.MAX_SUBSTEPS} sub-steps (resolution error {err:.3g}); use a "
                "smaller dt or input range"
            )
        k *= 2
    _SUBSTEPS[key] = k
    return k


def sample_limits_transitions(
    system: System | str,
    n: int,
    seed: int = 0,
    *,
    dt: float = DEFAULT_DT,
    noise_std: float = protocol.LIMITS_NOISE_STD,
    velocity_fraction: float = protocol.LIMITS_VELOCITY_FRACTION,
    effort_fraction: float = protocol.LIMITS_EFFORT_FRACTION,
    integrator: str = "rk4",
    substeps: int | str = "auto",
    unresolved: str = "error",
    _stream: int = _TRAIN,
) -> TransitionDataset:
    r"""Draw ``n`` transitions with the *limits protocol*, for any fixed-base robot:

    .. math::

        q \sim \mathcal U[q_{lo}, q_{hi}], \quad
        \dot q \sim \mathcal U[-a\,\dot q_{max}, a\,\dot q_{max}], \quad
        u \sim \mathcal U[-b\,\tau_{max}/G, b\,\tau_{max}/G], \quad
        x' = \mathrm{wrap}\big(f^d_k(x, u)\big),

    per joint, with the URDF's ``<limit lower upper velocity effort>`` (continuous joints:
    :math:`[-\pi, \pi]`), :math:`a, b` the fractions
    (:data:`~hybridsmm.protocol.LIMITS_VELOCITY_FRACTION`,
    :data:`~hybridsmm.protocol.LIMITS_EFFORT_FRACTION`), :math:`G` the gear, and
    :math:`f^d_k` the true system's RK4 over ``dt`` in :math:`k` sub-steps chosen from the
    system's time scales (:func:`limits_substeps`). The dataset's ``meta["substeps"]``
    records :math:`k`: a model of these data should be integrated with as many
    (``TrainingConfig(substeps=...)``; the generalisation experiment does so).

    Args:
        system: a :class:`~hybridsmm.systems.System` or a name of
            :func:`hybridsmm.systems.load`.
        n: number of transitions.
        seed: random seed (sets of one seed are nested in ``n``).
        dt: time step [s] (default the paper's).
        noise_std: σ of the noise added to ``x`` and ``x'`` (default
            :data:`~hybridsmm.protocol.LIMITS_NOISE_STD`; 0 for noiseless data).
        velocity_fraction: :math:`a`.
        effort_fraction: :math:`b`.
        integrator: the true system's integrator.
        substeps: :math:`k`, or ``"auto"`` (:func:`limits_substeps`).
        unresolved: as in :func:`sample_transitions`.

    Raises:
        DataError: bad sizes, missing limits, or unresolved transitions (with
            ``unresolved="error"``).
    """
    system = _as_system(system, "paper")
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise DataError(f"number of transitions must be an integer, at least 1, got {n!r}")
    if not noise_std >= 0:
        raise DataError(f"noise_std must be non-negative, got {noise_std}")
    n, dt = int(n), _check_dt(dt)
    if substeps == "auto":
        substeps = limits_substeps(
            system,
            dt,
            integrator=integrator,
            velocity_fraction=velocity_fraction,
            effort_fraction=effort_fraction,
        )
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise DataError(f"substeps must be a positive integer or 'auto', got {substeps!r}")
    x, u = _limits_draw(system, n, seed, _stream, velocity_fraction, effort_fraction)
    box = {
        "velocity_fraction": float(velocity_fraction),
        "effort_fraction": float(effort_fraction),
    }
    return _labelled_transitions(
        system,
        x,
        u,
        dt,
        integrator,
        substeps,
        unresolved,
        seed,
        _stream,
        float(noise_std),
        "limits",
        box,
    )


def limits_test_set(
    system: System | str, n: int | None = None, seed: int = 0, *, dt: float = DEFAULT_DT
) -> TransitionDataset:
    """The limits protocol's noiseless test set (its own random stream, as
    :func:`paper_test_set`); ``n`` default :data:`~hybridsmm.protocol.LIMITS_TEST_SIZE`."""
    n = protocol.LIMITS_TEST_SIZE if n is None else n
    return sample_limits_transitions(system, n, seed, dt=dt, noise_std=0.0, _stream=_TEST)


def sample_trajectories(
    system: System | str,
    n_trajectories: int,
    steps: int,
    seed: int = 0,
    *,
    dt: float = DEFAULT_DT,
    controls: torch.Tensor | None = None,
    x0: torch.Tensor | None = None,
    x0_range: float = math.pi,
    u_std: float = U_STD,
    u_clip: float = U_CLIP,
    noise_std: float = 0.0,
    variant: str = "paper",
    integrator: str = "rk4",
    substeps: int = 1,
    unresolved: str = "error",
) -> TrajectoryDataset:
    r"""Roll out the true system from random (or given) states under random (or given) inputs.

    Args:
        system: a :class:`~hybridsmm.systems.System` or a bundled name.
        n_trajectories: number of trajectories ``B``.
        steps: steps per trajectory ``T``.
        seed: random seed.
        dt: time step [s].
        controls: optional inputs ``(B, T, nu)`` (or ``(T, nu)``, shared); default iid
            :math:`\mathrm{clip}(\mathcal N(0, \sigma_u^2), \pm u_{clip})` per step.
        x0: optional initial states ``(B, 2 nq)``; default uniform on ``[-x0_range, x0_range]``.
        x0_range: range of the random initial states.
        u_std: :math:`\sigma_u` of the random inputs.
        u_clip: their clip :math:`u_{clip}`.
        noise_std: σ of iid measurement noise added to every stored state.
        variant: variant when ``system`` is a name.
        integrator: true-system integrator.
        substeps: its sub-steps per step of ``dt``.
        unresolved: as in :func:`sample_transitions` (flags are per step).

    Raises:
        DataError: bad sizes, shapes of ``controls`` / ``x0`` that do not fit, or steps
            the integrator does not resolve (with ``unresolved="error"``).
        NonFiniteError: if the true system diverges.
    """
    from ..integrators import rollout

    system = _as_system(system, variant)
    b, steps = int(n_trajectories), int(steps)
    if b < 1 or steps < 1:
        raise DataError(f"need n_trajectories >= 1 and steps >= 1, got {b} and {steps}")
    nx, nu = system.nx, system.nu
    if x0 is None:
        x0 = torch.from_numpy(_rng(seed, _TRAJ, 0).uniform(-x0_range, x0_range, (b, nx)))
    x0 = torch.as_tensor(x0, dtype=torch.float64)
    if x0.shape != (b, nx):
        raise DataError(f"x0 has shape {tuple(x0.shape)}; expected ({b}, {nx})")
    if controls is None:
        us = _rng(seed, _TRAJ, 1).normal(0.0, u_std, (b, steps, nu))
        controls = torch.from_numpy(np.clip(us, -u_clip, u_clip))
    controls = torch.as_tensor(controls, dtype=torch.float64)
    if controls.shape == (steps, nu):
        controls = controls.expand(b, steps, nu)
    if controls.shape != (b, steps, nu):
        raise DataError(
            f"controls have shape {tuple(controls.shape)}; expected ({b}, {steps}, {nu}) "
            f"or ({steps}, {nu})"
        )
    with torch.no_grad():
        xs, _ = rollout(
            system.discrete(dt, integrator, substeps), x0, controls=controls.transpose(0, 1)
        )
    xs = xs.transpose(0, 1).contiguous()
    flags, worst = _resolve(
        system,
        xs[:, :-1].reshape(-1, nx),
        controls.reshape(-1, nu),
        None,
        dt,
        integrator,
        substeps,
        unresolved,
        "trajectories",
    )
    if flags is not None:
        flags = flags.reshape(b, steps)
    if noise_std > 0:
        xs = xs + _noise(_rng(seed, _TRAJ, 2), tuple(xs.shape), noise_std)
    meta = {
        "sampler": "trajectories",
        "seed": int(seed),
        "variant": system.variant,
        "x0_range": float(x0_range),
        "u_std": float(u_std),
        "u_clip": float(u_clip),
        "noise_std": float(noise_std),
        "integrator": integrator,
        "substeps": int(substeps),
        "resolution_error": worst,
    }
    return TrajectoryDataset(
        xs, controls.contiguous(), dt, system.name, system.angle_mask, meta, flags
    )


def train_val_split(dataset, val_fraction: float = 0.1, seed: int = 0):
    """Random split into training and validation parts (trajectories stay whole).

    Args:
        dataset: a :class:`TransitionDataset` or :class:`TrajectoryDataset`.
        val_fraction: fraction for validation (the protocol uses 10 %); at least one sample
            goes to each part.
        seed: split seed.

    Returns:
        ``(train, val)`` of the same type.

    Raises:
        DataError: fraction outside (0, 1) or fewer than 2 samples.
    """
    if not 0 < val_fraction < 1:
        raise DataError(f"val_fraction must be in (0, 1), got {val_fraction}")
    n = len(dataset)
    if n < 2:
        raise DataError(f"cannot split a dataset of {n} sample(s); sample more data")
    n_val = min(n - 1, max(1, round(val_fraction * n)))
    perm = torch.from_numpy(_rng(seed, _SPLIT, 0).permutation(n))
    return dataset.subset(perm[n_val:].sort().values), dataset.subset(perm[:n_val].sort().values)
