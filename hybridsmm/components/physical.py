r"""Rigid-body terms with learnable, physically consistent inertial parameters.

The rigid-body dynamics of a URDF are linear in the inertial parameters of its bodies.
Body :math:`k` (the links a joint moves, expressed in the joint frame) has

.. math::

    \pi_k = [m,\ m c_x,\ m c_y,\ m c_z,\ I_{xx},\ I_{xy},\ I_{yy},\ I_{xz},\ I_{yz},\ I_{zz}]

(Pinocchio's order; mass [kg], first moment [kg·m], rotational inertia about the frame
origin [kg·m²]), and :math:`\tau = Y(q, \dot q, \ddot q)\,\pi` with Pinocchio's joint torque
regressor :math:`Y`. So :math:`g(q) = Y(q,0,0)\pi`, :math:`M(q)e_j = Y(q,0,e_j)\pi - g(q)`,
:math:`C(q,\dot q)\dot q = Y(q,\dot q,0)\pi - g(q)`, and derivatives w.r.t. :math:`\pi` are
regressor products.

A body is physically consistent (positive mass, positive-definite inertia obeying the
triangle inequalities) iff its pseudo-inertia is positive definite (Wensing et al. 2017):

.. math::

    J_k = \begin{bmatrix} \tfrac12 \mathrm{tr}(I)\,\mathbb 1 - I & h \\ h^\top & m
    \end{bmatrix} \succ 0, \qquad h = m c .

:class:`InertialParameters` keeps every learnable body consistent by construction:

* ``"log_cholesky"`` (default): :math:`J_k = U U^\top` with :math:`U` upper triangular,
  diagonal :math:`e^{\theta}` (Rucker & Wensing 2022): 10 free numbers per body;
* ``"scale"``: :math:`\pi_k = e^{s_k}\pi_k^0`: one positive factor per body, which scales
  mass and inertia together and keeps the centre of mass (how
  :func:`~hybridsmm.urdf_tools.perturb_urdf` makes a wrong URDF).

Both start at the URDF's values, or (``start="kinematic"``) at a guess from the kinematic
tree alone: the model then knows the joints' axes and offsets, not the bodies' inertias. :class:`PhysicalMassMatrix` and :class:`PhysicalPotential`
share one :class:`InertialParameters`; with a constant input matrix the model then uses one
fused ABA call per sample whose backward gives :math:`\partial\ddot q/\partial\pi =
-M^{-1}Y(q,\dot q,\ddot q)`. The user's ``pinocchio.Model`` is never modified: a copy
holds the current parameters.

>>> import hybridsmm as hs
>>> wrong = hs.systems.from_urdf("furuta_wrong.urdf")              # doctest: +SKIP
>>> model = hs.from_urdf(wrong, mass="physical", potential="physical",
...                      dissipation="learned", physical="scale")  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from ..exceptions import ShapeError, UnknownNameError, URDFError
from ..pinocchio import PinocchioRobot
from .mass_matrix import PinocchioMassMatrix
from .potential import PinocchioPotential

__all__ = [
    "InertialParameters",
    "JointArmature",
    "ArmatureMassMatrix",
    "PhysicalMassMatrix",
    "PhysicalPotential",
    "PARAMETERIZATIONS",
    "INERTIA_STARTS",
    "pi_of_theta",
    "point_mass_part",
    "pseudo_inertia",
]

#: valid ``parameterization`` values of :class:`InertialParameters`
PARAMETERIZATIONS = ("log_cholesky", "scale")
#: valid ``start`` values of :class:`InertialParameters`
INERTIA_STARTS = ("urdf", "kinematic")

# entries of U (row-major 4x4) filled by [exp(θ_0..3) on the diagonal, θ_4..9 above it]
_U_SLOTS = (0, 5, 10, 15, 1, 2, 3, 6, 7, 11)
_I_ROWS, _I_COLS = (0, 0, 1, 0, 1, 2), (0, 1, 1, 2, 2, 2)  # I_xx, I_xy, I_yy, I_xz, I_yz, I_zz


def pseudo_inertia(pi: torch.Tensor) -> torch.Tensor:
    r"""Pseudo-inertia :math:`J(\pi)`, ``(..., 10) -> (..., 4, 4)``."""
    m, h = pi[..., 0], pi[..., 1:4]
    eye = torch.eye(3, dtype=pi.dtype)
    inertia = torch.zeros(*pi.shape[:-1], 3, 3, dtype=pi.dtype)
    inertia[..., _I_ROWS, _I_COLS] = pi[..., 4:]
    inertia[..., _I_COLS, _I_ROWS] = pi[..., 4:]
    tr = inertia.diagonal(dim1=-2, dim2=-1).sum(-1)
    sigma = 0.5 * tr[..., None, None] * eye - inertia
    top = torch.cat([sigma, h.unsqueeze(-1)], -1)
    bottom = torch.cat([h, m.unsqueeze(-1)], -1).unsqueeze(-2)
    return torch.cat([top, bottom], -2)


def _pi_from_pseudo_inertia(J: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`pseudo_inertia`: :math:`I = \\mathrm{tr}(\\Sigma)\\mathbb 1 - \\Sigma`."""
    sigma = J[..., :3, :3]
    tr = sigma.diagonal(dim1=-2, dim2=-1).sum(-1)
    inertia = tr[..., None, None] * torch.eye(3, dtype=J.dtype) - sigma
    return torch.cat(
        [J[..., 3, 3].unsqueeze(-1), J[..., :3, 3], inertia[..., _I_ROWS, _I_COLS]], -1
    )


