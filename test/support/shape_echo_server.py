"""Test node: serves push_interfaces/srv/SpawnObject and echoes the shape it was sent."""

import sys

import rclpy
from rclpy.node import Node

from push_interfaces.srv import SpawnObject
from pushcell_common.ros_env import ensure_localhost_discovery


class ShapeEchoServer(Node):
    def __init__(self) -> None:
        super().__init__("shape_echo_server")
        self.create_service(SpawnObject, "spawn_object", self.on_spawn)
        self.get_logger().info("ready")

    def on_spawn(self, request: SpawnObject.Request, response: SpawnObject.Response) -> SpawnObject.Response:
        response.success = True
        response.message = f"{request.shape.kind} {list(request.shape.dimensions)} {request.shape.mass}"
        return response


def main() -> int:
    ensure_localhost_discovery()
    rclpy.init(args=sys.argv)
    node = ShapeEchoServer()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
