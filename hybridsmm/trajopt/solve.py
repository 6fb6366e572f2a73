"""Public entry point: transcribe a trajectory problem and solve it with the SQP."""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import numpy as np

from ..exceptions import SolverError
from .nlp import SQPOptions, SQPResult, parse_enum
from .problem import TrajectoryProblem
from .sqp import solve_nlp
from .transcription import HermiteSimpson, RK4Shooting, TrajectoryTranscription

__all__ = ["TranscriptionMethod", "make_transcription", "solve_trajectory"]


class TranscriptionMethod(enum.Enum):
    """How the dynamics become constraints (see :mod:`hybridsmm.trajopt.transcription`)."""

    HERMITE_SIMPSON = "hermite_simpson"
    RK4_SHOOTING = "rk4_shooting"


_CLASSES = {
    TranscriptionMethod.HERMITE_SIMPSON: HermiteSimpson,
    TranscriptionMethod.RK4_SHOOTING: RK4Shooting,
}


def make_transcription(
    problem: TrajectoryProblem, method: TranscriptionMethod | str = "hermite_simpson"
) -> TrajectoryTranscription:
    """The :class:`~hybridsmm.trajopt.StructuredNLP` of ``problem`` under ``method``."""
    return _CLASSES[parse_enum(TranscriptionMethod, method, "transcription method")](problem)


def _initial_z(nlp: TrajectoryTranscription, guess: Any) -> np.ndarray:
    if guess is None:
        return nlp.initial_guess()
    if isinstance(guess, SQPResult):
        guess = (guess.x, guess.u)
    if isinstance(guess, dict):
        guess = (guess["x"], guess["u"])
    x, u = guess
    return nlp.pack(x, u)


def solve_trajectory(
    problem: TrajectoryProblem,
    method: TranscriptionMethod | str = "hermite_simpson",
    initial_guess: Any = None,
    options: SQPOptions | None = None,
) -> SQPResult:
    """Optimise a trajectory of ``problem`` by sparse SQP.

    Args:
        problem: the :class:`TrajectoryProblem`.
        method: ``"hermite_simpson"`` (collocation on the continuous model, input at every
            knot) or ``"rk4_shooting"`` (defects of the RK4 model, ``N - 1`` inputs).
        initial_guess: ``None`` (straight line from ``x0`` to ``xg``, zero input), a tuple
            ``(x (N, nx), u (N or N-1, nu))``, a dict with ``"x"`` and ``"u"``, or a previous
            :class:`SQPResult` (of the same method, its multipliers warm-start too).
        options: :class:`SQPOptions`.

    Returns:
        :class:`SQPResult` with ``x (N, nx)``, ``u (N_u, nu)`` and ``method`` filled in; check
        ``result.success``.

    Raises:
        UnknownNameError: for an unknown ``method``.
        SolverError: if ``options.raise_on_failure`` and the solve did not converge.
    """
    nlp = make_transcription(problem, method)
    opts = options or SQPOptions()
    raise_later = opts.raise_on_failure
    if raise_later:
        opts = dataclasses.replace(opts, raise_on_failure=False)
    warm = None
    if isinstance(initial_guess, SQPResult) and initial_guess.method == nlp.name:
        warm = (initial_guess.multipliers, initial_guess.bound_multipliers)
    result = solve_nlp(nlp, _initial_z(nlp, initial_guess), opts, multipliers=warm)
    x, u = nlp.unpack(result.z)
    result = dataclasses.replace(result, x=x, u=u, method=nlp.name)
    if raise_later and not result.success:
        raise SolverError(
            f"trajectory optimisation ({nlp.name}) failed with status {result.status.value} "
            f"after {result.iterations} iterations ({result.message}; kkt="
            f"{result.kkt_residual:.2e}, max defect={result.max_defect():.2e}). Try another "
            "initial guess, more iterations, or check that the goal is reachable within the "
            "input bounds.",
            result=result,
        )
    return result
