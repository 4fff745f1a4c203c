"""Push trajectories (Sec. 4.5): approach + straight push; the finger stays within 1 mm of the line."""

import numpy as np
import pytest

from push_planner.collision import katana_collision_model
from push_planner.kinematics import katana_chain
from push_planner.planner import PathPlanner, PlannerConfig
from push_planner.push import PushPlanner, finger_orientation, tilt_of_orientation
from push_planner.trajectory import JointTrajectoryArrays

CHAIN = katana_chain()
HOME = np.array([0.0, -1.57, 1.57, 1.0, 0.0])


@pytest.fixture(scope="module")
def pusher():
    model = katana_collision_model(CHAIN, [])
    return PushPlanner(CHAIN, PathPlanner(CHAIN, model, PlannerConfig(time_limit_s=30.0)))


def dense_line_distance(traj, p0, p1, per_segment=25):
    """Finger distance from the segment along the executed cubic Hermite motion (independent resampling)."""
    t = np.concatenate(
        [np.linspace(a, b, per_segment, endpoint=False) for a, b in zip(traj.times[:-1], traj.times[1:])]
        + [traj.times[-1:]]
    )
    q, _ = traj.sample(t)
    p = CHAIN.forward_kinematics(q)[:, :3, 3]
    d = p1 - p0
    u = np.clip((p - p0) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (p0 + u[:, None] * d), axis=1)


@pytest.mark.parametrize(
    ("start", "direction", "length"),
    [
        ([0.10, 0.33, 0.04], [-1.0, 0.0, 0.0], 0.20),  # sideways across the front, like the original demo
        ([0.0, 0.30, 0.02], [0.0, 1.0, 0.0], 0.10),  # straight away from the base, low
        ([-0.05, 0.40, 0.10], [0.3, -1.0, 0.0], 0.10),  # diagonal towards the base, high
        ([-0.02, 0.28, 0.02], [0.1, 1.0, 0.0], 0.20),  # radial, 0.28 -> 0.48 m: the tilt must change
    ],
)
def test_push_keeps_the_finger_within_1mm_of_the_line(pusher, start, direction, length):
    p0 = np.array(start)
    d = np.array(direction) / np.linalg.norm(direction)
    plan = pusher.plan(HOME, p0, d, length, 2.5, seed=0)
    assert plan.success, plan.message
    traj = plan.trajectory
    k = plan.push_start_index
    push_t = traj.times[k:]
    push = JointTrajectoryArrays(push_t, traj.positions[k:], traj.velocities[k:])
    assert push.duration == pytest.approx(2.5)
    dist = dense_line_distance(push, p0, p0 + length * d)
    assert dist.max() <= 1e-3
    # It starts and ends where asked.
    ends = CHAIN.forward_kinematics(push.positions[[0, -1]])[:, :3, 3]
    assert ends[0] == pytest.approx(p0, abs=1e-4)
    assert ends[1] == pytest.approx(p0 + length * d, abs=1e-4)
    # The whole trajectory starts at the given configuration and never jumps.
    assert traj.positions[0] == pytest.approx(HOME)
    assert np.abs(np.diff(traj.positions, axis=0)).max() < 0.2
    # The finger orientation is of the reachable family and reported.
    assert "finger tilt" in plan.message
    assert tilt_of_orientation(plan.push_poses[0][:3, :3]) == pytest.approx(plan.tilt)
    assert tilt_of_orientation(plan.push_poses[-1][:3, :3]) == pytest.approx(plan.tilt_end)
    reached = CHAIN.forward_kinematics(push.positions)
    assert np.abs(reached[:, :3, :3] - plan.push_poses[:, :3, :3]).max() < 1e-3
    # Joint velocities at the push points match the finger velocity (DLS).
    jac = CHAIN.manipulator_jacobian(push.positions)
    lin = np.einsum("kij,kj->ki", jac[:, :3], push.velocities)
    speed = np.linalg.norm(lin, axis=1)
    assert speed.max() == pytest.approx(1.875 * length / 2.5, rel=0.05)  # peak of the minimum-jerk profile


def test_finger_orientation_family():
    r = finger_orientation(np.array([0.0, 0.35, 0.05]), np.radians(60))
    assert r.T @ r == pytest.approx(np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    assert tilt_of_orientation(r) == pytest.approx(np.radians(60))
    # At tilt 0 in front of the base it is frame A of the reference configuration.
    assert finger_orientation(np.array([0.0, 0.5, 0.2]), 0.0) == pytest.approx(CHAIN.tool_home[:3, :3])


@pytest.mark.parametrize(
    ("start", "direction", "length", "duration", "reason"),
    [
        ([0.1, 0.33, 0.04], [-1.0, 0.0, 0.0], 0.0, 2.0, "length must be a positive"),
        ([0.1, 0.33, 0.04], [0.0, 0.0, 0.0], 0.2, 2.0, "zero length"),
        ([0.1, 0.33, 0.04], [np.nan, 0.0, 0.0], 0.2, 2.0, "finite"),
        ([np.inf, 0.33, 0.04], [-1.0, 0.0, 0.0], 0.2, 2.0, "finite"),
        ([0.1, 0.33, 0.04], [-1.0, 0.0, 0.0], 0.2, 0.0, "duration"),
        ([0.0, 1.2, 0.04], [-1.0, 0.0, 0.0], 0.2, 2.0, "not reachable"),
        ([0.0, 0.02, 0.04], [1.0, 0.0, 0.0], 0.01, 2.0, "base axis"),
    ],
)
def test_bad_pushes_are_refused_with_a_reason(pusher, start, direction, length, duration, reason):
    plan = pusher.plan(HOME, np.array(start), np.array(direction), length, duration)
    assert not plan.success
    assert reason in plan.message


def test_start_configuration_outside_limits_is_refused(pusher):
    plan = pusher.plan(
        np.array([0.0, 1.0, 1.0, 0.0, 0.0]), np.array([0.1, 0.33, 0.04]), np.array([-1.0, 0, 0]), 0.2, 2.0
    )
    assert not plan.success and "outside the joint limits" in plan.message


def test_requested_finger_tilt_is_used_when_reachable(pusher):
    start = np.array([0.10, 0.33, 0.04])
    requested = finger_orientation(start, np.radians(65.0))
    plan = pusher.plan(HOME, start, np.array([-1.0, 0.0, 0.0]), 0.2, 2.5, preferred_rotation=requested, seed=0)
    assert plan.success, plan.message
    assert np.degrees(plan.tilt) == pytest.approx(65.0)
    assert "requested 65 deg" in plan.message
