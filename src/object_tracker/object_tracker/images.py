"""sensor_msgs/Image to an RGB array, for ROS messages and for rosbags' messages alike (ROS-free:
anything with width, height, encoding, step and data)."""

from __future__ import annotations

from typing import Any

import numpy as np


class ImageError(ValueError):
    """An image message the tracker cannot use; the message says why."""


def image_to_rgb(msg: Any) -> np.ndarray:
    """sensor_msgs/Image (rgb8 or bgr8) -> (H, W, 3) uint8 RGB; raises ImageError."""
    if msg.width == 0 or msg.height == 0 or len(msg.data) == 0:
        raise ImageError(f"empty image ({msg.width}x{msg.height}, {len(msg.data)} bytes)")
    if msg.encoding not in ("rgb8", "bgr8"):
        raise ImageError(f"unsupported encoding {msg.encoding!r} (expected rgb8 or bgr8)")
    step = msg.step or msg.width * 3
    if step < msg.width * 3 or len(msg.data) < step * msg.height:
        raise ImageError(f"image data of {len(msg.data)} bytes does not fit {msg.width}x{msg.height}, step {step}")
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8)[: step * msg.height].reshape(msg.height, step)
    rgb = buf[:, : msg.width * 3].reshape(msg.height, msg.width, 3)
    if msg.encoding == "bgr8":
        rgb = rgb[:, :, ::-1]
    return np.ascontiguousarray(rgb)
