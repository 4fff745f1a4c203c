"""Test node: publishes N rgb8 images at a rate on /camera/image_raw once a subscriber matches,
then prints how many it published."""

import sys
import time

import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from pushcell_common.ros_env import ensure_localhost_discovery


def main() -> int:
    count, rate, width, height = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    ensure_localhost_discovery()
    rclpy.init()
    node = rclpy.create_node("image_publisher")
    pub = node.create_publisher(
        Image, "/camera/image_raw", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    data = np.random.default_rng(0).integers(0, 255, size=(height, width, 3), dtype=np.uint8).tobytes()
    start = time.monotonic()
    for i in range(count):
        msg = Image(height=height, width=width, encoding="rgb8", step=width * 3, data=data)
        msg.header.stamp.sec, msg.header.frame_id = i, "camera"
        pub.publish(msg)
        time.sleep(max(0.0, start + (i + 1) / rate - time.monotonic()))
    print(f"PUBLISHED {count}", flush=True)
    time.sleep(1.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
