"""Tracking the object through the camera images of recorded trial bags (ROS-free): `pushcell track`.

Input: trial bags (pushcell_common.trial_bag) that also hold the cell camera's frames, as
`pushcell sim pushes --camera-size WxH` writes them and sim_node publishes them:
/camera/image_raw (sensor_msgs/Image, rgb8 or bgr8), /camera/camera_info (sensor_msgs/CameraInfo,
the first one is used) and /camera/pose (geometry_msgs/PoseStamped, world <- OpenCV camera frame).
A bag without any of them is refused naming the bag and the topic.

Per bag, the EdgeTracker runs over the images in stamp order:
- initialisation (`init`): "image" (default) finds the object in the first frame without being
  told its pose (initialization.RestingPoseSearch over the stable resting poses), re-trying on
  later frames until found, and of look-alike poses takes the one with the body z axis up
  (`_upright_frame`: which flange is which, as the thesis's operator told its tracker); "truth"
  refines the bag's first ground-truth pose on the first frame, the counterpart of the thesis's
  hand initialisation (Sec. 5.4.4). The tracker's API does not need a prior, so "image" uses no
  ground truth at all;
- frames where the track is lost hold the last tracked pose (a real recording has nothing
  better); frames before the first found pose take that first pose (the object rests during the
  first second of every push);
- the tracked pose at every finger stamp is the one of the latest image at or before it;
- settings (`offline_settings`): the tracker's defaults plus three guards that are off in the live
  node: after a turn faster than 10 degrees a frame, once the object is at rest, a re-detection is
  tried and taken when ranked higher (settle_recheck_deg; reality trial 741 of the mixed pool settled after
  a topple on a look-alike pose with full edge confidence, 6 mm and 85 degrees off for 60
  frames); a pose sunk more than 1 cm into the table scores 0 (max_below_table; at 320x240 a toppled
  polyflap's edges were fitted 17 cm under the table in one of 10 trials, 143 mm mean error, and
  the track never recovered), and after 5 frames in a row below the good confidence a
  re-detection is tried (recheck_frames). Offline, the cost of a re-detection is no dropped frame.

Output: a trial bag with /object/pose = the tracked poses at the finger stamps, the bag's ground
truth moved to /object/true_pose, the tracker's confidence per image on /object/confidence
(std_msgs/Float64), the images and camera infos dropped, every other topic copied through
(/sim/object_pose, /camera/pose, ...). The directory's pushes.json (if any) is copied with a
"tracking" section: the tracker settings, the initialisation mode and the measured error of the
tracked poses against the ground truth (mean/max position mm, rotation deg; minimised over the
body symmetries as in `pushcell bench tracker`, and without them), per trial and overall; and
per trial what a real cell can see of a doubtful track without ground truth: the lowest
confidence and the number of re-detections (trials_redetected overall).
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from multiprocessing import get_all_start_methods, get_context
from pathlib import Path
from typing import Any

import numpy as np

from object_tracker import TRACKER_VERSION
from object_tracker.edges import prepare_image
from object_tracker.images import ImageError, image_to_rgb
from object_tracker.initialization import is_upright
from object_tracker.model import Camera, body_symmetries, pose_errors
from object_tracker.tracker import EdgeTracker, TrackerSettings, TrackResult
from pushcell_common.machine import machine_description
from pushcell_common.rigid_body import Array, matrix_to_pose_vector, pose_vector_to_matrix
from pushcell_common.trial_bag import (
    FINGER_TOPIC,
    OBJECT_TOPIC,
    SHAPE_TOPIC,
    ExtraTopic,
    Trial,
    TrialFormatError,
    find_trial_bags,
    pose_stamped,
    read_trial,
    typestore,
    write_trial,
)

IMAGE_TOPIC = "/camera/image_raw"
CAMERA_INFO_TOPIC = "/camera/camera_info"
CAMERA_POSE_TOPIC = "/camera/pose"
TRUE_POSE_TOPIC = "/object/true_pose"
CONFIDENCE_TOPIC = "/object/confidence"
DROPPED_TOPICS = (IMAGE_TOPIC, CAMERA_INFO_TOPIC)
INIT_MODES = ("image", "truth")


def offline_settings(
    recheck_frames: int = 5, max_below_table: float | None = 0.01, settle_recheck_deg: float | None = 10.0
) -> TrackerSettings:
    """The tracker settings of `pushcell track` (module docstring)."""
    return TrackerSettings(
        recheck_frames=recheck_frames, max_below_table=max_below_table, settle_recheck_deg=settle_recheck_deg
    )


METADATA_NAME = "pushes.json"


class TrackingInputError(ValueError):
    """A bag (or directory) that cannot be tracked; the message names it and the problem."""


class TrackingFailedError(RuntimeError):
    """The tracker never found the object in a bag's images; the message names the bag."""


