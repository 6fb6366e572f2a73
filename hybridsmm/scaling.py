r"""Scale-free learning: data-derived normalisation of every learned network of a model.

A fully learned SMM-C is only defined up to a common scale of :math:`(M, V, B, \tilde F)`,
and the units of the data (rad or m, N or an actuator's command) set how large each term
must be. A fixed initialisation is therefore right for one system and wrong for the next:
:math:`\partial\ddot q/\partial u` can start 1000× off. :func:`calibrate` removes the units
once, from the training data, before training:

* inputs of every network are standardised, :math:`\hat q = (q - \mu_q)/\ell`,
  :math:`\hat{\dot q} = (\dot q - \mu_{\dot q})/s_{\dot q}`, :math:`\hat u = u / s_u` (angles
  fed as :math:`(\cos q, \sin q)` are left as they are, with :math:`\ell = 1` rad);
* a learned mass matrix starts at :math:`M_0 \approx \mathrm{diag}\big(1/(s_{\ddot q,i}\,
  \ell_i)\big)`: with a potential of unit energy scale, gravity-like forces
  :math:`\partial V/\partial q_i \sim 1/\ell_i` then give accelerations of the data's size
  :math:`s_{\ddot q,i}` (the scale of :math:`(M, V, B, \tilde F)` is fixed by choosing the
  energy unit);
* every learned force term is scaled to the generalised-force scale of the data under the
  model's own (initial or known) mass matrix, :math:`s_{\tau,i} = \mathrm{rms}\big((M_0(q)
  \ddot q)_i\big)`; a learned :math:`B` to :math:`s_{\tau,i}/s_{u,j}`; a learned potential to
  :math:`\bar{s_\tau \ell}`; a black-box network's output to :math:`s_{\ddot q}`.

* a learned mass matrix beside *known* force terms (a URDF's gravity or input matrix) is
  then rescaled by one factor :math:`\kappa`, :math:`\kappa M_0 \ddot q \approx Bu +
  \tilde F - \nabla V` over the data (known terms only; a reduced-major-axis fit): those
  terms fix the energy unit, which the rule above chooses freely only when nothing is
  known;
* a positive-semidefinite mass residual on a known mass matrix starts at 1 % of the known
  diagonal, :math:`\Delta M_0 \approx 10^{-2}\,\mathrm{diag}(M_{\text{known}})` (not at
  :math:`\approx 10^{-9}` of it);
* learnable physical actuator terms marked ``from_data`` (a gear, armature or friction that
  the URDF does not give, :func:`hybridsmm.builders.from_urdf` with ``input="gear"``,
  ``armature="learnable"`` or ``dissipation="friction_from_data"``) start at the linear
  least-squares fit of the manipulator equation, which is linear in them: per joint
  :math:`i` (actuator :math:`j`),

  .. math::

      a_i \ddot q_i + b_i \dot q_i + c_i \tanh(\dot q_i/s) - G_j u_j
      = -\big(M_0(q)\ddot q + C\dot q + \nabla V - \tilde F_0 - B_0 u\big)_i,

  with every *other* term (subscript 0) at its current value, evaluated at the midpoint
  of each transition with :math:`\ddot q = (\dot q' - \dot q)/\Delta t` (second order in
  :math:`\Delta t`); every learnable gear, armature and friction coefficient of the model
  joins that fit, and the results are clamped to stay physical (positive :math:`a, b, c`,
  gear sign kept);
* learned inertial parameters started from the kinematic tree alone
  (:class:`~hybridsmm.components.physical.InertialParameters` with ``start="kinematic"``)
  are first scaled per body, one factor of the mass and one of the rotational inertia about
  the centre of mass, by non-negative least squares on the same equation (linear in them).

Accelerations are estimated from the data as :math:`(\dot q' - \dot q)/\Delta t`. Scaling an
input or a coordinate of the data by a constant then leaves the normalised problem, and so
the training, unchanged (tested: ``u`` logged ×1 and ×500 train to the same predictions).
Known (URDF) terms hold no network and are left alone; a learned residual on a known term
gets the known term's force scale.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch

from .angles import state_difference, wrap_state
from .components import (
    ArmatureMassMatrix,
    CholeskyMassMatrixNet,
    DissipationNet,
    ForceNet,
    GramMassMatrixNet,
    InertialParameters,
    InputMatrixNet,
    JointArmature,
    JointFriction,
    PotentialNet,
    SelectionInputMatrix,
    ZeroDissipation,
    ZeroPotential,
)
from .components.physical import pi_of_theta, point_mass_part
from .exceptions import DataError
from .models import BlackBoxModel, DynamicsModel, StructuredMechanicalModel

__all__ = ["DataScales", "calibrate", "is_calibrated", "fit_physical_terms"]

_log = logging.getLogger(__name__)

#: a scale below this fraction of the largest scale of its kind is replaced by that
#: largest scale (a coordinate the data never moves carries no information about its size)
_REL_FLOOR = 1e-6
#: a learned force term is scaled to at least this fraction of the data's whole generalised
#: force, so a nearly exact known model still leaves its residual room to learn
_RESIDUAL_FLOOR = 1e-3
#: samples used to estimate the force scales (all of a smaller data set)
_MAX_SAMPLES = 8192
#: start of a PSD mass residual on a known mass matrix, relative to the known diagonal
_PSD_RESIDUAL_START = 1e-2


@dataclass(frozen=True)
class DataScales:
    r"""Per-coordinate statistics of a training set (float64 tensors).

    Attributes:
        q_shift: ``(nq,)`` mean position (0 for periodic angles) [rad or m].
        q_scale: ``(nq,)`` length scale :math:`\ell` (std; 1 rad for periodic angles).
        v_shift: ``(nq,)`` mean velocity [rad/s or m/s].
        v_scale: ``(nq,)`` std of the velocity [rad/s or m/s].
        u_scale: ``(nu,)`` RMS input (no shift: :math:`B(q) u` stays linear in ``u``).
        a_scale: ``(nq,)`` std of the acceleration estimate :math:`(\dot q' - \dot q)/\Delta t`.
    """

    q_shift: torch.Tensor
    q_scale: torch.Tensor
    v_shift: torch.Tensor
    v_scale: torch.Tensor
    u_scale: torch.Tensor
    a_scale: torch.Tensor

    @classmethod
    def from_arrays(
        cls,
        x: torch.Tensor,
        u: torch.Tensor,
        x_next: torch.Tensor,
        dt: float,
        periodic: tuple[bool, ...] | None = None,
    ) -> DataScales:
        """Statistics of transitions ``x (n, 2nq)``, ``u (n, nu)``, ``x_next (n, 2nq)``.

        Args:
            periodic: ``(nq,)`` mask of angles the networks embed as ``(cos, sin)``.

        Raises:
            DataError: fewer than two samples, or non-finite statistics.
        """
        x, u, x_next = (torch.as_tensor(t).detach().to(torch.float64) for t in (x, u, x_next))
        n, nq = x.shape[0], x.shape[-1] // 2
        if n < 2:
            raise DataError(f"need at least 2 transitions to compute data scales, got {n}")
        q, v = x[:, :nq], x[:, nq:]
        a = (x_next[:, nq:] - v) / float(dt)
        per = torch.zeros(nq, dtype=torch.bool) if periodic is None else torch.tensor(periodic)
        q_shift = torch.where(per, 0.0, q.mean(0))
        q_scale = torch.where(per, 1.0, _floored(q.std(0)))
        out = cls(
            q_shift=q_shift,
            q_scale=q_scale,
            v_shift=v.mean(0),
            v_scale=_floored(v.std(0)),
            u_scale=_floored(u.pow(2).mean(0).sqrt()),
            a_scale=_floored(a.std(0)),
        )
        for name in ("q_shift", "q_scale", "v_shift", "v_scale", "u_scale", "a_scale"):
            if not bool(torch.isfinite(getattr(out, name)).all()):
                raise DataError(f"data scale {name} is not finite: {getattr(out, name).tolist()}")
        return out

    @classmethod
    def from_dataset(cls, dataset, periodic: tuple[bool, ...] | None = None) -> DataScales:
        """Statistics of a :class:`~hybridsmm.data.TransitionDataset` or of the one-step
        windows of a :class:`~hybridsmm.data.TrajectoryDataset`."""
        if hasattr(dataset, "x_next"):
            x, u, xn = dataset.x, dataset.u, dataset.x_next
        elif hasattr(dataset, "windows"):
            x0, us, tg = dataset.windows(1)
            x, u, xn = x0, us[:, 0], tg[:, 0]
        else:
            raise DataError(
                f"cannot compute data scales from a {type(dataset).__name__}; pass a "
                "TransitionDataset or TrajectoryDataset"
            )
        return cls.from_arrays(x, u, xn, dataset.dt, periodic)


def _floored(s: torch.Tensor) -> torch.Tensor:
    top = float(s.max()) if s.numel() else 1.0
    if not top > 0:
        return torch.ones_like(s)
    return torch.where(s > _REL_FLOOR * top, s, torch.full_like(s, top))


def _nets(model: DynamicsModel):
    """Every network-backed term of ``model`` (sums included), by kind."""
    for m in model.modules():
        if isinstance(m, _NET_TERMS):
            yield m
    if isinstance(model, BlackBoxModel):
        yield model


def is_calibrated(model: DynamicsModel) -> bool:
    """Whether :func:`calibrate` has set the scales of ``model``'s networks (False for a
    model without networks)."""
    nets = [m.net for m in _nets(model)]
    return bool(nets) and any(n.is_normalized for n in nets)


@torch.no_grad()
def calibrate(model: DynamicsModel, dataset, *, overwrite: bool = False) -> DataScales | None:
    r"""Set the normalisation of every learned network of ``model`` from ``dataset``.

    See the module docstring for the rules. Idempotent: a calibrated model is left as it is
    unless ``overwrite`` (which changes the function the model computes). The scales are
    buffers, saved and loaded with the ``state_dict``.

    Args:
        model: a :class:`~hybridsmm.models.StructuredMechanicalModel` or
            :class:`~hybridsmm.models.BlackBoxModel`.
        dataset: its training data (never the test set).
        overwrite: recalibrate an already calibrated model.

    Returns:
        the :class:`DataScales` used, or ``None`` when nothing was done (no networks, or
        already calibrated).

    Raises:
        DataError: data of another shape than the model's.
    """
    nets = list(_nets(model))
    nq, nu = model.nq, model.nu
    if dataset.nq != nq or dataset.nu != nu:
        raise DataError(f"data has nq={dataset.nq}, nu={dataset.nu}; the model nq={nq}, nu={nu}")
    if isinstance(model, StructuredMechanicalModel) and _has_from_data_terms(model):
        fit_physical_terms(model, dataset)
    if not nets or (is_calibrated(model) and not overwrite):
        return None
    periodic = _periodic_mask(nets, nq)
    s = DataScales.from_dataset(dataset, periodic)
    dtype = next((p.dtype for p in model.parameters()), torch.float64)
    if isinstance(model, BlackBoxModel):
        model.net.set_normalization(
            torch.cat([s.q_shift, s.v_shift, torch.zeros(nu, dtype=torch.float64)]),
            torch.cat([s.q_scale, s.v_scale, s.u_scale]),
            s.a_scale,
        )
        return s
    assert isinstance(model, StructuredMechanicalModel)
    x, u, xn = _samples(dataset)
    q = x[:, :nq].to(dtype)
    a = ((xn[:, nq:] - x[:, nq:]) / float(dataset.dt)).to(dtype)
    ell = s.q_scale
    # 1. learned mass matrices: inputs standardised, then rows scaled so that the (learned
    #    part of the) mass matrix starts at diag(1 / (s_a ell)) whatever its diag_init
    for m in nets:
        if isinstance(m, _MASS_NETS):
            m.net.set_normalization(s.q_shift, s.q_scale)
            if not m.psd:
                d = torch.diagonal(m.cholesky(q), dim1=-2, dim2=-1).abs().mean(0).double()
                target = 1.0 / torch.sqrt(s.a_scale * ell)
                m.set_row_scale(m.row_scale.double() * target / d)
    # 1b. a learned mass matrix beside known force terms (a URDF's gravity, a known input
    #     matrix): those fix the energy unit, so the mass matrix is rescaled by the one
    #     factor that matches them, κ M0 q̈ ≈ Bu + F̃ - ∇V over the data
    learned = [m for m in nets if isinstance(m, _MASS_NETS) and not m.psd]
    if learned and not _known(model.mass) and _has_known_force_terms(model):
        kappa = _mass_unit(model, x, u, xn, float(dataset.dt), dtype)
        if kappa is not None:
            for m in learned:
                m.set_row_scale(m.row_scale.double() * kappa**0.5)
    # 2. generalised-force scale of the data under the model's own mass matrix
    M0 = model.mass.mass_matrix(q)
    for m in nets:  # a PSD residual on a known mass matrix starts at 1 % of its diagonal
        if isinstance(m, CholeskyMassMatrixNet) and m.psd:
            d = torch.diagonal(m.mass_matrix(q), dim1=-2, dim2=-1).mean(0).double()
            known = torch.diagonal(M0, dim1=-2, dim2=-1).mean(0).double() - d
            if bool((known > 0).all()) and bool((d > 0).all()):
                m.set_row_scale(m.row_scale.double() * (_PSD_RESIDUAL_START * known / d).sqrt())
    Ma = (M0 @ a.unsqueeze(-1)).squeeze(-1)
    full = _floored(Ma.double().pow(2).mean(0).sqrt())
    # what the networks must supply: the generalised force the known terms leave
    # unexplained, at the transitions' midpoints (second-order accurate for q̈ ≈ Δq̇/Δt);
    # all of M₀ q̈ for a fully learned model, e.g. the friction alone for a URDF prior
    if _has_known_force_terms(model):
        r = _unexplained_force(model, x, u, xn, float(dataset.dt), dtype)
        tau = torch.maximum(r.double().pow(2).mean(0).sqrt(), _RESIDUAL_FLOOR * full)
    else:  # a fully learned model: the networks supply all of M₀ q̈
        tau = full
    for m in nets:
        if isinstance(m, PotentialNet):
            m.net.set_normalization(s.q_shift, s.q_scale, (tau * ell).mean().reshape(1))
        elif isinstance(m, InputMatrixNet):
            out = tau.unsqueeze(-1) / s.u_scale.unsqueeze(0)  # (nq, nu), row-major as B
            m.net.set_normalization(s.q_shift, s.q_scale, out.reshape(-1))
        elif isinstance(m, DissipationNet):
            # passive form -L Lᵀ q̇: row i of L scaled by sqrt(τ_i / s_v,i), so that a damping
            # matrix of order one in the network's units gives forces of order τ
            out = (tau / s.v_scale).sqrt()[m.out_rows] if m.form == "passive" else tau
            m.net.set_normalization(
                torch.cat([s.q_shift, s.v_shift]), torch.cat([s.q_scale, s.v_scale]), out
            )
        elif isinstance(m, ForceNet):
            zeros = torch.zeros(nu, dtype=torch.float64)
            m.net.set_normalization(
                torch.cat([s.q_shift, s.v_shift, zeros]),
                torch.cat([s.q_scale, s.v_scale, s.u_scale]),
                tau,
            )
    _log.info(
        "calibrated %s: length scales %s, acceleration scales %s, force scales %s",
        type(model).__name__,
        [f"{t:.3g}" for t in ell.tolist()],
        [f"{t:.3g}" for t in s.a_scale.tolist()],
        [f"{t:.3g}" for t in tau.tolist()],
    )
    return s


#: ridge weight of the all-parameter fit of a kinematic inertia start, on columns of unit
#: norm (:func:`_fit_kinematic_start`): directions the data determine ten times less than
#: this stay at the scaled guess
INERTIAL_RIDGE = 1e-6
#: L-BFGS iterations of the all-parameter fit of a kinematic inertia start
#: (:func:`_fit_kinematic_start`)
INERTIAL_FIT_ITERATIONS = 2000

_LOG_RANGE = 30.0  # |log| of a Cholesky factor's diagonal in the fit: e^±30, far past any body

_MASS_NETS = (CholeskyMassMatrixNet, GramMassMatrixNet)
_NET_TERMS = (*_MASS_NETS, PotentialNet, InputMatrixNet, DissipationNet, ForceNet)


def _known(term):
    """The sub-terms of ``term`` that hold no network (a sum is opened)."""
    if term is None:
        return []
    subs = list(term.terms) if hasattr(term, "terms") else [term]
    return [t for t in subs if not isinstance(t, _NET_TERMS)]


def _has_known_force_terms(model) -> bool:
    terms = (model.mass, model.potential, model.input, model.dissipation_term)
    known = [t for term in terms for t in _known(term)]
    known += _known(model.general_force)
    # a zero term or a learned mass matrix's own (network) part explains nothing
    return any(not isinstance(t, ZeroDissipation | ZeroPotential) for t in known)


def _unexplained_force(model, x, u, xn, dt: float, dtype) -> torch.Tensor:
    r""":math:`r = M\ddot q + C\dot q + \nabla V - \tilde F - B u` with every network-backed
    term left out, at the midpoint of each transition (``(n, nq)``): the generalised force
    the model's networks have to produce. A learned mass matrix enters only through
    :math:`M_0\ddot q` (its Coriolis force at initialisation is arbitrary)."""
    nq = model.nq
    mask = model.angle_mask or (False,) * nq
    dq = state_difference(xn[:, :nq], x[:, :nq], mask)
    q = (x[:, :nq] + 0.5 * dq).to(dtype)
    v = (0.5 * (x[:, nq:] + xn[:, nq:])).to(dtype)
    a = ((xn[:, nq:] - x[:, nq:]) / dt).to(dtype)
    u = u.to(dtype)
    r = (model.mass.mass_matrix(q) @ a.unsqueeze(-1)).squeeze(-1)
    for t in _known(model.mass):
        r = r + t.coriolis_force(q, v)
    for t in _known(model.potential):
        r = r + t.gradient(q)
    for t in _known(model.input):
        r = r - t.force(q, u)
    for t in _known(model.dissipation_term):
        r = r - t.force(q, v)
    for t in _known(model.general_force):
        r = r - t.force(q, v, u)
    return r


def _mass_unit(model, x, u, xn, dt: float, dtype) -> float | None:
    r"""The factor :math:`\kappa` that scales a learned mass matrix to the units of the
    model's known force terms, fitted over the transitions' midpoints with
    :math:`y = M_0\ddot q` and :math:`\tau = y - r` (the known forces,
    :func:`_unexplained_force`).

    It is the reduced-major-axis (geometric-mean) fit :math:`\kappa = \|\tau\| / \|y\|`,
    signed by :math:`\sum y\cdot\tau` (Warton et al., "Bivariate line-fitting methods for
    allometry", Biol. Rev. 81, 2006). Ordinary least squares, :math:`\sum y\cdot\tau /
    \sum\|y\|^2`, is attenuated by everything in :math:`y` the known forces do not explain
    (the Coriolis force, the start's diagonal shape). On the four bundled systems it left
    the diagonal at 0.005-0.45 of the true one, against 0.04-0.8 for this fit.

    Returns:
        :math:`\kappa`, or ``None`` with a warning when the known forces are not positively
        correlated with :math:`M_0\ddot q`.
    """
    nq = model.nq
    mask = model.angle_mask or (False,) * nq
    dq = state_difference(xn[:, :nq], x[:, :nq], mask)
    q = (x[:, :nq] + 0.5 * dq).to(dtype)
    a = ((xn[:, nq:] - x[:, nq:]) / dt).to(dtype)
    y = (model.mass.mass_matrix(q) @ a.unsqueeze(-1)).squeeze(-1).double()
    tau = y - _unexplained_force(model, x, u, xn, dt, dtype).double()
    corr = float((y * tau).sum())
    tiny = torch.finfo(y.dtype).tiny
    kappa = float(tau.pow(2).sum().sqrt() / y.pow(2).sum().sqrt().clamp_min(tiny))
    if not corr > 0 or not 0 < kappa < float("inf"):
        _log.warning(
            "the known force terms are not positively correlated with the learned mass "
            "matrix's M0 q̈ (sum %.3g); it keeps its data-derived start, in an energy unit "
            "the known terms do not share",
            corr,
        )
        return None
    return kappa


def _periodic_mask(nets, nq: int) -> tuple[bool, ...]:
    """The coordinates the networks embed as (cos, sin): the first ``nq`` inputs of any."""
    for m in nets:
        per = m.net.periodic[:nq]
        if any(per):
            return tuple(per)
    return (False,) * nq


def _samples(dataset):
    if hasattr(dataset, "x_next"):
        x, u, xn = dataset.x, dataset.u, dataset.x_next
    else:
        x0, us, tg = dataset.windows(1)
        x, u, xn = x0, us[:, 0], tg[:, 0]
    if x.shape[0] > _MAX_SAMPLES:
        idx = torch.linspace(0, x.shape[0] - 1, _MAX_SAMPLES).long()
        x, u, xn = x[idx], u[idx], xn[idx]
    return x, u, xn


def _midpoints(x, xn, dataset, nq: int):
    r"""Midpoint ``q, v`` of each transition (the angles of ``x'`` unwrapped next to ``x``) and
    the acceleration by differences, :math:`(\dot q' - \dot q)/\Delta t`, each ``(n, nq)``:
    where the linear fits of the manipulator equation evaluate it."""
    mask = tuple(dataset.angle_mask)
    dx = wrap_state(xn - x, mask) if any(mask) else xn - x
    xm = x + 0.5 * dx
    return xm[:, :nq], xm[:, nq:], dx[:, nq:] / float(dataset.dt)


def _has_from_data_terms(model) -> bool:
    return any(getattr(m, "from_data", False) for m in model.modules())


def _friction_terms(model):
    return [m for m in model.modules() if isinstance(m, JointFriction) and m.learnable]


@torch.no_grad()
def fit_physical_terms(model: StructuredMechanicalModel, dataset) -> dict:
    r"""Set the learnable gears, armature and joint-friction coefficients of ``model`` to
    the linear least-squares fit of the manipulator equation to ``dataset`` (module
    docstring), after scaling a naive (``start="kinematic"``) set of inertial parameters
    per body to the data (the module docstring's last rule); every other term stays as it
    is.

    Returns:
        the fitted values, ``{"gear": [...], "armature": [...], "viscous": [...],
        "coulomb": [...], "body_scale": {"mass": [...], "inertia": [...]}}`` (only the kinds
        the model learns).

    Raises:
        DataError: data of another shape than the model's.
    """
    nq = model.nq
    if dataset.nq != nq or dataset.nu != model.nu:
        raise DataError(f"data has nq={dataset.nq}, nu={dataset.nu}; the model nq={nq}")
    arms = [
        m.armature
        for m in model.modules()
        if isinstance(m, ArmatureMassMatrix) and m.armature.learnable
    ]
    arms += [m for m in model.modules() if isinstance(m, JointArmature) and m.learnable]
    arm = arms[0] if arms else None
    gear = model.input if isinstance(model.input, SelectionInputMatrix) else None
    gear = gear if gear is not None and gear.learnable_gear else None
    fr = _friction_terms(model)
    fr = fr[0] if fr else None
    inertial = [m for m in model.modules() if isinstance(m, InertialParameters) and m.from_data]
    body_scales = _fit_kinematic_start(model, inertial[0], dataset) if inertial else None
    if arm is None and gear is None and fr is None:
        for m in model.modules():
            if hasattr(m, "from_data"):
                m.from_data = False
        return {} if body_scales is None else {"body_scale": body_scales}
    x, u, xn = _samples(dataset)
    dtype = next((p.dtype for p in model.parameters()), torch.float64)
    x, u, xn = x.to(dtype), u.to(dtype), xn.to(dtype)
    q, v, acc = _midpoints(x, xn, dataset, nq)
    # residual of the equation with the learnable terms removed: y = M0 a + Cv + ∇V - F0 - B0 u
    lhs = (model.mass.mass_matrix(q) @ acc.unsqueeze(-1)).squeeze(-1)
    lhs = lhs + model.mass.coriolis_force(q, v) + model.potential.gradient(q)
    rhs = model.generalized_force(q, v, u)
    if arm is not None:
        lhs = lhs - arm.values().to(dtype) * acc
    if gear is not None:
        rhs = rhs - gear.force(q, u)
    if fr is not None:
        rhs = rhs - fr.force(q, v)
    y = -(lhs - rhs).double()
    cols_of_gear = {}
    if gear is not None:
        for j, i in enumerate(gear.actuated):
            cols_of_gear[i] = j
    new = {
        "armature": arm.values().double().clone() if arm is not None else None,
        "gear": gear.gear.double().clone() if gear is not None else None,
        "viscous": fr.viscous.double().clone() if fr is not None else None,
        "coulomb": fr.coulomb.double().clone() if fr is not None else None,
    }
    for i in range(nq):
        cols, names = [], []
        if arm is not None:
            cols.append(acc[:, i]), names.append("armature")
        if fr is not None:
            cols.append(v[:, i]), names.append("viscous")
            cols.append(torch.tanh(v[:, i] / fr.smoothing)), names.append("coulomb")
        if gear is not None and i in cols_of_gear:
            cols.append(-u[:, cols_of_gear[i]]), names.append("gear")
        if not cols:
            continue
        A = torch.stack(cols, -1).double()
        scale = A.pow(2).mean(0).sqrt().clamp_min(1e-300)
        sol = torch.linalg.lstsq(A / scale, y[:, i : i + 1]).solution.squeeze(-1) / scale
        for name, val in zip(names, sol.tolist(), strict=True):
            k = cols_of_gear[i] if name == "gear" else i
            cur = new[name]
            if name == "gear":
                if val * float(cur[k]) > 0:  # keep the sign of the declared gear
                    cur[k] = val
            else:
                cur[k] = max(val, 0.0)
    if arm is not None:
        arm.set_values(new["armature"])
    if gear is not None:
        gear.set_gear(new["gear"])
    if fr is not None:
        fr.set_coefficients(new["viscous"], new["coulomb"])
    for m in model.modules():
        if hasattr(m, "from_data"):
            m.from_data = False
    out = {k: v.tolist() for k, v in new.items() if v is not None}
    if body_scales is not None:
        out["body_scale"] = body_scales
    _log.info("physical terms fitted to the data by least squares: %s", out)
    return out


def _nnls(A: torch.Tensor, b: torch.Tensor, iterations: int = 100) -> torch.Tensor:
    r""":math:`\min_{s \ge 0}\|As - b\|` by Lawson and Hanson's active-set method
    ("Solving Least Squares Problems", 1974, ch. 23), for the few columns of a body fit."""
    n = A.shape[1]
    s = torch.zeros(n, dtype=A.dtype)
    free = torch.zeros(n, dtype=torch.bool)
    tol = 1e-12 * float(A.abs().max()) * float(b.abs().max()) * A.shape[0]
    for _ in range(iterations):
        w = A.T @ (b - A @ s)
        if bool(free.all()) or float(w[~free].max()) <= tol:
            break
        j = int(torch.where(free, torch.full_like(w, -torch.inf), w).argmax())
        free[j] = True
        while True:
            z = torch.zeros(n, dtype=A.dtype)
            z[free] = torch.linalg.lstsq(A[:, free], b.unsqueeze(-1)).solution.squeeze(-1)
            if bool((z[free] > 0).all()):
                s = z
                break
            neg = free & (z <= 0)
            alpha = float((s[neg] / (s[neg] - z[neg])).min())
            s = s + alpha * (z - s)
            free &= s > 1e-15
    return s


class _OneStepError:
    """The one-step prediction error on (up to ``_MAX_SAMPLES`` of) the data of the
    model's network-free part (its learned :math:`\tilde F`, not yet calibrated, left out),
    RK4 with the data's sub-steps (``meta["substeps"]``): the judge of each start fit, which
    keeps the parameters it had when a fit does not lower it (a fit on finite-difference
    accelerations can be wrong where the step does not resolve the dynamics)."""

    def __init__(self, model, dataset):
        from .integrators import make_integrator

        self.model = model
        self.x, self.u, self.xn = (t.double() for t in _samples(dataset))
        self.mask = tuple(dataset.angle_mask)
        sub = int(dataset.meta.get("substeps", 1)) if isinstance(dataset.meta, dict) else 1
        known = _known(model.dissipation_term)
        rigid = StructuredMechanicalModel(
            model.mass,
            model.potential,
            input_matrix=model.input,
            dissipation=known[0] if len(known) == 1 else ZeroDissipation(model.nq),
            angle_mask=model.angle_mask,
        )
        self.step = make_integrator("rk4", rigid, float(dataset.dt), max(sub, 1))
        self.saved = self._state()
        self.best = self._error()

    def _state(self):
        return {k: v.detach().clone() for k, v in self.model.state_dict().items()}

    def _error(self) -> float:
        with torch.no_grad():
            pred = self.step(self.x, self.u)
            err = wrap_state(pred - self.xn, self.mask) if any(self.mask) else pred - self.xn
            e = float(err.pow(2).mean())
        return e if e == e else float("inf")  # NaN: a diverged prediction

    def current(self) -> float:
        return self.best

    def keep_if_better(self) -> float:
        """The error now; restores the previous parameters if it is not lower."""
        e = self._error()
        if e < self.best:
            self.best, self.saved = e, self._state()
        else:
            self.model.load_state_dict(self.saved)
            _log.info("a start fit raised the one-step error (%.3g > %.3g): undone", e, self.best)
        return e


def _fit_kinematic_start(model, inertial: InertialParameters, dataset) -> dict[str, list[float]]:
    r"""Put a naive start of learned inertial parameters into the data's units, in two
    linear fits of the manipulator equation at each transition's midpoint (it is linear in
    the inertial parameters, :math:`Y(q, \dot q, \ddot q)\pi = Bu + F_{\text{known}}`, with
    :math:`\ddot q = (\dot q' - \dot q)/\Delta t` and only the model's network-free force
    terms on the right: a learned :math:`\tilde F` starts near no force):

    1. *scale*: per learned body a factor :math:`a_k > 0` of its mass (and first moment) and
       :math:`b_k > 0` of its rotational inertia about the centre of mass
       (:meth:`~hybridsmm.components.physical.InertialParameters.scale_bodies`; one factor
       per body for the ``"scale"`` parameterization), by non-negative least squares on
       :math:`\sum_k a_k Y_k\pi^m_k + b_k Y_k\pi^I_k`, :math:`\pi_k = \pi^m_k + \pi^I_k` split
       into the point-mass part (mass, first moment, parallel-axis inertia) and the
       rotational inertia about the centre of mass. Factors the data do not determine (a
       zero fit) are floored at 1 % of the median factor.
    2. *all parameters* (``"log_cholesky"`` only): the ridge regression of every learned
       :math:`\pi` around the scaled guess :math:`\pi_s`, in columns scaled to unit norm
       (:math:`\hat A = A D^{-1}`, :math:`\delta = D(\pi - \pi_s)`),
       :math:`\min \|\hat A\delta - r\|^2 + \lambda\|\delta\|^2`, :math:`\lambda` =
       ``INERTIAL_RIDGE``, over physically consistent bodies only: :math:`\pi` is the
       log-Cholesky map of :math:`\theta` and the quadratic is minimised over
       :math:`\theta` by L-BFGS (``INERTIAL_FIT_ITERATIONS``), the unconstrained least
       squares followed by a projection being the alternative that fails: a planar link
       identifies its inertia about the joint axis, not the other two, and the fitted one
       then breaks the triangle inequality. What the data determine (a centre of mass the
       guess put on a joint, e.g. a leaf link's) moves there, what they do not stays near
       the guess or moves as far as consistency needs.

    Each fit is kept only if it lowers the model's one-step prediction error on the data
    (RK4 with the data's sub-steps, :class:`_OneStepError`): the finite-difference
    acceleration is wrong where one step does not resolve the dynamics.
    """
    nq = model.nq
    x, u, xn = _samples(dataset)
    x, u, xn = x.double(), u.double(), xn.double()
    q, v, acc = _midpoints(x, xn, dataset, nq)
    robot = inertial.robot

    def mine(term) -> bool:  # a physical term on these very parameters
        return getattr(term, "inertial", None) is inertial

    in_mass = any(mine(t) for t in _known(model.mass))
    in_potential = any(mine(t) for t in _known(model.potential))
    qn, vn, an = q.numpy(), v.numpy(), acc.numpy()
    # Y(q, q̇, q̈) holds the inertial and the gravity torques; keep the part these
    # parameters own in the model (M and C, V, or both)
    gravity = torch.from_numpy(robot.joint_torque_regressor(qn, 0 * vn, 0 * an))
    Y = gravity if not in_mass else torch.from_numpy(robot.joint_torque_regressor(qn, vn, an))
    if in_mass and not in_potential:
        Y = Y - gravity
    with torch.no_grad():
        pi = inertial.dynamic_parameters().double()
    nb = pi.shape[0]
    Y = Y.reshape(Y.shape[0], nq, nb, 10)
    pi_m = point_mass_part(pi)  # mass, first moment, parallel-axis inertia
    pi_rot = pi - pi_m
    rhs = torch.zeros(x.shape[0], nq, dtype=torch.float64)
    for t in _known(model.input):
        rhs = rhs + t.force(q, u).double()
    for t in _known(model.dissipation_term):
        rhs = rhs + t.force(q, v).double()
    with torch.no_grad():  # the other known rigid-body terms move to the right
        for t in _known(model.mass):
            if not mine(t):
                Ma = (t.mass_matrix(q) @ acc.unsqueeze(-1)).squeeze(-1)
                rhs = rhs - (Ma + t.coriolis_force(q, v)).double()
        for t in _known(model.potential):
            if not mine(t):
                rhs = rhs - t.gradient(q).double()
    learned = inertial._learn_idx
    fixed = torch.ones(nb, dtype=torch.bool)
    fixed[learned] = False
    rhs = (rhs - torch.einsum("nikj,kj->ni", Y[:, :, fixed], pi[fixed])).reshape(-1)
    whole = inertial.parameterization == "scale"
    parts = [pi[learned]] if whole else [pi_m[learned], pi_rot[learned]]
    A = torch.cat([torch.einsum("nikj,kj->nik", Y[:, :, learned], p) for p in parts], -1)
    A = A.reshape(-1, A.shape[-1])
    norms = A.pow(2).sum(0).sqrt().clamp_min(1e-300)
    f = _nnls(A / norms, rhs) / norms
    positive = f[f > 0]
    if positive.numel() == 0:
        _log.warning(
            "the data fit no positive scale of the kinematic inertia guess; it stays as it is"
        )
        inertial.from_data = False
        return {}
    f = f.clamp_min(1e-2 * float(positive.median()))
    n = len(learned)
    mass_f, inertia_f = (f, None) if whole else (f[:n], f[n:])
    step_error = _OneStepError(model, dataset)
    out = {"one_step_error": {"guess": step_error.current()}}
    inertial.scale_bodies(mass_f, inertia_f)
    out["one_step_error"]["scaled"] = step_error.keep_if_better()
    out.update(mass=mass_f.tolist(), inertia=(mass_f if whole else inertia_f).tolist())
    if not whole:
        with torch.no_grad():
            pi_s = inertial.dynamic_parameters().double()[learned].reshape(-1)
        A = Y[:, :, learned].reshape(-1, 10 * n)
        d = A.pow(2).sum(0).sqrt()
        d = d.clamp_min(1e-9 * float(d.max()))
        Ah = A / d
        G = Ah.T @ Ah + INERTIAL_RIDGE * torch.eye(10 * n, dtype=torch.float64)
        g = Ah.T @ (rhs - A @ pi_s)
        theta = inertial.theta.detach().double().clone().requires_grad_(True)
        opt = torch.optim.LBFGS([theta], max_iter=INERTIAL_FIT_ITERATIONS,
                                tolerance_grad=1e-12, tolerance_change=1e-14,
                                line_search_fn="strong_wolfe")  # fmt: skip

        best = [float("inf"), theta.detach().clone()]

        def objective():
            opt.zero_grad()
            # (the log-diagonal kept within exp's range: a line-search probe can go far)
            t = torch.cat([theta[:, :4].clamp(-_LOG_RANGE, _LOG_RANGE), theta[:, 4:]], -1)
            delta = d * (pi_of_theta(t).reshape(-1) - pi_s)
            loss = 0.5 * delta @ (G @ delta) - g @ delta
            if not bool(torch.isfinite(loss.detach())):
                return torch.tensor(float("inf"), dtype=torch.float64)
            loss.backward()
            value = float(loss.detach())
            if value < best[0]:
                best[0], best[1] = value, theta.detach().clone()
            return loss

        with torch.enable_grad():
            opt.step(objective)
        best[1][:, :4].clamp_(-_LOG_RANGE, _LOG_RANGE)
        inertial.set_log_cholesky(best[1])
        out["one_step_error"]["fitted"] = step_error.keep_if_better()
        out["rms_torque_before"] = float((A @ pi_s - rhs).pow(2).mean().sqrt())
        with torch.no_grad():
            pi_f = inertial.dynamic_parameters().double()[learned].reshape(-1)
        out["rms_torque_after"] = float((A @ pi_f - rhs).pow(2).mean().sqrt())
    inertial.from_data = False
    _log.info("kinematic inertia guess fitted to the data: %s", out)
    return out
