r"""Identified physical parameters of a trained model, and a URDF that carries them.

A hybrid model built from a URDF may learn physical terms: gear ratios
(:class:`~hybridsmm.components.SelectionInputMatrix` with ``learnable_gear``), joint
armature (:class:`~hybridsmm.components.physical.JointArmature`), viscous and Coulomb joint friction
(:class:`~hybridsmm.components.JointFriction`) and the bodies' inertial parameters
(:class:`~hybridsmm.components.physical.InertialParameters`). :func:`identified_parameters` reads
them (the trainers put them in ``TrainingResult.physical_parameters``) and
:func:`write_identified_urdf` writes a copy of the URDF with them.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import torch

from .components import (
    ArmatureMassMatrix,
    InertialParameters,
    JointArmature,
    JointFriction,
    SelectionInputMatrix,
)
from .models import DynamicsModel, StructuredMechanicalModel
from .urdf_tools import write_urdf_parameters

__all__ = ["identified_parameters", "write_identified_urdf"]

_log = logging.getLogger(__name__)


def _joint_names(model: StructuredMechanicalModel) -> list[str] | None:
    for m in model.modules():
        robot = getattr(m, "robot", None)
        if robot is not None and hasattr(robot, "joint_names"):
            return list(robot.joint_names)
    return None


@torch.no_grad()
def identified_parameters(model: DynamicsModel) -> dict:
    """The learnable physical parameters of ``model`` (JSON-serialisable).

    Returns:
        a dict with the kinds the model learns: ``gear`` ``{joint: ratio}``, ``armature``
        ``{joint: a}`` [kg·m² or kg], ``viscous`` and ``coulomb`` ``{joint: coefficient}``,
        ``bodies`` ``{link: {"mass", "com", "learned"}}``; ``{}`` for a model without
        learnable physical terms (e.g. a BBNN).
    """
    if not isinstance(model, StructuredMechanicalModel):
        return {}
    names = _joint_names(model) or [f"q{i}" for i in range(model.nq)]
    out: dict = {}
    inp = model.input
    if isinstance(inp, SelectionInputMatrix) and inp.learnable_gear:
        out["gear"] = {names[i]: float(g) for i, g in zip(inp.actuated, inp.gear, strict=True)}
    arms = [m.armature for m in model.modules() if isinstance(m, ArmatureMassMatrix)]
    arms += [m for m in model.modules() if isinstance(m, JointArmature) and m not in arms]
    for arm in arms:
        if arm.learnable:
            out["armature"] = dict(zip(names, arm.values().tolist(), strict=True))
    for fr in model.modules():
        if isinstance(fr, JointFriction) and fr.learnable:
            out["viscous"] = dict(zip(names, fr.viscous.tolist(), strict=True))
            out["coulomb"] = dict(zip(names, fr.coulomb.tolist(), strict=True))
    for ip in model.modules():
        if isinstance(ip, InertialParameters):
            out["bodies"] = ip.summary()
            if ip.parameterization == "scale":
                scales = ip.log_scale.exp().tolist()
                learned = [b for b, f in zip(ip.body_names, ip.learnable_mask, strict=True) if f]
                out["body_scales"] = dict(zip(learned, scales, strict=True))
    return out


def write_identified_urdf(
    model: DynamicsModel,
    urdf_path: str | os.PathLike,
    out_path: str | os.PathLike,
    overwrite: bool = False,
) -> Path:
    """Write a copy of ``urdf_path`` with the parameters ``model`` identified.

    Gear ratios go to ``<transmission>``'s ``<mechanicalReduction>`` (a transmission is
    added for a joint without one), friction to ``<dynamics damping friction>``, body scale
    factors (``physical="scale"``) to the moved link's mass and inertia; the armature, for
    which a URDF has no field, is written as an XML comment next to its joint (and is in
    :func:`identified_parameters`). The file goes through the one atomic writer and is
    validated with yourdfpy.

    Raises:
        URDFError: ``out_path`` exists and ``overwrite`` is False, or an unknown joint.
    """
    p = identified_parameters(model)
    dynamics = {}
    for j in set(p.get("viscous", {})) | set(p.get("coulomb", {})):
        dynamics[j] = (p.get("viscous", {}).get(j), p.get("coulomb", {}).get(j))
    path = write_urdf_parameters(
        urdf_path,
        out_path,
        gear=p.get("gear"),
        dynamics=dynamics or None,
        armature=p.get("armature"),
        link_scales=p.get("body_scales"),
        overwrite=overwrite,
    )
    _log.info("wrote the identified parameters to %s", path)
    return path
