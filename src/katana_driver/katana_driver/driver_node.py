"""katana_driver_node: the PC side of the Katana segment link as a ROS 2 node (thin adapter).

Publishes /joint_states, serves the action /driver/execute_trajectory (a new goal while moving
replaces the running trajectory's tail at the next segment boundary without stopping; cancel
freezes the arm) and the service /driver/stop (std_srvs/Trigger, freezes the arm). Link faults
are logged and end the running goal with success=false and the reason.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from katana_driver.executor import TrajectoryExecutor
from katana_driver.limits import JOINT_NAMES, POSITION_LOWER, POSITION_UPPER, VELOCITY_LIMIT
from katana_driver.link import KatanaLink
from katana_driver.safety import JointLimits, TrajectoryRejectedError
from push_interfaces.action import ExecuteTrajectory
from pushcell_common.ros_env import ensure_localhost_discovery, spin_node


def trajectory_to_arrays(msg: JointTrajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """JointTrajectory -> times (K,), positions and velocities (K, 5) in katana_joint1..5 order.

    Raises TrajectoryRejectedError naming the problem. Points without velocities get them from
    finite differences of the positions (zero at both ends).
    """
    names = list(msg.joint_names)
    if sorted(names) != sorted(JOINT_NAMES) or len(names) != len(JOINT_NAMES):
        raise TrajectoryRejectedError(f"joint_names must be exactly {list(JOINT_NAMES)} (any order), got {names}")
    order = [names.index(n) for n in JOINT_NAMES]
    if len(msg.points) < 1:
        raise TrajectoryRejectedError("trajectory has no points")
    times, positions, velocities = [], [], []
    have_velocities = all(len(p.velocities) == len(names) for p in msg.points)
    for k, point in enumerate(msg.points):
        if len(point.positions) != len(names):
            raise TrajectoryRejectedError(f"point {k} has {len(point.positions)} positions, expected {len(names)}")
        if len(point.velocities) not in (0, len(names)):
            raise TrajectoryRejectedError(f"point {k} has {len(point.velocities)} velocities, expected {len(names)}")
        times.append(point.time_from_start.sec + 1e-9 * point.time_from_start.nanosec)
        positions.append([point.positions[i] for i in order])
        if have_velocities:
            velocities.append([point.velocities[i] for i in order])
    t = np.array(times)
    p = np.array(positions, dtype=float)
    if have_velocities:
        v = np.array(velocities, dtype=float)
    elif len(t) >= 3 and np.all(np.diff(t) > 0):
        v = np.gradient(p, t, axis=0)
        v[0] = v[-1] = 0.0
    else:
        v = np.zeros_like(p)
    return t, p, v


class KatanaDriverNode(Node):
    def __init__(self) -> None:
        super().__init__("katana_driver")
        self.declare_parameter("port", "/dev/ttyUSB0")  # device path or socket://host:port
        self.declare_parameter("baudrate", 57600)
        self.declare_parameter("joint_state_rate_hz", 100.0)
        self.declare_parameter("state_period_s", 0.01)
        self.declare_parameter("low_mark", 6)
        self.declare_parameter("high_mark", 14)
        self.declare_parameter("window", 8)
        self.declare_parameter("reply_timeout_s", 0.04)
        self.declare_parameter("reconnect_period_s", 0.2)
        self.declare_parameter("replace_margin_s", 0.15)
        self.declare_parameter("start_tolerance_rad", 0.05)
        self.declare_parameter("feedback_rate_hz", 10.0)
        self.declare_parameter("position_lower", POSITION_LOWER.tolist())
        self.declare_parameter("position_upper", POSITION_UPPER.tolist())
        self.declare_parameter("velocity_limit", VELOCITY_LIMIT.tolist())
        g = self.get_parameter
        limits = JointLimits(
            np.array(g("position_lower").value, dtype=float),
            np.array(g("position_upper").value, dtype=float),
            np.array(g("velocity_limit").value, dtype=float),
        )
        self._feedback_period = 1.0 / float(g("feedback_rate_hz").value)
        self.link = KatanaLink(
            g("port").value,
            baudrate=int(g("baudrate").value),
            low_mark=int(g("low_mark").value),
            high_mark=int(g("high_mark").value),
            window=int(g("window").value),
            reply_timeout_s=float(g("reply_timeout_s").value),
            state_period_s=float(g("state_period_s").value),
            reconnect_period_s=float(g("reconnect_period_s").value),
        )
        self.executor_ = TrajectoryExecutor(
            self.link,
            limits=limits,
            start_tolerance_rad=float(g("start_tolerance_rad").value),
            replace_margin_s=float(g("replace_margin_s").value),
        )
        forward = self.link.on_fault

        def on_fault(reason: str) -> None:
            self.get_logger().error(f"fault: {reason}")
            forward(reason)

        self.link.on_fault = on_fault
        group = ReentrantCallbackGroup()
        self._joint_pub = self.create_publisher(JointState, "/joint_states", 10)
        self.create_timer(1.0 / float(g("joint_state_rate_hz").value), self._publish_joint_state)
        self._previous: tuple[float, np.ndarray] | None = None
        self._action = ActionServer(
            self,
            ExecuteTrajectory,
            "/driver/execute_trajectory",
            execute_callback=self._execute,
            goal_callback=lambda _goal: GoalResponse.ACCEPT,
            cancel_callback=lambda _goal: CancelResponse.ACCEPT,
            callback_group=group,
        )
        self.create_service(Trigger, "/driver/stop", self._on_stop, callback_group=group)
        self._was_connected = False
        self._last_warning = time.monotonic()
        self.create_timer(0.2, self._watch_link)
        self.link.start()
        self.get_logger().info(f"katana driver ready on {g('port').value}")

    def _watch_link(self) -> None:
        now = time.monotonic()
        if self.link.connected and not self._was_connected:
            self.get_logger().info(f"connected to the firmware at {self.link.url}")
        elif not self.link.connected and now - self._last_warning > 5.0:
            self._last_warning = now
            self.get_logger().warning(f"no firmware link: {self.link.last_error or 'connecting'}; retrying")
        self._was_connected = self.link.connected

    def _publish_joint_state(self) -> None:
        state = self.link.state
        if state is None or time.monotonic() - state.stamp > 0.5:
            return  # no fresh encoder reading (link down): publish nothing rather than stale positions
        if self._previous is not None and state.sampled <= self._previous[0]:
            return  # no new encoder reading since the last message
        msg = JointState()
        # Stamped with the time the firmware took the reading (its tick count on the host clock),
        # not the time it arrived or this timer fired: under load both run late, and a late stamp
        # pairs old positions with a later time.
        age = Duration(seconds=time.monotonic() - state.sampled)
        msg.header.stamp = (self.get_clock().now() - age).to_msg()
        msg.name = list(JOINT_NAMES)
        msg.position = state.positions.tolist()
        if self._previous is not None:
            msg.velocity = ((state.positions - self._previous[1]) / (state.sampled - self._previous[0])).tolist()
        self._previous = (state.sampled, state.positions)
        self._joint_pub.publish(msg)

    def _on_stop(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        ok, message = self.executor_.stop()
        response.success, response.message = ok, message
        (self.get_logger().warning if ok else self.get_logger().error)(f"stop: {message}")
        return response

    def _execute(self, goal_handle) -> ExecuteTrajectory.Result:
        result = ExecuteTrajectory.Result()
        try:
            t, p, v = trajectory_to_arrays(goal_handle.request.trajectory)
            motion = self.executor_.execute(t, p, v)
        except TrajectoryRejectedError as exc:
            self.get_logger().error(f"trajectory rejected: {exc}")
            result.success, result.message = False, f"rejected: {exc}"
            goal_handle.abort()
            return result
        self.get_logger().info(f"executing trajectory {motion.motion_id}: {len(motion.seg_ids)} segments")
        feedback = ExecuteTrajectory.Feedback()
        while not motion.wait(self._feedback_period):
            if goal_handle.is_cancel_requested:
                self.executor_.stop()
                motion.wait(1.0)
                result.success, result.message = False, "cancelled: arm frozen"
                result.max_tracking_error = motion.max_tracking_error
                goal_handle.canceled()
                return result
            state = self.link.state
            feedback.progress = motion.progress
            if state is not None:
                feedback.state.name = list(JOINT_NAMES)
                feedback.state.position = state.positions.tolist()
            goal_handle.publish_feedback(feedback)
        result.success, result.message = motion.success, motion.message
        result.max_tracking_error = motion.max_tracking_error
        if motion.success:
            goal_handle.succeed()
        else:
            self.get_logger().warning(f"trajectory {motion.motion_id} ended: {motion.message}")
            goal_handle.abort()
        return result

    def destroy_node(self) -> None:
        self.link.close()  # the serial link's reader thread and port go with the node
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    ensure_localhost_discovery()
    rclpy.init(args=sys.argv if argv is None else argv)
    return spin_node(KatanaDriverNode, threads=4)


if __name__ == "__main__":
    sys.exit(main())