@dataclass
class TrialImages:
    """A trial bag's trial, its camera and its raw images (decoded frame by frame)."""

    path: Path
    trial: Trial
    camera: Camera
    world_from_camera: Array
    image_stamps_ns: Array
    image_messages: list[Any]
    other_topics: list[ExtraTopic] = field(default_factory=list)

    def rgb(self, k: int) -> np.ndarray:
        try:
            rgb = image_to_rgb(self.image_messages[k])
        except ImageError as exc:
            raise TrackingInputError(f"{self.path}: {IMAGE_TOPIC} frame {k}: {exc}") from exc
        if rgb.shape[:2] != (self.camera.height, self.camera.width):
            raise TrackingInputError(
                f"{self.path}: {IMAGE_TOPIC} frame {k} is {rgb.shape[1]}x{rgb.shape[0]}, "
                f"{CAMERA_INFO_TOPIC} says {self.camera.width}x{self.camera.height}"
            )
        return rgb


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def read_trial_images(path: str | os.PathLike) -> TrialImages:
    """The trial, camera and images of a bag; TrackingInputError names the bag and what is missing."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    try:
        trial = read_trial(path, require_object_trajectory=True)
    except TrialFormatError as exc:
        raise TrackingInputError(str(exc)) from exc
    with AnyReader([path], default_typestore=typestore()) as reader:
        topics = {c.topic for c in reader.connections}
        for topic in (IMAGE_TOPIC, CAMERA_INFO_TOPIC, CAMERA_POSE_TOPIC):
            if topic not in topics:
                hint = " (render them with `pushcell sim pushes --camera-size WxH`)" if topic == IMAGE_TOPIC else ""
                raise TrackingInputError(f"{path}: no topic {topic}{hint}")
        camera_conns = [c for c in reader.connections if c.topic in (IMAGE_TOPIC, CAMERA_INFO_TOPIC, CAMERA_POSE_TOPIC)]
        images: list[tuple[int, Any]] = []
        info = pose = None
        for conn, _t, raw in reader.messages(connections=camera_conns):
            if conn.topic == IMAGE_TOPIC:
                msg = reader.deserialize(raw, conn.msgtype)
                images.append((_stamp(msg), msg))
            elif conn.topic == CAMERA_INFO_TOPIC and info is None:
                info = reader.deserialize(raw, conn.msgtype)
            elif conn.topic == CAMERA_POSE_TOPIC and pose is None:
                pose = reader.deserialize(raw, conn.msgtype)
        others: dict[int, ExtraTopic] = {}
        skip = (FINGER_TOPIC, OBJECT_TOPIC, SHAPE_TOPIC, *DROPPED_TOPICS)
        for conn in reader.connections:
            if conn.topic not in skip:
                others[conn.id] = ExtraTopic(
                    conn.topic, conn.msgtype, [], raw=True, msgdef=conn.msgdef.data, rihs01=conn.digest
                )
        wanted = [c for c in reader.connections if c.id in others]
        if wanted:
            for conn, timestamp, raw in reader.messages(connections=wanted):
                others[conn.id].messages.append((int(timestamp), bytes(raw)))
    for topic, msg in ((IMAGE_TOPIC, images), (CAMERA_INFO_TOPIC, info), (CAMERA_POSE_TOPIC, pose)):
        if not msg:
            raise TrackingInputError(f"{path}: topic {topic} has no message")
    try:
        camera = Camera.from_camera_info(info)
    except ValueError as exc:
        raise TrackingInputError(f"{path}: {CAMERA_INFO_TOPIC}: {exc}") from exc
    p, q = pose.pose.position, pose.pose.orientation
    vec = np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w], float)
    if not np.all(np.isfinite(vec)) or abs(np.linalg.norm(vec[3:]) - 1.0) > 1e-3:
        raise TrackingInputError(f"{path}: {CAMERA_POSE_TOPIC}: not a finite pose with a unit quaternion")
    images.sort(key=lambda item: item[0])
    return TrialImages(
        path,
        trial,
        camera,
        pose_vector_to_matrix(vec),
        np.array([s for s, _ in images], dtype=np.int64),
        [m for _, m in images],
        list(others.values()),
    )


@dataclass
class TrackedImages:
    """Tracker output per image: poses (N, 7, held while lost), confidence, lost flags, and the
    frames where the track was re-detected (after a loss, a re-check or a re-check at rest)."""

    poses: Array
    confidences: Array
    lost: Array
    init_confidence: float
    first_found: int
    cpu_s: float
    redetected: Array


def track_images(data: TrialImages, init: str = "image", settings: TrackerSettings | None = None) -> TrackedImages:
    """Run the EdgeTracker over every image of a bag (see the module docstring)."""
    if init not in INIT_MODES:
        raise ValueError(f"init: {init!r} is not one of {', '.join(INIT_MODES)}")
    tracker = EdgeTracker(data.trial.shape, data.camera, data.world_from_camera, settings or offline_settings())
    n = len(data.image_messages)
    poses: list[Array | None] = [None] * n
    conf = np.zeros(n)
    lost = np.ones(n, dtype=bool)
    redetected = np.zeros(n, dtype=bool)
    start = time.process_time()
    init_conf = 0.0
    for k in range(n):
        rgb = data.rgb(k)
        if k == 0:
            prior = None
            if init == "truth":
                prior = pose_vector_to_matrix(
                    data.trial.object_poses[_at_or_before(data.trial.object_stamps_ns, data.image_stamps_ns[0])]
                )
            result = tracker.initialize(rgb, prior)
            init_conf = float(result.confidence)
        else:
            result = tracker.update(rgb)
        if init == "image" and not any(p is not None for p in poses[:k]) and result.pose is not None:
            result = _upright_frame(tracker, rgb, result)
        conf[k] = result.confidence
        redetected[k] = k > 0 and result.redetected
        if result.pose is not None and not result.lost:
            poses[k] = result.pose
            lost[k] = False
    cpu = time.process_time() - start
    found = [k for k in range(n) if poses[k] is not None]
    if not found:
        raise TrackingFailedError(f"{data.path}: the tracker never found the object in {n} images")
    held = poses[found[0]]
    out = np.zeros((n, 7))
    for k in range(n):
        if poses[k] is not None:
            held = poses[k]
        out[k] = matrix_to_pose_vector(held)
    return TrackedImages(out, conf, lost, init_conf, found[0], cpu, redetected)


def _upright_frame(tracker: EdgeTracker, rgb: np.ndarray, found: TrackResult, margin: float = 0.1) -> TrackResult:
    """The first pose found from the image, turned body z up where an upright pose fits about as
    well (confidence within margin): first of its look-alike poses (body symmetries), then of the
    shape's resting poses (a search of the upright resting pose alone).

    Deviation, standing in for the thesis's hand initialisation: a person tells the tracker which
    flange is which, and how the object was placed. At 320x240 the standard polyflap's two flanges
    look alike up to the 4 mm plate thickness (the image alone picked the swapped frame in one of
    10 trials), and from the cell camera a polyflap lying on one flange can fit the edges of one
    standing on both flanges' edges better (reality trial 189 of the mixed pool, seed 1: 0.987
    against 0.966; held for 110 frames, 64-76 mm off). Every push starts with the object in the
    scenario's resting pose, body z up (sim_bridge.pushes.resting_pose).
    """
    upright = max((found.pose @ s for s in tracker.symmetries), key=lambda p: p[2, 2])
    best, moved = found, False  # moved: the tracker's state was re-initialised
    if not np.allclose(upright, found.pose):
        alternative, moved = tracker.initialize(rgb, upright), True
        if alternative.pose is not None and alternative.confidence >= found.confidence - margin:
            best = alternative
    if not is_upright(best.pose):
        searched = tracker.initializer().search(prepare_image(rgb), rgb, upright_only=True)
        if searched is not None and searched[1] >= found.confidence - margin:
            alternative, moved = tracker.initialize(rgb, searched[0]), True
            if alternative.pose is not None and alternative.confidence >= found.confidence - margin:
                best = alternative
    if moved:  # the last initialisation may have been of an alternative not taken
        tracker.set_pose(best.pose)
        tracker.confidence = best.confidence
    return best


def _at_or_before(stamps: Array, stamp: int) -> int:
    """Index of the latest of the sorted stamps at or before stamp (0 when all are later)."""
    return max(int(np.searchsorted(stamps, stamp, side="right")) - 1, 0)


def poses_at(stamps_ns: Array, source_stamps_ns: Array, source_poses: Array) -> Array:
    """The source pose of the latest source stamp at or before each stamp (the first before them)."""
    idx = np.clip(np.searchsorted(source_stamps_ns, stamps_ns, side="right") - 1, 0, len(source_stamps_ns) - 1)
    return np.asarray(source_poses)[idx]


def tracking_errors(tracked: Array, truth: Array, symmetries: list[Array]) -> dict[str, float]:
    """Mean and max position (mm) and rotation (deg) errors of tracked vs true pose vectors,
    minimised over the body symmetries, and the rotation error without them."""
    tracked, truth = pose_vector_to_matrix(np.asarray(tracked, float)), pose_vector_to_matrix(np.asarray(truth, float))
    pos, rot = pose_errors(tracked, truth, symmetries)
    rot_plain = pose_errors(tracked, truth, [np.eye(4)])[1]
    return {
        "pos_err_mm_mean": float(np.mean(pos)),
        "pos_err_mm_max": float(np.max(pos)),
        "rot_err_deg_mean": float(np.mean(rot)),
        "rot_err_deg_max": float(np.max(rot)),
        "rot_err_deg_mean_without_symmetry": float(np.mean(rot_plain)),
    }


def track_trial_bag(
    in_path: str | os.PathLike,
    out_path: str | os.PathLike,
    init: str = "image",
    settings: TrackerSettings | None = None,
) -> dict[str, Any]:
    """Track one bag into a new trial bag (module docstring); returns its tracking summary."""
    import cv2

    cv2.setNumThreads(1)  # one core per bag (--jobs decides the parallelism)
    wall = time.perf_counter()
    data = read_trial_images(in_path)
    tracked = track_images(data, init, settings or offline_settings())
    trial = data.trial
    object_poses = poses_at(trial.finger_stamps_ns, data.image_stamps_ns, tracked.poses)
    truth = poses_at(trial.finger_stamps_ns, trial.object_stamps_ns, trial.object_poses)
    store = typestore()
    extras = [
        ExtraTopic(
            TRUE_POSE_TOPIC,
            "geometry_msgs/msg/PoseStamped",
            [(int(s), pose_stamped(store, int(s), p)) for s, p in zip(trial.object_stamps_ns, trial.object_poses)],
        ),
        ExtraTopic(
            CONFIDENCE_TOPIC,
            "std_msgs/msg/Float64",
            [
                (int(s), store.types["std_msgs/msg/Float64"](data=float(c)))
                for s, c in zip(data.image_stamps_ns, tracked.confidences)
            ],
        ),
        *[t for t in data.other_topics if t.topic not in (TRUE_POSE_TOPIC, CONFIDENCE_TOPIC)],
    ]
    out = Trial(
        shape=trial.shape,
        finger_stamps_ns=trial.finger_stamps_ns,
        finger_poses=trial.finger_poses,
        object_stamps_ns=trial.finger_stamps_ns,
        object_poses=object_poses,
        name=Path(out_path).name,
    )
    write_trial(out_path, out, extra_topics=extras)
    return {
        "name": Path(out_path).name,
        "frames": len(data.image_messages),
        "frames_lost": int(tracked.lost.sum()),
        "first_found_frame": tracked.first_found,
        "init_confidence": tracked.init_confidence,
        "confidence_mean": float(tracked.confidences.mean()),
        # What a real cell can see of a doubtful track without ground truth:
        "confidence_min": float(tracked.confidences[tracked.first_found :].min()),
        "redetections": int(tracked.redetected.sum()),
        **tracking_errors(object_poses, truth, body_symmetries(trial.shape)),
        "track_cpu_s": tracked.cpu_s,
        "wall_s": time.perf_counter() - wall,
    }


def _track_many(pairs: list[tuple[str, str]], init: str, settings: dict) -> list[dict]:
    s = TrackerSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in settings.items()})
    return [track_trial_bag(a, b, init, s) for a, b in pairs]


def track_directory(
    in_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    jobs: int = 1,
    init: str = "image",
    settings: TrackerSettings | None = None,
) -> dict[str, Any]:
    """Track every trial bag under in_dir into out_dir (same bag names) and write out_dir/pushes.json
    (in_dir's, if any, with the "tracking" section); returns that metadata. Every bag is checked
    for images before any is tracked. jobs > 1 forks worker processes (one bag at a time each)."""
    if init not in INIT_MODES:
        raise ValueError(f"init: {init!r} is not one of {', '.join(INIT_MODES)}")
    if jobs < 1:
        raise ValueError(f"jobs: must be >= 1, got {jobs}")
    in_dir, out_dir = Path(in_dir), Path(out_dir)
    try:
        bags = find_trial_bags(in_dir)
    except TrialFormatError as exc:
        raise TrackingInputError(str(exc)) from exc
    if not bags:
        raise TrackingInputError(f"{in_dir}: no trial bags")
    for bag in bags:
        _check_has_images(bag)
    out_dir.mkdir(parents=True, exist_ok=True)
    existing = [b.name for b in bags if (out_dir / b.name).exists()]
    if existing:
        raise FileExistsError(f"{out_dir}: trial bags already exist ({existing[0]} ...)")
    settings = settings or offline_settings()
    pairs = [(os.fspath(b), os.fspath(out_dir / b.name)) for b in bags]
    start = time.perf_counter()
    if jobs == 1 or len(pairs) == 1:
        rows = _track_many(pairs, init, asdict(settings))
    else:
        chunks = [pairs[j::jobs] for j in range(jobs)]
        method = "fork" if "fork" in get_all_start_methods() else "spawn"
        with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context(method)) as pool:
            parts = list(pool.map(_track_many, chunks, [init] * jobs, [asdict(settings)] * jobs))
        by_name = {r["name"]: r for part in parts for r in part}
        rows = [by_name[b.name] for b in bags]
    wall = time.perf_counter() - start
    meta_in = in_dir / METADATA_NAME if in_dir.is_dir() and not (in_dir / "metadata.yaml").is_file() else None
    meta: dict[str, Any] = json.loads(meta_in.read_text()) if meta_in and meta_in.is_file() else {"trials": []}
    entries = {e.get("name"): e for e in meta.get("trials", [])}
    for row in rows:
        entry = entries.get(row["name"])
        if entry is None:
            entry = {"name": row["name"]}
            meta.setdefault("trials", []).append(entry)
        entry["tracking"] = row
    first = read_trial_images_header(bags[0])
    meta["tracking"] = {
        "tracker_version": TRACKER_VERSION,
        "source": os.fspath(in_dir),
        "init": init,
        "settings": asdict(settings),
        "camera": first,
        "object_pose_topic": OBJECT_TOPIC + " = tracked pose at every finger stamp",
        "ground_truth_topic": TRUE_POSE_TOPIC,
        "error_convention": "min over the body symmetries (object_tracker.model.body_symmetries), "
        "as in pushcell bench tracker",
        "trials": len(rows),
        "pos_err_mm_mean": float(np.mean([r["pos_err_mm_mean"] for r in rows])),
        "pos_err_mm_max": float(np.max([r["pos_err_mm_max"] for r in rows])),
        "rot_err_deg_mean": float(np.mean([r["rot_err_deg_mean"] for r in rows])),
        "rot_err_deg_max": float(np.max([r["rot_err_deg_max"] for r in rows])),
        "rot_err_deg_mean_without_symmetry": float(np.mean([r["rot_err_deg_mean_without_symmetry"] for r in rows])),
        "frames_lost_pct": 100.0 * sum(r["frames_lost"] for r in rows) / max(1, sum(r["frames"] for r in rows)),
        "trials_redetected": sum(1 for r in rows if r["redetections"]),
        "track_cpu_s_per_trial": float(np.mean([r["track_cpu_s"] for r in rows])),
        "wall_s": wall,
        "jobs": jobs,
        "machine": machine_description(),  # numpy's SIMD paths change some tracked poses' last bits
    }
    (out_dir / METADATA_NAME).write_text(json.dumps(meta, indent=1))
    return meta


def _check_has_images(bag: Path) -> None:
    """Refuse a bag without camera topics before tracking anything (cheap: the connections only)."""
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([bag], default_typestore=typestore()) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
    except Exception as exc:  # noqa: BLE001 - any unreadable bag is refused the same way
        raise TrackingInputError(f"{bag}: not a readable rosbag2: {exc}") from exc
    for topic in (IMAGE_TOPIC, CAMERA_INFO_TOPIC, CAMERA_POSE_TOPIC):
        if counts.get(topic, 0) == 0:
            hint = " (render them with `pushcell sim pushes --camera-size WxH`)" if topic == IMAGE_TOPIC else ""
            raise TrackingInputError(f"{bag}: no messages on {topic}{hint}")


def read_trial_images_header(bag: Path) -> dict[str, Any]:
    """Width, height and K of a bag's first CameraInfo, and the camera pose (for the metadata)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic in (CAMERA_INFO_TOPIC, CAMERA_POSE_TOPIC)]
        out: dict[str, Any] = {}
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == CAMERA_INFO_TOPIC and "width" not in out:
                out.update(width=int(msg.width), height=int(msg.height), k=[float(v) for v in msg.k])
            elif conn.topic == CAMERA_POSE_TOPIC and "world_from_camera" not in out:
                p, q = msg.pose.position, msg.pose.orientation
                out["world_from_camera"] = [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
            if len(out) == 4:
                break
    return out
