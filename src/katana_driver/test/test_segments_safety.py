"""Encoders, Hermite segments (Eq. 4.65) and the trajectory safety check."""

import numpy as np
import pytest

from katana_driver import limits
from katana_driver.encoders import angles_to_counts, angles_to_encoders, counts_to_angles
from katana_driver.safety import TrajectoryRejectedError, check_trajectory
from katana_driver.segments import hermite_segments, to_angles, to_counts

HOME = np.array([0.0, -0.6, 1.2, 0.6, 0.0])


def test_encoder_round_trip_and_facts_conventions():
    rng = np.random.default_rng(1)
    q = rng.uniform(limits.POSITION_LOWER, limits.POSITION_UPPER, size=(50, 5))
    assert np.allclose(counts_to_angles(angles_to_counts(q)), q, atol=1e-12)
    # the encoder offset 31000 sits at the calibration angle; one revolution = counts per rev
    assert np.allclose(angles_to_counts(limits.ANGLE_AT_OFFSET), 31000)
    step = angles_to_counts(limits.ANGLE_AT_OFFSET - 2 * np.pi) - 31000
    assert np.allclose(step, limits.ENCODER_DIRECTION * limits.COUNTS_PER_REV)
    enc = angles_to_encoders(q)
    assert enc.dtype == np.int64 and np.all(np.abs(counts_to_angles(enc) - q) <= np.pi / limits.COUNTS_PER_REV)


def test_hermite_segments_interpolate_waypoints_and_velocities():
    rng = np.random.default_rng(2)
    t = np.array([0.0, 0.13, 0.5, 0.52, 1.0])
    p = HOME + rng.normal(scale=0.1, size=(5, 5))
    v = rng.normal(scale=0.3, size=(5, 5))
    seg = hermite_segments(t, p, v)
    assert list(seg.durations) == [13, 37, 2, 48]
    sp, sv = seg.sample()
    assert sp.shape == (101, 5)
    ticks = np.rint(t / 0.01).astype(int)
    assert np.allclose(sp[ticks], p, atol=1e-12)
    assert np.allclose(sv[ticks], v, atol=1e-9)
    # C1 continuity at inner boundaries: both neighbouring segments agree
    for k in range(len(seg) - 1):
        q_end, v_end = seg.end_state(k)
        q_next, v_next = seg.evaluate(np.array(k + 1), np.array(0.0))
        assert np.allclose(q_end, q_next) and np.allclose(v_end, v_next / 0.01)
    # counts <-> angles of whole segments
    back = to_angles(to_counts(seg))
    assert np.allclose(back.coeffs, seg.coeffs, atol=1e-12)


def test_hermite_rejects_waypoints_in_one_tick():
    with pytest.raises(ValueError, match="at least one 10 ms tick"):
        hermite_segments(np.array([0.0, 0.004]), np.zeros((2, 5)), np.zeros((2, 5)))


def trajectory(delta, duration=1.0, n=11):
    t = np.linspace(0, duration, n)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    ds = 0.5 * np.pi / duration * np.sin(np.pi * t / duration)
    return t, HOME + s[:, None] * delta, ds[:, None] * delta


def test_safe_trajectory_passes():
    t, p, v = trajectory(np.array([0.3, 0.1, -0.1, 0.2, 0.5]))
    seg = check_trajectory(t, p, v, HOME)
    assert seg.total_ticks == 100


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda t, p, v: (t, p + np.array([0, 0, 0, 0, 3.5]) * (t[:, None] > 0.5), v), "katana_joint5 position"),
        (lambda t, p, v: (t, p, v * 30), "velocity"),
        (lambda t, p, v: (t[::-1], p, v), "increase strictly"),
        (lambda t, p, v: (t, p + 0.2, v), "discontinuous start"),
        (lambda t, p, v: (t, np.where(np.isnan(p), 0, p) * np.nan, v), "non-finite"),
        (lambda t, p, v: (t, p[:, :4], v[:, :4]), r"must both be \(11, 5\)"),
    ],
)
def test_bad_trajectories_rejected_with_reason(change, reason):
    t, p, v = change(*trajectory(np.array([0.3, 0.1, -0.1, 0.2, 0.5])))
    with pytest.raises(TrajectoryRejectedError, match=reason):
        check_trajectory(t, p, v, HOME)


def test_overshoot_between_waypoints_is_caught():
    """Waypoints inside the limits, but the Hermite cubic between them leaves the range of joint 3."""
    t = np.array([0.0, 1.0])
    p = np.array([[0, -0.6, 0.05, 0, 0], [0, -0.6, 0.05, 0, 0]])
    v = np.array([[0, 0, -1.0, 0, 0], [0, 0, -1.0, 0, 0]])
    with pytest.raises(TrajectoryRejectedError, match=r"katana_joint3 position .* interpolated tick"):
        check_trajectory(t, p, v)
