"""The bundled URDFs reproduce the closed forms of the Paper protocol page of the docs (docs/protocol.rst).

Checked with Pinocchio directly (no hybridsmm code), so a bug in the bridge cannot hide a
bug in a model file: mass matrix M(q) and potential V(q) at random angles, joint friction
of the ``friction`` variant, and the actuated joints named by the ``<transmission>``s.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

URDF_DIR = Path(__file__).resolve().parents[1] / "urdf"
SYSTEMS = ("cartpole", "acrobot", "furuta", "double_cartpole")
VARIANTS = ("paper", "friction")
N_SAMPLES = 25
TOL = 1e-9

JOINTS = {
    "cartpole": ("cart_slider", "pole_hinge"),
    "acrobot": ("shoulder", "elbow"),
    "furuta": ("arm_hinge", "pendulum_hinge"),
    "double_cartpole": ("cart_slider", "pole1_hinge", "pole2_hinge"),
}
ACTUATED = {
    "cartpole": ("cart_slider",),
    "acrobot": ("elbow",),
    "furuta": ("arm_hinge",),
    "double_cartpole": ("cart_slider",),
}
PRISMATIC = {"cart_slider"}


def _cartpole(q):
    _, th = q
    c = np.cos(th)
    M = np.array([[11.0, 5.0 * c], [5.0 * c, 3.5]])
    return M, 49.05 * c


def _acrobot(q):
    q1, q2 = q
    c2 = np.cos(q2)
    M = np.array([[2.663 + 2.0 * c2, 1.33 + c2], [1.33 + c2, 1.33]])
    return M, -14.715 * np.cos(q1) - 9.81 * np.cos(q1 + q2)


def _furuta(q):
    # Axis signs in the URDF (arm about +z, pendulum about the arm's +y) give M12 = +cos(a).
    _, a = q
    s, c = np.sin(a), np.cos(a)
    m11 = 1.334 + 1.3681 * s**2 + 0.0013 * c**2
    M = np.array([[m11, c], [c, 1.3681]])
    return M, -9.81 * c


def _double_cartpole(q):
    _, t1, t2 = q
    c1, c2, c12 = np.cos(t1), np.cos(t2), np.cos(t1 + t2)
    m12, m13, m23 = 15.0 * c1 + 5.0 * c12, 5.0 * c12, 3.5 + 5.0 * c2
    M = np.array([[21.0, m12, m13], [m12, 17.0 + 10.0 * c2, m23], [m13, m23, 3.5]])
    return M, 9.81 * (15.0 * c1 + 5.0 * c12)


CLOSED_FORM = {
    "cartpole": _cartpole,
    "acrobot": _acrobot,
    "furuta": _furuta,
    "double_cartpole": _double_cartpole,
}


def _path(system: str, variant: str) -> Path:
    return URDF_DIR / f"{system}_{variant}.urdf"


def _to_pin_q(model: pin.Model, coords: np.ndarray) -> np.ndarray:
    """Map generalised coordinates (angles, positions) to Pinocchio's configuration vector."""
    q = np.zeros(model.nq)
    for joint, x in zip(model.joints[1:], coords, strict=True):
        if joint.nq == 2:  # continuous joint stored as (cos, sin)
            q[joint.idx_q : joint.idx_q + 2] = np.cos(x), np.sin(x)
        else:
            assert joint.nq == 1
            q[joint.idx_q] = x
    return q


@pytest.fixture(scope="module", params=[(s, v) for s in SYSTEMS for v in VARIANTS], ids=str)
def loaded(request):
    system, variant = request.param
    model = pin.buildModelFromUrdf(str(_path(system, variant)))
    return system, variant, model


def test_joint_order_and_types(loaded):
    system, _, model = loaded
    assert tuple(model.names[1:]) == JOINTS[system]
    assert model.nv == len(JOINTS[system])
    for name, joint in zip(model.names[1:], model.joints[1:], strict=True):
        assert joint.nv == 1
        assert joint.nq == (1 if name in PRISMATIC else 2), name
    assert np.allclose(model.gravity.linear, [0.0, 0.0, -9.81])
    assert all(inertia.mass > 0 for inertia in model.inertias[1:])


