"""The only module that calls Pinocchio.

It wraps a ``pinocchio.Model`` in :class:`PinocchioRobot`, which works in *minimal
coordinates*: one generalised coordinate per 1-DoF joint (angle [rad] or displacement
[m]). Pinocchio stores a continuous joint as ``(cos θ, sin θ)`` (``nq = 2``, ``nv = 1``);
the conversion happens here, and since Pinocchio's derivatives are taken in the tangent
space (``nv``), the tangent derivative of a continuous joint equals ``d/dθ``, so analytic
derivatives pass through unchanged (checked in ``tests/test_bridge.py``).

Every quantity is exposed as a :class:`torch.autograd.Function` whose backward uses
Pinocchio's analytic derivatives. Batches are flattened and looped over in Python,
calling Pinocchio once per sample (a few µs each), which is the limit the bridge aims at.

Functions (all batched over leading dims, minimal coordinates):

* ``aba(q, v, tau) -> q̈`` with :math:`\\ddot q = M^{-1}(\\tau - C\\dot q - g)`,
  backward from ``computeABADerivatives``.
* ``mass_matrix(q) -> M`` (CRBA), backward through the RNEA derivatives:
  :math:`\\partial (M e_j)/\\partial q = \\partial\\,\\mathrm{rnea}(q, 0, e_j)/\\partial q
  - \\partial g/\\partial q`.
* ``coriolis(q, v) -> C(q, v) v = \\mathrm{rnea}(q, v, 0) - g(q)``, backward from
  ``computeRNEADerivatives`` minus ``computeGeneralizedGravityDerivatives``.
* ``gravity(q) -> g(q) = ∇V(q)``, backward from ``computeGeneralizedGravityDerivatives``.
* ``potential(q) -> V(q)``, backward :math:`\\partial V/\\partial q = g(q)`.

Pinocchio's ``aba``/``rnea`` ignore ``model.damping`` and ``model.friction``; joint friction
is a separate component (:mod:`hybridsmm.components.dissipation`).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
import torch

from .exceptions import (
    DifferentiabilityError,
    NonFiniteError,
    ShapeError,
    UnknownNameError,
    URDFError,
)

__all__ = ["PinocchioRobot"]

_log = logging.getLogger(__name__)


def _to_numpy(t: torch.Tensor, cols: int) -> np.ndarray:
    return np.ascontiguousarray(t.detach().to("cpu", torch.float64).reshape(-1, cols).numpy())


class PinocchioRobot:
    """A Pinocchio model in minimal coordinates with differentiable dynamics.

    The wrapped ``pinocchio.Model`` is never modified; ``pinocchio.Data`` objects are private
    caches of this wrapper.

    Args:
        model: a Pinocchio model whose joints all have one degree of freedom (revolute,
            continuous, prismatic, or their unaligned variants).
        urdf_path: the file it was built from, if any (kept for reference).

    Attributes:
        nq: number of generalised coordinates (= Pinocchio's ``nv``).
        joint_names: names of the 1-DoF joints, in coordinate order.
        angle_mask: ``(nq,)`` booleans, True for revolute/continuous joints.
    """

    def __init__(self, model: pin.Model, urdf_path: str | None = None):
        self.model = model
        self.urdf_path = urdf_path
        self._data = model.createData()
        names, angle, cont = [], [], []
        for jid in range(1, model.njoints):
            joint = model.joints[jid]
            short = joint.shortname()
            if joint.nv != 1:
                raise URDFError(
                    f"joint '{model.names[jid]}' is of type {short} with {joint.nv} DoF; "
                    "hybridsmm supports 1-DoF joints (revolute, continuous, prismatic). "
                    "Fix the base (no floating joint) and split multi-DoF joints."
                )
            names.append(model.names[jid])
            is_cont = joint.nq == 2
            cont.append(is_cont)
            kind = short.replace("JointModel", "")
            angle.append(not kind.startswith("P"))  # prismatic joints are lengths, others angles
        self.joint_names: tuple[str, ...] = tuple(names)
        self.nq: int = model.nv
        self.angle_mask: tuple[bool, ...] = tuple(angle)
        self._continuous = np.array(cont)
        # index maps: minimal coordinate i -> Pinocchio q index
        self._idx_q = np.array([model.joints[j].idx_q for j in range(1, model.njoints)])

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(cls, path: str | os.PathLike) -> PinocchioRobot:
        """Build from a URDF file (fixed base).

        Raises:
            URDFError: if the file is missing or Pinocchio cannot parse it.
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise URDFError(f"URDF file not found: {path!r}; pass an existing path")
        try:
            model = pin.buildModelFromUrdf(path)
        except Exception as err:  # Pinocchio raises plain RuntimeError / ValueError
            raise URDFError(f"Pinocchio could not parse {path!r}: {err}") from err
        return cls(model, urdf_path=path)

    def joint_index(self, name: str) -> int:
        """Coordinate index of the joint ``name``.

        Raises:
            UnknownNameError: listing the joints that exist.
        """
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise UnknownNameError(
                f"joint {name!r} is not in the model; its 1-DoF joints are {list(self.joint_names)}"
            ) from None

    @property
    def damping(self) -> np.ndarray:
        """Viscous joint damping from the URDF ``<dynamics damping>``, ``(nq,)``."""
        return np.array(self.model.damping, dtype=float).copy()

    @property
    def coulomb_friction(self) -> np.ndarray:
        """Coulomb joint friction from the URDF ``<dynamics friction>``, ``(nq,)``."""
        return np.array(self.model.friction, dtype=float).copy()

    @property
    def effort_limit(self) -> np.ndarray:
        """Effort limits from the URDF ``<limit effort>``, ``(nq,)``."""
        return np.array(self.model.effortLimit, dtype=float).copy()

    # ------------------------------------------------------------------ coordinates
    def to_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """Minimal coordinates ``(nq,)`` -> Pinocchio configuration ``(model.nq,)``."""
        out = np.empty(self.model.nq)
        for i, (iq, c) in enumerate(zip(self._idx_q, self._continuous, strict=True)):
            if c:
                out[iq] = np.cos(q[i])
                out[iq + 1] = np.sin(q[i])
            else:
                out[iq] = q[i]
        return out

    def from_pinocchio(self, qp: np.ndarray) -> np.ndarray:
        """Pinocchio configuration -> minimal coordinates."""
        out = np.empty(self.nq)
        for i, (iq, c) in enumerate(zip(self._idx_q, self._continuous, strict=True)):
            out[i] = np.arctan2(qp[iq + 1], qp[iq]) if c else qp[iq]
        return out

    def _pin_batch(self, q: np.ndarray) -> np.ndarray:
        """Vectorised ``to_pinocchio`` over rows of ``q`` ``(B, nq)``."""
        out = np.empty((q.shape[0], self.model.nq))
        for i, (iq, c) in enumerate(zip(self._idx_q, self._continuous, strict=True)):
            if c:
                out[:, iq] = np.cos(q[:, i])
                out[:, iq + 1] = np.sin(q[:, i])
            else:
                out[:, iq] = q[:, i]
        return out

    # ------------------------------------------------------------------ numpy kernels
    # Each kernel takes flat (B, nq) arrays and returns fresh arrays (Pinocchio's
    # returned arrays alias `data` and are copied before the next call).
    def _np_aba(self, q, v, tau, derivatives: bool):
        m, d = self.model, self._data
        qp = self._pin_batch(q)
        n = self.nq
        a = np.empty((q.shape[0], n))
        if not derivatives:
            for k in range(q.shape[0]):
                a[k] = pin.aba(m, d, qp[k], v[k], tau[k])
            return a
        da_dq = np.empty((q.shape[0], n, n))
        da_dv = np.empty_like(da_dq)
        minv = np.empty_like(da_dq)
        for k in range(q.shape[0]):
            dq, dv, mi = pin.computeABADerivatives(m, d, qp[k], v[k], tau[k])
            a[k] = d.ddq
            da_dq[k] = dq
            da_dv[k] = dv
            minv[k] = mi
        # Minv is filled in the upper triangle only; symmetrise the whole batch at once
        # (a per-sample np.triu costs ~40 µs, far more than the ABA derivatives themselves)
        minv = np.triu(minv) + np.swapaxes(np.triu(minv, 1), -1, -2)
        return a, da_dq, da_dv, minv

    def _np_crba(self, q):
        m, d = self.model, self._data
        qp = self._pin_batch(q)
        out = np.empty((q.shape[0], self.nq, self.nq))
        for k in range(q.shape[0]):
            out[k] = pin.crba(m, d, qp[k])
        return np.triu(out) + np.swapaxes(np.triu(out, 1), -1, -2)  # upper triangle -> full

    def _np_crba_vjp(self, q, G):
        """``dL/dq_k = Σ_ij G_ij ∂M_ij/∂q_k`` using RNEA derivatives at unit accelerations."""
        m, d = self.model, self._data
        qp = self._pin_batch(q)
        n = self.nq
        zero = np.zeros(n)
        out = np.zeros((q.shape[0], n))
        eye = np.eye(n)
        for k in range(q.shape[0]):
            dg = pin.computeGeneralizedGravityDerivatives(m, d, qp[k]).copy()
            acc = np.zeros(n)
            for j in range(n):
                dtau_dq, _, _ = pin.computeRNEADerivatives(m, d, qp[k], zero, eye[j])
                # column j of M differentiated: (n_i, n_k)
                acc += G[k, :, j] @ (dtau_dq - dg)
            out[k] = acc
        return out

    def _np_coriolis(self, q, v, derivatives: bool):
        m, d = self.model, self._data
        qp = self._pin_batch(q)
        n = self.nq
        zero = np.zeros(n)
        c = np.empty((q.shape[0], n))
        if not derivatives:
            for k in range(q.shape[0]):
                c[k] = pin.rnea(m, d, qp[k], v[k], zero) - pin.computeGeneralizedGravity(
                    m, d, qp[k]
                )
            return c
        dc_dq = np.empty((q.shape[0], n, n))
        dc_dv = np.empty_like(dc_dq)
        for k in range(q.shape[0]):
            dg = pin.computeGeneralizedGravityDerivatives(m, d, qp[k]).copy()
            g = d.g.copy()
            dq, dv, _ = pin.computeRNEADerivatives(m, d, qp[k], v[k], zero)
            c[k] = d.tau - g
            dc_dq[k] = dq - dg
            dc_dv[k] = dv
        return c, dc_dq, dc_dv

    def _np_gravity(self, q, derivatives: bool):
        m, d = self.model, self._data
        qp = self._pin_batch(q)
        n = self.nq
        g = np.empty((q.shape[0], n))
        if not derivatives:
            for k in range(q.shape[0]):
                g[k] = pin.computeGeneralizedGravity(m, d, qp[k])
            return g
        dg = np.empty((q.shape[0], n, n))
        for k in range(q.shape[0]):
            dg[k] = pin.computeGeneralizedGravityDerivatives(m, d, qp[k])
            g[k] = d.g
        return g, dg

    def _np_potential(self, q):
        m, d = self.model, self._data
        qp = self._pin_batch(q)
        out = np.empty(q.shape[0])
        for k in range(q.shape[0]):
            out[k] = pin.computePotentialEnergy(m, d, qp[k])
        return out

    # ------------------------------------------------------------------ torch API
    def _check(self, name: str, t: torch.Tensor) -> None:
        if not isinstance(t, torch.Tensor):
            raise ShapeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if t.ndim == 0 or t.shape[-1] != self.nq:
            raise ShapeError(
                f"{name} has shape {tuple(t.shape)}; expected (..., {self.nq}) for this "
                f"robot (joints {list(self.joint_names)})"
            )
        if not torch.isfinite(t).all():
            raise NonFiniteError(f"{name} contains NaN or Inf; check the state fed to the model")

    def aba(self, q: torch.Tensor, v: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """Forward dynamics :math:`\\ddot q = M(q)^{-1}(\\tau - C(q,\\dot q)\\dot q - g(q))`.

        Args:
            q: positions ``(..., nq)`` [rad or m].
            v: velocities ``(..., nq)`` [rad/s or m/s].
            tau: generalised forces ``(..., nq)`` [N·m or N].

        Returns:
            accelerations ``(..., nq)``; differentiable w.r.t. all three inputs.
        """
        for n, t in (("q", q), ("v", v), ("tau", tau)):
            self._check(n, t)
        q, v, tau = torch.broadcast_tensors(q, v, tau)
        return _ABA.apply(self, q, v, tau)

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """Joint-space inertia matrix :math:`M(q)` (CRBA), ``(..., nq, nq)`` [kg, kg·m²]."""
        self._check("q", q)
        return _CRBA.apply(self, q)

    def coriolis(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Coriolis and centrifugal force :math:`C(q,\\dot q)\\dot q`, ``(..., nq)``."""
        self._check("q", q)
        self._check("v", v)
        q, v = torch.broadcast_tensors(q, v)
        return _Coriolis.apply(self, q, v)

    def gravity(self, q: torch.Tensor) -> torch.Tensor:
        """Generalised gravity :math:`g(q) = \\nabla V(q)`, ``(..., nq)``."""
        self._check("q", q)
        return _Gravity.apply(self, q)

    def potential(self, q: torch.Tensor) -> torch.Tensor:
        """Gravitational potential energy :math:`V(q)` [J], ``(...)``."""
        self._check("q", q)
        return _Potential.apply(self, q)

    def selection_matrix(self, actuated: Sequence[str]) -> np.ndarray:
        """``(nq, nu)`` matrix with a 1 at (joint, actuator) for each actuated joint name."""
        S = np.zeros((self.nq, len(actuated)))
        for j, name in enumerate(actuated):
            S[self.joint_index(name), j] = 1.0
        return S


def _first_order_only(name: str) -> None:
    """Refuse double backward loudly instead of returning silently incomplete derivatives.

    The backward passes below contract constant Jacobians from Pinocchio, so their results
    are not differentiable again; autograd runs a backward with grad mode on exactly when
    ``create_graph=True`` was asked for.
    """
    if torch.is_grad_enabled():
        raise DifferentiabilityError(
            f"{name}: Pinocchio-backed terms have analytic first derivatives only; second "
            "derivatives (create_graph=True, Hessians) are not available. Use finite "
            "differences of first derivatives (hybridsmm.trajopt falls back to them), or "
            "a learned/parametric component if you need them"
        )


def _back(t: np.ndarray, like: torch.Tensor, shape) -> torch.Tensor:
    return torch.from_numpy(t).to(device=like.device, dtype=like.dtype).reshape(shape)


# Each Function: forward calls the numpy kernel (with derivatives when a gradient will be
# needed) and saves the Jacobians; backward contracts them with the incoming gradient.
class _ABA(torch.autograd.Function):
    # d q̈ = (∂q̈/∂q) dq + (∂q̈/∂v) dv + M⁻¹ dτ  (computeABADerivatives)
    @staticmethod
    def forward(ctx, robot, q, v, tau):
        n = robot.nq
        args = [_to_numpy(t, n) for t in (q, v, tau)]
        if not any(ctx.needs_input_grad[1:]):
            a = robot._np_aba(*args, derivatives=False)
            ctx.jac = None
        else:
            a, dq, dv, minv = robot._np_aba(*args, derivatives=True)
            ctx.jac = tuple(torch.from_numpy(j).to(q.dtype) for j in (dq, dv, minv))
        ctx.shape = q.shape
        return _back(a, q, q.shape)

    @staticmethod
    def backward(ctx, g):
        _first_order_only("_ABA")
        n = g.shape[-1]
        gf = g.reshape(-1, 1, n).to("cpu")
        grads = [(gf @ j).reshape(ctx.shape).to(g.device) for j in ctx.jac]
        return (None, *grads)


class _CRBA(torch.autograd.Function):
    # dL/dq = Σ_ij G_ij ∂M_ij/∂q, via RNEA derivatives (see PinocchioRobot._np_crba_vjp)
    @staticmethod
    def forward(ctx, robot, q):
        n = robot.nq
        qn = _to_numpy(q, n)
        ctx.robot, ctx.qn, ctx.shape = robot, qn, q.shape
        return _back(robot._np_crba(qn), q, (*q.shape, n))

    @staticmethod
    def backward(ctx, G):
        _first_order_only("_CRBA")
        n = ctx.robot.nq
        Gn = G.detach().to("cpu", torch.float64).reshape(-1, n, n).numpy()
        return None, _back(ctx.robot._np_crba_vjp(ctx.qn, Gn), G, ctx.shape)


class _Coriolis(torch.autograd.Function):
    # d(Cq̇) = (∂rnea/∂q − ∂g/∂q) dq + ∂rnea/∂v dv at zero acceleration
    @staticmethod
    def forward(ctx, robot, q, v):
        n = robot.nq
        c, dq, dv = robot._np_coriolis(_to_numpy(q, n), _to_numpy(v, n), derivatives=True)
        ctx.jac = (torch.from_numpy(dq).to(q.dtype), torch.from_numpy(dv).to(q.dtype))
        ctx.shape = q.shape
        return _back(c, q, q.shape)

    @staticmethod
    def backward(ctx, g):
        _first_order_only("_Coriolis")
        n = g.shape[-1]
        gf = g.reshape(-1, 1, n).to("cpu")
        return (None, *[(gf @ j).reshape(ctx.shape).to(g.device) for j in ctx.jac])


class _Gravity(torch.autograd.Function):
    # dg = (∂g/∂q) dq  (computeGeneralizedGravityDerivatives)
    @staticmethod
    def forward(ctx, robot, q):
        n = robot.nq
        gq, dg = robot._np_gravity(_to_numpy(q, n), derivatives=True)
        ctx.jac = torch.from_numpy(dg).to(q.dtype)
        ctx.shape = q.shape
        return _back(gq, q, q.shape)

    @staticmethod
    def backward(ctx, g):
        _first_order_only("_Gravity")
        n = g.shape[-1]
        return None, (g.reshape(-1, 1, n).to("cpu") @ ctx.jac).reshape(ctx.shape).to(g.device)


class _Potential(torch.autograd.Function):
    # dV = g(q)ᵀ dq. Differentiable twice: backward calls the gravity Function.
    @staticmethod
    def forward(ctx, robot, q):
        ctx.robot = robot
        ctx.save_for_backward(q)
        return _back(robot._np_potential(_to_numpy(q, robot.nq)), q, q.shape[:-1])

    @staticmethod
    def backward(ctx, g):
        (q,) = ctx.saved_tensors
        return None, g.unsqueeze(-1) * _Gravity.apply(ctx.robot, q)
