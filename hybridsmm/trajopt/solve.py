"""Public entry point: transcribe a trajectory problem and solve it with the SQP."""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import InvalidValueError, SolverError
from .driver import solve_nlp
from .nlp import IterationRecord, SQPOptions, SQPResult, SQPStatus, SQPTimings, parse_enum
from .problem import TrajectoryProblem
from .transcription import (
    INTEGRATION_CHECK_SUBSTEPS,
    HermiteSimpson,
    RK4Shooting,
    TrajectoryTranscription,
)

__all__ = ["TranscriptionMethod", "TrajectorySolution", "make_transcription", "solve_trajectory"]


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


@dataclass(frozen=True)
class TrajectorySolution:
    """A planned trajectory and the SQP result of the NLP it was read from.

    The trajectory-level view of a solve: states and inputs by knot, the transcription,
    and the NLP-level :class:`SQPResult` (``sqp``: the variable vector ``z``, residuals,
    multipliers, history, timings), whose status and residuals are forwarded.

    Attributes:
        x: ``(N, nx)`` states at the knots.
        u: ``(N_u, nu)`` inputs (``N_u = N`` for Hermite–Simpson, ``N - 1`` for RK4 shooting).
        method: the transcription's name (``"hermite_simpson"`` or ``"rk4_shooting"``).
        sqp: the :class:`SQPResult` of the transcribed NLP.
        transcription: the NLP the plan was read from (for :meth:`integration_errors`).
    """

    x: np.ndarray
    u: np.ndarray
    method: str
    sqp: SQPResult
    transcription: TrajectoryTranscription | None = dataclasses.field(
        default=None, repr=False, compare=False
    )

    def integration_errors(self, substeps: int = INTEGRATION_CHECK_SUBSTEPS) -> np.ndarray:
        """``(N - 1,)`` per-segment distance between the plan and the model's motion under
        the plan's inputs (:meth:`TrajectoryTranscription.integration_errors`): a converged
        plan with errors far above the transcription's discretisation error is spurious.

        Raises:
            InvalidValueError: the solution carries no transcription.
        """
        if self.transcription is None:
            raise InvalidValueError(
                "this TrajectorySolution has no transcription; call "
                "make_transcription(problem, method).integration_errors(x, u)"
            )
        return self.transcription.integration_errors(self.x, self.u, substeps)

    @property
    def status(self) -> SQPStatus:
        return self.sqp.status

    @property
    def success(self) -> bool:
        """Whether the SQP converged (``status is CONVERGED``)."""
        return self.sqp.success

    @property
    def objective(self) -> float:
        return self.sqp.objective

    @property
    def iterations(self) -> int:
        return self.sqp.iterations

    @property
    def message(self) -> str:
        return self.sqp.message

    @property
    def kkt_residual(self) -> float:
        return self.sqp.kkt_residual

    @property
    def multipliers(self) -> np.ndarray:
        """``(m,)`` multipliers of the defects and boundary conditions."""
        return self.sqp.multipliers

    @property
    def bound_multipliers(self) -> np.ndarray:
        return self.sqp.bound_multipliers

    @property
    def history(self) -> list[IterationRecord]:
        return self.sqp.history

    @property
    def timings(self) -> SQPTimings:
        return self.sqp.timings

    def max_defect(self) -> float:
        """Largest dynamics defect or boundary-condition residual (∞-norm)."""
        return self.sqp.max_defect()

    def is_feasible(self, tol: float = 1e-8) -> bool:
        return self.sqp.is_feasible(tol)

    def history_array(self, name: str) -> np.ndarray:
        return self.sqp.history_array(name)


def _initial_z(nlp: TrajectoryTranscription, guess: Any) -> np.ndarray:
    if guess is None:
        return nlp.initial_guess()
    if isinstance(guess, TrajectorySolution):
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
) -> TrajectorySolution:
    """Optimise a trajectory of ``problem`` by sparse SQP.

    Args:
        problem: the :class:`TrajectoryProblem`.
        method: ``"hermite_simpson"`` (collocation on the continuous model, input at every
            knot) or ``"rk4_shooting"`` (defects of the RK4 model, ``N - 1`` inputs).
        initial_guess: ``None`` (straight line from ``x0`` to ``xg``, zero input), a tuple
            ``(x (N, nx), u (N or N-1, nu))``, a dict with ``"x"`` and ``"u"``, or a previous
            :class:`TrajectorySolution` (of the same method, its multipliers warm-start too).
        options: :class:`SQPOptions`.

    Returns:
        :class:`TrajectorySolution` with ``x (N, nx)``, ``u (N_u, nu)``, ``method`` and the
        NLP's :class:`SQPResult`; check ``result.success``.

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
    if isinstance(initial_guess, TrajectorySolution) and initial_guess.method == nlp.name:
        warm = (initial_guess.multipliers, initial_guess.bound_multipliers)
    sqp = solve_nlp(nlp, _initial_z(nlp, initial_guess), opts, multipliers=warm)
    x, u = nlp.unpack(sqp.z)
    result = TrajectorySolution(x=x, u=u, method=nlp.name, sqp=sqp, transcription=nlp)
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
