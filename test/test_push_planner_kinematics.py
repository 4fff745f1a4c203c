"""Kinematics: PoE forward kinematics vs the facts.md closed form, Jacobians vs finite differences, URDF chains."""

import numpy as np
import pytest

from push_planner.kinematics import (
    KinematicsError,
    chain_from_urdf,
    chain_to_urdf,
    katana_chain,
    pose_error,
    sim_bridge_urdf_path,
)
from pushcell_common import katana
from pushcell_common.rigid_body import se3_exp, se3_log, so3_log, transform_inverse

CHAIN = katana_chain()


def random_q(n, seed=0):
    return np.random.default_rng(seed).uniform(CHAIN.lower, CHAIN.upper, (n, CHAIN.dof))


def closed_form_wrist(q):
    """facts.md, written out independently of pushcell_common.katana."""
    l0, l1, l2 = 0.2035, 0.1902, 0.1391
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    r = np.cos(q2) * l1 + np.cos(q2 + q3) * l2
    return np.stack([-np.sin(q1) * r, np.cos(q1) * r, l0 - np.sin(q2) * l1 - np.sin(q2 + q3) * l2], -1)


def test_forward_kinematics_matches_closed_form():
    q = random_q(500)
    wrist = CHAIN.frame(q, "wrist")[:, :3, 3]
    assert np.abs(wrist - closed_form_wrist(q)).max() < 1e-12
    # The finger tip lies L3 + rod beyond the wrist along the last link (pitch q2 + q3 + q4).
    pitch = q[:, 1] + q[:, 2] + q[:, 3]
    direction = np.stack([-np.sin(q[:, 0]) * np.cos(pitch), np.cos(q[:, 0]) * np.cos(pitch), -np.sin(pitch)], -1)
    tip = closed_form_wrist(q) + (0.1916 + 0.10) * direction
    assert np.abs(CHAIN.forward_kinematics(q)[:, :3, 3] - tip).max() < 1e-12
    assert np.abs(CHAIN.frame(q, "tool_flange")[:, :3, 3] - (closed_form_wrist(q) + 0.1916 * direction)).max() < 1e-12


def test_reference_configuration_stretched_along_y_and_frame_a_convention():
    g = CHAIN.forward_kinematics(np.zeros(5))
    assert g[:3, 3] == pytest.approx([0.0, 0.1902 + 0.1391 + 0.1916 + 0.10, 0.2035], abs=1e-12)
    assert g[:3, 2] == pytest.approx([0.0, -1.0, 0.0])  # z of A along the rod towards the wrist
    # z of A keeps pointing from the tip to the flange in any configuration.
    q = random_q(50, 3)
    tip = CHAIN.forward_kinematics(q)
    flange = CHAIN.frame(q, "tool_flange")[:, :3, 3]
    towards_wrist = (flange - tip[:, :3, 3]) / 0.10
    assert np.abs(towards_wrist - tip[:, :3, 2]).max() < 1e-12


def test_revolute_exponential_equals_general_se3_exp():
    q = random_q(200, 1)
    assert np.abs(CHAIN.joint_exponentials(q) - se3_exp(CHAIN.twists * q[..., None])).max() < 1e-12


def test_forward_kinematics_is_a_product_of_exponentials():
    q = random_q(20, 2)
    exps = se3_exp(CHAIN.twists * q[..., None])
    expected = exps[:, 0] @ exps[:, 1] @ exps[:, 2] @ exps[:, 3] @ exps[:, 4] @ CHAIN.tool_home  # Eq. 4.11
    assert np.abs(CHAIN.forward_kinematics(q) - expected).max() < 1e-12


