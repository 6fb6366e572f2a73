"""The :class:`PinocchioRobot`: a Pinocchio model in minimal coordinates, its numpy
kernels (one Pinocchio call per sample) and its differentiable torch API.

The kernels (``_np_*``) take flat ``(B, nq)`` float64 arrays and return fresh arrays
(Pinocchio's returned arrays alias ``data`` and are copied before the next call); the
autograd Functions of :mod:`hybridsmm.pinocchio._functions` call them.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin
import torch

from ..exceptions import (
    InvalidValueError,
    NonFiniteError,
    ShapeError,
    UnknownNameError,
    URDFError,
)
from ._functions import ABA, CRBA, Coriolis, Gravity, Potential

__all__ = ["PinocchioRobot", "pinocchio_modules"]


def _body_name(model: pin.Model, joint: int) -> str:
    """Link name of the body that joint ``joint`` moves (the joint's name if it has none)."""
    for f in model.frames:
        if f.parentJoint == joint and f.type == pin.FrameType.BODY:
            return f.name
    return model.names[joint]


def _broadcast(*ts: torch.Tensor) -> list[torch.Tensor]:
    """Broadcast inputs to one shape in one floating dtype (the promoted one)."""
    try:
        ts = torch.broadcast_tensors(*ts)
    except RuntimeError:
        shapes = [tuple(t.shape) for t in ts]
        raise ShapeError(f"input shapes {shapes} do not broadcast together") from None
    dtype = ts[0].dtype
    for t in ts[1:]:
        dtype = torch.promote_types(dtype, t.dtype)
    return [t.to(dtype) for t in ts]


class PinocchioRobot:
    """A Pinocchio model in minimal coordinates with differentiable dynamics.

    The wrapped ``pinocchio.Model`` is never modified; ``pinocchio.Data`` objects are private
    caches of this wrapper. :meth:`with_inertial_parameters` makes a robot on a private copy
    of the model whose inertial parameters follow a torch tensor (learnable inertia); its
    quantities are then differentiable w.r.t. those parameters too.

    Args:
        model: a Pinocchio model whose joints all have one degree of freedom (revolute,
            continuous, prismatic, or their unaligned variants).
        urdf_path: the file it was built from, if any (kept for reference).

    Attributes:
        nq: number of generalised coordinates (= Pinocchio's ``nv``).
        joint_names: names of the 1-DoF joints, in coordinate order.
        angle_mask: ``(nq,)`` booleans, True for revolute/continuous joints.
        base_mask: ``(nq,)`` booleans, True for the joints attached to the world frame.
            Moving such a joint moves everything it carries rigidly, which leaves the
            kinetic energy unchanged: the mass matrix does not depend on these coordinates.
        parents: ``(nq,)`` the kinematic tree: the coordinate of each joint's parent joint,
            ``-1`` for a joint attached to the world.
        body_names: link name of the body each joint moves, in joint order.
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
        self.base_mask: tuple[bool, ...] = tuple(
            int(model.parents[j]) == 0 for j in range(1, model.njoints)
        )
        # 1-DoF joints: joint j (1-based, 0 is the world) is coordinate j - 1
        self.parents: tuple[int, ...] = tuple(
            int(model.parents[j]) - 1 for j in range(1, model.njoints)
        )
        self._continuous = np.array(cont)
        # index maps: minimal coordinate i -> Pinocchio q index
        self._idx_q = np.array([model.joints[j].idx_q for j in range(1, model.njoints)])
        self.body_names: tuple[str, ...] = tuple(
            _body_name(model, j) for j in range(1, model.njoints)
        )
        # learnable inertia (with_inertial_parameters) and armature (with_armature): the
        # sources of π and of the armature, and the values last written into the private model
        self._inertia_source: Callable[[], torch.Tensor] | None = None
        self._synced: np.ndarray | None = None
        self._armature_source: Callable[[], torch.Tensor] | None = None
        self._synced_armature: np.ndarray | None = None
        # Pinocchio's batched ABA (abaInParallel) works on copies of the model in a pool;
        # the pool is rebuilt when the private model's parameters change (_model_version)
        self._pool: pin.ModelPool | None = None
        self._pool_version = -1
        self._model_version = 0

    def __getstate__(self) -> dict:
        # the pool is a cache of model copies, rebuilt on demand (not pickled or deep-copied)
        state = self.__dict__.copy()
        state["_pool"], state["_pool_version"] = None, -1
        return state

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

    def check_mass_matrix(self, samples: int = 3, seed: int = 0) -> None:
        r"""Check that :math:`M(q)` is finite and positive definite at ``q = 0`` and at
        ``samples - 1`` random configurations (angles in :math:`[-\pi, \pi]`, lengths in
        [-1, 1] m, seeded), as the forward dynamics need.

        A joint that moves no inertia about its own axis (e.g. a point mass on the axis of
        a revolute joint) makes :math:`M` singular and :math:`\ddot q` NaN.

        Raises:
            URDFError: naming the joints whose diagonal entry vanishes (or all joints of
                the offending configuration) and the remedy.
        """
        rng = np.random.default_rng(seed)
        lim = np.where(self.angle_mask, np.pi, 1.0)
        qs = np.vstack([np.zeros(self.nq), rng.uniform(-lim, lim, (max(samples, 1) - 1, self.nq))])
        for M, q in zip(self._np_crba(qs), qs, strict=True):
            scale = max(float(np.abs(np.diag(M)).max()), 1e-300) if np.isfinite(M).all() else 1.0
            eig = np.linalg.eigvalsh(M) if np.isfinite(M).all() else np.array([np.nan])
            if np.isfinite(eig).all() and eig[0] > 1e-12 * scale:
                continue
            diag = np.diag(M) if np.isfinite(M).all() else np.full(self.nq, np.nan)
            bad = [self.joint_names[i] for i in range(self.nq) if not diag[i] > 1e-12 * scale]
            raise URDFError(
                f"the mass matrix of {self.urdf_path or 'the model'} is singular at q = "
                f"{q.round(3).tolist()} (smallest eigenvalue {float(eig[0]):.3g}); joints "
                f"{bad or list(self.joint_names)} move no inertia about their axes. Give the "
                "links they move a non-zero inertia (not a point mass on the axis), or make "
                "those joints fixed; systems.load(..., validate=False) skips this check"
            )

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
    def armature(self) -> np.ndarray:
        r"""Armature (reflected rotor inertia) per joint ``(nq,)`` [kg·m² or kg], Pinocchio's
        ``model.armature``, added to the diagonal of :math:`M(q)` by CRBA and ABA (zero unless
        set with :meth:`with_armature`; a URDF has no field for it)."""
        if self._armature_source is not None:
            return self._armature_source().detach().to("cpu", torch.float64).numpy().copy()
        return np.array(self.model.armature, dtype=float).copy()

    @property
    def effort_limit(self) -> np.ndarray:
        """Effort limits from the URDF ``<limit effort>``, ``(nq,)``."""
        return np.array(self.model.effortLimit, dtype=float).copy()

    @property
    def velocity_limit(self) -> np.ndarray:
        """Velocity limits from the URDF ``<limit velocity>``, ``(nq,)`` [rad/s or m/s]."""
        return np.array(self.model.velocityLimit, dtype=float).copy()

    @property
    def position_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` joint position limits in minimal coordinates, each ``(nq,)``
        [rad or m], from the URDF's ``<limit lower upper>``; a continuous joint (no limit)
        gets :math:`[-\\pi, \\pi]`, and a joint whose limits are not finite gets infinities."""
        lo = np.array(self.model.lowerPositionLimit, dtype=float)
        hi = np.array(self.model.upperPositionLimit, dtype=float)
        lower, upper = np.empty(self.nq), np.empty(self.nq)
        for i, (iq, c) in enumerate(zip(self._idx_q, self._continuous, strict=True)):
            if c:
                lower[i], upper[i] = -np.pi, np.pi
            else:
                lower[i], upper[i] = lo[iq], hi[iq]
        return lower, upper

    # ------------------------------------------------------------------ inertial parameters
    def dynamic_parameters(self) -> np.ndarray:
        r"""Inertial parameters :math:`\pi` of the bodies, ``(nb, 10)`` (``nb = nq``), in
        Pinocchio's order :math:`[m, mc_x, mc_y, mc_z, I_{xx}, I_{xy}, I_{yy}, I_{xz}, I_{yz},
        I_{zz}]` (rotational inertia about the joint frame's origin)."""
        return np.stack(
            [self.model.inertias[j].toDynamicParameters() for j in range(1, self.model.njoints)]
        )

    def kinematic_inertia_guess(self, mass: float = 1.0) -> np.ndarray:
        r"""Inertial parameters guessed from the kinematic tree alone, ``(nb, 10)`` in
        :meth:`dynamic_parameters`' order; the URDF's masses and inertias are not read.

        Body :math:`k`'s *segment* runs from its joint's origin to the mean origin of its
        child joints (for a leaf, to the farthest frame it carries: a merged tool or hand;
        the robot's mean segment length when it carries none). The guess is a uniform solid
        sphere of mass ``mass`` [kg] centred on the segment's midpoint :math:`c`, of radius
        :math:`\rho = \max(L/2,\ \bar L/4)` (:math:`L` the segment's length, :math:`\bar L`
        the mean over bodies): :math:`I_c = \tfrac25 m\rho^2\mathbb 1`, so every body's
        pseudo-inertia is positive definite. Used as the naive start of learned inertial
        parameters (:class:`~hybridsmm.components.physical.InertialParameters` with
        ``start="kinematic"``): what a user knows of a robot without its inertias.

        Args:
            mass: the mass of every body [kg].

        Raises:
            InvalidValueError: ``mass`` not a finite positive number.
        """
        if not (np.isfinite(mass) and mass > 0):
            raise InvalidValueError(f"mass must be a finite positive number [kg], got {mass!r}")
        m = self.model
        ends = []
        for j in range(1, m.njoints):
            kids = [
                m.jointPlacements[c].translation for c in range(1, m.njoints) if m.parents[c] == j
            ]
            if kids:
                ends.append(np.mean(kids, axis=0))
                continue
            pts = [f.placement.translation for f in m.frames if f.parentJoint == j]
            ends.append(max(pts, key=np.linalg.norm) if pts else np.zeros(3))
        ends = np.asarray(ends, dtype=float)
        lengths = np.linalg.norm(ends, axis=1)
        mean = float(lengths[lengths > 0].mean()) if np.any(lengths > 0) else 0.1
        out = np.empty((len(ends), 10))
        for k, (end, length) in enumerate(zip(ends, lengths, strict=True)):
            if length == 0:  # a leaf carrying nothing: a sphere at its joint, of the robot's scale
                end = np.zeros(3)
            rho = max(length / 2, mean / 4)
            body = pin.Inertia(float(mass), end / 2, 0.4 * mass * rho**2 * np.eye(3))
            out[k] = body.toDynamicParameters()
        return out

    def with_inertial_parameters(self, source: Callable[[], torch.Tensor]) -> PinocchioRobot:
        r"""A robot on a private copy of this model whose inertias follow ``source()``.

        Every call of ``aba``, ``mass_matrix``, ``coriolis``, ``gravity`` or ``potential``
        reads :math:`\pi` = ``source()`` ``(nb, 10)``, writes it into the copy (skipped when
        unchanged) and is differentiable w.r.t. :math:`\pi` as well as its inputs (through
        the joint torque regressor :math:`\tau = Y(q, \dot q, \ddot q)\pi`). This robot's
        model is never modified.

        Args:
            source: callable returning the current :math:`\pi`, e.g.
                :meth:`~hybridsmm.components.physical.InertialParameters.dynamic_parameters`.
        """
        robot = PinocchioRobot(self.model.copy(), urdf_path=self.urdf_path)
        robot._inertia_source = source
        robot._armature_source = self._armature_source
        return robot

    def with_armature(
        self, armature: Sequence[float] | np.ndarray | Callable[[], torch.Tensor]
    ) -> PinocchioRobot:
        r"""A robot on a private copy of this model with joint armature :math:`a`.

        The armature (a motor's rotor inertia :math:`J_r` reflected through a gear of ratio
        :math:`G`: :math:`a = G^2 J_r`) is Pinocchio's ``model.armature``; CRBA and ABA add it
        to the diagonal, :math:`M(q) = M_{\text{links}}(q) + \mathrm{diag}(a)`, so the fused
        ABA path stays one call. This robot's model is never modified.

        Args:
            armature: ``(nq,)`` non-negative values [kg·m² for revolute, kg for prismatic
                joints], or a callable returning the current ``(nq,)`` tensor (a learnable
                armature, e.g. :class:`~hybridsmm.components.physical.JointArmature`); ``aba`` and
                ``mass_matrix`` are then differentiable w.r.t. it
                (:math:`\partial\ddot q/\partial a_i = -M^{-1} e_i\,\ddot q_i`,
                :math:`\partial M/\partial a_i = e_i e_i^\top`).

        Raises:
            ShapeError: not ``nq`` finite non-negative values.
        """
        robot = PinocchioRobot(self.model.copy(), urdf_path=self.urdf_path)
        robot._inertia_source = self._inertia_source
        if callable(armature):
            robot._armature_source = armature
            return robot
        a = np.asarray(armature, dtype=float).reshape(-1)
        if a.shape != (self.nq,) or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ShapeError(
                f"armature must be {self.nq} finite non-negative values (one per joint "
                f"{list(self.joint_names)}), got {a.tolist()}"
            )
        robot.model.armature = a.copy()
        robot._data = robot.model.createData()
        robot._model_version += 1
        return robot

    def _parameters(self) -> torch.Tensor | None:
        r"""The current :math:`\pi` for a learnable-inertia robot, else None."""
        return None if self._inertia_source is None else self._inertia_source()

    def _armature_values(self) -> torch.Tensor | None:
        """The current armature ``(nq,)`` for a learnable-armature robot, else None."""
        return None if self._armature_source is None else self._armature_source()

    def _sync(self, pi: torch.Tensor | None, armature: torch.Tensor | None = None) -> None:
        r"""Write :math:`\pi` ``(nb, 10)`` and the armature ``(nq,)`` into the private model
        (each skipped when unchanged)."""
        if armature is not None:
            if self._armature_source is None:
                raise ShapeError(
                    "an armature was passed to a robot that does not own its model; use "
                    "robot.with_armature(source)"
                )
            a = armature.detach().to("cpu", torch.float64).numpy().reshape(-1)
            if self._synced_armature is None or not np.array_equal(a, self._synced_armature):
                self.model.armature = a.copy()
                self._synced_armature = a.copy()
                self._model_version += 1
        if pi is None:
            return
        if self._inertia_source is None:  # never write into a model the user owns
            raise ShapeError(
                "inertial parameters were passed to a robot that does not own its model; "
                "use robot.with_inertial_parameters(source)"
            )
        p = pi.detach().to("cpu", torch.float64).numpy()
        if self._synced is not None and np.array_equal(p, self._synced):
            return
        for k in range(p.shape[0]):
            self.model.inertias[k + 1] = pin.Inertia.FromDynamicParameters(p[k])
        self._synced = p.copy()
        self._model_version += 1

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
            if self._pool is None or self._pool_version != self._model_version:
                self._pool = pin.ModelPool(m, 1)
                self._pool_version = self._model_version
            # one C++ call for the batch, on one thread (columns are samples)
            # (one sample comes back as a vector: the result is reshaped, not transposed)
            out = pin.abaInParallel(1, self._pool, qp.T, v.T, tau.T)
            return np.array(out.T, copy=True).reshape(q.shape[0], n)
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

    def _np_crba_jacobian(self, q):
        """``[b, i, j, k] = ∂M_ij/∂q_k``: RNEA derivatives at unit accelerations minus ∂g."""
        m, d = self.model, self._data
        qp = self._pin_batch(q)
        n = self.nq
        zero, eye = np.zeros(n), np.eye(n)
        out = np.empty((q.shape[0], n, n, n))
        for b in range(q.shape[0]):
            dg = pin.computeGeneralizedGravityDerivatives(m, d, qp[b]).copy()
            for j in range(n):
                dtau_dq, _, _ = pin.computeRNEADerivatives(m, d, qp[b], zero, eye[j])
                out[b, :, j, :] = dtau_dq - dg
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

    def _np_regressors(self, q, v, a):
        """Joint torque regressors :math:`Y(q, \\dot q, \\ddot q)` per sample, ``(B, nq, 10 nb)``."""
        m, d = self.model, self._data
        qp = self._pin_batch(q)
        out = np.empty((q.shape[0], self.nq, 10 * (m.njoints - 1)))
        for k in range(q.shape[0]):
            out[k] = pin.computeJointTorqueRegressor(m, d, qp[k], v[k], a[k])
        return out

    def joint_torque_regressor(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        r"""Pinocchio's joint torque regressor per sample: :math:`\tau = Y(q, \dot q, \ddot q)
        \pi` with :math:`\pi` :meth:`dynamic_parameters` flattened (body-major).

        Args:
            q: positions ``(B, nq)`` (NumPy, float64).
            v: velocities ``(B, nq)``.
            a: accelerations ``(B, nq)``.

        Returns:
            :math:`Y` ``(B, nq, 10 nb)``; it depends on the kinematic tree only, not on the
            model's inertias.
        """
        q, v, a = (np.asarray(t, dtype=float).reshape(-1, self.nq) for t in (q, v, a))
        return self._np_regressors(q, v, a)

    def _np_potential_regressor(self, q):
        """:math:`r(q)` with :math:`V = r(q)^\\top \\pi`, per sample, ``(B, 10 nb)``."""
        m, d = self.model, self._data
        qp = self._pin_batch(q)
        out = np.empty((q.shape[0], 10 * (m.njoints - 1)))
        for k in range(q.shape[0]):
            out[k] = pin.computePotentialEnergyRegressor(m, d, qp[k])
        return out

    # ------------------------------------------------------------------ torch API
    def _check(self, name: str, t: torch.Tensor) -> torch.Tensor:
        """Validate ``t`` and apply the bridge's dtype rule: floating inputs keep their dtype
        (the result has it), bool/integer inputs are read as float64 (never truncated)."""
        if not isinstance(t, torch.Tensor):
            raise ShapeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if t.is_complex():
            raise InvalidValueError(f"{name} has complex dtype {t.dtype}; pass a real tensor")
        if t.ndim == 0 or t.shape[-1] != self.nq:
            raise ShapeError(
                f"{name} has shape {tuple(t.shape)}; expected (..., {self.nq}) for this "
                f"robot (joints {list(self.joint_names)})"
            )
        if not t.is_floating_point():
            return t.to(torch.float64)
        if not torch.isfinite(t).all():
            raise NonFiniteError(f"{name} contains NaN or Inf; check the state fed to the model")
        return t

    def aba(self, q: torch.Tensor, v: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """Forward dynamics :math:`\\ddot q = M(q)^{-1}(\\tau - C(q,\\dot q)\\dot q - g(q))`.

        Args:
            q: positions ``(..., nq)`` [rad or m].
            v: velocities ``(..., nq)`` [rad/s or m/s].
            tau: generalised forces ``(..., nq)`` [N·m or N].

        Returns:
            accelerations ``(..., nq)``; differentiable w.r.t. all three inputs.
        """
        q, v, tau = (self._check(n, t) for n, t in (("q", q), ("v", v), ("tau", tau)))
        q, v, tau = _broadcast(q, v, tau)
        return ABA.apply(self, q, v, tau, self._parameters(), self._armature_values())

    def aba_derivatives(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        r"""Forward dynamics and its analytic first derivatives for a batch, in numpy.

        The fast path of trajectory optimisation and MPC (no autograd):
        :math:`\ddot q = \mathrm{ABA}(q, \dot q, \tau)` with
        :math:`\partial\ddot q/\partial q`, :math:`\partial\ddot q/\partial\dot q` from
        Pinocchio's ``computeABADerivatives`` and :math:`\partial\ddot q/\partial\tau = M^{-1}`,
        one C++ call per sample; learnable inertial parameters and armature are used at
        their current values.

        Args:
            q: ``(B, nq)`` positions [rad or m] (minimal coordinates).
            v: ``(B, nq)`` velocities.
            tau: ``(B, nq)`` generalised forces [N·m or N].

        Returns:
            ``a (B, nq)``, ``da_dq (B, nq, nq)``, ``da_dv (B, nq, nq)``, ``Minv (B, nq, nq)``
            (fresh arrays, float64).
        """
        self._sync(self._parameters(), self._armature_values())
        args = [np.ascontiguousarray(np.asarray(t, dtype=np.float64)) for t in (q, v, tau)]
        return self._np_aba(*args, derivatives=True)

    def aba_values(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """:meth:`aba_derivatives` without the derivatives: ``a (B, nq)`` in numpy."""
        self._sync(self._parameters(), self._armature_values())
        args = [np.ascontiguousarray(np.asarray(t, dtype=np.float64)) for t in (q, v, tau)]
        return self._np_aba(*args, derivatives=False)

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """Joint-space inertia matrix :math:`M(q)` (CRBA), ``(..., nq, nq)`` [kg, kg·m²]."""
        q = self._check("q", q)
        return CRBA.apply(self, q, self._parameters(), self._armature_values())

    def coriolis(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Coriolis and centrifugal force :math:`C(q,\\dot q)\\dot q`, ``(..., nq)``."""
        q, v = self._check("q", q), self._check("v", v)
        q, v = _broadcast(q, v)
        return Coriolis.apply(self, q, v, self._parameters())

    def gravity(self, q: torch.Tensor) -> torch.Tensor:
        """Generalised gravity :math:`g(q) = \\nabla V(q)`, ``(..., nq)``."""
        q = self._check("q", q)
        return Gravity.apply(self, q, self._parameters())

    def potential(self, q: torch.Tensor) -> torch.Tensor:
        """Gravitational potential energy :math:`V(q)` [J], ``(...)``."""
        q = self._check("q", q)
        return Potential.apply(self, q, self._parameters())

    def selection_matrix(self, actuated: Sequence[str]) -> np.ndarray:
        """``(nq, nu)`` matrix with a 1 at (joint, actuator) for each actuated joint name."""
        S = np.zeros((self.nq, len(actuated)))
        for j, name in enumerate(actuated):
            S[self.joint_index(name), j] = 1.0
        return S


def pinocchio_modules(module: torch.nn.Module) -> list[str]:
    """Names (and classes) of the submodules of ``module`` that hold a
    :class:`PinocchioRobot`: the terms computed by Pinocchio, whose autograd Functions run
    NumPy code that neither :func:`torch.func.vmap` nor :func:`torch.compile` can trace.

    Returns:
        e.g. ``["mass (PinocchioMassMatrix)"]``; empty for a model without such terms.
    """
    return [
        f"{name or '<root>'} ({type(m).__name__})"
        for name, m in module.named_modules()
        if any(isinstance(v, PinocchioRobot) for v in vars(m).values())
    ]
