"""katana_driver_node as a real process against the standalone firmware emulator over a pty.

Checks /joint_states rate, a trajectory through the /driver/execute_trajectory action, a goal
replacing a running one, a rejected (out-of-limit) goal, and /driver/stop.
"""

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Duration
from node_support import call_in_executor
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from push_interfaces.action import ExecuteTrajectory

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HOME = [0.0, -0.6, 1.2, 0.6, 0.0]
NAMES = [f"katana_joint{i}" for i in range(1, 6)]
NODE = Path(sys.prefix) / "lib" / "katana_driver" / "katana_driver_node"


def trajectory(start, delta, duration, dt=0.05, names=NAMES):
    msg = JointTrajectory()
    msg.joint_names = names
    t = np.arange(0.0, duration + 1e-9, dt)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    ds = 0.5 * np.pi / duration * np.sin(np.pi * t / duration)
    for tk, sk, dsk in zip(t, s, ds):
        pt = JointTrajectoryPoint()
        pt.positions = (np.asarray(start) + sk * np.asarray(delta)).tolist()
        pt.velocities = (dsk * np.asarray(delta)).tolist()
        pt.time_from_start = Duration(sec=int(tk), nanosec=round(float(tk - int(tk)) * 1e9))
        msg.points.append(pt)
    return msg


class Client:
    def __init__(self, domain_id: int) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("driver_test_client", context=self.context)
        self.action = ActionClient(self.node, ExecuteTrajectory, "/driver/execute_trajectory")
        self.stop = self.node.create_client(Trigger, "/driver/stop")
        self.states: list[tuple[float, list[float]]] = []
        self.node.create_subscription(JointState, "/joint_states", self._on_state, 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self._spin = threading.Thread(target=self._run, daemon=True)
        self._spin.start()

    def _run(self):
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_state(self, msg):
        self.states.append((time.monotonic(), list(msg.position)))

    def wait(self, future, timeout):
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert future.done(), "no answer in time"
        return future.result()

    def send(self, traj):
        goal = ExecuteTrajectory.Goal(trajectory=traj)
        handle = self.wait(call_in_executor(self.node, lambda: self.action.send_goal_async(goal)), 20)
        assert handle.accepted
        return handle

    def close(self):
        self._running = False
        self._spin.join(timeout=5)
        # Bounded: a spin in another thread can miss the shutdown wake-up (ros2/rclpy#968).
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def start_emulator(link_path, initial):
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.firmware_emulator", "--pty", "--link", str(link_path), "--initial"]
        + [str(x) for x in initial],
        stdout=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()
    assert line.startswith("DEVICE "), line
    return proc, line.split(None, 1)[1].strip()


def stop_process(proc):
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


@pytest.mark.timeout(240)
def test_driver_node_executes_trajectories_through_the_action(ros_env, tmp_path):
    emulator, device = start_emulator(tmp_path / "ttyKATANA0", HOME)
    node = None
    client = None
    try:
        node = subprocess.Popen(
            [str(NODE), "--ros-args", "-p", f"port:={device}"],
            env=ros_env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        log: list[str] = []
        threading.Thread(target=lambda: [log.append(x) for x in node.stdout], daemon=True).start()
        client = Client(int(ros_env["ROS_DOMAIN_ID"]))
        assert client.action.wait_for_server(timeout_sec=60), "".join(log)
        assert client.stop.wait_for_service(timeout_sec=30)
        deadline = time.monotonic() + 30
        while len(client.states) < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        # /joint_states rate (>= 50 Hz) over one second
        n0, t0 = len(client.states), time.monotonic()
        time.sleep(1.0)
        rate = (len(client.states) - n0) / (time.monotonic() - t0)
        assert rate >= 50.0, rate
        assert np.allclose(client.states[-1][1], HOME, atol=1e-3)

        # 1. a trajectory executes through the action
        delta = [0.3, 0.1, -0.1, 0.2, 0.3]
        handle = client.send(trajectory(HOME, delta, 1.5))
        result = client.wait(handle.get_result_async(), 30).result
        assert result.success, result.message
        assert result.max_tracking_error < 0.002
        time.sleep(0.2)
        here = np.array(client.states[-1][1])
        assert np.allclose(here, np.add(HOME, delta), atol=1e-3)

        # 2. a new goal while moving replaces the running one's tail
        first = client.send(trajectory(here, [-0.3, 0, 0, 0, 0], 3.0))
        time.sleep(1.0)
        mid = np.array(client.states[-1][1])
        second = client.send(trajectory(mid, [0.0, 0.0, 0.1, 0.0, 0.0], 1.0))
        r1 = client.wait(first.get_result_async(), 30).result
        r2 = client.wait(second.get_result_async(), 30).result
        assert not r1.success and "replaced" in r1.message, r1.message
        assert r2.success, r2.message

        # 3. out-of-limit trajectory: rejected with the reason, the arm stays
        time.sleep(0.2)
        before = np.array(client.states[-1][1])
        bad = client.send(trajectory(before, [0.0, 2.0, 0.0, 0.0, 0.0], 1.0))
        rb = client.wait(bad.get_result_async(), 30).result
        assert not rb.success and "katana_joint2 position" in rb.message, rb.message
        time.sleep(0.2)
        assert np.allclose(client.states[-1][1], before, atol=1e-4)

        # 4. stop freezes a moving arm
        moving = client.send(trajectory(before, [0.4, 0, 0, 0, 0], 3.0))
        time.sleep(0.8)
        response = client.wait(client.stop.call_async(Trigger.Request()), 20)
        assert response.success, response.message
        rm = client.wait(moving.get_result_async(), 30).result
        assert not rm.success and "stopped" in rm.message
        time.sleep(0.2)
        frozen = np.array(client.states[-1][1])
        time.sleep(0.5)
        assert np.allclose(client.states[-1][1], frozen, atol=1e-4)
        assert 0.01 < frozen[0] - before[0] < 0.39  # stopped part-way

        # 5. the firmware's link disappears mid-motion: the goal fails with the fault, the node
        #    keeps running, reconnects when the device is back, and executes again
        moving = client.send(trajectory(frozen, [-0.3, 0, 0, 0, 0], 3.0))
        time.sleep(0.8)
        stop_process(emulator)
        rl = client.wait(moving.get_result_async(), 30).result
        assert not rl.success and "link lost" in rl.message, rl.message
        assert node.poll() is None
        time.sleep(0.5)
        emulator, device2 = start_emulator(tmp_path / "ttyKATANA0", frozen)
        assert device2 == device
        deadline = time.monotonic() + 30
        n = len(client.states)
        while len(client.states) < n + 10 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(client.states) >= n + 10, "no joint states after the reconnect"
        here = np.array(client.states[-1][1])
        again = client.send(trajectory(here, [0.1, 0, 0, 0, 0], 1.0))
        ra = client.wait(again.get_result_async(), 30).result
        assert ra.success, ra.message
        assert any("fault: link lost" in x for x in log), "".join(log)
    finally:
        if client is not None:
            client.close()
        for proc in (node, emulator):
            if proc is not None:
                stop_process(proc)