def point_mass_part(pi: torch.Tensor) -> torch.Tensor:
    r"""The point-mass part of inertial parameters ``(..., 10) -> (..., 10)``: the mass and
    first moment, and the parallel-axis inertia :math:`m(\lvert c\rvert^2 \mathbb 1 -
    cc^\top)` of the mass at the centre of mass :math:`c = h/m` (Pinocchio's order);
    ``pi - point_mass_part(pi)`` is the rotational inertia about the centre of mass."""
    m, h = pi[..., :1], pi[..., 1:4]
    c = h / m.clamp_min(1e-300)
    eye = torch.eye(3, dtype=pi.dtype)
    par = m[..., None] * (
        c.pow(2).sum(-1)[..., None, None] * eye - c[..., :, None] * c[..., None, :]
    )
    return torch.cat([pi[..., :4], par[..., _I_ROWS, _I_COLS]], -1)


def pi_of_theta(theta: torch.Tensor) -> torch.Tensor:
    r"""Inertial parameters ``(n, 10)`` of log-Cholesky parameters ``(n, 10)``:
    :math:`J = UU^\top`, :math:`U` upper triangular with diagonal :math:`e^{\theta_{0..3}}`
    (differentiable; every value is a physically consistent body)."""
    vals = torch.cat([theta[:, :4].exp(), theta[:, 4:]], -1)
    U = (
        torch.zeros(theta.shape[0], 16, dtype=theta.dtype)
        .index_copy(1, torch.tensor(_U_SLOTS), vals)
        .reshape(-1, 4, 4)
    )
    return _pi_from_pseudo_inertia(U @ U.transpose(-1, -2))


def _theta_of(J: torch.Tensor) -> torch.Tensor:
    """The log-Cholesky parameters ``(n, 10)`` of positive-definite pseudo-inertias
    ``(n, 4, 4)``: :math:`J = UU^\top`, :math:`U` upper triangular."""
    flip = torch.flip(torch.eye(4, dtype=torch.float64), [0])
    U = flip @ torch.linalg.cholesky(flip @ J @ flip) @ flip  # upper, J = U Uᵀ
    flat = U.reshape(J.shape[0], 16)[:, list(_U_SLOTS)]
    return torch.cat([flat[:, :4].log(), flat[:, 4:]], -1)


