"""planner_node: ROS 2 adapter of the push_planner library.

Services /planner/plan_path (push_interfaces/srv/PlanPath) and /planner/plan_push
(push_interfaces/srv/PlanPush); the current configuration comes from /joint_states, whose
forward kinematics (finger frame A) it publishes on /finger/pose; with
`execute` the result goes to the driver's /driver/execute_trajectory action. Weights, limits and
obstacles are ROS parameters declared up front. Malformed or infeasible requests are answered
with success = false and a reason; the node keeps serving.
"""

from __future__ import annotations

import threading

import numpy as np

from push_planner.collision import Box, katana_collision_model
from push_planner.ik import DifferentialEvolutionIK
from push_planner.kinematics import RevoluteChain, katana_chain
from push_planner.planner import PathPlanner, PlannerConfig, PlanningError
from push_planner.push import PushConfig, PushPlanner
from push_planner.trajectory import JointTrajectoryArrays
from pushcell_common.rigid_body import make_transform, matrix_to_quat, quat_to_matrix
from pushcell_common.ros_env import ensure_localhost_discovery, spin_node

PARAMETERS: dict[str, object] = {
    "joint_names": list(katana_chain().joint_names),
    "joint_lower": katana_chain().lower.tolist(),
    "joint_upper": katana_chain().upper.tolist(),
    "obstacles": [0.0] * 0,  # 6 numbers per box: cx cy cz hx hy hz (m)
    "table_height": 0.0,
    "collision_skin": 0.01,
    "ik.population_size": 32,
    "ik.crossover": 0.05,
    "ik.differential_weight": 0.5,
    "ik.w_pos": 0.95,
    "ik.w_rot": 0.05,
    "ik.w_home": 1e-6,
    "ik.w_cur": 1e-6,
    "ik.orientation_scale": 0.02,
    "ik.max_rounds": 40,
    "ik.time_limit_s": 0.5,
    "goal_position_tolerance": 0.002,
    "goal_orientation_tolerance": 0.2,
    "planner.uniform_samples": 250,
    "planner.generator_samples": 40,
    "planner.d_max": 1.2,
    "planner.local_replans": 2,
    "planner.w_dist": 1.0,
    "planner.w_goal": 1.0,
    "planner.w_home": 0.0,
    "planner.w_joint": 1.0,
    "planner.w_pos": 1.0,
    "planner.w_rot": 0.05,
    "planner.home": [0.0, -1.57, 1.57, 1.0, 0.0],
    "planner.anneal_sweeps": 8,
    "planner.max_joint_speed": 0.6,
    "planner.time_limit_s": 5.0,
    "planner.seed": 0,
    "push.approach_height": 0.05,
    "push.control_period": 0.04,
    "push.max_line_error": 0.001,
    "execute_timeout_s": 120.0,
    # Publish the finger frame A (forward kinematics of /joint_states) on /finger/pose.
    "publish_finger_pose": True,
}


def build_libraries(
    params: dict[str, object],
) -> tuple[RevoluteChain, PathPlanner, DifferentialEvolutionIK, PushPlanner]:
    """Library objects from the node parameters (ROS-free, so tests can build the same thing)."""
    base = katana_chain()
    chain = RevoluteChain(
        base.axes,
        base.points,
        base.tool_home,
        np.asarray(params["joint_lower"], dtype=float),
        np.asarray(params["joint_upper"], dtype=float),
        tuple(params["joint_names"]),
        base.link_frames,
    )
    obstacles = Box.from_flat(params["obstacles"])
    collision = katana_collision_model(chain, obstacles, float(params["table_height"]), float(params["collision_skin"]))
    config = PlannerConfig(
        uniform_samples=int(params["planner.uniform_samples"]),
        generator_samples=int(params["planner.generator_samples"]),
        d_max=float(params["planner.d_max"]),
        local_replans=int(params["planner.local_replans"]),
        w_dist=float(params["planner.w_dist"]),
        w_goal=float(params["planner.w_goal"]),
        w_home=float(params["planner.w_home"]),
        w_joint=float(params["planner.w_joint"]),
        w_pos=float(params["planner.w_pos"]),
        w_rot=float(params["planner.w_rot"]),
        home=list(params["planner.home"]),
        anneal_sweeps=int(params["planner.anneal_sweeps"]),
        max_joint_speed=float(params["planner.max_joint_speed"]),
        time_limit_s=float(params["planner.time_limit_s"]),
        seed=int(params["planner.seed"]),
    )
    planner = PathPlanner(chain, collision, config)
    ik = DifferentialEvolutionIK(
        chain,
        population_size=int(params["ik.population_size"]),
        crossover=float(params["ik.crossover"]),
        differential_weight=float(params["ik.differential_weight"]),
        w_pos=float(params["ik.w_pos"]),
        w_rot=float(params["ik.w_rot"]),
        w_home=float(params["ik.w_home"]),
        w_cur=float(params["ik.w_cur"]),
        home=np.asarray(params["planner.home"], dtype=float),
        orientation_scale=float(params["ik.orientation_scale"]),
        max_rounds=int(params["ik.max_rounds"]),
        time_limit_s=float(params["ik.time_limit_s"]),
        collision_free=collision.is_free,
    )
    push_config = PushConfig(
        approach_height=float(params["push.approach_height"]),
        control_period=float(params["push.control_period"]),
        max_line_error=float(params["push.max_line_error"]),
    )
    push = PushPlanner(chain, planner, DifferentialEvolutionIK(chain, max_rounds=8), push_config)
    return chain, planner, ik, push


