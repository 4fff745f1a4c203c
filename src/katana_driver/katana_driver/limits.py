"""Katana 6M180 joint figures in one place (facts.md: KNI 3.9.2 ranges, encoder conventions).

Velocity limits come from the public driver's speed limit of about 180 encoder counts per 10 ms
quantum, converted to rad/s with each joint's counts per revolution.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = tuple(f"katana_joint{i}" for i in range(1, 6))
N_JOINTS = 5

# KNI 3.9.2, Katana 300 (facts.md), rad.
POSITION_LOWER = np.array([-3.0255, -2.1686, -0.0000, -2.0333, -2.9898])
POSITION_UPPER = np.array([3.0255, 0.3273, 2.2218, 2.0281, 2.9932])

# Encoder counts per revolution (facts.md, 6M180 / Katana 300).
COUNTS_PER_REV = np.array([51200, 94976, 81408, 51200, 51200])
ENCODER_OFFSET = np.array([31000, 31000, 31000, 31000, 31000])
# Rotation direction of each encoder relative to the joint angle (this project's convention).
ENCODER_DIRECTION = np.array([-1, 1, -1, 1, 1])
# Joint angle at the encoder offset (the calibration stop): the upper limit of each joint.
ANGLE_AT_OFFSET = POSITION_UPPER.copy()

TICK_S = 0.01  # controller trajectory time quantum (facts.md)
SPEED_LIMIT_COUNTS_PER_TICK = 180.0
VELOCITY_LIMIT = SPEED_LIMIT_COUNTS_PER_TICK / TICK_S * 2.0 * np.pi / COUNTS_PER_REV  # rad/s
