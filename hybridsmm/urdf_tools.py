"""URDF reading, checking and editing with yourdfpy, before Pinocchio sees a file.

* :func:`validate_urdf` parses a file and checks that it is physically meaningful
  (positive masses, symmetric positive-definite inertias obeying the triangle
  inequality, known joint references).
* :func:`read_transmissions` reads the actuated joints and their gear ratios
  (``<mechanicalReduction>``) from ``<transmission>`` elements, :func:`read_actuated_joints`
  just the joints (yourdfpy 0.0.60 does not parse transmissions, so the XML is read directly).
* :func:`perturb_urdf` writes a copy with scaled link masses/inertias (a wrong prior).
"""

from __future__ import annotations

import logging
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import yourdfpy

from .exceptions import UnknownNameError, URDFError
from .io import atomic_write

__all__ = [
    "validate_urdf",
    "read_transmissions",
    "read_actuated_joints",
    "movable_joints",
    "perturb_urdf",
    "write_urdf_parameters",
]

_log = logging.getLogger(__name__)

_MOVABLE = ("revolute", "continuous", "prismatic")


def _load(path: str | os.PathLike) -> yourdfpy.URDF:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise URDFError(f"URDF file not found: {path!r}; pass the path of an existing .urdf file")
    try:
        return yourdfpy.URDF.load(
            path, load_meshes=False, build_scene_graph=False, build_collision_scene_graph=False
        )
    except Exception as err:
        raise URDFError(f"could not parse URDF {path!r}: {err}") from err


def validate_urdf(path: str | os.PathLike) -> yourdfpy.URDF:
    """Parse and check a URDF; return the yourdfpy object.

    Checks: the file exists and parses; every link with an ``<inertial>`` has a finite
    mass > 0 and a symmetric positive-definite inertia satisfying the triangle inequality
    (:math:`I_1 + I_2 \\ge I_3` for the principal moments); at least one link has mass;
    joints reference existing links.

    Raises:
        URDFError: naming the link or joint and the offending value.
    """
    urdf = _load(path)
    robot = urdf.robot
    links = {link.name for link in robot.links}
    for joint in robot.joints:
        for end in (joint.parent, joint.child):
            if end not in links:
                raise URDFError(f"joint {joint.name!r} references unknown link {end!r} in {path}")
    total = 0.0
    for link in robot.links:
        inertial = link.inertial
        if inertial is None:
            continue
        m = inertial.mass
        inertia = np.asarray(inertial.inertia, dtype=float)
        if m == 0 and np.all(inertia == 0):
            # a massless placeholder (e.g. ur5's ee_link, panda's link8): contributes nothing
            _log.debug("link %r in %s is massless (mass 0, zero inertia)", link.name, path)
            continue
        if m is None or not np.isfinite(m) or m <= 0:
            raise URDFError(
                f"link {link.name!r} in {path} has non-positive mass {m}; every <inertial> "
                "needs mass > 0 (remove the <inertial> of a massless link, or give it mass 0 "
                "and a zero inertia)"
            )
        total += m
        if not np.all(np.isfinite(inertia)) or not np.allclose(inertia, inertia.T):
            raise URDFError(
                f"link {link.name!r} in {path} has an invalid inertia {inertia.tolist()}"
            )
        eig = np.linalg.eigvalsh(inertia)
        if eig[0] <= 0:
            raise URDFError(
                f"link {link.name!r} in {path} has a non-positive-definite inertia "
                f"(principal moments {eig.tolist()}); inertias must be positive definite"
            )
        if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
            raise URDFError(
                f"link {link.name!r} in {path} violates the triangle inequality of principal "
                f"moments {eig.tolist()} (I1 + I2 >= I3): no physical body has this inertia"
            )
    if total <= 0:
        raise URDFError(f"URDF {path} has no link with mass; add <inertial> elements")
    return urdf


def movable_joints(path: str | os.PathLike) -> list[str]:
    """Names of the revolute, continuous and prismatic joints, in file order."""
    return [j.name for j in _load(path).robot.joints if j.type in _MOVABLE]


