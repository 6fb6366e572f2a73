"""Quadratic-cost weights: the one rule that turns ``Q``, ``R``, ``Q_F`` into matrices.

LQR, TVLQR and trajectory optimisation all accept a weight as a scalar :math:`w`
(:math:`wI`), a diagonal :math:`(n,)` or a full :math:`(n, n)` matrix, checked finite,
symmetric and positive (semi)definite by :func:`weight_matrix`.
"""

from __future__ import annotations

import numpy as np
import torch

from .exceptions import NonFiniteError, NotPositiveDefiniteError, ShapeError

__all__ = ["weight_matrix"]


def weight_matrix(W, n: int, name: str, definite: bool = False) -> np.ndarray:
    """A cost weight as an ``(n, n)`` symmetric matrix.

    Args:
        W: scalar (``W·I``), ``(n,)`` diagonal, or ``(n, n)`` matrix (array or tensor).
        n: size.
        name: for messages (``"Q"``, ``"R"``, ...).
        definite: require positive definite (else positive semidefinite).

    Returns:
        ``(n, n)`` float64 array, symmetrised :math:`(W + W^\\top)/2`.

    Raises:
        ShapeError: wrong size or not symmetric.
        NonFiniteError: NaN or Inf entries.
        NotPositiveDefiniteError: not (semi)definite (an eigenvalue below
            :math:`-10^{-12}\\max(1, |\\lambda|_\\max)`, or not positive when ``definite``).
    """
    a = np.asarray(W.detach().numpy() if isinstance(W, torch.Tensor) else W, dtype=float)
    if a.ndim == 0:
        a = float(a) * np.eye(n)
    elif a.ndim == 1:
        if a.shape != (n,):
            raise ShapeError(f"{name} diagonal has {a.shape[0]} entries, expected {n}")
        a = np.diag(a)
    if a.shape != (n, n):
        raise ShapeError(f"{name} has shape {a.shape}; expected a scalar, ({n},) or ({n}, {n})")
    if not np.all(np.isfinite(a)):
        raise NonFiniteError(f"{name} contains NaN or Inf")
    if not np.allclose(a, a.T, atol=1e-12 * max(1.0, np.abs(a).max())):
        raise ShapeError(f"{name} is not symmetric: {a.tolist()}")
    a = 0.5 * (a + a.T)
    ev = np.linalg.eigvalsh(a)
    scale = max(1.0, float(np.abs(ev).max()))
    if (definite and ev.min() <= 0) or ev.min() < -1e-12 * scale:
        kind = "positive definite" if definite else "positive semidefinite"
        raise NotPositiveDefiniteError(
            f"{name} must be {kind}; its eigenvalues are {ev.tolist()} "
            f"(use e.g. {name} = w·I with w > 0)"
        )
    return a
