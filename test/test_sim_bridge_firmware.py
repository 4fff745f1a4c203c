"""sim_node's firmware emulator driven through its pty by the katana_driver link layer: the
simulated arm follows streamed cubic segments (the encoder counts the emulator reports)."""

import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from sim_bridge.world import HOME_JOINT_POSITIONS

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.mark.timeout(240)
@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_arm_follows_segments_streamed_over_the_serial_link(ros_env, transport):
    from katana_driver.link import KatanaLink
    from katana_driver.segments import hermite_segments, to_counts

    cmd = [
        sys.executable,
        "-X",
        "faulthandler",
        "-m",
        "sim_bridge.sim_node",
        "--ros-args",
        "-p",
        "camera_width:=64",
        "-p",
        "camera_height:=48",
        "-p",
        f"firmware_transport:={transport}",
    ]
    proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, device = [], None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and device is None:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("DEVICE "):
            device = line.split(None, 1)[1].strip()
    threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True).start()
    link = None
    try:
        assert device, "".join(lines)
        if transport == "tcp":
            assert device.startswith("socket://127.0.0.1:")
        link = KatanaLink(device).start()
        assert link.wait_connected(30), link.last_error
        state = link.wait_state(time.monotonic(), 10)
        assert state is not None
        q0 = state.positions.copy()
        # The emulator reads the simulated arm at its home configuration.
        assert np.allclose(q0, HOME_JOINT_POSITIONS, atol=0.02), q0
        goal = q0 + np.array([0.4, 0.2, -0.2, 0.1, 0.5])
        times = np.linspace(0.0, 2.0, 5)
        s = (1 - np.cos(np.pi * times / 2.0)) / 2.0
        ds = np.pi / 4.0 * np.sin(np.pi * times / 2.0)
        positions = q0 + s[:, None] * (goal - q0)
        velocities = ds[:, None] * (goal - q0)
        segments = to_counts(hermite_segments(times, positions, velocities))
        link.append(segments.durations, segments.coeffs, first=True, last=True)
        deadline = time.monotonic() + 30
        final = None
        while time.monotonic() < deadline:
            final = link.wait_state(time.monotonic(), 5)
            if final is not None and np.abs(final.positions - goal).max() < 0.01:
                break
            time.sleep(0.05)
        assert final is not None and np.abs(final.positions - goal).max() < 0.01, (final, goal, link.last_error)
    finally:
        if link is not None:
            link.close()
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = None
    assert code == 0, "".join(lines)
