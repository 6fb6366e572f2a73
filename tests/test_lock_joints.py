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
        j = full.joints[jid]
        if j.nq == 2:  # continuous: (cos, sin)
            q_ref[j.idx_q : j.idx_q + 2] = math.cos(value), math.sin(value)
        else:
            q_ref[j.idx_q] = value
    return pin.buildReducedModel(full, ids, q_ref)


def _random_q(model: pin.Model, rng) -> np.ndarray:
    """A random configuration (angles in [-1.5, 1.5]; continuous joints as cos, sin)."""
    q = pin.neutral(model)
    for j in model.joints[1:]:
        a = rng.uniform(-1.5, 1.5)
        if j.nq == 2:
            q[j.idx_q : j.idx_q + 2] = math.cos(a), math.sin(a)
        else:
            q[j.idx_q] = a
    return q


def _assert_same_dynamics(a: pin.Model, b: pin.Model, n: int = 6, seed: int = 0) -> None:
    """Same joints (names, order), M(q), g(q), rnea(q, v, 0) and every body frame's
    world placement at random states."""
    assert list(a.names) == list(b.names)
    da, db = a.createData(), b.createData()
    rng = np.random.default_rng(seed)
    frames = [f.name for f in b.frames if f.type == pin.FrameType.BODY]
    assert frames
    for _ in range(n):
        q = _random_q(a, rng)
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
            fa = da.oMf[a.getFrameId(name, pin.FrameType.BODY)]
            fb = db.oMf[b.getFrameId(name, pin.FrameType.BODY)]
            assert np.abs(fa.homogeneous - fb.homogeneous).max() <= TOL, name


def test_rpy_round_trip_including_the_singularity():
    rng = np.random.default_rng(1)
    cases = [rng.uniform(-math.pi, math.pi, 3) for _ in range(200)]
    cases += [np.array([r, s * (math.pi / 2 - d), y]) for r in (-2.0, 0.0, 0.7)
              for y in (0.3, -3.0) for s in (1, -1) for d in (0.0, 1e-16, 5e-10, 1e-9, 2e-9, 1e-6)]  # fmt: skip
    for rpy in cases:
        R = _rpy_matrix(rpy)
        assert np.abs(R @ R.T - np.eye(3)).max() < 1e-14
        back = _matrix_rpy(R)
        assert -math.pi / 2 <= back[1] <= math.pi / 2
        assert np.abs(_rpy_matrix(back) - R).max() < 1e-15, rpy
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
    with pytest.raises(UnknownNameError, match="'panda_hand_joint' is fixed, not movable"):
        lock_joints(panda, tmp_path / "a.urdf", ["panda_hand_joint"])
    with pytest.raises(UnknownNameError, match="'no_such_joint' is not in the URDF"):
        lock_joints(panda, tmp_path / "a.urdf", ["no_such_joint"])
    with pytest.raises(URDFError, match=r"0\.2.*\[0\.0, 0\.04\]"):
        lock_joints(panda, tmp_path / "b.urdf", {"panda_finger_joint1": 0.2})
    with pytest.raises(URDFError, match="mimics"):
        lock_joints(panda, tmp_path / "c.urdf", {"panda_finger_joint1": 0.01, "panda_finger_joint2": 0.0})  # fmt: skip
    with pytest.raises(URDFError, match="finite"):
        lock_joints(ur5, tmp_path / "d.urdf", {"elbow_joint": float("nan")})
    with pytest.raises(URDFError, match="got 'elbow_joint'"):
        lock_joints(ur5, tmp_path / "e.urdf", "elbow_joint")  # a string, not a list
    for bad in ("abc", None, True, np.array([0.5])):
        with pytest.raises(URDFError, match="position of joint 'elbow_joint' must be a number"):
            lock_joints(ur5, tmp_path / "e.urdf", {"elbow_joint": bad})
    with pytest.raises(URDFError, match="empty"):
        lock_joints(ur5, tmp_path / "e.urdf", [])
    with pytest.raises(URDFError, match="must be strings"):
        lock_joints(ur5, tmp_path / "e.urdf", [("elbow_joint", 0.5)])
    with pytest.raises(URDFError, match="is a folder"):
        lock_joints(ur5, tmp_path, ["elbow_joint"], overwrite=True)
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


