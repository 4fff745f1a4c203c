"""Closed-form Katana 6M180 kinematics (facts.md), for checking the URDF and placing the arm.

The planner owns the real kinematics (push_planner); this is the closed form of the original
code, used by sim_bridge's tests and to choose configurations of the simulated arm.
"""

from __future__ import annotations

import numpy as np

from pushcell_common.rigid_body import Array

L0, L1, L2, L3 = 0.2035, 0.1902, 0.1391, 0.1916
FINGER_LENGTH = 0.10
JOINT_LOWER = np.array([-3.0255, -2.1686, -0.0000, -2.0333, -2.9898])
JOINT_UPPER = np.array([3.0255, 0.3273, 2.2218, 2.0281, 2.9932])


def wrist_point(q: Array) -> Array:
    """Wrist point (..., 3) of joint vectors q (..., 5) (facts.md closed form):
    x = -sin q1 (cos q2 L1 + cos(q2+q3) L2), y = cos q1 (...), z = L0 - sin q2 L1 - sin(q2+q3) L2."""
    q = np.asarray(q, float)
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    r = np.cos(q2) * L1 + np.cos(q2 + q3) * L2
    z = L0 - np.sin(q2) * L1 - np.sin(q2 + q3) * L2
    return np.stack([-np.sin(q1) * r, np.cos(q1) * r, z], axis=-1)


def tool_direction(q: Array) -> Array:
    """Unit vector (..., 3) along the last link (wrist towards flange): pitch q2+q3+q4 below horizontal."""
    q = np.asarray(q, float)
    phi = q[..., 1] + q[..., 2] + q[..., 3]
    return np.stack([-np.sin(q[..., 0]) * np.cos(phi), np.cos(q[..., 0]) * np.cos(phi), -np.sin(phi)], axis=-1)


def finger_point(q: Array) -> Array:
    """Finger frame A origin (sphere centre): wrist + (L3 + 0.10) along the last link."""
    return wrist_point(q) + (L3 + FINGER_LENGTH) * tool_direction(q)
