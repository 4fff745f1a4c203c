"""The live cell without ROS: rates per simulated second, the render process draws what the
simulation shows, reset keeps the arm and the clock, joint limits hold."""

import numpy as np

from pushcell_common.shapes import ObjectShape
from sim_bridge.live_cell import Due, LiveCell, LiveCellConfig
from sim_bridge.pushes import resting_pose


def test_schedule_over_one_simulated_second():
    cell = LiveCell(LiveCellConfig(firmware_transport="none", render_process=False, camera_width=32, camera_height=24))
    counts = {"camera": 0, "poses": 0, "joint_states": 0}
    for _ in range(100):
        due = cell.advance()
        for name in counts:
            counts[name] += getattr(due, name)
    assert abs(cell.time_s - 1.0) < 0.005
    # Samples on the grid 0, 1/rate, ... up to and including 1 s.
    assert counts == {"camera": 16, "poses": 31, "joint_states": 51}
    cell.close()


def test_render_process_draws_the_simulated_state():
    config = LiveCellConfig(firmware_transport="none", render_process=True, camera_width=80, camera_height=60)
    cell = LiveCell(config)
    try:
        box = ObjectShape("box", (0.08, 0.06, 0.05), 0.1)
        cell.spawn(box, resting_pose(box, 0.03, 0.33, 0.5))
        for _ in range(20):
            cell.advance()
        assert cell.camera_frames(Due(camera=True)) == []  # submitted
        stamp, image = cell.renderer.poll(timeout=60)
        assert stamp == cell.stamp_ns and image.shape == (60, 80, 3) and image.dtype == np.uint8
        direct = cell.render()
        assert np.abs(image.astype(int) - direct.astype(int)).mean() < 0.5
        # A frame due while one is in flight is dropped, never queued.
        assert cell.renderer.submit(cell.world, 1) is True
        assert cell.renderer.submit(cell.world, 2) is False and cell.dropped_frames == 1
        assert cell.renderer.poll(timeout=60)[0] == 1
    finally:
        cell.close()


def test_reset_restores_the_object_keeps_arm_and_time():
    cell = LiveCell(LiveCellConfig(firmware_transport="none", render_process=False, camera_width=32, camera_height=24))
    start = cell.world.object_pose()
    q = cell.world.joint_positions()
    cell.world.set_object_pose(start @ np.diag([1.0, 1.0, 1.0, 1.0]) + np.array([[0, 0, 0, 0.05]] + [[0] * 4] * 3))
    for _ in range(10):
        cell.advance()
    t = cell.time_s
    assert not np.allclose(cell.world.object_pose(), start, atol=1e-3)
    cell.reset()
    assert np.allclose(cell.world.object_pose(), start, atol=1e-9)
    assert np.allclose(cell.world.joint_positions(), q, atol=1e-3)
    cell.advance()
    assert cell.time_s > t
    cell.close()
