"""tracker_node: the object tracker as a ROS 2 node (a thin adapter over EdgeTracker).

Subscribes /camera/image_raw (sensor_msgs/Image, rgb8 or bgr8), /camera/camera_info
(sensor_msgs/CameraInfo) and /object/shape (push_interfaces/ObjectShape, transient local);
publishes /object/pose (geometry_msgs/PoseStamped, frame `world`, stamped with the image) and
/object/confidence (std_msgs/Float64) for every image; serves /tracker/initialize
(push_interfaces/srv/InitTracker).

Parameters:
- camera_pose: [x, y, z, qx, qy, qz, qw], the camera in the world, OpenCV axes (x right,
  y down, z forward); the default is the cell's table camera (sim_bridge's default view).
- auto_initialize (true): search for the object while there is no track.
- world_frame ("world").
- prior_topic (""): a PoseStamped topic of predicted object poses (e.g. from the predictor);
  a prediction stamped within 0.1 s of an image is tried as a tracking hypothesis.
- best_effort_images (false): subscribe to images best-effort (for a sensor-QoS camera driver);
  by default reliable, keeping only the newest image, like sim_bridge's publisher.

Bad input (empty image, unsupported encoding, inconsistent sizes, no CameraInfo or shape yet,
an invalid shape): a logged warning, no pose published; the node keeps running and tracks
again when good data arrives.
"""

from __future__ import annotations

import sys

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Float64

from object_tracker.images import ImageError, image_to_rgb
from object_tracker.model import Camera
from object_tracker.tracker import EdgeTracker
from push_interfaces.msg import ObjectShape as ObjectShapeMsg
from push_interfaces.srv import InitTracker
from pushcell_common.msg_conversions import matrix_to_pose_msg, pose_msg_to_vector, stamp_to_ns
from pushcell_common.rigid_body import is_unit_quaternion, make_transform, pose_vector_to_matrix
from pushcell_common.ros_env import ensure_localhost_discovery, spin_node
from pushcell_common.shapes import ObjectShape, ShapeError


def _default_camera_pose() -> list[float]:
    """The cell's table camera: at (0.35, 0.70, 0.55) looking at (0, 0.33, 0.02), OpenCV axes."""
    eye, target = np.array([0.35, 0.70, 0.55]), np.array([0.0, 0.33, 0.02])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    from pushcell_common.rigid_body import matrix_to_pose_vector

    return [float(v) for v in matrix_to_pose_vector(make_transform(np.column_stack([x, np.cross(z, x), z]), eye))]


