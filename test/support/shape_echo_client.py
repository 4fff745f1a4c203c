"""Test node: calls spawn_object once with a polyflap and prints the reply, then idles."""

import sys
import time

import rclpy
from rclpy.node import Node

from push_interfaces.msg import ObjectShape
from push_interfaces.srv import SpawnObject
from pushcell_common.ros_env import ensure_localhost_discovery


def main() -> int:
    ensure_localhost_discovery()
    rclpy.init(args=sys.argv)
    node = Node("shape_echo_client")
    client = node.create_client(SpawnObject, "spawn_object")
    try:
        if not client.wait_for_service(timeout_sec=20.0):
            print("RESULT no service", flush=True)
            return 3
        request = SpawnObject.Request(
            shape=ObjectShape(
                kind="polyflap", dimensions=[0.1, 0.1, 0.1, 0.1, 0.004, 1.5707963267948966, 0.0, 0.0], mass=0.1
            )
        )
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=20.0)
        result = future.result()
        print(f"RESULT {result.success} {result.message}", flush=True)
        while rclpy.ok():  # stay up until the launcher stops us
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
