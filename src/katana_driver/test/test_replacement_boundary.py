"""replacement_boundary: where a new trajectory may take over a running one."""

import numpy as np

from katana_driver.executor import replacement_boundary
from katana_driver.limits import TICK_S

DURATIONS = np.array([10, 10, 10, 10])  # ticks


def test_the_first_boundary_at_least_the_margin_ahead_is_chosen():
    margin = 5 * TICK_S
    assert replacement_boundary(DURATIONS, 0, 2, 0.0, margin) == 0  # 8 ticks ahead
    assert replacement_boundary(DURATIONS, 0, 6, 0.0, margin) == 1  # 4 ahead: the next one, 14
    assert replacement_boundary(DURATIONS, 3, 6, 0.0, margin) is None  # the trajectory ends too soon


def test_an_old_reading_moves_the_boundary_on_by_its_age():
    margin = 5 * TICK_S
    # Read 2 ticks into segment 0; 4 ticks have passed since the firmware took the reading.
    assert replacement_boundary(DURATIONS, 0, 2, 0.0, margin) == 0
    assert replacement_boundary(DURATIONS, 0, 2, 4 * TICK_S, margin) == 1
    assert replacement_boundary(DURATIONS, 2, 2, 12 * TICK_S, margin) == 3
    assert replacement_boundary(DURATIONS, 2, 2, 14 * TICK_S, margin) is None
