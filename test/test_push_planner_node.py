"""planner_node over DDS: plan_path / plan_push answered, bad requests refused with reasons, node keeps serving."""

import math
import subprocess
import sys
import time

import pytest
from node_support import call_service as call
from node_support import stop_node

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HOME = [0.0, -1.57, 1.57, 1.0, 0.0]


@pytest.fixture
def planner(ros_env):
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "push_planner.planner_node",
            "--ros-args",
            "-p",
            "obstacles:=[0.0, 0.38, 0.08, 0.04, 0.04, 0.08]",
        ],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    yield proc
    stop_node(proc)


def test_planner_node_serves_and_refuses_bad_requests(planner, ros_env):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from push_interfaces.srv import PlanPath, PlanPush

    context = Context()
    rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("planner_test_client", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        path_client = node.create_client(PlanPath, "/planner/plan_path")
        push_client = node.create_client(PlanPush, "/planner/plan_push")
        assert path_client.wait_for_service(timeout_sec=60.0), "plan_path service did not appear"
        assert push_client.wait_for_service(timeout_sec=30.0)

        # A joint goal from an explicit start: a trajectory that starts and ends where asked.
        req = PlanPath.Request(start_joints=HOME, goal_joints=[0.8, -1.2, 1.2, 0.9, 0.3])
        res = call(executor, path_client, req)
        assert res.success, res.message
        pts = res.trajectory.points
        assert list(res.trajectory.joint_names) == [f"katana_joint{i}" for i in range(1, 6)]
        assert pts[0].positions.tolist() == pytest.approx(HOME, abs=1e-9)
        assert pts[-1].positions.tolist() == pytest.approx([0.8, -1.2, 1.2, 0.9, 0.3], abs=1e-9)
        assert len(pts[-1].velocities) == 5

        # With execute but no driver running: the plan comes back, success false with the reason.
        req.execute = True
        res = call(executor, path_client, req)
        assert not res.success and "/driver/execute_trajectory not available" in res.message
        assert len(res.trajectory.points) == len(pts)

        # Bad input: each refused with a reason.
        bad = [
            (PlanPath.Request(start_joints=HOME, goal_joints=[math.nan, 0, 0, 0, 0]), "NaN"),
            (PlanPath.Request(start_joints=[0.0, 1.0, 0.5, 0.0, 0.0], goal_joints=HOME), "outside the joint limits"),
            (PlanPath.Request(start_joints=[0.0, 0.3, 0.5, 0.5, 0.0], goal_joints=HOME), "collision"),
            (PlanPath.Request(start_joints=HOME, goal_joints=[0.0, 0.0]), "5 joint values"),
            (PlanPath.Request(goal_joints=HOME), "no /joint_states"),
        ]
        far = PlanPath.Request(start_joints=HOME)
        far.goal_pose.position.x, far.goal_pose.position.y, far.goal_pose.position.z = 2.0, 0.0, 0.3
        far.goal_pose.orientation.w = 1.0
        bad.append((far, "outside the reachable workspace"))
        inf_pose = PlanPath.Request(start_joints=HOME)
        inf_pose.goal_pose.position.x = math.inf
        inf_pose.goal_pose.orientation.w = 1.0
        bad.append((inf_pose, "NaN or infinite"))
        for request, reason in bad:
            res = call(executor, path_client, request)
            assert not res.success
            assert reason in res.message, res.message

        zero = PlanPush.Request(start_joints=HOME, length=0.0, duration=2.0)
        zero.start_pose.position.x, zero.start_pose.position.y, zero.start_pose.position.z = 0.1, 0.33, 0.04
        zero.direction.x = -1.0
        res = call(executor, push_client, zero)
        assert not res.success and "length" in res.message

        # A push from the current joint state (published on /joint_states) still works afterwards.
        pub = node.create_publisher(JointState, "/joint_states", 10)
        push = PlanPush.Request(length=0.2, duration=2.0)
        push.start_pose.position.x, push.start_pose.position.y, push.start_pose.position.z = 0.1, 0.30, 0.04
        push.direction.x = -1.0
        deadline = time.monotonic() + 60.0
        while True:
            msg = JointState(name=[f"katana_joint{i}" for i in range(1, 6)], position=HOME)
            msg.header.stamp = node.get_clock().now().to_msg()
            pub.publish(msg)
            executor.spin_once(timeout_sec=0.1)
            res = call(executor, push_client, push, timeout=90.0)
            if res.success or "no /joint_states" not in res.message or time.monotonic() > deadline:
                break
        assert res.success, res.message
        assert "finger tilt" in res.message
        assert 0 < res.push_start_index < len(res.trajectory.points)
        assert len(res.finger_trajectory) > 10
        first = res.finger_trajectory[0].pose.position
        last = res.finger_trajectory[-1].pose.position
        assert (first.x, first.y, first.z) == pytest.approx((0.1, 0.30, 0.04), abs=1e-9)
        assert (last.x, last.y, last.z) == pytest.approx((-0.1, 0.30, 0.04), abs=1e-9)
        assert planner.poll() is None, "planner_node died"
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
