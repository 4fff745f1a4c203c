"""planner_node end to end: current state from the driver's /joint_states, plan, execute through the driver action.

Runs the real katana_driver_node against the sim_bridge firmware emulator over a pty (top-level tests
may use other packages; the planner itself never imports them).
"""

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped

from push_planner.kinematics import katana_chain

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HOME = [0.0, -1.57, 1.57, 1.0, 0.0]
GOAL = [0.5, -1.2, 1.4, 0.9, 0.3]
DRIVER = Path(sys.prefix) / "lib" / "katana_driver" / "katana_driver_node"
PLANNER = Path(sys.prefix) / "lib" / "push_planner" / "planner_node"


def stop(proc):
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(subprocess.signal.SIGINT)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


def drain(proc, log):
    threading.Thread(target=lambda: [log.append(x) for x in proc.stdout], daemon=True).start()


@pytest.mark.timeout(300)
def test_plan_path_from_the_current_state_and_execute_it(ros_env, tmp_path):
    if not DRIVER.exists():
        pytest.skip("katana_driver_node not installed")
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from push_interfaces.srv import PlanPath

    emulator = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.firmware_emulator", "--pty", "--link", str(tmp_path / "ttyK"), "--initial"]
        + [str(x) for x in HOME],
        stdout=subprocess.PIPE,
        text=True,
    )
    driver = planner = None
    context = None
    log: list[str] = []
    try:
        line = emulator.stdout.readline()
        assert line.startswith("DEVICE "), line
        device = line.split(None, 1)[1].strip()
        driver = subprocess.Popen(
            [str(DRIVER), "--ros-args", "-p", f"port:={device}"],
            env=ros_env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        drain(driver, log)
        planner = subprocess.Popen(
            [str(PLANNER)], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        drain(planner, log)
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
        node = rclpy.create_node("planner_execute_test", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        client = node.create_client(PlanPath, "/planner/plan_path")
        fingers: list = []
        node.create_subscription(PoseStamped, "/finger/pose", fingers.append, 10)
        assert client.wait_for_service(timeout_sec=60.0), "".join(log)
        request = PlanPath.Request(goal_joints=GOAL, execute=True)  # start = current joint state
        deadline = time.monotonic() + 60.0
        while True:
            future = client.call_async(request)
            # The whole test takes ~12 s here; under a loaded 2-core machine one answer took over 120 s.
            executor.spin_until_future_complete(future, timeout_sec=300.0)
            res = future.result()
            assert res is not None, "plan_path: no answer in 300 s\n" + "".join(log[-30:])
            if res.success or "no /joint_states" not in res.message or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        assert res.success, res.message + "\n" + "".join(log[-30:])
        assert "driver:" in res.message
        assert res.trajectory.points[0].positions.tolist() == pytest.approx(HOME, abs=2e-3)
        assert res.trajectory.points[-1].positions.tolist() == pytest.approx(GOAL, abs=1e-9)
        # /finger/pose: forward kinematics of the driver's joint states, now at the goal.
        fingers.clear()
        deadline = time.monotonic() + 30.0
        while not fingers and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert fingers, "no /finger/pose published"
        p = fingers[-1].pose.position
        expected = katana_chain().forward_kinematics(np.array(GOAL))[:3, 3]
        assert np.allclose([p.x, p.y, p.z], expected, atol=2e-3)
        assert fingers[-1].header.frame_id == "world"
        node.destroy_node()
    finally:
        if context is not None:
            rclpy.shutdown(context=context)
        stop(planner)
        stop(driver)
        emulator.terminate()
        emulator.wait(timeout=20)
