"""sim_node as a real process over DDS: topics publish, services answer, bad input is refused."""

import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

TOPICS = [
    "/clock",
    "/camera/image_raw",
    "/camera/camera_info",
    "/sim/object_pose",
    "/sim/finger_pose",
    "/sim/joint_states",
    "/sim/firmware_device",
    "/camera/pose",
]


def _start(ros_env, *params):
    args = []
    for p in params:
        args += ["-p", p]
    cmd = [sys.executable, "-X", "faulthandler", "-m", "sim_bridge.sim_node", "--ros-args", *args]
    proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    device = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("DEVICE "):
            device = line.split(None, 1)[1].strip()
        if "sim_node ready" in line:
            break
    else:
        proc.kill()
        raise AssertionError("sim_node did not start:\n" + "".join(lines))
    # Drain the rest of the output so the pipe never blocks the node.
    threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True).start()
    return proc, device, lines


def _stop(proc):
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None


@pytest.mark.timeout(180)
def test_sim_node_publishes_and_serves(ros_env):
    import rclpy
    from geometry_msgs.msg import Pose, PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, Image, JointState
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from push_interfaces.msg import ObjectShape
    from push_interfaces.srv import SpawnObject

    proc, device, lines = _start(
        ros_env, "camera_width:=160", "camera_height:=120", "firmware_transport:=pty", "real_time:=false"
    )
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        assert device and os.path.exists(device), lines
        node = rclpy.create_node("sim_node_test", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        got: dict[str, list] = {t: [] for t in TOPICS}
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        types = {
            "/clock": Clock,
            "/camera/image_raw": Image,
            "/camera/camera_info": CameraInfo,
            "/sim/object_pose": PoseStamped,
            "/sim/finger_pose": PoseStamped,
            "/sim/joint_states": JointState,
            "/sim/firmware_device": String,
            "/camera/pose": PoseStamped,
        }
        for topic, msg_type in types.items():
            qos = latched if topic in ("/sim/firmware_device", "/camera/pose") else 10
            node.create_subscription(msg_type, topic, lambda m, t=topic: got[t].append(m), qos)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not all(
            len(v) >= 2 or (k in ("/sim/firmware_device", "/camera/pose") and v) for k, v in got.items()
        ):
            executor.spin_once(timeout_sec=0.1)
        missing = [t for t, v in got.items() if not v]
        assert not missing, (missing, "".join(lines))
        img = got["/camera/image_raw"][-1]
        assert (img.width, img.height, img.encoding, img.step) == (160, 120, "rgb8", 480)
        assert len(img.data) == 160 * 120 * 3
        info = got["/camera/camera_info"][-1]
        assert info.k[2] == 80.0 and info.k[5] == 59.0 and info.k[0] == info.k[4]
        assert got["/sim/firmware_device"][0].data == device
        js = got["/sim/joint_states"][-1]
        assert list(js.name) == [f"katana_joint{i}" for i in range(1, 6)] and len(js.position) == 5
        obj = got["/sim/object_pose"][-1]
        assert obj.header.frame_id == "world" and abs(obj.pose.position.y - 0.35) < 0.01
        clocks = [m.clock.sec + 1e-9 * m.clock.nanosec for m in got["/clock"]]
        assert clocks[-1] > clocks[0]

        spawn = node.create_client(SpawnObject, "/sim/spawn_object")
        reset = node.create_client(Trigger, "/sim/reset")
        assert spawn.wait_for_service(timeout_sec=30) and reset.wait_for_service(timeout_sec=30)

        def call(client, request):
            future = client.call_async(request)
            executor.spin_until_future_complete(future, timeout_sec=30)
            assert future.done()
            return future.result()

        def spawn_request(kind, dims, mass=0.1, x=0.05, qw=1.0):
            req = SpawnObject.Request()
            req.shape = ObjectShape(kind=kind, dimensions=list(dims), mass=mass)
            req.pose = Pose()
            req.pose.position.x, req.pose.position.y, req.pose.position.z = x, 0.35, 0.04
            req.pose.orientation.w = qw
            return req

        bad = [
            (spawn_request("sphere", [0.1]), "kind"),
            (spawn_request("box", [0.1, -0.1, 0.1]), "size_y"),
            (spawn_request("box", [0.1, 0.1]), "dimensions"),
            (spawn_request("polyflap", [0.1, 0.1, 0.1, 0.1, 0.004, math.pi, 0.0, 0.0]), "angle"),
            (spawn_request("box", [0.1, 0.1, 0.1], mass=0.0), "mass"),
            (spawn_request("box", [0.1, 0.1, 0.1], qw=0.3), "orientation"),
        ]
        for request, field in bad:
            response = call(spawn, request)
            assert not response.success and field in response.message, (field, response.message)
        assert proc.poll() is None  # still running
        response = call(spawn, spawn_request("box", [0.08, 0.08, 0.08], x=0.05))
        assert response.success, response.message
        got["/sim/object_pose"].clear()
        deadline = time.monotonic() + 30
        while len(got["/sim/object_pose"]) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert len(got["/sim/object_pose"]) >= 3
        box = got["/sim/object_pose"][-1].pose.position
        assert abs(box.x - 0.05) < 0.01 and abs(box.z - 0.04) < 0.005
        assert call(reset, Trigger.Request()).success
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        code = _stop(proc)
    assert code == 0, "".join(lines)
    assert np.isfinite(clocks[-1])