class InertialParameters(nn.Module):
    r"""Learnable inertial parameters :math:`\pi` of a robot's bodies (module docstring).

    Args:
        robot: the :class:`~hybridsmm.pinocchio.PinocchioRobot` whose URDF values
            are the starting point (its model is copied, never modified).
        parameterization: ``"log_cholesky"`` or ``"scale"``.
        bodies: joint or link names of the bodies to learn (default: every body with
            mass; with ``start="kinematic"`` every body); the others stay at their URDF
            values.
        start: where the learned bodies start: ``"urdf"`` (the URDF's inertias) or
            ``"kinematic"`` (a guess from the kinematic tree alone, 1 kg spheres on the
            links' segments, :meth:`~hybridsmm.pinocchio.PinocchioRobot.kinematic_inertia_guess`:
            the model then uses the URDF's joint axes and offsets but none of its masses,
            centres of mass or inertias).

    Attributes:
        robot: a private robot copy whose dynamics use the current parameters.
        body_names: link name of the body each joint moves, in joint order.
        learnable_mask: ``(nb,)`` True for learned bodies.

    Raises:
        UnknownNameError: unknown parameterization, start or body name (lists the valid
            ones).
        URDFError: a learned body whose URDF pseudo-inertia is not positive definite
            (``"log_cholesky"`` only; use ``"scale"`` or give it a non-degenerate inertia).
    """

    def __init__(
        self,
        robot: PinocchioRobot,
        parameterization: str = "log_cholesky",
        bodies: Sequence[str] | None = None,
        start: str = "urdf",
    ):
        super().__init__()
        if parameterization not in PARAMETERIZATIONS:
            raise UnknownNameError(
                f"unknown inertial parameterization {parameterization!r}; valid: "
                f"{list(PARAMETERIZATIONS)}"
            )
        if start not in INERTIA_STARTS:
            raise UnknownNameError(
                f"unknown inertia start {start!r}; valid: {list(INERTIA_STARTS)}"
            )
        pi0 = robot.dynamic_parameters()
        self.parameterization = parameterization
        self.start = start
        self.joint_names = robot.joint_names
        self.body_names = robot.body_names
        learn = pi0[:, 0] > 0 if start == "urdf" else np.ones(len(pi0), dtype=bool)
        if bodies is not None:
            valid = set(self.joint_names) | set(self.body_names)
            unknown = [b for b in bodies if b not in valid]
            if unknown:
                raise UnknownNameError(
                    f"bodies {unknown} not in the robot; joints {list(self.joint_names)}, "
                    f"links {list(self.body_names)}"
                )
            chosen = np.array(
                [
                    j in bodies or b in bodies
                    for j, b in zip(self.joint_names, self.body_names, strict=True)
                ]
            )
            learn &= chosen
        if start == "kinematic":  # the learned bodies forget the URDF's inertias
            pi0[learn] = robot.kinematic_inertia_guess()[learn]
        self.learnable_mask = tuple(bool(b) for b in learn)
        self.register_buffer("pi0", torch.from_numpy(pi0.copy()))
        idx = torch.nonzero(torch.from_numpy(learn)).flatten()
        self.register_buffer("_learn_idx", idx, persistent=False)
        if parameterization == "scale":
            self.log_scale = nn.Parameter(torch.zeros(len(idx), dtype=torch.float64))
        else:
            J0 = pseudo_inertia(self.pi0[idx])
            eig = torch.linalg.eigvalsh(J0)
            bad = [self.body_names[int(i)] for i, e in zip(idx, eig, strict=True) if e[0] <= 0]
            if bad:
                raise URDFError(
                    f"bodies {bad} have a pseudo-inertia that is not positive definite "
                    f"(eigenvalues {eig.tolist()}): a point mass or a body violating the "
                    "triangle inequality; use parameterization='scale' or fix their inertia"
                )
            self.theta = nn.Parameter(_theta_of(J0))
        self._robot = robot.with_inertial_parameters(self.dynamic_parameters)
        # a naive start is put in the data's units by hybridsmm.scaling.calibrate (one
        # positive factor per learned body, fitted by least squares)
        self.from_data = start == "kinematic"

    @torch.no_grad()
    def scale_bodies(self, mass_factors, inertia_factors=None) -> None:
        r"""Rescale each learned body ``(n_learned,)`` factors, in the joint order of the
        learned bodies; clears ``from_data``.

        ``mass_factors`` :math:`a_k` scale the mass and first moment (the centre of mass
        stays), ``inertia_factors`` :math:`b_k` the rotational inertia about the centre of
        mass: :math:`m \leftarrow a m`, :math:`I_c \leftarrow b I_c`. Without
        ``inertia_factors`` the body scales as a whole (:math:`b = a`). Positive factors keep
        a consistent body consistent. The ``"scale"`` parameterization takes whole-body
        factors only.

        Raises:
            ShapeError: not one finite positive factor per learned body, or inertia factors
                for the ``"scale"`` parameterization.
        """
        n = len(self._learn_idx)

        def factors(values, what):
            f = torch.as_tensor(values, dtype=torch.float64).reshape(-1)
            if f.shape != (n,) or not bool(torch.isfinite(f).all()) or bool((f <= 0).any()):
                raise ShapeError(
                    f"need {n} finite positive {what} (one per learned body), got {f.tolist()}"
                )
            return f

        a = factors(mass_factors, "mass factors")
        b = a if inertia_factors is None else factors(inertia_factors, "inertia factors")
        if self.parameterization == "scale":
            if inertia_factors is not None and not torch.equal(a, b):
                raise ShapeError("the 'scale' parameterization scales whole bodies only")
            self.log_scale.add_(a.log().to(self.log_scale.dtype))
        else:
            pi = self._learned().double()
            m, h = pi[:, :1], pi[:, 1:4]
            par = point_mass_part(pi)[:, 4:]
            rot = pi[:, 4:] - par
            new = torch.cat(
                [a[:, None] * m, a[:, None] * h, a[:, None] * par + b[:, None] * rot], -1
            )
            self.theta.copy_(_theta_of(pseudo_inertia(new)).to(self.theta.dtype))
        self.from_data = False

    @torch.no_grad()
    def set_log_cholesky(self, theta) -> None:
        r"""Set the learned bodies' log-Cholesky parameters ``(n_learned, 10)``
        (:func:`~hybridsmm.components.physical.pi_of_theta`; ``"log_cholesky"`` only); clears ``from_data``.

        Raises:
            ShapeError: wrong shape, non-finite values or the ``"scale"`` parameterization.
        """
        t = torch.as_tensor(theta, dtype=torch.float64)
        if self.parameterization == "scale":
            raise ShapeError("the 'scale' parameterization learns factors, not parameters")
        if t.shape != tuple(self.theta.shape) or not bool(torch.isfinite(t).all()):
            raise ShapeError(f"need {tuple(self.theta.shape)} finite values, got {tuple(t.shape)}")
        self.theta.copy_(t.to(self.theta.dtype))
        self.from_data = False

    @torch.no_grad()
    def set_learned_parameters(self, pi) -> None:
        r"""Set the learned bodies' :math:`\pi` ``(n_learned, 10)`` (``"log_cholesky"``
        only); clears ``from_data``.

        Raises:
            ShapeError: wrong shape, non-finite values, a body whose pseudo-inertia is not
                positive definite, or the ``"scale"`` parameterization.
        """
        n = len(self._learn_idx)
        p = torch.as_tensor(pi, dtype=torch.float64)
        if self.parameterization == "scale":
            raise ShapeError("the 'scale' parameterization learns factors, not parameters")
        if p.shape != (n, 10) or not bool(torch.isfinite(p).all()):
            raise ShapeError(f"need ({n}, 10) finite inertial parameters, got {tuple(p.shape)}")
        J = pseudo_inertia(p)
        if not bool((torch.linalg.eigvalsh(J)[:, 0] > 0).all()):
            raise ShapeError("every body's pseudo-inertia must be positive definite")
        self.theta.copy_(_theta_of(J).to(self.theta.dtype))
        self.from_data = False

    @property
    def robot(self) -> PinocchioRobot:
        """Robot whose ``aba``/``mass_matrix``/... use the current parameters."""
        return self._robot

    def _learned(self) -> torch.Tensor:
        if self.parameterization == "scale":
            return self.log_scale.exp().unsqueeze(-1) * self.pi0[self._learn_idx]
        return pi_of_theta(self.theta)

    def dynamic_parameters(self) -> torch.Tensor:
        r"""Current :math:`\pi`, ``(nb, 10)`` (differentiable w.r.t. the parameters)."""
        return self.pi0.index_copy(0, self._learn_idx, self._learned())

    def forward(self) -> torch.Tensor:
        return self.dynamic_parameters()

    def masses(self) -> torch.Tensor:
        """Body masses [kg], ``(nb,)``."""
        return self.dynamic_parameters()[:, 0]

    def centers_of_mass(self) -> torch.Tensor:
        """Centres of mass in the joint frames [m], ``(nb, 3)`` (zero for massless bodies)."""
        pi = self.dynamic_parameters()
        return pi[:, 1:4] / pi[:, :1].clamp_min(1e-300)

    def pseudo_inertias(self) -> torch.Tensor:
        """:math:`J_k`, ``(nb, 4, 4)``; positive definite for every learned body."""
        return pseudo_inertia(self.dynamic_parameters())

    def summary(self) -> dict[str, dict]:
        """Per-body ``mass``, ``com`` and ``learned`` flag (JSON-serialisable)."""
        with torch.no_grad():
            m, c = self.masses(), self.centers_of_mass()
        return {
            name: {"mass": float(m[k]), "com": c[k].tolist(), "learned": self.learnable_mask[k]}
            for k, name in enumerate(self.body_names)
        }


