r"""One plotting style for every figure of the library and its examples.

The figures of :mod:`hybridsmm.experiments` and of ``examples/`` are drawn with
:func:`figure` and written with :func:`save` (one font size, grid, line width and
resolution), label their axes with :func:`state_labels` and :func:`input_labels` (joint
names and units: rad, m, rad/s, m/s, N·m, N), print numbers with :func:`fmt` (three
significant digits) and draw wrapped angles with :func:`break_wraps` (no vertical line
where an angle jumps from :math:`\pi` to :math:`-\pi`).

>>> from hybridsmm.plotting import fmt, state_labels
>>> fmt(1.0448389560313696e-25), fmt(0.1234567), fmt(None)
('1.04e-25', '0.123', '–')
>>> state_labels(["cart", "pole"], [False, True])
['cart [m]', 'pole [rad]', 'cart velocity [m/s]', 'pole velocity [rad/s]']
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .exceptions import ShapeError

__all__ = ["STYLE", "figure", "save", "fmt", "state_labels", "input_labels", "break_wraps"]

#: Matplotlib settings of every hybridsmm figure (applied by :func:`figure` and :func:`save`).
STYLE = {
    "font.size": 10,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "legend.fontsize": 8,
    "legend.framealpha": 0.8,
    "lines.linewidth": 1.5,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "savefig.bbox": "tight",
}


def figure(nrows: int = 1, ncols: int = 1, *, size: tuple[float, float] = (8.0, 3.6), **kw):
    """A figure and its axes in the hybridsmm style (headless: the Agg backend).

    Args:
        nrows: rows of panels.
        ncols: columns of panels.
        size: ``(width, height)`` of the figure [inch].
        **kw: passed to :func:`matplotlib.pyplot.subplots` (``sharex``, ``squeeze``, ...).

    Returns:
        ``(fig, axes)`` as :func:`matplotlib.pyplot.subplots` returns them.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with plt.rc_context(STYLE):
        return plt.subplots(nrows, ncols, figsize=size, **kw)


def save(fig, path: str | os.PathLike) -> Path:
    """Lay out ``fig`` in the style, write it to ``path`` atomically (folders created;
    :func:`hybridsmm.io.atomic_write`, format from the suffix, PNG by default) and close it.
    The one writer of every figure the library and its examples draw."""
    import matplotlib.pyplot as plt

    from .io import atomic_write

    path = Path(path)
    fmt_ = path.suffix.lstrip(".").lower() or "png"
    try:
        with plt.rc_context(STYLE):
            fig.tight_layout()
            with atomic_write(path) as fh:
                fig.savefig(fh, format=fmt_)
    finally:
        plt.close(fig)
    return path


def fmt(value: float | None, digits: int = 3) -> str:
    """``value`` with ``digits`` significant digits (``1.04e-25``, ``0.123``); ``–`` for
    ``None`` or a non-finite value."""
    if value is None or not math.isfinite(float(value)):
        return "–"
    return f"{float(value):.{digits}g}"


def state_labels(joint_names: Sequence[str], angle_mask: Sequence[bool]) -> list[str]:
    """Axis labels of the state :math:`x = [q, \\dot q]`: joint names with units.

    Args:
        joint_names: the ``nq`` joint names (e.g. ``system.robot.joint_names``).
        angle_mask: ``(nq,)`` True for angular (revolute) coordinates [rad], False for
            prismatic ones [m].
    """
    if len(joint_names) != len(angle_mask):
        raise ShapeError("joint_names and angle_mask must have the same length")
    pos = [f"{n} [{'rad' if a else 'm'}]" for n, a in zip(joint_names, angle_mask, strict=True)]
    vel = [
        f"{n} velocity [{'rad/s' if a else 'm/s'}]"
        for n, a in zip(joint_names, angle_mask, strict=True)
    ]
    return pos + vel


def input_labels(
    joint_names: Sequence[str], angle_mask: Sequence[bool], actuated: Sequence[int]
) -> list[str]:
    """Axis labels of the inputs: the actuated joints' names with N·m (revolute) or N.

    Args:
        joint_names: the ``nq`` joint names.
        angle_mask: ``(nq,)`` True for revolute coordinates.
        actuated: indices of the actuated coordinates, one per input.
    """
    return [
        f"{joint_names[i]} {'torque [N·m]' if angle_mask[i] else 'force [N]'}" for i in actuated
    ]


def break_wraps(t, y, jump: float = math.pi):
    """``(t, y)`` with a NaN inserted wherever ``y`` jumps by more than ``jump`` between
    samples (an angle wrapped from :math:`\\pi` to :math:`-\\pi`), so that the line breaks
    there instead of drawing a vertical segment.

    Args:
        t: ``(T,)`` times.
        y: ``(T,)`` values (e.g. a wrapped angle [rad]).
        jump: the smallest step drawn as a break.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    cut = np.flatnonzero(np.abs(np.diff(y)) > jump) + 1
    return np.insert(t, cut, np.nan), np.insert(y, cut, np.nan)
