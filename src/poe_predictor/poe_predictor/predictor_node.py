"""predictor_node: ROS 2 adapter of the poe_predictor library.

- service /predictor/predict_push (push_interfaces/srv/PredictPush): predicts a push open loop
  (shape, initial object pose, stamped finger trajectory, method, temperature, num_modes) and
  returns the predicted object poses at the finger stamps with per-step log densities and,
  on request, alternative modes with weights;
- publishes each prediction as geometry_msgs/PoseArray /predictor/prediction and
  visualization_msgs/MarkerArray /predictor/markers (trajectory line, final object plates);
- parameters: model_path (the default model), model_paths (extra "method=path" entries),
  online_learning (learn from each executed push observed on /finger/pose, /object/pose and
  /object/shape), online_method (a method to learn from scratch when no model of it is loaded),
  online_still_steps, online_min_travel.
Malformed requests (NaN or non-unit quaternions, empty or non-monotonic finger trajectory, an
unknown method, a model learned for another shape kind, ...) are answered with success = false
and the reason; the node keeps serving.
"""

from __future__ import annotations

import bisect
import threading
from typing import Any

import numpy as np

from poe_predictor.methods import METHODS, UnknownMethodError, make_predictor
from poe_predictor.model_io import ModelFormatError, load_model
from poe_predictor.prediction import Prediction, PredictionInputError
from pushcell_common import rigid_body as rb
from pushcell_common.msg_conversions import pose_msg_to_vector, stamp_to_ns, vector_to_pose_msg
from pushcell_common.ros_env import ensure_localhost_discovery, spin_node
from pushcell_common.shapes import ObjectShape, ShapeError
from pushcell_common.trial_bag import Trial

PARAMETERS: dict[str, Any] = {
    "model_path": "",
    "model_paths": [""],
    "online_learning": False,
    "online_method": "",
    "online_still_steps": 15,
    "online_min_travel": 0.01,
    "frame_id": "world",
}


class ModelSet:
    """The loaded models by method (ROS-free part of the node)."""

    def __init__(self, default_path: str = "", extra: list[str] | None = None) -> None:
        self.models: dict[str, Any] = {}
        self.default_method = ""
        if default_path:
            model = load_model(default_path)
            self.models[model.method] = model
            self.default_method = model.method
        for entry in extra or []:
            if not entry:
                continue
            method, sep, path = entry.partition("=")
            if not sep:
                raise ValueError(f"model_paths: entry {entry!r} is not method=path")
            model = load_model(path, expected_method=method)
            self.models[method] = model
            self.default_method = self.default_method or method

    def predictor(self, method: str) -> Any:
        name = method or self.default_method
        if not name:
            raise PredictionInputError("method: no method given and no model loaded (set model_path)")
        if name not in METHODS:
            raise PredictionInputError(f"method: unknown method {name!r} (expected one of {', '.join(METHODS)})")
        if name not in self.models:
            loaded = ", ".join(sorted(self.models)) or "none"
            raise PredictionInputError(f"method: no model loaded for {name!r} (loaded: {loaded})")
        return self.models[name]


def predict_request(models: ModelSet, request: Any) -> tuple[Prediction, np.ndarray, str]:
    """(prediction, finger stamps, method) for a PredictPush request; raises PredictionInputError."""
    try:
        shape = ObjectShape.from_msg(request.shape)
    except ShapeError as exc:
        raise PredictionInputError(f"shape: {exc}") from exc
    predictor = models.predictor(str(request.method))
    stamps = np.array([stamp_to_ns(p.header.stamp) for p in request.finger_trajectory], dtype=np.int64)
    fingers = np.array([pose_msg_to_vector(p.pose) for p in request.finger_trajectory], dtype=float).reshape(-1, 7)
    pose0 = np.asarray(pose_msg_to_vector(request.initial_object_pose), float)
    saved = getattr(predictor, "temperature", None)
    if request.temperature > 0.0 and saved is not None:
        predictor.temperature = float(request.temperature)  # this request only
    try:
        prediction = predictor.predict(shape, pose0, stamps, fingers, num_modes=int(request.num_modes))
    finally:
        if saved is not None:
            predictor.temperature = saved
    return prediction, stamps, predictor.method