class PhysicalMassMatrix(PinocchioMassMatrix):
    r"""Rigid-body :math:`M(q)` (CRBA) and :math:`C(q,\dot q)\dot q` (RNEA) whose inertial
    parameters are learned (module docstring); differentiable w.r.t. :math:`q, \dot q` and
    :math:`\pi`.

    Args:
        parameters: the :class:`InertialParameters`; share it with a
            :class:`PhysicalPotential` so that both terms (and the fused ABA path) agree.
    """

    def __init__(self, parameters: InertialParameters):
        super().__init__(parameters.robot)
        self.inertial = parameters


class PhysicalPotential(PinocchioPotential):
    r"""Gravitational :math:`V(q) = r(q)^\top\pi` and :math:`\nabla V = g(q) = Y(q,0,0)\pi`
    with learned inertial parameters (share the :class:`InertialParameters` with
    :class:`PhysicalMassMatrix`)."""

    def __init__(self, parameters: InertialParameters):
        super().__init__(parameters.robot)
        self.inertial = parameters


class JointArmature(nn.Module):
    r"""Joint armature :math:`a \ge 0` ``(nq,)``: a motor's rotor inertia reflected through
    its gear, :math:`a_i = G_i^2 J_{r,i}` [kg·m² (kg for prismatic joints)], the term a URDF
    has no field for. It adds to the diagonal of the mass matrix,
    :math:`M(q) = M_{\text{links}}(q) + \mathrm{diag}(a)`.

    Known (a buffer) or learnable, :math:`a_i = e^{\theta_i} > 0` (a positive term whose
    log moves at the optimiser's rate, so it can grow by orders of magnitude where a
    softplus residual near zero cannot). A learnable armature built without values has
    ``from_data = True``: :func:`hybridsmm.scaling.calibrate` then sets its start from the
    training data by least squares.

    Args:
        nq: number of joints.
        values: ``(nq,)`` known values or the learnable start (default: from the data).
        learnable: learn :math:`a` (joints whose start is 0 start at a small positive value).

    Raises:
        ShapeError: not ``nq`` finite non-negative values.
    """

    def __init__(self, nq: int, values: Sequence[float] | None = None, learnable: bool = False):
        super().__init__()
        self.nq = int(nq)
        self.from_data = values is None and learnable
        a = torch.zeros(self.nq, dtype=torch.float64)
        if values is not None:
            a = torch.as_tensor(np.asarray(values, dtype=float), dtype=torch.float64).reshape(-1)
            if a.numel() == 1:
                a = a.expand(self.nq).clone()
        if a.shape != (self.nq,) or not bool((torch.isfinite(a) & (a >= 0)).all()):
            raise ShapeError(
                f"armature must be {self.nq} finite non-negative values, got {a.tolist()}"
            )
        self.learnable = bool(learnable)
        if self.learnable:
            floor = max(float(a.max()), 1.0) * 1e-6
            self.log_armature = nn.Parameter(a.clamp_min(floor).log())
        else:
            self.register_buffer("_armature", a.clone())

    def values(self) -> torch.Tensor:
        """Current :math:`a`, ``(nq,)`` (differentiable w.r.t. the parameters)."""
        return self.log_armature.exp() if self.learnable else self._armature

    def set_values(self, values) -> None:
        """Set a learnable armature's current value (clamped to be positive)."""
        if not self.learnable:
            raise ShapeError("this armature is fixed; build it with learnable=True")
        a = torch.as_tensor(values, dtype=torch.float64).reshape(-1)
        if a.shape != (self.nq,) or not bool(torch.isfinite(a).all()):
            raise ShapeError(f"armature must be {self.nq} finite values, got {a.tolist()}")
        floor = max(float(a.abs().max()), 1.0) * 1e-6
        with torch.no_grad():
            self.log_armature.copy_(a.clamp_min(floor).log().to(self.log_armature.dtype))
        self.from_data = False

    def forward(self) -> torch.Tensor:
        return self.values()