class TrackerNode(Node):
    def __init__(self) -> None:
        super().__init__("tracker_node")
        self.declare_parameter("camera_pose", _default_camera_pose())
        self.declare_parameter("auto_initialize", True)
        self.declare_parameter("world_frame", "world")
        self.declare_parameter("best_effort_images", False)
        self.declare_parameter("prior_topic", "")
        pose = [float(v) for v in self.get_parameter("camera_pose").value]
        if len(pose) != 7 or not is_unit_quaternion(pose[3:]):
            raise ValueError(f"camera_pose: expected x, y, z, qx, qy, qz, qw with a unit quaternion, got {pose}")
        self.world_from_camera = pose_vector_to_matrix(np.array(pose))
        self.auto_initialize = bool(self.get_parameter("auto_initialize").value)
        self.frame = str(self.get_parameter("world_frame").value)
        self.best_effort = bool(self.get_parameter("best_effort_images").value)
        self.prior: tuple[int, np.ndarray] | None = None
        self.shape: ObjectShape | None = None
        self.camera: Camera | None = None
        self.tracker: EdgeTracker | None = None
        self.last_rgb: np.ndarray | None = None
        self.pending_pose: np.ndarray | None = None
        latched = QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
        )
        self.pose_pub = self.create_publisher(PoseStamped, "/object/pose", 10)
        self.conf_pub = self.create_publisher(Float64, "/object/confidence", 10)
        self.create_subscription(ObjectShapeMsg, "/object/shape", self.on_shape, latched)
        self.create_subscription(CameraInfo, "/camera/camera_info", self.on_camera_info, qos_profile_sensor_data)
        # Only the newest image: a slow frame (a re-detection) must not queue stale ones.
        reliability = ReliabilityPolicy.BEST_EFFORT if self.best_effort else ReliabilityPolicy.RELIABLE
        latest = QoSProfile(depth=1, reliability=reliability)
        self.create_subscription(Image, "/camera/image_raw", self.on_image, latest)
        self.create_service(InitTracker, "/tracker/initialize", self.on_initialize)
        prior_topic = str(self.get_parameter("prior_topic").value)
        if prior_topic:
            self.create_subscription(PoseStamped, prior_topic, self.on_prior, 10)
        self.get_logger().info("tracker_node ready")

    # Inputs.

    def on_shape(self, msg: ObjectShapeMsg) -> None:
        try:
            shape = ObjectShape.from_msg(msg)
        except ShapeError as exc:
            self.get_logger().warning(f"/object/shape rejected: {exc}")
            return
        if shape != self.shape:
            self.shape = shape
            self.tracker = None
            self.get_logger().info(f"object shape: {shape.kind} {list(shape.dimensions)}")

    def on_camera_info(self, msg: CameraInfo) -> None:
        try:
            camera = Camera.from_camera_info(msg)
        except ValueError as exc:
            self.get_logger().warning(f"/camera/camera_info rejected: {exc}", throttle_duration_sec=2.0)
            return
        if (
            self.camera is None
            or camera.width != self.camera.width
            or camera.height != self.camera.height
            or not np.allclose(camera.K, self.camera.K)
        ):
            self.camera = camera
            self.tracker = None

    def on_prior(self, msg: PoseStamped) -> None:
        """A predicted object pose (world) for the image with this stamp, e.g. from the predictor."""
        vec = pose_msg_to_vector(msg.pose)
        if not np.all(np.isfinite(vec)) or not is_unit_quaternion(vec[3:]):
            self.get_logger().warning("prior pose rejected: not a finite pose with a unit quaternion")
            return
        self.prior = (stamp_to_ns(msg.header.stamp), pose_vector_to_matrix(vec))

    def _prior_for(self, stamp_ns: int) -> np.ndarray | None:
        if self.prior is None or abs(self.prior[0] - stamp_ns) > 100_000_000:
            return None
        return self.prior[1]

    def _ensure_tracker(self) -> str | None:
        """None when the tracker is ready, else why not."""
        if self.shape is None:
            return "no object shape received on /object/shape yet"
        if self.camera is None:
            return "no CameraInfo received on /camera/camera_info yet"
        if self.tracker is None:
            self.tracker = EdgeTracker(self.shape, self.camera, self.world_from_camera)
        return None

    def on_image(self, msg: Image) -> None:
        try:
            rgb = image_to_rgb(msg)
        except ImageError as exc:
            self.get_logger().warning(f"/camera/image_raw: {exc}; no pose published", throttle_duration_sec=1.0)
            return
        problem = self._ensure_tracker()
        if problem is None and (rgb.shape[1] != self.camera.width or rgb.shape[0] != self.camera.height):
            problem = (
                f"image {rgb.shape[1]}x{rgb.shape[0]} does not match "
                f"CameraInfo {self.camera.width}x{self.camera.height}"
            )
        if problem is not None:
            self.get_logger().warning(f"{problem}; no pose published", throttle_duration_sec=1.0)
            return
        self.last_rgb = rgb
        tracker = self.tracker
        if self.pending_pose is not None:
            result = tracker.initialize(rgb, self.pending_pose)
            self.pending_pose = None
        elif tracker.lost and tracker.pose is None and not self.auto_initialize:
            self.conf_pub.publish(Float64(data=0.0))
            return
        elif tracker.pose is None:
            result = tracker.initialize(rgb)
        else:
            result = tracker.update(rgb, prior_pose=self._prior_for(stamp_to_ns(msg.header.stamp)))
        self.conf_pub.publish(Float64(data=float(result.confidence)))
        if result.pose is not None and not result.lost:
            out = PoseStamped()
            out.header.stamp = msg.header.stamp
            out.header.frame_id = self.frame
            out.pose = matrix_to_pose_msg(result.pose)
            self.pose_pub.publish(out)

    # Service.

    def on_initialize(self, request: InitTracker.Request, response: InitTracker.Response) -> InitTracker.Response:
        problem = self._ensure_tracker()
        pose = None
        if request.use_pose:
            vec = pose_msg_to_vector(request.pose)
            if not np.all(np.isfinite(vec)) or not is_unit_quaternion(vec[3:]):
                response.success = False
                response.message = "pose: orientation must be a unit quaternion and all values finite"
                return response
            pose = pose_vector_to_matrix(vec)
        if problem is not None:
            response.success = False
            response.message = problem
            return response
        if self.last_rgb is None:
            if pose is None:
                response.success = False
                response.message = "no usable image received on /camera/image_raw yet"
                return response
            self.pending_pose = pose
            response.success = True
            response.message = "pose accepted; refined on the next image"
            response.pose = matrix_to_pose_msg(pose)
            return response
        result = self.tracker.initialize(self.last_rgb, pose)
        response.confidence = float(result.confidence)
        if result.pose is None:
            response.success = False
            response.message = f"object not found (confidence {result.confidence:.2f})"
            return response
        response.success = True
        response.message = "initialised from the given pose" if pose is not None else "found on the table"
        response.pose = matrix_to_pose_msg(result.pose)
        return response


def main(argv: list[str] | None = None) -> int:
    ensure_localhost_discovery()
    rclpy.init(args=argv if argv is not None else sys.argv)
    return spin_node(TrackerNode, start_errors=(ValueError,), program="tracker_node")


if __name__ == "__main__":
    sys.exit(main())
