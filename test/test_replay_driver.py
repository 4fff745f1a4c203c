"""Replay (c): the joint motion recorded from the cell, replayed as a trajectory through a real
katana_driver_node and the firmware emulator over a pty; executed vs recorded joint states."""

import subprocess
import sys

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from node_support import DATA, Listener, call_in_executor, start_node, stop_node
from rclpy.action import ActionClient
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from push_interfaces.action import ExecuteTrajectory
from pushcell_bringup.recording import read_topic_messages
from pushcell_common.launcher import find_executable
from pushcell_common.msg_conversions import stamp_to_ns

pytestmark = [pytest.mark.ros, pytest.mark.slow]
BAG = DATA / "push_1"
NAMES = [f"katana_joint{i}" for i in range(1, 6)]
STEP_S = 0.04  # the planner's control period


def recorded_motion() -> tuple[np.ndarray, np.ndarray]:
    """(times from the start of motion (s), positions (N, 5)) of the bag's /joint_states."""
    msgs = [m for _, m in read_topic_messages(BAG, "/joint_states")]
    stamps = np.array([stamp_to_ns(m.header.stamp) for m in msgs]) * 1e-9
    order = np.argsort(stamps)
    q = np.array([[m.position[list(m.name).index(n)] for n in NAMES] for m in msgs])[order]
    t = stamps[order]
    # The approach and push: from the first motion to the first rest of 0.5 s (the arm then lifts home).
    first = max(int(np.flatnonzero(np.abs(q - q[0]).max(axis=1) > 1e-4)[0]) - 1, 0)
    step = np.r_[np.abs(np.diff(q, axis=0)).max(axis=1), 0.0]
    last = len(q) - 1
    for i in range(first + 10, len(q)):
        window = (t >= t[i]) & (t < t[i] + 0.5)
        if t[i] + 0.5 <= t[-1] and step[window].max() < 1e-5:
            last = i
            break
    return t[first:last] - t[first], q[first:last]


def as_trajectory(times: np.ndarray, positions: np.ndarray) -> JointTrajectory:
    """Waypoints every STEP_S at the recorded positions, velocities from them (at rest at both ends)."""
    grid = np.arange(0.0, times[-1], STEP_S)
    q = np.column_stack([np.interp(grid, times, positions[:, j]) for j in range(5)])
    qd = np.gradient(q, STEP_S, axis=0)  # central differences on the grid: smoother than the raw states
    qd[0] = qd[-1] = 0.0
    msg = JointTrajectory(joint_names=NAMES)
    for t, p, v in zip(grid, q, qd):
        sec = int(t)
        msg.points.append(
            JointTrajectoryPoint(
                positions=p.tolist(),
                velocities=v.tolist(),
                time_from_start=Duration(sec=sec, nanosec=round((t - sec) * 1e9)),
            )
        )
    return msg


def test_driver_reproduces_the_recorded_joint_motion(ros_env):
    times, positions = recorded_motion()
    assert times[-1] > 3.0 and np.abs(positions - positions[0]).max() > 0.1  # a real motion
    emulator = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim_bridge.firmware_emulator",
            "--pty",
            "--initial",
            *(f"{v:.6f}" for v in positions[0]),
        ],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    log: list[str] = []
    driver = None
    listener = None
    try:
        line = emulator.stdout.readline()
        assert line.startswith("DEVICE "), line
        driver = start_node(
            [*find_executable("katana_driver", "katana_driver_node"), "--ros-args", "-p", f"port:={line.split()[1]}"],
            ros_env,
            log,
        )
        listener = Listener(ros_env, "replay_driver_test")
        states: list = []
        listener.node.create_subscription(JointState, "/joint_states", states.append, 200)
        client = ActionClient(listener.node, ExecuteTrajectory, "/driver/execute_trajectory")
        assert client.wait_for_server(timeout_sec=60.0), "".join(log[-20:])
        listener.wait_for(lambda: len(states) > 5, 30, "joint states from the driver")
        goal_msg = ExecuteTrajectory.Goal(trajectory=as_trajectory(times, positions))
        goal = call_in_executor(listener.node, lambda: client.send_goal_async(goal_msg))
        listener.wait_for(goal.done, 30, "the goal to be accepted")
        assert goal.result().accepted
        sent = stamp_to_ns(states[-1].header.stamp) * 1e-9
        result = goal.result().get_result_async()
        listener.wait_for(result.done, times[-1] * 4 + 60, "the trajectory to finish")
        assert result.result().result.success, result.result().result.message
    finally:
        if listener is not None:
            listener.close()
        if driver is not None:
            stop_node(driver)
        emulator.terminate()
        emulator.wait(timeout=20)
    executed_t = np.array([stamp_to_ns(m.header.stamp) * 1e-9 for m in states]) - sent
    executed_q = np.array([[m.position[list(m.name).index(n)] for n in NAMES] for m in states])
    # Align on the start of motion (refined to the best shift within +-0.1 s: the stamps of the two
    # recordings jitter by a few ms), then compare over the whole recorded motion.
    start = executed_t[np.flatnonzero(np.abs(executed_q - executed_q[0]).max(axis=1) > 1e-4)[0]]
    probe = np.arange(0.2, times[-1] - 0.2, 0.02)
    recorded = np.column_stack([np.interp(probe, times, positions[:, j]) for j in range(5)])

    def executed_at(shift: float) -> np.ndarray:
        return np.column_stack([np.interp(probe + start + shift, executed_t, executed_q[:, j]) for j in range(5)])

    shift = min(np.arange(-0.1, 0.1001, 0.005), key=lambda d: np.abs(executed_at(d) - recorded).mean())
    error = np.abs(executed_at(shift) - recorded)
    # Bound on the worst sample (state stamps jitter under load), tight bound on the RMS.
    assert error.max() < 0.05, f"max joint error {error.max():.4f} rad (shift {shift:.3f} s)"
    assert np.sqrt((error**2).mean()) < 0.005
    assert np.abs(executed_q[-1] - positions[-1]).max() < 0.005
