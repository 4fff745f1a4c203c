"""Katana 6M180 figures shared by the cell (facts.md; KNI 3.9.2 joint ranges).

ROS-free constants only. Conventions (common brief): the base frame is `world` (table top z = 0),
the reference configuration q = 0 is the arm stretched along +Y, axis 1 is vertical, axes 2-4
are parallel pitch axes, axis 5 rolls about the last link. With the facts.md closed form
(wrist z = L0 - sin q2 L1 - sin(q2+q3) L2) a positive q2 lowers the arm, so the pitch axes
point along -X. The finger rod (0.10 m, radius 0.006 m) continues the last link beyond the tool
flange and ends in a sphere of radius 0.015 m whose centre is frame A; z of A points along the
rod towards the wrist (-Y at q = 0) and x of A is +X at q = 0.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = ("katana_joint1", "katana_joint2", "katana_joint3", "katana_joint4", "katana_joint5")

# Link lengths (m): base to shoulder, upper arm, forearm, wrist to tool flange.
L0 = 0.2035
L1 = 0.1902
L2 = 0.1391
L3 = 0.1916

FINGER_ROD_LENGTH = 0.10
FINGER_ROD_RADIUS = 0.006
FINGER_SPHERE_RADIUS = 0.015

# Joint ranges (rad), Katana 300 with KNI 3.9.2.
JOINT_LOWER = np.array([-3.0255, -2.1686, -0.0000, -2.0333, -2.9898])
JOINT_UPPER = np.array([3.0255, 0.3273, 2.2218, 2.0281, 2.9932])

ENCODER_COUNTS_PER_REV = np.array([51200, 94976, 81408, 51200, 51200])

# Joint axes (unit omega) and one point on each axis at q = 0, in the base frame (thesis Fig. 4.3).
JOINT_AXES = np.array(
    [
        [0.0, 0.0, 1.0],
        [-1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
    ]
)
JOINT_POINTS = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, L0],
        [0.0, L1, L0],
        [0.0, L1 + L2, L0],
        [0.0, L1 + L2, L0],
    ]
)
# Tool flange and finger tip (frame A) positions at q = 0.
FLANGE_POSITION = np.array([0.0, L1 + L2 + L3, L0])
FINGER_TIP_POSITION = np.array([0.0, L1 + L2 + L3 + FINGER_ROD_LENGTH, L0])
# Rotation of frame A at q = 0 (columns: x, y, z of A in the base frame).
FINGER_TIP_ROTATION = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def wrist_point(q: np.ndarray) -> np.ndarray:
    """Closed form of facts.md: the wrist point (on axis 4, before L3) for joint angles (..., 5)."""
    q = np.asarray(q, dtype=float)
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    r = np.cos(q2) * L1 + np.cos(q2 + q3) * L2
    return np.stack([-np.sin(q1) * r, np.cos(q1) * r, L0 - np.sin(q2) * L1 - np.sin(q2 + q3) * L2], axis=-1)


def finger_tip_point(q: np.ndarray) -> np.ndarray:
    """Closed form of frame A's origin: wrist point + (L3 + rod) along the last link (pitch q2+q3+q4)."""
    q = np.asarray(q, dtype=float)
    q1, pitch = q[..., 0], q[..., 1] + q[..., 2] + q[..., 3]
    direction = np.stack([-np.sin(q1) * np.cos(pitch), np.cos(q1) * np.cos(pitch), -np.sin(pitch)], axis=-1)
    return wrist_point(q) + (L3 + FINGER_ROD_LENGTH) * direction
