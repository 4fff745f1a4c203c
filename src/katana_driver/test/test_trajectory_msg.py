"""JointTrajectory -> arrays for the executor (the node's only conversion)."""

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from katana_driver.driver_node import trajectory_to_arrays
from katana_driver.safety import TrajectoryRejectedError

NAMES = [f"katana_joint{i}" for i in range(1, 6)]


def make(names, points):
    msg = JointTrajectory()
    msg.joint_names = names
    for t, q, v in points:
        pt = JointTrajectoryPoint()
        pt.positions = list(q)
        pt.velocities = list(v)
        pt.time_from_start = Duration(sec=int(t), nanosec=round((t - int(t)) * 1e9))
        msg.points.append(pt)
    return msg


def test_reorders_joints_by_name():
    names = NAMES[::-1]
    msg = make(names, [(0.0, [5, 4, 3, 2, 1], [0.5, 0.4, 0.3, 0.2, 0.1]), (1.5, [5, 4, 3, 2, 1], [0] * 5)])
    t, p, v = trajectory_to_arrays(msg)
    assert np.allclose(t, [0, 1.5])
    assert np.allclose(p[0], [1, 2, 3, 4, 5]) and np.allclose(v[0], [0.1, 0.2, 0.3, 0.4, 0.5])


def test_missing_velocities_from_finite_differences():
    msg = make(NAMES, [(k * 0.5, [k * 0.1] * 5, []) for k in range(4)])
    _, _, v = trajectory_to_arrays(msg)
    assert np.allclose(v[1:-1], 0.2) and np.allclose(v[[0, -1]], 0.0)


@pytest.mark.parametrize(
    ("names", "points", "reason"),
    [
        (NAMES[:4], [(0.0, [0] * 4, [])], "joint_names must be exactly"),
        (NAMES, [], "no points"),
        (NAMES, [(0.0, [0] * 4, [])], "point 0 has 4 positions"),
        (NAMES, [(0.0, [0] * 5, [0] * 3)], "point 0 has 3 velocities"),
    ],
)
def test_malformed_trajectories_rejected(names, points, reason):
    with pytest.raises(TrajectoryRejectedError, match=reason):
        trajectory_to_arrays(make(names, points))
