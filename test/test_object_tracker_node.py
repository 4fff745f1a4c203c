"""tracker_node as a real subprocess over DDS: bad input gives warnings and no pose, then it recovers."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

import rclpy
import tracker_scenes as ts
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Float64

from object_tracker.model import body_symmetries
from push_interfaces.srv import InitTracker
from pushcell_common.msg_conversions import pose_msg_to_matrix
from pushcell_common.rigid_body import matrix_to_pose_vector

pytestmark = [pytest.mark.ros, pytest.mark.slow]

EXE = Path(sys.prefix) / "lib" / "object_tracker" / "tracker_node"


def image_msg(rgb: np.ndarray, encoding: str = "rgb8") -> Image:
    h, w = rgb.shape[:2]
    data = rgb if encoding == "rgb8" else rgb[:, :, ::-1]
    return Image(height=h, width=w, encoding=encoding, step=w * 3, data=np.ascontiguousarray(data).tobytes())


def info_msg(scene) -> CameraInfo:
    info = scene.camera_info()
    return CameraInfo(width=info["width"], height=info["height"], k=[float(v) for v in info["k"]], d=[0.0] * 5)


class Harness:
    """Publisher/subscriber side of the test, spinning in a thread with its own context."""

    def __init__(self, domain_id: int) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("tracker_test", context=self.context)
        latched = QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
        )
        from push_interfaces.msg import ObjectShape as ObjectShapeMsg

        self.shape_pub = self.node.create_publisher(ObjectShapeMsg, "/object/shape", latched)
        self.info_pub = self.node.create_publisher(CameraInfo, "/camera/camera_info", qos_profile_sensor_data)
        self.image_pub = self.node.create_publisher(Image, "/camera/image_raw", 2)  # like sim_bridge
        self.poses: list[PoseStamped] = []
        self.confidences: list[float] = []
        self.lock = threading.Lock()
        self.node.create_subscription(PoseStamped, "/object/pose", self._on_pose, 10)
        self.node.create_subscription(Float64, "/object/confidence", self._on_conf, 10)
        self.client = self.node.create_client(InitTracker, "/tracker/initialize")
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_pose(self, msg: PoseStamped) -> None:
        with self.lock:
            self.poses.append(msg)

    def _on_conf(self, msg: Float64) -> None:
        with self.lock:
            self.confidences.append(msg.data)

    def counts(self) -> tuple[int, int]:
        with self.lock:
            return len(self.poses), len(self.confidences)

    def publish_frames(self, msg: Image, seconds: float, info: CameraInfo | None = None, rate: float = 10.0) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if info is not None:
                self.info_pub.publish(info)
            self.image_pub.publish(msg)
            time.sleep(1.0 / rate)

    def call(self, request: InitTracker.Request, timeout: float = 60.0) -> InitTracker.Response:
        assert self.client.wait_for_service(timeout_sec=timeout)
        future = self.client.call_async(request)
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            time.sleep(0.05)
        assert future.done(), "service call timed out"
        return future.result()

    def close(self) -> None:
        # Bounded: a spin in another thread can miss the shutdown wake-up (ros2/rclpy#968).
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def wait_for(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def settle(harness: Harness, quiet: float = 2.0, timeout: float = 60.0) -> int:
    """Pose count once the node has worked through its queue (no new pose for `quiet` s)."""
    end = time.monotonic() + timeout
    count, since = harness.counts()[0], time.monotonic()
    while time.monotonic() < end:
        time.sleep(0.1)
        now = harness.counts()[0]
        if now != count:
            count, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet:
            break
    return count


def test_bad_input_gives_no_pose_and_the_node_recovers(ros_env, tmp_path):
    scene = ts.renderer(width=640, height=480)
    truth = ts.resting_pose(ts.FLAP, -0.02, 0.36, 0.4)
    try:
        good = image_msg(scene.render(truth, None))
        good_bgr = image_msg(scene.render(truth, None), "bgr8")
        info = info_msg(scene)
        camera_pose = [float(v) for v in matrix_to_pose_vector(scene.world_from_camera)]
    finally:
        scene.close()
    log = open(tmp_path / "tracker_node.log", "w+")
    proc = subprocess.Popen(
        [str(EXE), "--ros-args", "-p", f"camera_pose:={camera_pose}"],
        env=ros_env,
        stdout=log,
        stderr=subprocess.STDOUT,
        text=True,
    )
    harness = Harness(int(ros_env["ROS_DOMAIN_ID"]))
    try:
        assert wait_for(lambda: harness.client.service_is_ready(), 60.0), "tracker_node did not come up"
        # 1. Good images but no shape and no CameraInfo yet: warnings, no pose.
        harness.publish_frames(good, 1.5)
        # 2. Shape and CameraInfo, but bad images: empty, unsupported encoding, truncated data.
        harness.shape_pub.publish(ts.FLAP.to_msg())
        harness.publish_frames(Image(height=0, width=0, encoding="rgb8"), 1.0, info)
        mono = Image(height=480, width=640, encoding="mono8", step=640, data=bytes(640 * 480))
        harness.publish_frames(mono, 1.0, info)
        short = Image(height=480, width=640, encoding="rgb8", step=1920, data=bytes(100))
        harness.publish_frames(short, 1.0, info)
        assert harness.counts()[0] == 0, "a pose was published for bad input"
        assert proc.poll() is None, "tracker_node died on bad input"
        # 3. Good data returns: the node finds the object by itself and publishes poses.
        harness.publish_frames(good, 0.1, info)
        assert wait_for(lambda: harness.publish_frames(good, 0.3, info) or harness.counts()[0] >= 3, 90.0)
        with harness.lock:
            last = harness.poses[-1]
        assert last.header.frame_id == "world"
        mm, deg = ts.errors(pose_msg_to_matrix(last.pose), truth, body_symmetries(ts.FLAP))
        assert mm < 5.0 and deg < 5.0, (mm, deg)
        # 4. Bad again: no new poses; bgr8 is accepted too.
        before = settle(harness)
        harness.publish_frames(mono, 1.0, info)
        time.sleep(0.3)
        assert harness.counts()[0] == before
        harness.publish_frames(good_bgr, 1.0, info)
        assert wait_for(lambda: harness.counts()[0] > before, 30.0)
        # 5. The service: a bad quaternion is refused, a search without a pose succeeds.
        bad = InitTracker.Request(use_pose=True)
        bad.pose.orientation.w = 0.0
        response = harness.call(bad)
        assert not response.success and "quaternion" in response.message
        response = harness.call(InitTracker.Request(use_pose=False))
        assert response.success, response.message
        mm, deg = ts.errors(pose_msg_to_matrix(response.pose), truth, body_symmetries(ts.FLAP))
        assert mm < 5.0 and deg < 5.0
        assert proc.poll() is None
    finally:
        harness.close()
        proc.send_signal(2)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.seek(0)
        output = log.read()
        log.close()
    for needle in ("no object shape", "empty image", "unsupported encoding 'mono8'", "does not fit"):
        assert needle in output, f"missing warning {needle!r} in:\n{output}"