def solve_pose_goal(
    chain: RevoluteChain,
    ik: DifferentialEvolutionIK,
    goal: np.ndarray,
    seed_q: np.ndarray,
    position_tolerance: float,
    orientation_tolerance: float,
) -> tuple[np.ndarray, float, float]:
    """DE IK for a finger pose goal; raises PlanningError naming the distance when not reachable."""
    if not np.all(np.isfinite(goal)):
        raise PlanningError("goal pose contains NaN or infinite values")
    r = ik.solve(goal, seed_q=seed_q, current_q=seed_q)
    if not np.isfinite(r.cost):
        raise PlanningError(f"goal pose not reachable: {r.message}")
    if r.position_error > position_tolerance or r.orientation_error > orientation_tolerance:
        raise PlanningError(
            f"goal pose outside the reachable workspace: best reachable pose is {r.position_error * 1000:.1f} mm "
            f"and {r.orientation_error:.3f} rad away (tolerances {position_tolerance * 1000:.1f} mm, "
            f"{orientation_tolerance:.3f} rad)"
        )
    return r.q, r.position_error, r.orientation_error


def main(args: list[str] | None = None) -> None:
    ensure_localhost_discovery()
    import rclpy
    from builtin_interfaces.msg import Duration
    from geometry_msgs.msg import PoseStamped
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.action import ActionClient
    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from push_interfaces.action import ExecuteTrajectory
    from push_interfaces.srv import PlanPath, PlanPush

    class PlannerNode(Node):
        def __init__(self) -> None:
            super().__init__("planner_node")
            for name, default in PARAMETERS.items():
                if name == "obstacles":
                    # An empty list has no type of its own: declare the type (no value = no obstacles).
                    self.declare_parameter(
                        name,
                        Parameter.Type.DOUBLE_ARRAY,
                        ParameterDescriptor(description="cx cy cz hx hy hz (m) per obstacle box"),
                    )
                else:
                    self.declare_parameter(name, default)
            params = {
                name: self.get_parameter_or(name, Parameter(name, value=[])).value
                if name == "obstacles"
                else self.get_parameter(name).value
                for name in PARAMETERS
            }
            if params["obstacles"] is None:
                params["obstacles"] = []
            self.chain, self.planner, self.ik, self.push = build_libraries(params)
            self.params = params
            self._lock = threading.Lock()
            # One planning query at a time: the planner keeps per-query state (skin, step).
            self._plan_lock = threading.Lock()
            self._joints: np.ndarray | None = None
            group = ReentrantCallbackGroup()
            self._finger_pub = (
                self.create_publisher(PoseStamped, "/finger/pose", 10) if params["publish_finger_pose"] else None
            )
            self.create_subscription(JointState, "/joint_states", self._on_joint_state, 10, callback_group=group)
            self.create_service(PlanPath, "/planner/plan_path", self._plan_path, callback_group=group)
            self.create_service(PlanPush, "/planner/plan_push", self._plan_push, callback_group=group)
            # Goals go out from a callback of the action client's own exclusive group: sent from a
            # service thread, the goal response can be handled before rclpy has registered the
            # request ("Ignoring unexpected goal response") and the goal would never be acknowledged.
            self._action_group = MutuallyExclusiveCallbackGroup()
            self._execute = ActionClient(
                self, ExecuteTrajectory, "/driver/execute_trajectory", callback_group=self._action_group
            )
            self.get_logger().info(
                f"planner_node ready: {len(self.planner.collision.obstacles)} obstacle boxes, "
                f"table at z = {params['table_height']} m"
            )

        # -- inputs ---------------------------------------------------------------------------------
        def _on_joint_state(self, msg: JointState) -> None:
            index = {n: i for i, n in enumerate(msg.name)}
            if not all(n in index for n in self.chain.joint_names) or len(msg.position) < len(msg.name):
                return
            joints = np.array([msg.position[index[n]] for n in self.chain.joint_names], dtype=float)
            with self._lock:
                self._joints = joints
            if self._finger_pub is not None:
                finger = self.chain.forward_kinematics(joints)
                pose = PoseStamped()
                pose.header.stamp, pose.header.frame_id = msg.header.stamp, "world"
                p, q = finger[:3, 3], matrix_to_quat(finger[:3, :3])
                pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in p)
                o = pose.pose.orientation
                o.x, o.y, o.z, o.w = (float(v) for v in q)
                self._finger_pub.publish(pose)

        def _start(self, requested: list[float] | np.ndarray) -> np.ndarray:
            arr = np.asarray(requested, dtype=float)
            if arr.size:
                return arr
            with self._lock:
                if self._joints is None:
                    raise PlanningError("no start_joints given and no /joint_states received yet")
                return self._joints.copy()

        # -- outputs --------------------------------------------------------------------------------
        def _trajectory_msg(self, traj: JointTrajectoryArrays) -> JointTrajectory:
            msg = JointTrajectory()
            msg.joint_names = list(self.chain.joint_names)
            for t, p, v in zip(traj.times, traj.positions, traj.velocities):
                point = JointTrajectoryPoint()
                point.positions = [float(x) for x in p]
                point.velocities = [float(x) for x in v]
                sec = int(np.floor(t))
                point.time_from_start = Duration(sec=sec, nanosec=round((t - sec) * 1e9) % 1_000_000_000)
                msg.points.append(point)
            return msg

        def _send(self, trajectory: JointTrajectory) -> tuple[bool, str]:
            if not self._execute.wait_for_server(timeout_sec=2.0):
                return False, "driver action /driver/execute_trajectory not available"
            goal = ExecuteTrajectory.Goal()
            goal.trajectory = trajectory
            done = threading.Event()
            holder: dict[str, object] = {}

            def on_goal(future) -> None:
                handle = future.result()
                if handle is None or not handle.accepted:
                    holder["result"] = (False, "driver rejected the trajectory")
                    done.set()
                    return

                def on_result(res_future) -> None:
                    res = res_future.result().result
                    holder["result"] = (
                        bool(res.success),
                        f"driver: {res.message} (max tracking error {res.max_tracking_error:.4f} rad)",
                    )
                    done.set()

                handle.get_result_async().add_done_callback(on_result)

            def send() -> None:
                timer.cancel()
                self._execute.send_goal_async(goal).add_done_callback(on_goal)

            timer = self.create_timer(0.0, send, callback_group=self._action_group)
            finished = done.wait(float(self.params["execute_timeout_s"]))
            self.destroy_timer(timer)
            if not finished:
                return False, "driver did not finish the trajectory in time"
            return holder["result"]  # type: ignore[return-value]

        # -- services -------------------------------------------------------------------------------
        def _refuse(self, response, service: str, exc: Exception, internal: bool = False):
            """Answer a request with success = false and the reason, and log it."""
            response.success = False
            if internal:
                response.message = f"internal error: {type(exc).__name__}: {exc}"
                self.get_logger().error(f"{service} failed: {response.message}")
            else:
                response.message = str(exc)
                self.get_logger().warning(f"{service} refused: {exc}")
            return response

        def _plan_path(self, request: PlanPath.Request, response: PlanPath.Response) -> PlanPath.Response:
            with self._plan_lock:
                response = self._plan_path_locked(request, response)
            if response.success and request.execute:
                ok, info = self._send(response.trajectory)
                response.success = ok
                response.message += "; " + info
            return response

        def _plan_push(self, request: PlanPush.Request, response: PlanPush.Response) -> PlanPush.Response:
            with self._plan_lock:
                response = self._plan_push_locked(request, response)
            if response.success and request.execute:
                ok, info = self._send(response.trajectory)
                response.success = ok
                response.message += "; " + info
            return response

        def _plan_path_locked(self, request: PlanPath.Request, response: PlanPath.Response) -> PlanPath.Response:
            try:
                start = self._start(request.start_joints)
                goal_q = np.asarray(request.goal_joints, dtype=float)
                dp = dr = 0.0
                if goal_q.size == 0:
                    p = request.goal_pose.position
                    o = request.goal_pose.orientation
                    position = np.array([p.x, p.y, p.z])
                    quat = np.array([o.x, o.y, o.z, o.w])
                    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat))):
                        raise PlanningError("goal pose contains NaN or infinite values")
                    if abs(np.linalg.norm(quat) - 1.0) > 1e-3:
                        raise PlanningError(
                            f"goal orientation is not a unit quaternion (norm {np.linalg.norm(quat):.4f})"
                        )
                    goal = make_transform(quat_to_matrix(quat), position)
                    seed = start if self.chain.within_limits(start) else np.asarray(self.params["planner.home"])
                    goal_q, dp, dr = solve_pose_goal(
                        self.chain,
                        self.ik,
                        goal,
                        np.clip(seed, self.chain.lower, self.chain.upper),
                        float(self.params["goal_position_tolerance"]),
                        float(self.params["goal_orientation_tolerance"]),
                    )
                result = self.planner.plan(start, goal_q, float(request.duration))
                if not result.success:
                    raise PlanningError(result.message)
            except (PlanningError, ValueError) as exc:
                return self._refuse(response, "plan_path", exc)
            except Exception as exc:  # keep serving whatever happens in one query
                return self._refuse(response, "plan_path", exc, internal=True)
            response.trajectory = self._trajectory_msg(result.trajectory)
            response.goal_position_error = float(dp)
            response.goal_orientation_error = float(dr)
            response.success = True
            response.message = (
                f"ok: {len(result.path)} waypoints, {len(result.trajectory.times)} points, "
                f"{result.trajectory.duration:.2f} s, planned in {result.stats.get('plan_ms', 0.0):.0f} ms"
            )
            return response

        def _plan_push_locked(self, request: PlanPush.Request, response: PlanPush.Response) -> PlanPush.Response:
            try:
                start = self._start(request.start_joints)
                p = request.start_pose.position
                o = request.start_pose.orientation
                quat = np.array([o.x, o.y, o.z, o.w])
                if not np.all(np.isfinite(quat)):
                    raise PlanningError("start pose orientation contains NaN or infinite values")
                preferred = quat_to_matrix(quat / np.linalg.norm(quat)) if np.linalg.norm(quat) > 1e-6 else None
                d = request.direction
                plan = self.push.plan(
                    start,
                    np.array([p.x, p.y, p.z]),
                    np.array([d.x, d.y, d.z]),
                    float(request.length),
                    float(request.duration),
                    preferred,
                )
                if not plan.success:
                    raise PlanningError(plan.message)
            except (PlanningError, ValueError) as exc:
                return self._refuse(response, "plan_push", exc)
            except Exception as exc:  # keep serving whatever happens in one query
                return self._refuse(response, "plan_push", exc, internal=True)
            response.trajectory = self._trajectory_msg(plan.trajectory)
            response.push_start_index = int(plan.push_start_index)
            for t, pose in zip(plan.push_times, plan.push_poses):
                ps = PoseStamped()
                ps.header.frame_id = "world"
                sec = int(np.floor(t))
                ps.header.stamp.sec = sec
                ps.header.stamp.nanosec = round((t - sec) * 1e9) % 1_000_000_000
                ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = (float(v) for v in pose[:3, 3])
                q = matrix_to_quat(pose[:3, :3])
                ps.pose.orientation.x, ps.pose.orientation.y, ps.pose.orientation.z, ps.pose.orientation.w = (
                    float(v) for v in q
                )
                response.finger_trajectory.append(ps)
            response.success = True
            response.message = plan.message
            return response

    rclpy.init(args=args)
    spin_node(PlannerNode, threads=4)


if __name__ == "__main__":
    main()
