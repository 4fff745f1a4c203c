"""Angle <-> encoder conversion per joint (facts.md, KNI convention with gain 1, offset 0).

    angle = angleOffset - 2 pi (enc - encOffset) / (countsPerRev * dir)
    enc   = encOffset + dir * countsPerRev * (angleOffset - angle) / (2 pi)

Both are affine, so a cubic in angle is a cubic in encoder counts with scaled coefficients
(`counts_per_rad`, sign included).
"""

from __future__ import annotations

import numpy as np

from katana_driver.limits import ANGLE_AT_OFFSET, COUNTS_PER_REV, ENCODER_DIRECTION, ENCODER_OFFSET

# d(enc)/d(angle) per joint: -dir * cpr / (2 pi).
COUNTS_PER_RAD = -ENCODER_DIRECTION * COUNTS_PER_REV / (2.0 * np.pi)


def angles_to_counts(angles: np.ndarray) -> np.ndarray:
    """Joint angles (rad, last axis = 5 joints) -> encoder counts (float, not rounded)."""
    angles = np.asarray(angles, dtype=float)
    return ENCODER_OFFSET + ENCODER_DIRECTION * COUNTS_PER_REV * (ANGLE_AT_OFFSET - angles) / (2.0 * np.pi)


def counts_to_angles(counts: np.ndarray) -> np.ndarray:
    """Encoder counts (last axis = 5 joints) -> joint angles (rad)."""
    counts = np.asarray(counts, dtype=float)
    return ANGLE_AT_OFFSET - 2.0 * np.pi * (counts - ENCODER_OFFSET) / (COUNTS_PER_REV * ENCODER_DIRECTION)


def angles_to_encoders(angles: np.ndarray) -> np.ndarray:
    """Joint angles -> integer encoder readings (rounded to the nearest count)."""
    return np.rint(angles_to_counts(angles)).astype(np.int64)
