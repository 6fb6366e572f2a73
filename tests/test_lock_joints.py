"""``urdf_tools.lock_joints`` against Pinocchio's ``buildReducedModel`` (the oracle).

The copy of a URDF with joints locked at positions ``theta`` must have the dynamics of the
original with those joints held at ``theta``: the same mass matrix, gravity torque and
bias forces at random states, and the same world placement of every link frame. Checked
on robots whose joint origins are rotated (the UR5's pitch of pi/2, a singularity of
roll-pitch-yaw), on a prismatic joint (the cart-pole's cart) and on a mimic pair (the
Panda's fingers).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
import torch

import hybridsmm as hs
from hybridsmm.exceptions import UnknownNameError, URDFError
from hybridsmm.urdf_tools import (
    _axis_rotation,
    _matrix_rpy,
    _rpy_matrix,
    lock_joints,
    read_actuated_joints,
    validate_urdf,
)

PANDA = "panda_description/urdf/panda.urdf"
UR5 = "ur_description/urdf/ur5_robot.urdf"
TOL = 1e-10


def _reduced(src, positions):
    """Pinocchio's model of ``src`` with ``positions`` held (the oracle)."""
    full = pin.buildModelFromUrdf(str(src))
    q_ref = pin.neutral(full)
    ids = []
    for name, value in positions.items():
        jid = full.getJointId(name)
        ids.append(jid)
        q_ref[full.joints[jid].idx_q] = value
    return pin.buildReducedModel(full, ids, q_ref)


def _assert_same_dynamics(a: pin.Model, b: pin.Model, n: int = 6, seed: int = 0) -> None:
    """Same joints (names, order), M(q), g(q), rnea(q, v, 0) and every body frame's
    world placement at random states."""
    assert list(a.names) == list(b.names)
    da, db = a.createData(), b.createData()
    rng = np.random.default_rng(seed)
    frames = [f.name for f in b.frames if f.type == pin.FrameType.BODY]
    assert frames
    for _ in range(n):
        q = rng.uniform(-1.5, 1.5, a.nq)
        v = rng.uniform(-2.0, 2.0, a.nv)
        for m, d in ((a, da), (b, db)):
            pin.crba(m, d, q)
            d.M = np.triu(d.M) + np.triu(d.M, 1).T
            pin.framesForwardKinematics(m, d, q)
        scale = max(1.0, float(np.abs(db.M).max()))
        assert np.abs(da.M - db.M).max() <= TOL * scale
        ga = pin.computeGeneralizedGravity(a, da, q)
        gb = pin.computeGeneralizedGravity(b, db, q)
        assert np.abs(ga - gb).max() <= TOL * max(1.0, float(np.abs(gb).max()))
        ha = pin.rnea(a, da, q, v, np.zeros(a.nv))
        hb = pin.rnea(b, db, q, v, np.zeros(b.nv))
        assert np.abs(ha - hb).max() <= TOL * max(1.0, float(np.abs(hb).max()))
        for name in frames:
            fa = da.oMf[a.getFrameId(name)]
            fb = db.oMf[b.getFrameId(name)]
            assert np.abs(fa.homogeneous - fb.homogeneous).max() <= TOL, name


def test_rpy_round_trip_including_the_singularity():
    rng = np.random.default_rng(1)
    cases = [rng.uniform(-math.pi, math.pi, 3) for _ in range(200)]
    cases += [np.array([r, s * math.pi / 2, y]) for r in (-2.0, 0.0, 0.7) for y in (0.3, -3.0)
              for s in (1, -1)]  # fmt: skip
    for rpy in cases:
        R = _rpy_matrix(rpy)
        assert np.abs(R @ R.T - np.eye(3)).max() < 1e-14
        back = _matrix_rpy(R)
        assert -math.pi / 2 <= back[1] <= math.pi / 2
        assert np.abs(_rpy_matrix(back) - R).max() < 1e-12, rpy
    # URDF's convention, checked against Pinocchio's own rpy conversion
    for rpy in cases[:20]:
        assert np.abs(_rpy_matrix(rpy) - pin.rpy.rpyToMatrix(*rpy)).max() < 1e-14
    # Rodrigues: a rotation about a unit axis, and the rotation's exponential
    a = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    assert np.abs(_axis_rotation(a, 0.9) - pin.exp3(0.9 * a)).max() < 1e-14


@pytest.mark.parametrize(
    "positions",
    [
        {"shoulder_lift_joint": 0.7},  # origin pitch pi/2, axis y
        {"wrist_1_joint": -2.1, "elbow_joint": 0.4},
        {"shoulder_pan_joint": 3.0, "wrist_3_joint": -1.0},
    ],
)
def test_locked_ur5_matches_pinocchio_reduced_model(positions, tmp_path):
    src = hs.systems.example_robot_urdf(UR5)
    out = lock_joints(src, tmp_path / "ur5_locked.urdf", positions)
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(src, positions))
    kept = [n for n in hs.urdf_tools.movable_joints(src) if n not in positions]
    assert hs.urdf_tools.movable_joints(out) == kept