def read_transmissions(path: str | os.PathLike) -> list[tuple[str, float]] | None:
    """Actuated joints and gear ratios of the file's ``<transmission>`` elements, in order.

    The ratio is the transmission's ``<mechanicalReduction>`` :math:`G` (joint torque
    :math:`\tau = G u` for an actuator effort ``u``), read from its ``<actuator>`` (ROS
    format) or from the transmission itself (the older format); 1 when absent.

    Returns:
        ``[(joint_name, reduction), ...]``, or None if the file has no transmission.

    Raises:
        URDFError: a transmission names a joint the file does not have, a joint appears in
            two transmissions, or a reduction is not a finite non-zero number.
    """
    path = os.fspath(path)
    _load(path)
    root = ET.parse(path).getroot()
    out: list[tuple[str, float]] = []
    for tr in root.iter("transmission"):
        el = tr.find("actuator/mechanicalReduction")
        if el is None:
            el = tr.find("mechanicalReduction")
        text = (el.text or "").strip() if el is not None else "1"
        try:
            ratio = float(text)
        except ValueError:
            ratio = float("nan")
        if not (np.isfinite(ratio) and ratio != 0):
            raise URDFError(
                f"transmission {tr.get('name')!r} in {path} has <mechanicalReduction> "
                f"{text!r}; it must be a finite non-zero number (the gear ratio)"
            )
        for j in tr.findall("joint"):
            out.append((j.get("name") or (j.text or "").strip(), ratio))
    if not out:
        return None
    movable = movable_joints(path)
    seen = set()
    for n, _ in out:
        if n not in movable:
            raise URDFError(
                f"transmission in {path} names joint {n!r}, which is not a movable joint; "
                f"movable joints: {movable}"
            )
        if n in seen:
            raise URDFError(f"joint {n!r} appears in two transmissions in {path}")
        seen.add(n)
    return out


def read_actuated_joints(path: str | os.PathLike) -> list[str] | None:
    """Actuated joints named by the file's ``<transmission>`` elements, in order.

    Returns:
        the joint names, or None if the file has no transmission.

    Raises:
        URDFError: as :func:`read_transmissions`.
    """
    tr = read_transmissions(path)
    return None if tr is None else [n for n, _ in tr]


def perturb_urdf(
    path: str | os.PathLike,
    out_path: str | os.PathLike,
    scale: float | Mapping[str, float] = 1.3,
    overwrite: bool = False,
) -> Path:
    """Write a copy of a URDF whose link masses and inertias are scaled (a wrong prior).

    Scaling mass and rotational inertia by the same factor keeps the body physical
    (centre of mass unchanged).

    Args:
        path: source URDF.
        out_path: where to write.
        scale: one factor for every link with mass, or ``{link_name: factor}``.
        overwrite: allow replacing an existing ``out_path``.

    Raises:
        URDFError: unknown link names, non-positive factors, or ``out_path`` exists.
    """
    out_path = Path(out_path)
    if out_path.exists() and not overwrite:  # refuse before any work (checked again on write)
        raise URDFError(f"{out_path} exists; pass overwrite=True to replace it")
    validate_urdf(path)
    tree = ET.parse(os.fspath(path))
    links = {link.get("name"): link for link in tree.getroot().iter("link")}
    if isinstance(scale, Mapping):
        unknown = [n for n in scale if n not in links]
        if unknown:
            raise UnknownNameError(f"links {unknown} not in {path}; links: {sorted(links)}")
        factors = dict(scale)
    else:
        factors = {n: float(scale) for n, el in links.items() if el.find("inertial") is not None}
    for name, f in factors.items():
        if not f > 0:
            raise URDFError(f"scale for link {name!r} must be positive, got {f}")
        inertial = links[name].find("inertial")
        if inertial is None:
            continue
        mass = inertial.find("mass")
        mass.set("value", repr(float(mass.get("value")) * f))
        inertia = inertial.find("inertia")
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            if inertia is not None and inertia.get(key) is not None:
                inertia.set(key, repr(float(inertia.get(key)) * f))
    with atomic_write(out_path, overwrite=overwrite, exists_error=URDFError) as fh:
        tree.write(fh, xml_declaration=True, encoding="utf-8")
    _log.info("wrote %s with link scales %s", out_path, factors)
    return out_path


