"""Dataset containers: :class:`TransitionDataset` and :class:`TrajectoryDataset`.

Both validate their arrays on construction (shapes, NaN/Inf, ``dt``) and can check that
they were made for a given system and time step. They do not know their file format:
:func:`~hybridsmm.data.save_dataset` and :func:`~hybridsmm.data.load_dataset`
(:mod:`hybridsmm.data.io`) write and read them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch

from ..angles import wrap_state
from ..exceptions import DataError
from ..systems import System

__all__ = ["TransitionDataset", "TrajectoryDataset"]


def _check_array(name: str, t: Any, ndim: int, last: int | None) -> torch.Tensor:
    if not isinstance(t, torch.Tensor):
        t = torch.as_tensor(np.asarray(t))
    if t.ndim != ndim or (last is not None and t.shape[-1] != last):
        want = f"{ndim}-D" + (f" with last dimension {last}" if last is not None else "")
        raise DataError(f"{name} has shape {tuple(t.shape)}; expected a {want} array")
    if not t.is_floating_point():
        t = t.to(torch.float64)
    bad = ~torch.isfinite(t)
    if bool(bad.any()):
        rows = torch.nonzero(bad.reshape(t.shape[0], -1).any(-1)).flatten()[:5].tolist()
        raise DataError(
            f"{name} contains {int(bad.sum())} NaN/Inf entries (first rows {rows}); "
            "drop those samples or regenerate the data"
        )
    return t


def _check_dt(dt: Any) -> float:
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise DataError(f"dt must be a number of seconds, got {dt!r}") from None
    if not (math.isfinite(dt) and dt > 0):
        raise DataError(f"dt must be a positive finite time step [s], got {dt}")
    return dt


def _check_context(ds, system: System | str | None, dt: float | None) -> None:
    """Raise DataError if ``ds`` was not made for ``system`` / ``dt``."""
    if dt is not None and not math.isclose(ds.dt, float(dt), rel_tol=1e-9, abs_tol=1e-12):
        raise DataError(
            f"dataset time step dt={ds.dt} s differs from the expected dt={dt} s; "
            "regenerate the data at this dt or train/evaluate with the dataset's dt"
        )
    if system is None:
        return
    name = system.name if isinstance(system, System) else str(system)
    if ds.system != name:
        raise DataError(
            f"dataset was generated for system {ds.system!r} but is used with {name!r}; "
            "load the file made for this system or regenerate it"
        )
    if isinstance(system, System):
        variant = ds.meta.get("variant")
        if variant is not None and variant != system.variant:
            raise DataError(
                f"dataset was generated for {ds.system!r} variant {variant!r} but the system "
                f"is variant {system.variant!r}; regenerate it for this variant"
            )
        if tuple(system.angle_mask) != tuple(ds.angle_mask) or system.nu != ds.nu:
            raise DataError(
                f"dataset has angle mask {ds.angle_mask} and nu={ds.nu}, system {name!r} has "
                f"{tuple(system.angle_mask)} and nu={system.nu}; regenerate the data"
            )


def _map_arrays(ds, fn):
    """A copy of a dataset whose tensor fields are ``fn(tensor)``; ``meta`` is copied too."""
    arrays = {
        f.name: fn(getattr(ds, f.name)) for f in fields(ds) if torch.is_tensor(getattr(ds, f.name))
    }
    return replace(ds, **arrays, meta=dict(ds.meta))


def _subset(ds, index):
    if not isinstance(index, slice):
        index = torch.as_tensor(index, dtype=torch.long)
    return _map_arrays(ds, lambda a: a[index].clone())


@dataclass
class TransitionDataset:
    """One-step transitions :math:`(x_i, u_i, x'_i)`, validated on construction.

    Attributes:
        x: states ``(N, 2 nq)`` [rad, m, rad/s, m/s].
        u: inputs ``(N, nu)`` [N·m or N], held constant over the step.
        x_next: next states ``(N, 2 nq)`` after ``dt`` (angles wrapped to [-π, π)).
        dt: time step [s].
        system: name of the system that generated the data.
        angle_mask: ``(nq,)`` True for angular coordinates (errors on them are wrapped).
        meta: JSON-serialisable provenance (sampler, seed, noise, variant, ...).

    Raises:
        DataError: wrong shapes, NaN/Inf, inconsistent sizes or a bad ``dt``.
    """

    x: torch.Tensor
    u: torch.Tensor
    x_next: torch.Tensor
    dt: float
    system: str
    angle_mask: tuple[bool, ...]
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.angle_mask = tuple(bool(a) for a in np.asarray(self.angle_mask).reshape(-1))
        nx = 2 * len(self.angle_mask)
        self.x = _check_array("x", self.x, 2, nx)
        self.x_next = _check_array("x_next", self.x_next, 2, nx)
        self.u = _check_array("u", self.u, 2, None)
        n = {self.x.shape[0], self.u.shape[0], self.x_next.shape[0]}
        if len(n) != 1:
            raise DataError(
                f"x, u and x_next disagree on the number of samples: {self.x.shape[0]}, "
                f"{self.u.shape[0]}, {self.x_next.shape[0]}"
            )
        if self.x.shape[0] == 0:
            raise DataError("the dataset is empty; sample at least one transition")
        self.dt = _check_dt(self.dt)
        self.system = str(self.system)
        self.meta = dict(self.meta)

    def __len__(self) -> int:
        return self.x.shape[0]

    @property
    def nq(self) -> int:
        """Number of generalised coordinates."""
        return len(self.angle_mask)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return self.u.shape[-1]

    @property
    def nx(self) -> int:
        """State dimension ``2 nq``."""
        return 2 * self.nq

    def check(self, system: System | str | None = None, dt: float | None = None) -> None:
        """Raise :class:`~hybridsmm.exceptions.DataError` unless made for ``system``/``dt``."""
        _check_context(self, system, dt)

    def subset(self, index: torch.Tensor | Sequence[int] | slice) -> TransitionDataset:
        """The transitions at ``index`` (a copy)."""
        return _subset(self, index)

    def to(self, dtype: torch.dtype) -> TransitionDataset:
        """Copy with floating arrays cast to ``dtype``."""
        return _map_arrays(self, lambda a: a.to(dtype))


@dataclass
class TrajectoryDataset:
    """Trajectories :math:`x_0, u_0, x_1, \\dots, u_{T-1}, x_T` sampled every ``dt``.

    Attributes:
        x: states ``(B, T + 1, 2 nq)``.
        u: inputs ``(B, T, nu)`` (zero-order hold).
        dt, system, angle_mask, meta: as in :class:`TransitionDataset`.

    Raises:
        DataError: wrong shapes, NaN/Inf, or ``T < 1``.
    """

    x: torch.Tensor
    u: torch.Tensor
    dt: float
    system: str
    angle_mask: tuple[bool, ...]
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.angle_mask = tuple(bool(a) for a in np.asarray(self.angle_mask).reshape(-1))
        self.x = _check_array("x", self.x, 3, 2 * len(self.angle_mask))
        self.u = _check_array("u", self.u, 3, None)
        b, t1 = self.x.shape[:2]
        if self.u.shape[:2] != (b, t1 - 1) or t1 < 2:
            raise DataError(
                f"trajectories need x (B, T+1, nx) and u (B, T, nu) with T >= 1; got x "
                f"{tuple(self.x.shape)} and u {tuple(self.u.shape)}"
            )
        self.dt = _check_dt(self.dt)
        self.system = str(self.system)
        self.meta = dict(self.meta)

    def __len__(self) -> int:
        return self.x.shape[0]

    @property
    def horizon(self) -> int:
        """Number of steps ``T`` per trajectory."""
        return self.u.shape[1]

    nq = TransitionDataset.nq
    nx = TransitionDataset.nx

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return self.u.shape[-1]

    check = TransitionDataset.check

    def subset(self, index) -> TrajectoryDataset:
        """The trajectories at ``index`` (a copy)."""
        return _subset(self, index)

    def to(self, dtype: torch.dtype) -> TrajectoryDataset:
        """Copy with floating arrays cast to ``dtype``."""
        return _map_arrays(self, lambda a: a.to(dtype))

    def windows(self, length: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """All sub-trajectories of ``length`` steps (stride 1), for multi-step losses.

        Returns:
            ``x0 (W, nx)``, ``u (W, length, nu)``, ``targets (W, length, nx)`` with
            ``W = B (T - length + 1)``.

        Raises:
            DataError: if ``length`` is not in ``1..T``.
        """
        if not 1 <= length <= self.horizon:
            raise DataError(
                f"window length {length} must be between 1 and the horizon T={self.horizon}"
            )
        starts = range(self.horizon - length + 1)
        x0 = torch.cat([self.x[:, s] for s in starts])
        us = torch.cat([self.u[:, s : s + length] for s in starts])
        tg = torch.cat([self.x[:, s + 1 : s + 1 + length] for s in starts])
        return x0, us, tg

    def transitions(self) -> TransitionDataset:
        """Every step as a transition ``(x_k, u_k, x_{k+1})`` (angles of ``x'`` wrapped)."""
        x0, us, tg = self.windows(1)
        meta = dict(self.meta, from_trajectories=True)
        return TransitionDataset(
            x0,
            us[:, 0],
            wrap_state(tg[:, 0], self.angle_mask),
            self.dt,
            self.system,
            self.angle_mask,
            meta,
        )
