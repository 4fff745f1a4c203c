"""sim_node: the pybullet cell as ROS 2 node (thin adapter over sim_bridge.live_cell).

Publishes /clock (simulated time), /camera/image_raw (rgb8) and /camera/camera_info, the camera
pose /camera/pose (latched, world <- OpenCV camera frame), ground truth /sim/object_pose and
/sim/finger_pose (PoseStamped, frame world; the object's ObjectShape body frame, finger frame A),
/sim/object_shape (latched), /sim/joint_states of the simulated arm (ground truth; the
arm's /joint_states come from the driver) and the firmware emulator's device
path /sim/firmware_device (latched std_msgs/String; also printed as `DEVICE <path>`). Services
/sim/reset (std_srvs/Trigger) and /sim/spawn_object (push_interfaces/srv/SpawnObject: a bad
shape or pose is answered success=false naming the field). Runs in real time or as fast as
possible (parameter real_time).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from pushcell_common.msg_conversions import matrix_to_pose_msg, ns_to_stamp, pose_msg_to_vector
from pushcell_common.rigid_body import is_unit_quaternion, pose_vector_to_matrix
from pushcell_common.ros_env import ensure_localhost_discovery
from pushcell_common.shapes import ObjectShape, ShapeError
from sim_bridge.camera import CAMERA_FRAME
from sim_bridge.live_cell import JOINT_NAMES_DEFAULT, LiveCell, LiveCellConfig
from sim_bridge.physics import physics_preset


def _declare(node, name: str, default):
    return node.declare_parameter(name, default).value


def make_node():
    import rclpy.node
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, Image, JointState
    from std_msgs.msg import Header, String
    from std_srvs.srv import Trigger

    from push_interfaces.msg import ObjectShape as ObjectShapeMsg
    from push_interfaces.srv import SpawnObject

    class SimNode(rclpy.node.Node):
        def __init__(self) -> None:
            super().__init__("sim_node")
            self.real_time = bool(_declare(self, "real_time", True))
            physics = str(_declare(self, "physics", "nominal"))
            config = LiveCellConfig(
                physics=physics_preset(physics),
                camera_width=int(_declare(self, "camera_width", 640)),
                camera_height=int(_declare(self, "camera_height", 480)),
                camera_rate=float(_declare(self, "camera_rate", 15.0)),
                camera_noise_std=float(_declare(self, "camera_noise_std", 0.0)),
                camera_blur_sigma=float(_declare(self, "camera_blur_sigma", 0.0)),
                camera_seed=int(_declare(self, "camera_seed", 0)),
                pose_rate=float(_declare(self, "pose_rate", 30.0)),
                joint_state_rate=float(_declare(self, "joint_state_rate", 50.0)),
                firmware_transport=str(_declare(self, "firmware_transport", "pty")),
                firmware_port=int(_declare(self, "firmware_port", 0)),
                firmware_device_link=str(_declare(self, "firmware_device_link", "")),
                render_process=bool(_declare(self, "render_process", True)),
            )
            config.firmware_watchdog = self.real_time
            spawn = bool(_declare(self, "spawn_object", True))
            x = float(_declare(self, "object_x", 0.0))
            y = float(_declare(self, "object_y", 0.35))
            yaw = float(_declare(self, "object_yaw", 0.0))
            shape_file = str(_declare(self, "object_shape_file", ""))
            if shape_file:
                from sim_bridge.cli import load_shape

                config.object_shape = load_shape(shape_file)  # ShapeError names the file and field
            if not spawn:
                config.object_shape = None
            else:
                from sim_bridge.pushes import resting_pose

                config.object_pose = resting_pose(config.object_shape, x, y, yaw)
            self.cell = LiveCell(config)
            latched = QoSProfile(
                depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
            )
            self.clock_pub = self.create_publisher(Clock, "/clock", 10)
            self.image_pub = self.create_publisher(Image, "/camera/image_raw", 2)
            self.info_pub = self.create_publisher(CameraInfo, "/camera/camera_info", 2)
            self.camera_pose_pub = self.create_publisher(PoseStamped, "/camera/pose", latched)
            self.object_pub = self.create_publisher(PoseStamped, "/sim/object_pose", 10)
            self.finger_pub = self.create_publisher(PoseStamped, "/sim/finger_pose", 10)
            self.shape_pub = self.create_publisher(ObjectShapeMsg, "/sim/object_shape", latched)
            self.joint_pub = self.create_publisher(JointState, "/sim/joint_states", 10)
            self.device_pub = self.create_publisher(String, "/sim/firmware_device", latched)
            self.create_service(Trigger, "/sim/reset", self.on_reset)
            self.create_service(SpawnObject, "/sim/spawn_object", self.on_spawn)
            self._msgs = {"Header": Header, "Clock": Clock, "Image": Image, "CameraInfo": CameraInfo}
            self._msgs.update(PoseStamped=PoseStamped, JointState=JointState)
            self.camera_pose_pub.publish(self._pose_stamped(self.cell.camera.world_from_camera, 0))
            self._publish_shape()
            if self.cell.device:
                print(f"DEVICE {self.cell.device}", flush=True)
                self.device_pub.publish(String(data=self.cell.device))
            self.get_logger().info(
                f"sim_node ready: real_time={self.real_time} physics={physics} "
                f"camera {config.camera_width}x{config.camera_height}@{config.camera_rate} Hz "
                f"firmware={config.firmware_transport} {self.cell.device}"
            )

        # ------------------------------------------------------------ publishing

        def _header(self, stamp_ns: int, frame: str):
            return self._msgs["Header"](stamp=ns_to_stamp(stamp_ns), frame_id=frame)

        def _pose_stamped(self, transform, stamp_ns: int):
            return self._msgs["PoseStamped"](header=self._header(stamp_ns, "world"), pose=matrix_to_pose_msg(transform))

        def _publish_shape(self) -> None:
            obj = self.cell.world.object
            if obj is not None:
                self.shape_pub.publish(obj.shape.to_msg())

        def publish(self, due) -> None:
            stamp = self.cell.stamp_ns
            self.clock_pub.publish(self._msgs["Clock"](clock=ns_to_stamp(stamp)))
            world = self.cell.world
            if due.joint_states:
                js = self._msgs["JointState"](header=self._header(stamp, ""))
                js.name = list(JOINT_NAMES_DEFAULT)
                js.position = [float(v) for v in world.joint_positions()]
                js.velocity = [float(v) for v in world.joint_velocities()]
                self.joint_pub.publish(js)
            if due.poses:
                if world.object is not None:
                    self.object_pub.publish(self._pose_stamped(world.object_pose(), stamp))
                self.finger_pub.publish(self._pose_stamped(world.finger_pose(), stamp))
            for frame_stamp, rgb in self.cell.camera_frames(due, wait=not self.real_time):
                header = self._header(frame_stamp, CAMERA_FRAME)
                img = self._msgs["Image"](header=header, height=rgb.shape[0], width=rgb.shape[1], encoding="rgb8")
                img.is_bigendian = 0
                img.step = rgb.shape[1] * 3
                img.data = rgb.tobytes()
                self.image_pub.publish(img)
                info = self.cell.camera.camera_info()
                ci = self._msgs["CameraInfo"](header=header, width=info["width"], height=info["height"])
                ci.distortion_model = info["distortion_model"]
                ci.d = info["d"]
                ci.k = info["k"]
                ci.r = info["r"]
                ci.p = info["p"]
                self.info_pub.publish(ci)

        # ------------------------------------------------------------ services

        def on_reset(self, request, response):
            try:
                self.cell.reset()
                response.success, response.message = True, "scene reset"
            except Exception as exc:  # keep serving
                response.success, response.message = False, f"reset failed: {exc}"
            return response

        def on_spawn(self, request, response):
            try:
                shape = ObjectShape.from_msg(request.shape)
            except ShapeError as exc:
                response.success, response.message = False, f"shape.{exc}"
                return response
            vector = pose_msg_to_vector(request.pose)
            if not np.all(np.isfinite(vector)):
                response.success, response.message = False, "pose: not finite"
                return response
            if not is_unit_quaternion(vector[3:], tolerance=1e-3):
                response.success, response.message = False, "pose.orientation: not a unit quaternion"
                return response
            vector[3:] /= np.linalg.norm(vector[3:])
            try:
                self.cell.spawn(shape, pose_vector_to_matrix(vector))
            except Exception as exc:
                response.success, response.message = False, f"spawn failed: {exc}"
                return response
            self._publish_shape()
            response.success, response.message = True, f"spawned {shape.kind}"
            return response

    return SimNode


def run(node) -> None:
    """The simulation loop: services, one quantum, publishing, real-time pacing."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        _loop(node, executor)
    finally:
        # Destroy the executor's SIGINT guard condition now, while the context lives: left to the
        # garbage collector during the KeyboardInterrupt it crashed the process (SIGSEGV) at exit.
        executor.shutdown(timeout_sec=0.0)


def _loop(node, executor) -> None:
    import rclpy

    wall0 = time.monotonic()
    sim0 = node.cell.time_s
    while rclpy.ok():
        try:
            executor.spin_once(timeout_sec=0.0)
            due = node.cell.advance()
            node.publish(due)
        except Exception:
            if not rclpy.ok():  # shut down by a signal while publishing
                break
            raise
        if node.real_time:
            ahead = (node.cell.time_s - sim0) - (time.monotonic() - wall0)
            if ahead > 0:
                time.sleep(ahead)
            elif ahead < -0.5:  # cannot keep up: do not try to catch up a backlog
                wall0 = time.monotonic()
                sim0 = node.cell.time_s


def main(argv: list[str] | None = None) -> int:
    ensure_localhost_discovery()
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=sys.argv if argv is None else argv)
    node = None
    code = 0
    try:
        node = make_node()()
        run(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ShapeError, ValueError) as exc:  # bad parameters: say which, exit non-zero
        print(f"sim_node: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        cell = getattr(node, "cell", None)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if cell is not None:
            cell.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