def test_jacobian_columns_match_finite_differences():
    q = random_q(10, 4)
    h = 1e-6
    js, jb, jm = CHAIN.spatial_jacobian(q), CHAIN.body_jacobian(q), CHAIN.manipulator_jacobian(q)
    assert js.shape == (10, 6, 5)
    for i in range(5):
        dq = np.zeros(5)
        dq[i] = h
        gp, gm = CHAIN.forward_kinematics(q + dq), CHAIN.forward_kinematics(q - dq)
        spatial = se3_log(gp @ transform_inverse(gm)) / (2 * h)
        body = se3_log(transform_inverse(gm) @ gp) / (2 * h)
        linear = (gp[:, :3, 3] - gm[:, :3, 3]) / (2 * h)
        angular = so3_log(gp[:, :3, :3] @ np.swapaxes(gm[:, :3, :3], -1, -2)) / (2 * h)
        assert np.abs(spatial - js[:, :, i]).max() < 1e-7
        assert np.abs(body - jb[:, :, i]).max() < 1e-7
        assert np.abs(linear - jm[:, :3, i]).max() < 1e-7
        assert np.abs(angular - jm[:, 3:, i]).max() < 1e-7


def test_vectorised_over_leading_dimensions():
    q = random_q(12, 5).reshape(3, 4, 5)
    g = CHAIN.forward_kinematics(q)
    assert g.shape == (3, 4, 4, 4)
    assert np.allclose(g[1, 2], CHAIN.forward_kinematics(q[1, 2]))
    assert CHAIN.manipulator_jacobian(q).shape == (3, 4, 6, 5)


def test_urdf_round_trip_of_the_chain():
    other = chain_from_urdf(chain_to_urdf(CHAIN))
    q = random_q(300, 6)
    assert other.joint_names == katana.JOINT_NAMES
    assert np.allclose(other.lower, CHAIN.lower) and np.allclose(other.upper, CHAIN.upper)
    assert np.abs(other.forward_kinematics(q) - CHAIN.forward_kinematics(q)).max() < 1e-10


def test_katana_model_matches_the_sim_bridge_urdf():
    path = sim_bridge_urdf_path()
    if path is None:
        pytest.skip("sim_bridge URDF (share/sim_bridge/urdf/katana_6m180.urdf) not installed yet")
    urdf = chain_from_urdf(path)
    q = random_q(1000, 7)
    assert urdf.joint_names == katana.JOINT_NAMES
    assert np.abs(urdf.forward_kinematics(q) - CHAIN.forward_kinematics(q)).max() < 1e-9
    flange = chain_from_urdf(path, tip_link="tool_flange")
    assert np.abs(flange.forward_kinematics(q)[:, :3, 3] - CHAIN.frame(q, "tool_flange")[:, :3, 3]).max() < 1e-9


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<robot", "not valid XML"),
        ('<robot name="r"><link name="base_link"/></robot>', "no joint chain"),
        (
            '<robot name="r"><joint name="j" type="prismatic"><parent link="base_link"/><child link="finger_tip"/>'
            "</joint></robot>",
            "unsupported type",
        ),
        (
            '<robot name="r"><joint name="j" type="revolute"><parent link="base_link"/><child link="finger_tip"/>'
            '<axis xyz="0 0 x"/></joint></robot>',
            "axis",
        ),
    ],
)
def test_bad_urdf_is_refused_with_a_reason(text, message):
    with pytest.raises(KinematicsError, match=message):
        chain_from_urdf(text)


def test_missing_urdf_file_is_named(tmp_path):
    with pytest.raises(KinematicsError, match="does not exist"):
        chain_from_urdf(tmp_path / "nope.urdf")


def test_pose_error_small_angles():
    g = CHAIN.forward_kinematics(np.zeros(5))
    h = CHAIN.forward_kinematics(np.array([0.0, 0.0, 0.0, 0.0, 1e-7]))
    dp, dr = pose_error(h, g)
    assert dp < 1e-12 and dr == pytest.approx(1e-7, rel=1e-3)


def test_shared_katana_closed_forms_match_the_chain():
    q = random_q(200, 8)
    assert np.abs(katana.wrist_point(q) - closed_form_wrist(q)).max() < 1e-12
    assert np.abs(katana.finger_tip_point(q) - CHAIN.forward_kinematics(q)[:, :3, 3]).max() < 1e-12
    assert np.allclose(katana.JOINT_LOWER, CHAIN.lower) and np.allclose(katana.JOINT_UPPER, CHAIN.upper)
    assert katana.ENCODER_COUNTS_PER_REV.tolist() == [51200, 94976, 81408, 51200, 51200]