def test_mass_matrix_and_potential(loaded):
    system, _, model = loaded
    data = model.createData()
    rng = np.random.default_rng(SYSTEMS.index(system))
    coords = rng.uniform(-2 * np.pi, 2 * np.pi, size=(N_SAMPLES, model.nv))
    coords[0] = 0.0  # reference configuration q0 for the potential
    v_ref = v_ref_closed = None
    for x in coords:
        q = _to_pin_q(model, x)
        M = pin.crba(model, data, q).copy()
        M = np.triu(M) + np.triu(M, 1).T
        V = pin.computePotentialEnergy(model, data, q)
        M_cf, V_cf = CLOSED_FORM[system](x)
        np.testing.assert_allclose(M, M_cf, rtol=0.0, atol=TOL)
        if v_ref is None:
            v_ref, v_ref_closed = V, V_cf
        assert abs((V - v_ref) - (V_cf - v_ref_closed)) <= TOL


def test_joint_friction(loaded):
    system, variant, model = loaded
    damping = np.array([0.5 if n in PRISMATIC else 0.1 for n in JOINTS[system]])
    friction = np.array([0.2 if n in PRISMATIC else 0.05 for n in JOINTS[system]])
    if variant == "paper":
        damping[:] = 0.0
        friction[:] = 0.0
    np.testing.assert_allclose(model.damping, damping, rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(model.friction, friction, rtol=0.0, atol=1e-15)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("system", SYSTEMS)
def test_yourdfpy_loads(system, variant):
    urdf = yourdfpy.URDF.load(str(_path(system, variant)), load_meshes=False)
    assert urdf.validate()
    assert [j.name for j in urdf.robot.joints] == list(JOINTS[system])
    for j in urdf.robot.joints:
        if j.name in ACTUATED[system]:
            assert j.limit is not None and float(j.limit.effort) == 200.0
        if j.name in PRISMATIC:
            assert j.type == "prismatic"
            assert float(j.limit.lower) == -1000.0 and float(j.limit.upper) == 1000.0
        else:
            assert j.type == "continuous"
        if variant == "paper":
            assert j.dynamics is None
        else:  # yourdfpy keeps <dynamics> attributes as strings
            assert float(j.dynamics.damping) == (0.5 if j.name in PRISMATIC else 0.1)
            assert float(j.dynamics.friction) == (0.2 if j.name in PRISMATIC else 0.05)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("system", SYSTEMS)
def test_transmissions_name_actuated_joints(system, variant):
    # yourdfpy 0.0.60 does not parse <transmission> (URDF.robot.transmission stays empty),
    # so read the XML directly.
    root = ET.parse(_path(system, variant)).getroot()
    transmissions = root.findall("transmission")
    named = [j.get("name") for t in transmissions for j in t.findall("joint")]
    assert sorted(named) == sorted(ACTUATED[system])
    for t in transmissions:
        assert t.findtext("type") == "transmission_interface/SimpleTransmission"
        for j in t.findall("joint"):
            assert [h.text for h in j.findall("hardwareInterface")] == ["EffortJointInterface"]
        assert len(t.findall("actuator")) == 1


def test_variants_differ_only_in_dynamics():
    for system in SYSTEMS:
        paper = pin.buildModelFromUrdf(str(_path(system, "paper")))
        fric = pin.buildModelFromUrdf(str(_path(system, "friction")))
        assert list(paper.names) == list(fric.names)
        for a, b in zip(paper.inertias, fric.inertias, strict=True):
            assert np.allclose(a.toDynamicParameters(), b.toDynamicParameters())
        for a, b in zip(paper.jointPlacements, fric.jointPlacements, strict=True):
            assert a.isApprox(b)