def _chain_urdf(path, *, extra_joint="", extra_robot=""):
    """Five revolute joints in a chain, a -> b -> c -> d -> e; b mimics a (-2 a + 0.3), c
    mimics b (0.5 b); a has its own transmission, d and e share a differential one."""
    links = "".join(
        f'<link name="l{k}"><inertial><origin xyz="0.1 0.02 0.3" rpy="0 0 0"/><mass value="{1 + k}"/>'
        f'<inertia ixx="0.02" ixy="0.001" ixz="0" iyy="0.03" iyz="0" izz="0.015"/></inertial></link>'
        for k in range(1, 7)
    )  # fmt: skip
    axes = {"a": "0 0 1", "b": "0 1 0", "c": "1 0 0", "d": "0 0.6 0.8", "e": "0 -1 0"}
    mimic = {"b": '<mimic joint="a" multiplier="-2" offset="0.3"/>', "c": '<mimic joint="b" multiplier="0.5"/>'}  # fmt: skip
    joints = "".join(
        f'<joint name="{n}" type="revolute"><parent link="l{k}"/><child link="l{k + 1}"/>'
        f'<origin xyz="0 0.1 0.4" rpy="0.2 -0.3 0.5"/><axis xyz="{axes[n]}"/>'
        f'<limit lower="-2" upper="2" effort="10" velocity="5"/>{mimic.get(n, "")}'
        f"{extra_joint if n == 'a' else ''}</joint>"
        for k, n in enumerate("abcde", start=1)
    )  # fmt: skip
    transmissions = (
        '<transmission name="ta"><type>transmission_interface/SimpleTransmission</type>'
        '<joint name="a"/><actuator name="ma"><mechanicalReduction>50</mechanicalReduction></actuator></transmission>'
        '<transmission name="tde"><type>transmission_interface/DifferentialTransmission</type>'
        '<joint name="d"/><joint name="e"/><actuator name="md"><mechanicalReduction>20</mechanicalReduction></actuator></transmission>'
    )  # fmt: skip
    path.write_text(
        f'<?xml version="1.0"?><robot name="chain" {extra_robot}><!-- a comment to keep -->'
        f'<link name="world"/><joint name="base" type="fixed"><parent link="world"/><child link="l1"/></joint>'
        f"{links}{joints}{transmissions}</robot>"
    )  # fmt: skip
    return path


def test_chained_mimics_are_locked_down_the_chain(tmp_path):
    src = _chain_urdf(tmp_path / "chain.urdf")
    out = lock_joints(src, tmp_path / "locked.urdf", {"a": 0.4})
    assert hs.urdf_tools.movable_joints(out) == ["d", "e"]
    held = {"a": 0.4, "b": -0.5, "c": -0.25}  # b = -2 a + 0.3, c = 0.5 b
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(src, held))
    with pytest.raises(URDFError, match=r"'b' cannot be locked at -3\.7 \(it mimics 'a'\)"):
        lock_joints(src, tmp_path / "x.urdf", {"a": 2.0})  # within a's limit, b's is broken
    with pytest.raises(URDFError, match="mimics 'b'"):
        lock_joints(src, tmp_path / "x.urdf", {"a": 0.4, "c": 0.0})
    assert not (tmp_path / "x.urdf").exists()


