"""Conversions between numpy poses/transforms and geometry_msgs (rclpy message objects).

Pose vectors are (x, y, z, qx, qy, qz, qw), as in pushcell_common.rigid_body.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pushcell_common.rigid_body import Array, matrix_to_pose_vector, pose_vector_to_matrix


def pose_msg_to_vector(pose: Any) -> Array:
    """geometry_msgs/Pose -> 7-vector."""
    p, q = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w], dtype=float)


def vector_to_pose_msg(vector: Sequence[float]) -> Any:
    """7-vector -> geometry_msgs/Pose."""
    from geometry_msgs.msg import Point, Pose, Quaternion

    v = [float(x) for x in vector]
    return Pose(position=Point(x=v[0], y=v[1], z=v[2]), orientation=Quaternion(x=v[3], y=v[4], z=v[5], w=v[6]))


def pose_msg_to_matrix(pose: Any) -> Array:
    """geometry_msgs/Pose -> 4x4 transform."""
    return pose_vector_to_matrix(pose_msg_to_vector(pose))


def matrix_to_pose_msg(transform: Array) -> Any:
    """4x4 transform -> geometry_msgs/Pose."""
    return vector_to_pose_msg(matrix_to_pose_vector(transform))


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(nanoseconds: int) -> Any:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    from builtin_interfaces.msg import Time

    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def pose_stamped_msg(stamp_ns: int, vector: Sequence[float], frame_id: str = "world") -> Any:
    """geometry_msgs/PoseStamped from a stamp in ns and a 7-vector."""
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Header

    return PoseStamped(header=Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id), pose=vector_to_pose_msg(vector))


def pose_stamped_list_to_arrays(poses: Sequence[Any]) -> tuple[Array, Array]:
    """[PoseStamped] -> (stamps_ns (N,), poses (N, 7))."""
    stamps = np.array([stamp_to_ns(p.header.stamp) for p in poses], dtype=np.int64)
    vectors = np.array([pose_msg_to_vector(p.pose) for p in poses], dtype=float).reshape(-1, 7)
    return stamps, vectors
