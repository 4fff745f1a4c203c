"""A client of the running cell: service and action calls, and the topics the demo watches.

Everything goes over ROS (topics, services, the driver's action); nothing here imports a node
package, so the same client drives the simulated cell or real hardware.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pushcell_common.msg_conversions import pose_msg_to_vector, stamp_to_ns


class CellError(RuntimeError):
    """A call to the cell failed; the message names the call and the reason."""


@dataclass
class PoseLog:
    """Stamped poses (ns, 7-vector) received on one topic, thread-safe."""

    stamps: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, msg: Any) -> None:
        with self.lock:
            self.stamps.append(stamp_to_ns(msg.header.stamp))
            self.poses.append(pose_msg_to_vector(msg.pose))

    def since(self, stamp_ns: int) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            s = np.array(self.stamps, dtype=np.int64)
            p = np.array(self.poses).reshape(-1, 7)
        keep = s >= stamp_ns
        return s[keep], p[keep]

    def latest(self) -> tuple[int, np.ndarray] | None:
        with self.lock:
            return (self.stamps[-1], self.poses[-1]) if self.stamps else None


class CellClient:
    """rclpy node that talks to the cell; spins in a background thread."""

    def __init__(self, name: str = "pushcell_demo") -> None:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.action import ActionClient
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import CameraInfo, Image
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger

        from push_interfaces.action import ExecuteTrajectory
        from push_interfaces.msg import ObjectShape as ObjectShapeMsg
        from push_interfaces.srv import InitTracker, PlanPath, PlanPush, PredictPush, SpawnObject

        self._rclpy = rclpy
        self.node = rclpy.create_node(name)
        latched = QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
        )
        self.shape_pub = self.node.create_publisher(ObjectShapeMsg, "/object/shape", latched)
        self.logs = {"truth": PoseLog(), "tracked": PoseLog(), "finger": PoseLog()}
        self.node.create_subscription(PoseStamped, "/sim/object_pose", self.logs["truth"].add, 50)
        self.node.create_subscription(PoseStamped, "/object/pose", self.logs["tracked"].add, 50)
        self.node.create_subscription(PoseStamped, "/sim/finger_pose", self.logs["finger"].add, 50)
        self.confidence = float("nan")
        self.node.create_subscription(Float64, "/object/confidence", self._on_confidence, 10)
        self.sim_time_ns = 0
        self.node.create_subscription(Clock, "/clock", self._on_clock, 10)
        self.camera_info: Any = None
        self.camera_pose: np.ndarray | None = None
        self.node.create_subscription(CameraInfo, "/camera/camera_info", self._on_camera_info, 5)
        self.node.create_subscription(PoseStamped, "/camera/pose", self._on_camera_pose, latched)
        self._image_lock = threading.Lock()
        self._images: list[tuple[int, Any]] = []
        self.keep_images = False
        self.node.create_subscription(Image, "/camera/image_raw", self._on_image, 5)
        self.clients = {
            "/sim/spawn_object": self.node.create_client(SpawnObject, "/sim/spawn_object"),
            "/sim/reset": self.node.create_client(Trigger, "/sim/reset"),
            "/tracker/initialize": self.node.create_client(InitTracker, "/tracker/initialize"),
            "/planner/plan_push": self.node.create_client(PlanPush, "/planner/plan_push"),
            "/planner/plan_path": self.node.create_client(PlanPath, "/planner/plan_path"),
            "/predictor/predict_push": self.node.create_client(PredictPush, "/predictor/predict_push"),
            "/driver/stop": self.node.create_client(Trigger, "/driver/stop"),
        }
        # Goals are sent from a callback of the action client's own mutually exclusive group: sent
        # from another thread, the goal response can arrive before rclpy has registered the request
        # ("Ignoring unexpected goal response") and the goal is never acknowledged.
        self._action_group = MutuallyExclusiveCallbackGroup()
        self.execute_client = ActionClient(
            self.node, ExecuteTrajectory, "/driver/execute_trajectory", callback_group=self._action_group
        )
        self.types = {
            "SpawnObject": SpawnObject,
            "InitTracker": InitTracker,
            "PlanPush": PlanPush,
            "PlanPath": PlanPath,
            "PredictPush": PredictPush,
            "ExecuteTrajectory": ExecuteTrajectory,
        }
        self.executor = MultiThreadedExecutor(num_threads=3)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - shutdown races end the spin thread quietly
            pass

    def _on_confidence(self, msg: Any) -> None:
        self.confidence = float(msg.data)

    def _on_clock(self, msg: Any) -> None:
        self.sim_time_ns = stamp_to_ns(msg.clock)

    def _on_camera_info(self, msg: Any) -> None:
        self.camera_info = msg

    def _on_camera_pose(self, msg: Any) -> None:
        self.camera_pose = pose_msg_to_vector(msg.pose)

    def _on_image(self, msg: Any) -> None:
        with self._image_lock:
            if self.keep_images:
                self._images.append((stamp_to_ns(msg.header.stamp), msg))
            else:
                self._images = [(stamp_to_ns(msg.header.stamp), msg)]

    def images(self) -> list[tuple[int, Any]]:
        with self._image_lock:
            return list(self._images)

    def clear_images(self) -> None:
        with self._image_lock:
            self._images = self._images[-1:]

    # Calls.

    def call(self, service: str, request: Any, timeout_s: float = 60.0) -> Any:
        """Call a service and return its response; CellError when it fails or reports failure."""
        client = self.clients[service]
        if not client.wait_for_service(timeout_sec=min(timeout_s, 30.0)):
            raise CellError(f"{service}: service not available")
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout_s):
            raise CellError(f"{service}: no answer within {timeout_s:.0f} s")
        response = future.result()
        if hasattr(response, "success") and not response.success:
            raise CellError(f"{service}: {getattr(response, 'message', 'failed')}")
        return response

    def execute(self, trajectory: Any, timeout_s: float) -> Any:
        """Send a joint trajectory to the driver's action and wait for its result."""
        if not self.execute_client.wait_for_server(timeout_sec=30.0):
            raise CellError("/driver/execute_trajectory: action server not available")
        goal = self.types["ExecuteTrajectory"].Goal(trajectory=trajectory)
        state: dict[str, Any] = {}
        accepted, finished = threading.Event(), threading.Event()

        def on_result(future) -> None:
            state["result"] = future.result().result
            finished.set()

        def on_goal(future) -> None:  # runs in the action group: safe to ask for the result here
            state["handle"] = handle = future.result()
            accepted.set()
            if handle.accepted:
                handle.get_result_async().add_done_callback(on_result)

        def send() -> None:
            timer.cancel()
            self.execute_client.send_goal_async(goal).add_done_callback(on_goal)

        timer = self.node.create_timer(0.0, send, callback_group=self._action_group)
        try:
            if not accepted.wait(30.0):
                raise CellError("/driver/execute_trajectory: goal not acknowledged")
            if not state["handle"].accepted:
                raise CellError("/driver/execute_trajectory: goal rejected")
            if not finished.wait(timeout_s):
                raise CellError(f"/driver/execute_trajectory: not finished within {timeout_s:.0f} s")
        finally:
            self.node.destroy_timer(timer)
        result = state["result"]
        if not result.success:
            raise CellError(f"/driver/execute_trajectory: {result.message}")
        return result

    def wait_for(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise CellError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            time.sleep(0.05)

    def sleep_sim(self, seconds: float, timeout_s: float = 60.0) -> None:
        """Wait until the cell's clock has advanced by seconds."""
        target = self.sim_time_ns + int(seconds * 1e9)
        self.wait_for(lambda: self.sim_time_ns >= target, timeout_s, f"{seconds} s of cell time")

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