def write_urdf_parameters(
    path: str | os.PathLike,
    out_path: str | os.PathLike,
    *,
    gear: Mapping[str, float] | None = None,
    dynamics: Mapping[str, tuple[float | None, float | None]] | None = None,
    armature: Mapping[str, float] | None = None,
    link_scales: Mapping[str, float] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a copy of a URDF with actuator, friction and mass values replaced.

    Args:
        path: source URDF; out_path: where to write (through the one atomic writer).
        gear: ``{joint: ratio}`` written to ``<mechanicalReduction>`` (a
            ``SimpleTransmission`` is added for a joint without one).
        dynamics: ``{joint: (damping, friction)}`` for ``<dynamics>`` (None keeps a value).
        armature: ``{joint: a}``, written as a comment (a URDF has no armature field).
        link_scales: ``{link: factor}`` applied to the link's mass and inertia.
        overwrite: allow replacing ``out_path``.

    Raises:
        URDFError: ``out_path`` exists without ``overwrite``, or the result is invalid.
        UnknownNameError: a joint or link the file does not have.
    """
    out_path = Path(out_path)
    if out_path.exists() and not overwrite:
        raise URDFError(f"{out_path} exists; pass overwrite=True to replace it")
    validate_urdf(path)
    tree = ET.parse(os.fspath(path))
    root = tree.getroot()
    joints = {j.get("name"): j for j in root.iter("joint") if j.get("type") in _MOVABLE}
    for what in (gear, dynamics, armature):
        _check_names(list(what or {}), list(joints), "joint")
    for name, ratio in (gear or {}).items():
        tr = next(
            (
                t
                for t in root.iter("transmission")
                for j in t.findall("joint")
                if j.get("name") == name
            ),
            None,
        )
        if tr is None:
            tr = ET.SubElement(root, "transmission", name=f"{name}_transmission")
            ET.SubElement(tr, "type").text = "transmission_interface/SimpleTransmission"
            ET.SubElement(tr, "joint", name=name)
            ET.SubElement(
                ET.SubElement(tr, "actuator", name=f"{name}_motor"), "mechanicalReduction"
            )
        el = tr.find("actuator/mechanicalReduction")
        if el is None:
            el = tr.find("mechanicalReduction")
        if el is None:
            act = tr.find("actuator")
            if act is None:
                act = ET.SubElement(tr, "actuator", name=f"{name}_motor")
            el = ET.SubElement(act, "mechanicalReduction")
        el.text = repr(float(ratio))
    for name, (damping, friction) in (dynamics or {}).items():
        dyn = joints[name].find("dynamics")
        if dyn is None:
            dyn = ET.SubElement(joints[name], "dynamics")
        if damping is not None:
            dyn.set("damping", repr(float(damping)))
        if friction is not None:
            dyn.set("friction", repr(float(friction)))
    for name, a in (armature or {}).items():
        joints[name].append(
            ET.Comment(f" hybridsmm: armature {float(a)!r} (reflected rotor inertia) ")
        )
    if link_scales:
        links = {link.get("name"): link for link in root.iter("link")}
        _check_names(list(link_scales), list(links), "link")
        for name, f in link_scales.items():
            inertial = links[name].find("inertial")
            if inertial is None:
                continue
            mass = inertial.find("mass")
            mass.set("value", repr(float(mass.get("value")) * float(f)))
            inertia = inertial.find("inertia")
            for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                if inertia is not None and inertia.get(key) is not None:
                    inertia.set(key, repr(float(inertia.get(key)) * float(f)))
    with atomic_write(out_path, overwrite=overwrite, exists_error=URDFError) as fh:
        tree.write(fh, xml_declaration=True, encoding="utf-8")
    validate_urdf(out_path)
    return out_path


def _check_names(names: Sequence[str], valid: Sequence[str], what: str) -> None:
    for n in names:
        if n not in valid:
            raise UnknownNameError(f"{what} {n!r} is not in the URDF; valid: {list(valid)}")
