"""FirmwareClock: the host time of the firmware's readings, whatever latency they arrive with."""

import numpy as np

from katana_driver.link import FirmwareClock

TICK = 0.01


def test_readings_are_timed_by_their_tick_not_their_late_arrival():
    rng = np.random.default_rng(3)
    clock = FirmwareClock(window_s=1.0)
    start = 100.0  # host time of tick 0
    errors = []
    for tick in range(0, 1000):
        taken = start + tick * TICK
        latency = 0.001 + (rng.exponential(0.01) if rng.random() < 0.8 else rng.uniform(0.05, 0.2))
        errors.append(clock.sample_time(tick, taken + latency) - taken)
    errors = np.array(errors[20:])  # once a quick reading has come
    assert errors.min() >= 0.001 - 1e-9  # never before the reading was taken
    assert errors.max() < 0.003, errors.max()  # the 50-200 ms stalls do not show
    assert clock.sample_time(1000, start + 5.0) <= start + 5.0  # never after the arrival


def test_a_firmware_that_skipped_quanta_is_followed_within_the_window():
    clock = FirmwareClock(window_s=0.5)
    for tick in range(100):
        clock.sample_time(tick, 10.0 + tick * TICK + 0.001)
    # the firmware fell 2 s behind and skipped ahead: its tick 100 is taken at host 13.0
    late = [clock.sample_time(tick, 13.0 + (tick - 100) * TICK + 0.001) for tick in range(100, 200)]
    truth = 13.0 + np.arange(100) * TICK
    assert late[0] - truth[0] < 0.002  # an arrival bounds the estimate: never later than it
    assert np.abs(np.array(late[60:]) - truth[60:] - 0.001).max() < 1e-9  # offset re-learnt after 0.5 s


def test_a_tick_count_that_goes_back_starts_afresh():
    clock = FirmwareClock()
    for tick in range(5000, 5100):
        clock.sample_time(tick, 50.0 + tick * TICK)
    assert abs(clock.sample_time(3, 200.001) - 200.001) < 1e-12  # restarted firmware: offset unknown
    assert abs(clock.sample_time(4, 200.05) - 200.011) < 1e-9  # timed from the restarted reading