def test_transmissions_of_locked_joints(tmp_path, caplog):
    src = _chain_urdf(tmp_path / "chain.urdf")
    assert read_actuated_joints(src) == ["a", "d", "e"]
    with pytest.raises(URDFError, match=r"'tde' .* drives \['d', 'e'\].* leave \['e'\]"):
        lock_joints(src, tmp_path / "x.urdf", {"d": 0.2})  # e would keep half an actuator
    assert not (tmp_path / "x.urdf").exists()
    out = lock_joints(src, tmp_path / "de.urdf", {"d": 0.2, "e": -0.1})
    assert hs.urdf_tools.read_transmissions(out) == [("a", 50.0)]
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(src, {"d": 0.2, "e": -0.1}))
    caplog.clear()
    with caplog.at_level("WARNING", logger="hybridsmm.urdf_tools"):
        out = lock_joints(src, tmp_path / "a.urdf", {"a": 0.1})  # ta goes, tde stays
    assert not caplog.text and read_actuated_joints(out) == ["d", "e"]
    with caplog.at_level("WARNING", logger="hybridsmm.urdf_tools"):
        out = lock_joints(hs.systems.urdf_path("cartpole"), tmp_path / "pole.urdf", ["cart_slider"])  # fmt: skip
    assert read_actuated_joints(out) is None
    assert "fully actuated" in caplog.text and "actuated=[...]" in caplog.text


def test_comments_namespaces_and_extensions(tmp_path):
    """The copy keeps the file's comments and namespace prefixes; a locked joint loses its
    extension elements (a fixed joint has no gear)."""
    ns = 'xmlns:drake="http://drake.mit.edu"'
    src = _chain_urdf(tmp_path / "chain.urdf", extra_joint='<drake:gear_ratio value="30"/>', extra_robot=ns)  # fmt: skip
    text = src.read_text().replace('<joint name="d" type="revolute">', '<joint name="d" type="revolute"><drake:rotor_inertia value="1e-4"/>')  # fmt: skip
    src.write_text(text)
    out = lock_joints(src, tmp_path / "locked.urdf", {"e": 0.0, "d": 0.0})
    copy = out.read_text()
    assert "a comment to keep" in copy and "drake:gear_ratio" in copy  # a is free
    out = lock_joints(src, tmp_path / "locked_a.urdf", {"a": 0.3})
    copy = out.read_text()
    assert "drake:rotor_inertia" in copy and "ns0:" not in copy and "drake:gear_ratio" not in copy


def test_source_that_only_the_lock_repairs(tmp_path):
    """validate_urdf refuses a joint that moves only massless links and recommends making
    it fixed; lock_joints can do that (it checks the copy, not the source)."""
    src = hs.systems.urdf_path("acrobot")
    text = src.read_text().replace("</robot>", (
        '<link name="tip"/><joint name="dummy" type="revolute"><parent link="link2"/>'
        '<child link="tip"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>'))  # fmt: skip
    bad = tmp_path / "acrobot_dummy.urdf"
    bad.write_text(text)
    with pytest.raises(URDFError, match="make the joint fixed"):
        validate_urdf(bad)
    out = lock_joints(bad, tmp_path / "fixed.urdf", {"dummy": 0.5})
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), pin.buildModelFromUrdf(str(src)))


def test_continuous_joints_and_unset_limits(tmp_path):
    """Continuous joints lock at any angle; a limit of [0, 0] (what files that leave it
    out read as) is not a range and is not checked."""
    cont = hs.systems.example_robot_urdf("double_pendulum_description/urdf/double_pendulum_continuous.urdf")  # fmt: skip
    joints = hs.urdf_tools.movable_joints(cont)
    out = lock_joints(cont, tmp_path / "c.urdf", {joints[1]: 2.5})
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(cont, {joints[1]: 2.5}))
    out = lock_joints(cont, tmp_path / "c2.urdf", {joints[0]: -3.5})
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(cont, {joints[0]: -3.5}))
    fixed = hs.systems.example_robot_urdf("double_pendulum_description/urdf/double_pendulum.urdf")
    name = hs.urdf_tools.movable_joints(fixed)[1]
    out = lock_joints(fixed, tmp_path / "f.urdf", {name: 1.0})
    _assert_same_dynamics(pin.buildModelFromUrdf(str(out)), _reduced(fixed, {name: 1.0}))


def test_axis_without_xyz_is_refused(tmp_path):
    text = hs.systems.urdf_path("acrobot").read_text()
    bad = tmp_path / "noaxis.urdf"
    bad.write_text(text.replace('<axis xyz="0 1 0"/>', "<axis/>", 1))
    assert bad.read_text() != text
    with pytest.raises(URDFError, match="<axis> without xyz"):
        validate_urdf(bad)
