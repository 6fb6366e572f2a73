"""Angle wrapping and state differences on mixed linear/angular coordinates."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

__all__ = ["wrap_to_pi", "wrap_state", "state_difference"]


def wrap_to_pi(a: torch.Tensor) -> torch.Tensor:
    r"""Wrap angles to :math:`[-\pi, \pi)`.

    Args:
        a: angles [rad], any shape.

    Returns:
        :math:`a - 2\pi \lfloor (a + \pi) / 2\pi \rfloor`, same shape and dtype.
    """
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def _mask(angle_mask: Sequence[bool] | torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    m = torch.as_tensor(angle_mask, dtype=torch.bool, device=x.device)
    nq = m.shape[-1]
    if x.shape[-1] == 2 * nq:  # a state [q, v]: only the positions wrap
        m = torch.cat([m, torch.zeros_like(m)])
    elif x.shape[-1] != nq:
        from .exceptions import ShapeError

        raise ShapeError(
            f"angle mask has {nq} entries but the array's last dimension is {x.shape[-1]}; "
            f"expected nq={nq} (positions) or 2*nq={2 * nq} (states)"
        )
    return m


def wrap_state(x: torch.Tensor, angle_mask: Sequence[bool] | torch.Tensor) -> torch.Tensor:
    """Wrap the angular position coordinates of ``x`` to [-pi, pi).

    Args:
        x: positions ``(..., nq)`` or states ``(..., 2 nq)``.
        angle_mask: ``(nq,)`` booleans, True where the coordinate is an angle.
    """
    m = _mask(angle_mask, x)
    return torch.where(m, wrap_to_pi(x), x)


def state_difference(
    x1: torch.Tensor, x2: torch.Tensor, angle_mask: Sequence[bool] | torch.Tensor
) -> torch.Tensor:
    """``x1 - x2`` with angular differences wrapped to [-pi, pi).

    Args:
        x1: ``(..., nq)`` or ``(..., 2 nq)``.
        x2: same trailing size as ``x1``, broadcastable with it.
        angle_mask: ``(nq,)`` booleans.
    """
    d = x1 - x2
    m = _mask(angle_mask, d)
    return torch.where(m, wrap_to_pi(d), d)
