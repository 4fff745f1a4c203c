"""The Katana URDF: forward kinematics match the closed form of facts.md; limits and frames."""

import xml.etree.ElementTree as ET

import numpy as np

from sim_bridge.kinematics import JOINT_LOWER, JOINT_UPPER, L3, finger_point, tool_direction, wrist_point
from sim_bridge.world import JOINT_NAMES, CellWorld, urdf_path


def _link_frames(world: CellWorld, q: np.ndarray) -> dict[str, np.ndarray]:
    c = world.client
    for j, value in zip(world.joint_indices, q):
        c.resetJointState(world.arm_id, j, float(value))
    out = {}
    for j in range(c.getNumJoints(world.arm_id)):
        name = c.getJointInfo(world.arm_id, j)[12].decode()
        state = c.getLinkState(world.arm_id, j, computeForwardKinematics=True)
        rot = np.array(c.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        out[name] = (np.array(state[4]), rot)
    return out


def test_fk_at_random_joint_vectors_matches_closed_form():
    world = CellWorld(arm=True)
    rng = np.random.default_rng(20)
    qs = rng.uniform(JOINT_LOWER, JOINT_UPPER, size=(20, 5))
    for q in qs:
        frames = _link_frames(world, q)
        wrist, _ = frames["link4"]
        assert np.linalg.norm(wrist - wrist_point(q)) < 1e-6
        flange, _ = frames["tool_flange"]
        assert np.linalg.norm(flange - (wrist_point(q) + L3 * tool_direction(q))) < 1e-6
        tip, rot = frames["finger_tip"]
        assert np.linalg.norm(tip - finger_point(q)) < 1e-6
        # Frame A: z along the rod towards the wrist.
        assert np.allclose(rot[:, 2], -tool_direction(q), atol=1e-6)
    world.close()


def test_reference_configuration_is_stretched_along_y():
    world = CellWorld(arm=True)
    frames = _link_frames(world, np.zeros(5))
    tip, _ = frames["finger_tip"]
    assert np.allclose(tip, [0.0, 0.1902 + 0.1391 + 0.1916 + 0.10, 0.2035], atol=1e-9)
    world.close()


def test_urdf_names_and_limits():
    root = ET.parse(urdf_path()).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {link.get("name") for link in root.findall("link")}
    assert {"base_link", "link1", "link2", "link3", "link4", "link5", "tool_flange", "finger_tip"} <= links
    lower = [float(joints[n].find("limit").get("lower")) for n in JOINT_NAMES]
    upper = [float(joints[n].find("limit").get("upper")) for n in JOINT_NAMES]
    assert np.allclose(lower, JOINT_LOWER) and np.allclose(upper, JOINT_UPPER)
    for link in root.findall("link"):
        assert float(link.find("inertial/mass").get("value")) > 0.0


def test_position_control_respects_joint_limits():
    world = CellWorld(arm=True)
    world.set_joint_targets(JOINT_UPPER + 0.5, np.zeros(5))
    world.step(960)
    q = world.joint_positions()
    assert np.all(q <= JOINT_UPPER + 0.02), q
    assert np.all(np.abs(q - JOINT_UPPER) < 0.05), q
    world.close()