def test_origin_at_the_rpy_singularity(tmp_path):
    """A joint about x behind an origin of pitch pi/2: the locked origin has cos(pitch) = 0
    exactly, where roll and yaw are not separable."""
    src = hs.systems.example_robot_urdf(UR5)
    tree = ET.parse(src)
    for j in tree.getroot().findall("joint"):  # not the <transmission>s' <joint>s
        if j.get("name") == "wrist_1_joint":
            j.find("axis").set("xyz", "1 0 0")
    edited = tmp_path / "ur5_x.urdf"
    tree.write(edited)
    out = lock_joints(edited, tmp_path / "locked.urdf", {"wrist_1_joint": 0.8})
    origin = next(j for j in ET.parse(out).getroot().findall("joint") if j.get("name") == "wrist_1_joint").find("origin")  # fmt: skip
    assert abs(abs(float(origin.get("rpy").split()[1])) - math.pi / 2) < 1e-9
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(edited, {"wrist_1_joint": 0.8}))  # fmt: skip


@pytest.mark.parametrize(
    ("system", "joint", "value"),
    [(UR5, "elbow_joint", 0.7), (UR5, "wrist_2_joint", -2.5), ("cartpole", "cart_slider", 0.5)],
)
def test_general_origins(system, joint, value, tmp_path):
    """Origins rotated about an axis other than the joint's (rotations that do not
    commute), for a revolute and a prismatic joint."""
    src = hs.systems.urdf_path(system) if system == "cartpole" else hs.systems.example_robot_urdf(system)  # fmt: skip
    tree = ET.parse(src)
    for j in tree.getroot().findall("joint"):
        if j.get("name") == joint:
            j.find("origin").set("rpy", "0.4 -0.9 1.3")
    edited = tmp_path / "edited.urdf"
    tree.write(edited)
    out = lock_joints(edited, tmp_path / "locked.urdf", {joint: value})
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(edited, {joint: value}))


def test_locked_prismatic_cart_and_its_transmission(tmp_path):
    """The cart-pole with its cart locked 0.5 m along the rail: the pole alone, its
    transmission (on the cart) removed, its M the pole's inertia about the hinge."""
    src = hs.systems.urdf_path("cartpole")
    out = lock_joints(src, tmp_path / "pole.urdf", {"cart_slider": 0.5})
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(src, {"cart_slider": 0.5}))
    assert read_actuated_joints(src) == ["cart_slider"]
    assert read_actuated_joints(out) is None
    pole = hs.systems.load(out)
    q = torch.tensor([[0.3], [-2.0]], dtype=torch.float64)
    M = pole.true_model.mass.mass_matrix(q)
    assert torch.allclose(M, torch.full_like(M, 3.5), atol=1e-12)  # the protocol's m l^2 + I


@pytest.mark.parametrize("how", ["names", "leader only", "open"])
def test_panda_fingers_locked_with_their_mimic(how, tmp_path):
    src = hs.systems.example_robot_urdf(PANDA)
    joints = {
        "names": ["panda_finger_joint1", "panda_finger_joint2"],
        "leader only": {"panda_finger_joint1": 0.0},
        "open": {"panda_finger_joint1": 0.03, "panda_finger_joint2": 0.03},
    }[how]
    out = lock_joints(src, tmp_path / "arm.urdf", joints)
    value = 0.03 if how == "open" else 0.0
    both = {"panda_finger_joint1": value, "panda_finger_joint2": value}
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(src, both))
    validate_urdf(out)  # no mimic left: the copy passes without waivers
    arm = hs.systems.load(out)
    assert arm.nq == 7
    assert list(arm.robot.joint_names) == [f"panda_joint{k}" for k in range(1, 8)]


def test_lock_joints_refuses_bad_requests(tmp_path):
    panda = hs.systems.example_robot_urdf(PANDA)
    ur5 = hs.systems.example_robot_urdf(UR5)
    with pytest.raises(UnknownNameError, match="panda_hand_joint"):
        lock_joints(panda, tmp_path / "a.urdf", ["panda_hand_joint"])  # a fixed joint
    with pytest.raises(URDFError, match=r"0\.2.*\[0\.0, 0\.04\]"):
        lock_joints(panda, tmp_path / "b.urdf", {"panda_finger_joint1": 0.2})
    with pytest.raises(URDFError, match="mimics"):
        lock_joints(panda, tmp_path / "c.urdf", {"panda_finger_joint1": 0.01, "panda_finger_joint2": 0.0})  # fmt: skip
    with pytest.raises(URDFError, match="finite"):
        lock_joints(ur5, tmp_path / "d.urdf", {"elbow_joint": float("nan")})
    with pytest.raises(URDFError, match="string"):
        lock_joints(ur5, tmp_path / "e.urdf", "elbow_joint")
    with pytest.raises(URDFError, match="no movable joint"):
        lock_joints(ur5, tmp_path / "f.urdf", hs.urdf_tools.movable_joints(ur5))
    for name in "abcdef":
        assert not (tmp_path / f"{name}.urdf").exists()
    out = lock_joints(ur5, tmp_path / "g.urdf", ["elbow_joint"])
    before = out.read_bytes()
    with pytest.raises(URDFError, match="exists"):
        lock_joints(ur5, out, ["wrist_1_joint"])
    assert out.read_bytes() == before
    lock_joints(ur5, out, ["wrist_1_joint"], overwrite=True)
    assert "elbow_joint" in hs.urdf_tools.movable_joints(out)
