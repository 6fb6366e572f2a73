"""Contract checks of the forces: dissipation and the general force."""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch

from ..components import DissipationNet, JointFriction, ZeroDissipation
from ._context import BATCH_SHAPES, _Ctx, _dims, _other_dtype, _weights


def _is_passive(component) -> bool:
    if isinstance(component, JointFriction | ZeroDissipation):
        return True
    if isinstance(component, DissipationNet):
        return component.form == "passive"
    terms = getattr(component, "terms", None)
    return terms is not None and all(_is_passive(t) for t in terms)


def check_dissipation(
    component,
    nq: int | None = None,
    passive: bool | None = None,
    batch_shapes: Sequence[tuple[int, ...]] = BATCH_SHAPES,
    dtype: torch.dtype = torch.float64,
    other_dtypes: Sequence[torch.dtype] = (torch.float32,),
    scale: float = 2.0,
    atol: float = 1e-8,
    seed: int = 0,
) -> dict[str, float]:
    r"""Contract of a :class:`~hybridsmm.components.Dissipation` :math:`\tilde F(q, \dot q)`.

    Checks shapes and batch consistency, Jacobians w.r.t. ``q`` and ``q̇`` against finite
    differences, gradient flow and dtype. When ``passive`` (default: for
    :class:`~hybridsmm.components.JointFriction`, :class:`~hybridsmm.components.ZeroDissipation`,
    a ``"passive"`` :class:`~hybridsmm.components.DissipationNet` and sums of them) also
    passivity :math:`\dot q^\top \tilde F \le 0` (the term never adds energy); for ``JointFriction`` the coefficients are non-negative, and stay so when the
    raw learnable parameters are pushed negative. Other arguments as in :func:`check_mass_matrix`.
    """
    nq = _dims(component, nq)
    passive = _is_passive(component) if passive is None else passive
    c = _Ctx(f"dissipation {type(component).__name__}", dtype, seed, scale, atol)
    for bs in batch_shapes:
        q, v = c.rand(*bs, nq), c.rand(*bs, nq)
        F = component.force(q, v)
        c.shape("force(q, v)", F, (*bs, nq))
        c.batch("force", component.force, (q, v), F, len(bs))
        if passive:
            power = (v * F).sum(-1).detach()
            c.report["passivity max vᵀF"] = max(
                c.report.get("passivity max vᵀF", -1e300),
                float(power.max()) if power.numel() else 0.0,
            )
            if bool((power > 1e-12).any()):
                c.fail(f"not passive: vᵀF = {float(power.max()):.3g} > 0 (the term adds energy)")
    if isinstance(component, JointFriction):
        _check_friction_coefficients(c, component)
    if dtype == torch.float64:
        q, v = c.rand(2, nq), c.rand(2, nq)
        c.jac("force", component.force, (q, v))
    q, v = c.rand(3, nq), c.rand(3, nq)
    w = _weights(c, q)

    def loss():
        return (component.force(q, v) * w).sum()

    c.param_flow(component, loss)
    c.param_fd(component, loss)
    for dt in other_dtypes:
        other = _other_dtype(component, dt)
        q, v = c.rand(2, nq, dtype=dt), c.rand(2, nq, dtype=dt)
        c.shape(f"force ({dt})", other.force(q, v), (2, nq), dt)
    return c.report


def _check_friction_coefficients(c: _Ctx, component: JointFriction) -> None:
    probe = copy.deepcopy(component)
    if probe.learnable:
        with torch.no_grad():
            probe.raw_viscous.fill_(-30.0)
            probe.raw_coulomb.normal_(generator=c.gen).mul_(10.0)
    for comp in (component, probe):
        for name in ("viscous", "coulomb"):
            coef = getattr(comp, name)
            if coef.shape != (comp.nq,) or bool((coef < 0).any()):
                c.fail(
                    f"{name} coefficients {coef.tolist()} must be non-negative, shape ({comp.nq},)"
                )
    v = c.rand(64, component.nq)
    if bool(((v * probe.force(v, v)).sum(-1) > 0).any()):
        c.fail("friction with extreme learnable parameters adds energy")


def check_generalized_force(
    component,
    nq: int | None = None,
    nu: int | None = None,
    batch_shapes: Sequence[tuple[int, ...]] = BATCH_SHAPES,
    dtype: torch.dtype = torch.float64,
    other_dtypes: Sequence[torch.dtype] = (torch.float32,),
    scale: float = 2.0,
    atol: float = 1e-8,
    seed: int = 0,
) -> dict[str, float]:
    r"""Contract of a :class:`~hybridsmm.components.GeneralizedForce` :math:`F(q,\dot q,u)`.

    Checks shapes, broadcasting of a single ``u`` against a batch of states, batch
    consistency, Jacobians w.r.t. ``q``, ``q̇``, ``u`` against finite differences, gradient
    flow and dtype. For a control-affine force, :math:`F = \tilde F + B u`.
    Other arguments as in :func:`check_mass_matrix`.
    """
    nq, nu = _dims(component, nq, nu, with_nu=True)
    c = _Ctx(f"generalized force {type(component).__name__}", dtype, seed, scale, atol)
    for bs in batch_shapes:
        q, v, u = c.rand(*bs, nq), c.rand(*bs, nq), c.rand(*bs, nu)
        F = component.force(q, v, u)
        c.shape("force(q, v, u)", F, (*bs, nq))
        c.batch("force", component.force, (q, v, u), F, len(bs))
        if hasattr(component, "input_matrix") and hasattr(component, "dissipation"):
            ref = component.dissipation.force(q, v) + component.input_matrix.force(q, u)
            c.close("control-affine F = F̃ + B u", F, ref)
    q, v, u = c.rand(4, nq), c.rand(4, nq), c.rand(nu)
    c.close("broadcast u", component.force(q, v, u), component.force(q, v, u.expand(4, nu)))
    if dtype == torch.float64:
        q, v, u = c.rand(2, nq), c.rand(2, nq), c.rand(2, nu)
        c.jac("force", component.force, (q, v, u))
    q, v, u = c.rand(3, nq), c.rand(3, nq), c.rand(3, nu)
    w = _weights(c, q)

    def loss():
        return (component.force(q, v, u) * w).sum()

    c.param_flow(component, loss)
    c.param_fd(component, loss)
    for dt in other_dtypes:
        other = _other_dtype(component, dt)
        args = (c.rand(2, nq, dtype=dt), c.rand(2, nq, dtype=dt), c.rand(2, nu, dtype=dt))
        c.shape(f"force ({dt})", other.force(*args), (2, nq), dt)
    return c.report
