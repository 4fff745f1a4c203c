"""predictor_node over DDS: predicts pushes, publishes them, refuses bad requests with reasons and keeps
serving, learns online from an observed push."""

import subprocess
import sys
import time

import numpy as np
import pytest
from node_support import call_service as call
from node_support import stop_node

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture(scope="module")
def pushes():
    from poe_predictor.synthetic_pushes import generate_pushes

    return generate_pushes(50, seed=21), generate_pushes(3, seed=22)


@pytest.fixture
def predictor_node(ros_env, tmp_path, pushes):
    from poe_predictor.methods import make_predictor
    from poe_predictor.model_io import save_model

    model = save_model(tmp_path / "poe.npz", make_predictor("poe").fit(pushes[0]))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "poe_predictor.predictor_node",
            "--ros-args",
            "-p",
            f"model_path:={model}",
            "-p",
            "online_learning:=true",
        ],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    yield proc
    stop_node(proc)


def make_request(trial, method=""):
    from geometry_msgs.msg import PoseStamped

    from push_interfaces.srv import PredictPush
    from pushcell_common.msg_conversions import ns_to_stamp, vector_to_pose_msg

    req = PredictPush.Request()
    req.shape = trial.shape.to_msg()
    req.initial_object_pose = vector_to_pose_msg(trial.object_poses[0])
    for stamp, pose in zip(trial.finger_stamps_ns, trial.finger_poses):
        msg = PoseStamped()
        msg.header.frame_id = "world"
        msg.header.stamp = ns_to_stamp(int(stamp))
        msg.pose = vector_to_pose_msg(pose)
        req.finger_trajectory.append(msg)
    req.method = method
    return req


def test_predictor_node_serves_refuses_bad_input_and_learns_online(predictor_node, ros_env, pushes):
    import rclpy
    from geometry_msgs.msg import PoseArray, PoseStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from visualization_msgs.msg import MarkerArray

    from push_interfaces.msg import ObjectShape as ObjectShapeMsg
    from push_interfaces.srv import PredictPush
    from pushcell_common.msg_conversions import ns_to_stamp, pose_msg_to_vector, vector_to_pose_msg
    from pushcell_common.shapes import ObjectShape

    train, held_out = pushes
    trial = held_out[0]
    context = Context()
    rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("predictor_test_client", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        received = {"poses": [], "markers": []}
        node.create_subscription(PoseArray, "/predictor/prediction", received["poses"].append, 10)
        node.create_subscription(MarkerArray, "/predictor/markers", received["markers"].append, 10)
        client = node.create_client(PredictPush, "/predictor/predict_push")
        assert client.wait_for_service(timeout_sec=60.0), "predict_push did not appear"
        time.sleep(1.0)  # let the topic subscriptions match

        res = call(executor, client, make_request(trial))
        assert res.success, res.message
        assert len(res.object_poses) == len(trial.finger_poses)
        assert len(res.log_densities) == len(trial.finger_poses) and res.log_densities[0] == 0.0
        first = pose_msg_to_vector(res.object_poses[0].pose)
        assert np.allclose(first, trial.object_poses[0], atol=1e-9)
        assert res.object_poses[5].header.stamp.nanosec == ns_to_stamp(int(trial.finger_stamps_ns[5])).nanosec
        assert "online pushes learned: 0" in res.message
        deadline = time.monotonic() + 10.0
        while (not received["poses"] or not received["markers"]) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert received["poses"] and len(received["poses"][-1].poses) == len(trial.finger_poses)
        assert received["markers"] and received["markers"][-1].markers[0].type == 4  # LINE_STRIP

        def refused(req, reason):
            r = call(executor, client, req)
            assert not r.success and reason in r.message, r.message

        req = make_request(trial)
        req.finger_trajectory[4].pose.position.x = float("nan")
        refused(req, "not finite")
        req = make_request(trial)
        req.finger_trajectory[2].pose.orientation.w = 3.0
        refused(req, "quaternion 2 is not unit")
        req = make_request(trial)
        req.initial_object_pose.orientation.w = float("nan")
        refused(req, "initial_object_pose")
        req = make_request(trial)
        req.finger_trajectory = []
        refused(req, "empty")
        req = make_request(trial)
        req.finger_trajectory[7].header.stamp = req.finger_trajectory[3].header.stamp
        refused(req, "strictly increasing")
        refused(make_request(trial, method="teleport"), "unknown method 'teleport'")
        refused(make_request(trial, method="lwpr"), "no model loaded for 'lwpr'")
        req = make_request(trial)
        req.shape = ObjectShape("box", (0.1, 0.1, 0.1), 0.1).to_msg()
        refused(req, "learned for kind 'polyflap'")
        req = make_request(trial)
        req.shape.dimensions = [0.1, 0.1]
        refused(req, "dimensions")

        # Still serving, and with modes on request.
        req = make_request(trial)
        req.num_modes = 1
        res = call(executor, client, req)
        assert res.success, res.message
        assert len(res.mode_poses) == len(res.mode_weights) * len(trial.finger_poses)

        # Online learning from an observed push on /finger/pose and /object/pose.
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        shape_pub = node.create_publisher(ObjectShapeMsg, "/object/shape", latched)
        finger_pub = node.create_publisher(PoseStamped, "/finger/pose", 200)
        object_pub = node.create_publisher(PoseStamped, "/object/pose", 200)
        shape_pub.publish(train[0].shape.to_msg())
        time.sleep(1.0)
        observed = train[1]
        for stamp, finger, obj in zip(observed.finger_stamps_ns, observed.finger_poses, observed.object_poses):
            for pub, pose in ((finger_pub, finger), (object_pub, obj)):
                msg = PoseStamped()
                msg.header.frame_id = "world"
                msg.header.stamp = ns_to_stamp(int(stamp))
                msg.pose = vector_to_pose_msg(pose)
                pub.publish(msg)
            time.sleep(0.005)
        deadline = time.monotonic() + 30.0
        while True:
            res = call(executor, client, make_request(trial))
            assert res.success, res.message
            if "online pushes learned: 1" in res.message or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        assert "online pushes learned: 1" in res.message, res.message
        assert predictor_node.poll() is None, "node exited"
    finally:
        rclpy.shutdown(context=context)