class ObservationPairer:
    """Pairs each observed object pose with the finger pose at its stamp: the latest finger pose at
    or before it, at most max_gap_ns older. Trial bags share stamps exactly; in the live cell the
    finger comes from the arm's joint states at their own rate and the object from camera frames.
    An object pose waits until a finger pose at or after its stamp has arrived, so that delivery
    order across the two topics does not pair it too early."""

    def __init__(self, max_gap_ns: int = 100_000_000, keep: int = 2000) -> None:
        self.max_gap_ns = max_gap_ns
        self.keep = keep
        self.finger_stamps: list[int] = []
        self.finger_poses: list[np.ndarray] = []
        self.objects: list[tuple[int, np.ndarray]] = []

    def add_finger(self, stamp_ns: int, pose: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
        i = bisect.bisect_right(self.finger_stamps, stamp_ns)
        self.finger_stamps.insert(i, stamp_ns)
        self.finger_poses.insert(i, pose)
        del self.finger_stamps[: -self.keep], self.finger_poses[: -self.keep]
        return self._ready()

    def add_object(self, stamp_ns: int, pose: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
        self.objects.append((stamp_ns, pose))
        self.objects.sort(key=lambda item: item[0])
        del self.objects[: -self.keep]
        return self._ready()

    def _ready(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        if not self.finger_stamps:
            return []
        pairs = []
        while self.objects and self.objects[0][0] <= self.finger_stamps[-1]:
            stamp, obj = self.objects.pop(0)
            i = bisect.bisect_right(self.finger_stamps, stamp) - 1
            if i >= 0 and stamp - self.finger_stamps[i] <= self.max_gap_ns:
                pairs.append((stamp, self.finger_poses[i], obj))
        return pairs


class OnlinePushSegmenter:
    """Cuts the observed stream of (finger, object) poses into pushes for online learning: a push
    starts when the finger has moved min_travel from where it rested and ends when it has been
    still for still_steps samples."""

    def __init__(self, still_steps: int = 15, min_travel: float = 0.01) -> None:
        self.still_steps = still_steps
        self.min_travel = min_travel
        self.stamps: list[int] = []
        self.fingers: list[np.ndarray] = []
        self.objects: list[np.ndarray] = []

    def add(self, stamp_ns: int, finger: np.ndarray, obj: np.ndarray) -> tuple[np.ndarray, ...] | None:
        if self.stamps and stamp_ns <= self.stamps[-1]:
            return None
        self.stamps.append(stamp_ns)
        self.fingers.append(finger)
        self.objects.append(obj)
        f = np.array(self.fingers)[:, :3]
        moved = np.linalg.norm(f - f[0], axis=1).max() >= self.min_travel
        if not moved:
            # Keep a short approach history only.
            if len(self.stamps) > self.still_steps:
                del self.stamps[0], self.fingers[0], self.objects[0]
            return None
        tail = f[-self.still_steps :]
        if len(tail) == self.still_steps and np.linalg.norm(tail - tail[-1], axis=1).max() < 5e-4:
            push = (np.array(self.stamps), np.array(self.fingers), np.array(self.objects))
            self.stamps, self.fingers, self.objects = self.stamps[-1:], self.fingers[-1:], self.objects[-1:]
            return push
        return None


def main(args: list[str] | None = None) -> None:
    ensure_localhost_discovery()
    import rclpy
    from geometry_msgs.msg import Point, PoseArray, PoseStamped, Vector3
    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    from push_interfaces.msg import ObjectShape as ObjectShapeMsg
    from push_interfaces.srv import PredictPush

    class PredictorNode(Node):
        def __init__(self) -> None:
            super().__init__("predictor_node")
            for name, default in PARAMETERS.items():
                self.declare_parameter(name, default)
            p = {name: self.get_parameter(name).value for name in PARAMETERS}
            self.frame_id = str(p["frame_id"])
            self.lock = threading.Lock()
            try:
                self.models = ModelSet(str(p["model_path"]), [str(e) for e in p["model_paths"]])
            except (ModelFormatError, ValueError, UnknownMethodError) as exc:
                self.get_logger().error(f"no model loaded: {exc}")
                self.models = ModelSet()
            self.pose_pub = self.create_publisher(PoseArray, "/predictor/prediction", 10)
            self.marker_pub = self.create_publisher(MarkerArray, "/predictor/markers", 10)
            self.create_service(
                PredictPush, "/predictor/predict_push", self.on_predict, callback_group=MutuallyExclusiveCallbackGroup()
            )
            self.online_pushes = 0
            if p["online_learning"] and p["online_method"] and p["online_method"] not in self.models.models:
                try:  # learn this method from scratch on the observed pushes
                    self.models.models[p["online_method"]] = make_predictor(str(p["online_method"]))
                    self.models.default_method = self.models.default_method or str(p["online_method"])
                except UnknownMethodError as exc:
                    self.get_logger().error(f"online_method: {exc}")
            if p["online_learning"]:
                self.segmenter = OnlinePushSegmenter(int(p["online_still_steps"]), float(p["online_min_travel"]))
                self.shape: ObjectShape | None = None
                self.pairer = ObservationPairer()
                latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
                group = MutuallyExclusiveCallbackGroup()
                self.create_subscription(ObjectShapeMsg, "/object/shape", self.on_shape, latched, callback_group=group)
                self.create_subscription(PoseStamped, "/finger/pose", self.on_finger, 50, callback_group=group)
                self.create_subscription(PoseStamped, "/object/pose", self.on_object, 50, callback_group=group)
            # Said last: the line tells a caller (and the tests) that the node is up.
            self.get_logger().info(f"models loaded: {sorted(self.models.models) or 'none'}")

        # Service.

        def on_predict(self, request: Any, response: Any) -> Any:
            try:
                with self.lock:
                    prediction, stamps, method = predict_request(self.models, request)
            except (PredictionInputError, ValueError) as exc:
                response.success = False
                response.message = str(exc)
                return response
            except Exception as exc:  # keep serving whatever went wrong
                response.success = False
                response.message = f"prediction failed: {type(exc).__name__}: {exc}"
                self.get_logger().error(response.message)
                return response
            response.object_poses = [self.stamped(s, v) for s, v in zip(stamps, prediction.object_poses)]
            response.log_densities = [float(v) for v in prediction.log_densities]
            response.mode_poses = [self.stamped(s, v) for _, poses in prediction.modes for s, v in zip(stamps, poses)]
            response.mode_weights = [float(w) for w, _ in prediction.modes]
            response.success = True
            response.message = (
                f"predicted {len(stamps)} poses with {method} ({len(prediction.modes)} modes; "
                f"online pushes learned: {self.online_pushes})"
            )
            self.publish(request, prediction, stamps)
            return response

        def stamped(self, stamp_ns: int, pose: np.ndarray) -> Any:
            msg = PoseStamped()
            msg.header.frame_id = self.frame_id
            sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
            msg.pose = vector_to_pose_msg(pose)
            return msg

        def publish(self, request: Any, prediction: Prediction, stamps: np.ndarray) -> None:
            array = PoseArray()
            array.header.frame_id = self.frame_id
            array.header.stamp = self.stamped(stamps[0], prediction.object_poses[0]).header.stamp
            array.poses = [vector_to_pose_msg(v) for v in prediction.object_poses]
            self.pose_pub.publish(array)
            markers = MarkerArray()
            line = Marker()
            line.header = array.header
            line.ns, line.id, line.type, line.action = "predicted_trajectory", 0, Marker.LINE_STRIP, Marker.ADD
            line.pose.orientation.w = 1.0
            line.scale.x = 0.003
            line.color = ColorRGBA(r=1.0, g=0.5, b=0.0, a=1.0)
            line.points = [Point(x=float(v[0]), y=float(v[1]), z=float(v[2])) for v in prediction.object_poses]
            markers.markers.append(line)
            shape = ObjectShape.from_msg(request.shape)
            final = rb.pose_vector_to_matrix(prediction.object_poses[-1])
            for i, plate in enumerate(shape.plates):
                m = Marker()
                m.header = array.header
                m.ns, m.id, m.type, m.action = "predicted_final_pose", i, Marker.CUBE, Marker.ADD
                m.pose = vector_to_pose_msg(
                    rb.matrix_to_pose_vector(final @ rb.make_transform(plate.rotation, plate.center))
                )
                size = 2.0 * plate.half_extents
                m.scale = Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2]))
                m.color = ColorRGBA(r=1.0, g=0.5, b=0.0, a=0.5)
                markers.markers.append(m)
            self.marker_pub.publish(markers)

        # Online learning.

        def on_shape(self, msg: Any) -> None:
            try:
                self.shape = ObjectShape.from_msg(msg)
            except ShapeError as exc:
                self.get_logger().warning(f"/object/shape ignored: {exc}")

        def on_finger(self, msg: Any) -> None:
            pose = np.asarray(pose_msg_to_vector(msg.pose), float)
            self.observe(self.pairer.add_finger(stamp_to_ns(msg.header.stamp), pose))

        def on_object(self, msg: Any) -> None:
            pose = np.asarray(pose_msg_to_vector(msg.pose), float)
            self.observe(self.pairer.add_object(stamp_to_ns(msg.header.stamp), pose))

        def observe(self, pairs: list[tuple[int, np.ndarray, np.ndarray]]) -> None:
            for stamp, finger, obj in pairs:
                push = self.segmenter.add(stamp, finger, obj)
                if push is not None:
                    self.learn(*push)

        def learn(self, stamps: np.ndarray, fingers: np.ndarray, objects: np.ndarray) -> None:
            if self.shape is None:
                self.get_logger().warning("observed push ignored: no /object/shape yet")
                return
            trial = Trial(self.shape, stamps, fingers, stamps, objects, name=f"online_{self.online_pushes}")
            with self.lock:
                learned = 0
                for method, model in self.models.models.items():
                    if hasattr(model, "partial_fit"):
                        try:
                            model.partial_fit([trial])
                            learned += 1
                        except ValueError as exc:
                            self.get_logger().warning(f"online learning ({method}): {exc}")
                if learned:
                    self.online_pushes += 1
            self.get_logger().info(f"learned online from an observed push of {len(stamps)} steps")

    rclpy.init(args=args)
    spin_node(PredictorNode, threads=2)


if __name__ == "__main__":
    main()