class ArmatureMassMatrix(PinocchioMassMatrix):
    r""":math:`M(q) = M_{\text{links}}(q) + \mathrm{diag}(a)` from a URDF plus a
    :class:`JointArmature`, through Pinocchio's ``model.armature`` (CRBA and ABA add it), so
    a model with a Pinocchio potential on its ``robot`` keeps the fused ABA path;
    :math:`C(q,\dot q)\dot q` is the links' (the armature is constant). Differentiable
    w.r.t. a learnable armature (:math:`\partial\ddot q/\partial a = -M^{-1}
    \mathrm{diag}(\ddot q)`).

    Args:
        robot: the URDF's :class:`~hybridsmm.pinocchio.PinocchioRobot` (its own armature,
            if any, is replaced; its model is never modified).
        armature: the :class:`JointArmature`.

    Attributes:
        robot: a private robot copy whose dynamics include the armature; build the
            potential on it (``PinocchioPotential(mass.robot)``) for the fused path.
    """

    def __init__(self, robot: PinocchioRobot, armature: JointArmature):
        if armature.nq != robot.nq:
            raise ShapeError(f"armature has nq={armature.nq}, the robot nq={robot.nq}")
        source = armature.values if armature.learnable else armature.values().numpy()
        super().__init__(robot.with_armature(source))
        self.armature = armature
