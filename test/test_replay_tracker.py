"""Replay (a): recorded camera images into a real tracker_node; tracked poses vs the bag's truth."""

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from node_support import DATA, Listener, replay, start_node, stop_node

from pushcell_bringup.demo import align
from pushcell_bringup.recording import read_pose_topic, read_topic_messages
from pushcell_common.launcher import find_executable
from pushcell_common.msg_conversions import pose_msg_to_vector, stamp_to_ns

pytestmark = [pytest.mark.ros, pytest.mark.slow]
BAG = DATA / "push_1"


def test_tracker_follows_the_replayed_push(ros_env):
    true_stamps, true_poses = read_pose_topic(BAG, "/sim/object_pose")
    camera_pose = pose_msg_to_vector(read_topic_messages(BAG, "/camera/pose")[0][1].pose)
    log: list[str] = []
    tracker = start_node(
        [
            *find_executable("object_tracker", "tracker_node"),
            "--ros-args",
            "-p",
            "camera_pose:=[" + ",".join(f"{v:.9f}" for v in camera_pose) + "]",
        ],
        ros_env,
        log,
    )
    listener = Listener(ros_env, "replay_tracker_test")
    tracked: list = []
    listener.node.create_subscription(PoseStamped, "/object/pose", tracked.append, 100)
    try:
        replay(BAG, ros_env, ["/camera/image_raw", "/camera/camera_info", "/object/shape"])
        listener.wait_for(lambda: len(tracked) > 0, 30, "a tracked pose")
    finally:
        listener.close()
        stop_node(tracker)
    images = len(read_topic_messages(BAG, "/camera/image_raw"))
    assert len(tracked) >= 0.7 * images, f"{len(tracked)} poses for {images} images\n" + "".join(log[-20:])
    stamps = np.array([stamp_to_ns(m.header.stamp) for m in tracked])
    poses = np.array([pose_msg_to_vector(m.pose) for m in tracked])
    truth = align(true_stamps, true_poses, stamps)
    errors_mm = np.linalg.norm(poses[:, :3] - truth[:, :3], axis=1) * 1000
    assert np.median(errors_mm) < 3.0 and np.percentile(errors_mm, 90) < 8.0, errors_mm
    # The object moved several centimetres in the bag: the track must have followed it.
    moved = np.linalg.norm(truth[-1, :3] - truth[0, :3])
    assert moved > 0.05
    assert np.linalg.norm(poses[-1, :3] - poses[0, :3]) > 0.8 * moved
