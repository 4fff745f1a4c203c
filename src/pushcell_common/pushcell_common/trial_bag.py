"""The push-trial format: one rosbag2 directory (MCAP storage) per push.

Topics (sim_bridge issue, "Trial format"):
- /finger/pose, /object/pose: geometry_msgs/msg/PoseStamped, frame `world`, same stamps, 15 Hz;
  /object/pose may hold only the initial pose in a prediction request;
- /object/shape: push_interfaces/msg/ObjectShape, once at the start;
- anything else (copied through untouched by tools that rewrite a trial).

Bags are written and read with rosbags; the custom ObjectShape type is registered from the
installed .msg file so its type hash matches what ROS itself computes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pushcell_common.rigid_body import Array
from pushcell_common.shapes import ObjectShape, ShapeError

FINGER_TOPIC = "/finger/pose"
OBJECT_TOPIC = "/object/pose"
SHAPE_TOPIC = "/object/shape"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
SHAPE_TYPE = "push_interfaces/msg/ObjectShape"
WORLD_FRAME = "world"
CACHE_NAME = "trials_cache.npz"
CACHE_FORMAT = 1


class TrialFormatError(ValueError):
    """A trial bag that cannot be read as a push trial; the message names the bag and the problem."""


@dataclass
class ExtraTopic:
    """Messages of one more topic to write into a trial: (stamp_ns, message) pairs or raw CDR."""

    topic: str
    msgtype: str
    messages: list[tuple[int, Any]] = field(default_factory=list)
    raw: bool = False
    msgdef: str | None = None
    rihs01: str | None = None


@dataclass
class Trial:
    """One push: finger and object poses (x, y, z, qx, qy, qz, qw) in the world frame."""

    shape: ObjectShape
    finger_stamps_ns: Array
    finger_poses: Array
    object_stamps_ns: Array
    object_poses: Array
    name: str = ""

    def __post_init__(self) -> None:
        self.finger_stamps_ns = np.asarray(self.finger_stamps_ns, dtype=np.int64)
        self.object_stamps_ns = np.asarray(self.object_stamps_ns, dtype=np.int64)
        self.finger_poses = np.asarray(self.finger_poses, dtype=float).reshape(-1, 7)
        self.object_poses = np.asarray(self.object_poses, dtype=float).reshape(-1, 7)

    @property
    def times_s(self) -> Array:
        """Finger stamps in seconds from the first one."""
        return (self.finger_stamps_ns - self.finger_stamps_ns[0]) * 1e-9

    @property
    def has_object_trajectory(self) -> bool:
        """True when /object/pose covers every finger stamp (a full trial, not a request)."""
        return len(self.object_poses) == len(self.finger_poses) and np.array_equal(
            self.object_stamps_ns, self.finger_stamps_ns
        )


_TYPESTORE = None


def object_shape_msgdef() -> str:
    """Text of push_interfaces/msg/ObjectShape.msg from the install (or the source tree)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("push_interfaces")) / "msg/ObjectShape.msg")
    except Exception:
        pass
    candidates.append(Path(__file__).resolve().parents[2] / "push_interfaces/msg/ObjectShape.msg")
    for path in candidates:
        if path.is_file():
            return path.read_text()
    raise FileNotFoundError("push_interfaces/msg/ObjectShape.msg not found (is push_interfaces installed?)")


def typestore() -> Any:
    """The rosbags type store of ROS 2 Jazzy with push_interfaces/msg/ObjectShape registered."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS2_JAZZY)
        store.register(get_types_from_msg(object_shape_msgdef(), SHAPE_TYPE))
        _TYPESTORE = store
    return _TYPESTORE


def pose_stamped(store: Any, stamp_ns: int, pose: Sequence[float], frame_id: str = WORLD_FRAME) -> Any:
    """A rosbags PoseStamped from a 7-vector."""
    t = store.types
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
    )
    p = [float(v) for v in pose]
    return t[POSE_TYPE](
        header=header,
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=t["geometry_msgs/msg/Quaternion"](x=p[3], y=p[4], z=p[5], w=p[6]),
        ),
    )


def write_trial(
    path: str | os.PathLike, trial: Trial, extra_topics: Iterable[ExtraTopic] = (), compress: bool = False
) -> Path:
    """Write a trial bag directory (MCAP). Fails if path exists. compress: zstd-compressed MCAP
    chunks (rosbag2's storage compression; for bags with images), read as usual by rosbags and mcap."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    store = typestore()
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path}: trial bag already exists")
    path.parent.mkdir(parents=True, exist_ok=True)
    start = int(trial.finger_stamps_ns[0]) if len(trial.finger_stamps_ns) else 0
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        shape_conn = writer.add_connection(SHAPE_TOPIC, SHAPE_TYPE, typestore=store)
        finger_conn = writer.add_connection(FINGER_TOPIC, POSE_TYPE, typestore=store)
        object_conn = writer.add_connection(OBJECT_TOPIC, POSE_TYPE, typestore=store)
        extras = []
        for extra in extra_topics:
            if extra.raw:
                conn = writer.add_connection(extra.topic, extra.msgtype, msgdef=extra.msgdef, rihs01=extra.rihs01)
            else:
                conn = writer.add_connection(extra.topic, extra.msgtype, typestore=store)
            extras.append((conn, extra))
        shape_msg = store.types[SHAPE_TYPE](
            kind=trial.shape.kind, dimensions=np.asarray(trial.shape.dimensions, float), mass=trial.shape.mass
        )
        writer.write(shape_conn, start, store.serialize_cdr(shape_msg, SHAPE_TYPE))
        # Interleave by stamp, finger before object at equal stamps (as the example bags do).
        records = [(int(s), 0, finger_conn, p) for s, p in zip(trial.finger_stamps_ns, trial.finger_poses)]
        records += [(int(s), 1, object_conn, p) for s, p in zip(trial.object_stamps_ns, trial.object_poses)]
        for conn, extra in extras:
            for stamp, msg in extra.messages:
                data = msg if extra.raw else store.serialize_cdr(msg, extra.msgtype)
                records.append((int(stamp), 2, conn, bytes(data)))
        records.sort(key=lambda r: (r[0], r[1]))
        for stamp, kind, conn, payload in records:
            if kind < 2:
                payload = store.serialize_cdr(pose_stamped(store, stamp, payload), POSE_TYPE)
            writer.write(conn, stamp, payload)
    return path


def _pose_vector(msg: Any) -> list[float]:
    p, q = msg.pose.position, msg.pose.orientation
    return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def read_trial(path: str | os.PathLike, require_object_trajectory: bool = False) -> Trial:
    """Read a trial bag; raises TrialFormatError naming the bag and the missing or bad part."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise TrialFormatError(f"{path}: no such trial bag")
    try:
        reader = AnyReader([path], default_typestore=typestore())
        reader.open()
    except Exception as exc:
        raise TrialFormatError(f"{path}: not a readable rosbag2: {exc}") from exc
    try:
        topics = {c.topic: c for c in reader.connections}
        for topic, msgtype in ((FINGER_TOPIC, POSE_TYPE), (OBJECT_TOPIC, POSE_TYPE), (SHAPE_TOPIC, SHAPE_TYPE)):
            if topic not in topics:
                raise TrialFormatError(f"{path}: missing topic {topic}")
            if topics[topic].msgtype != msgtype:
                raise TrialFormatError(f"{path}: topic {topic} has type {topics[topic].msgtype}, expected {msgtype}")
        wanted = [topics[FINGER_TOPIC], topics[OBJECT_TOPIC], topics[SHAPE_TOPIC]]
        finger, obj, shapes = [], [], []
        for conn, _timestamp, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == SHAPE_TOPIC:
                shapes.append(msg)
            else:
                if msg.header.frame_id not in (WORLD_FRAME, ""):
                    raise TrialFormatError(f"{path}: {conn.topic} in frame {msg.header.frame_id!r}, expected 'world'")
                (finger if conn.topic == FINGER_TOPIC else obj).append((_stamp_ns(msg), _pose_vector(msg)))
    except TrialFormatError:
        raise
    except Exception as exc:
        raise TrialFormatError(f"{path}: corrupt trial bag: {exc}") from exc
    finally:
        reader.close()
    if not shapes:
        raise TrialFormatError(f"{path}: topic {SHAPE_TOPIC} has no message")
    if not finger:
        raise TrialFormatError(f"{path}: topic {FINGER_TOPIC} has no message")
    if not obj:
        raise TrialFormatError(f"{path}: topic {OBJECT_TOPIC} has no message")
    try:
        shape = ObjectShape(str(shapes[0].kind), tuple(float(d) for d in shapes[0].dimensions), float(shapes[0].mass))
    except ShapeError as exc:
        raise TrialFormatError(f"{path}: bad {SHAPE_TOPIC}: {exc}") from exc
    finger.sort(key=lambda r: r[0])
    obj.sort(key=lambda r: r[0])
    trial = Trial(
        shape=shape,
        finger_stamps_ns=[s for s, _ in finger],
        finger_poses=[p for _, p in finger],
        object_stamps_ns=[s for s, _ in obj],
        object_poses=[p for _, p in obj],
        name=path.name,
    )
    if not np.all(np.isfinite(trial.finger_poses)) or not np.all(np.isfinite(trial.object_poses)):
        raise TrialFormatError(f"{path}: non-finite pose values")
    if require_object_trajectory and not trial.has_object_trajectory:
        raise TrialFormatError(f"{path}: {OBJECT_TOPIC} does not cover every {FINGER_TOPIC} stamp")
    return trial


def find_trial_bags(directory: str | os.PathLike) -> list[Path]:
    """Trial bag directories (holding metadata.yaml) directly below directory, or directory itself."""
    directory = Path(directory)
    if (directory / "metadata.yaml").is_file():
        return [directory]
    if not directory.is_dir():
        raise TrialFormatError(f"{directory}: no such directory of trial bags")
    return sorted(p for p in directory.iterdir() if (p / "metadata.yaml").is_file())


def _bag_signature(paths: Sequence[Path]) -> str:
    entries = []
    for p in paths:
        for f in sorted(p.iterdir()):
            st = f.stat()
            entries.append([str(f.relative_to(p.parent)), st.st_size, st.st_mtime_ns])
    return json.dumps(entries)


def load_trials(directory: str | os.PathLike, use_cache: bool = True) -> list[Trial]:
    """All full trials below directory, via an npz cache beside them rebuilt when stale.

    The cache holds plain arrays and a JSON index (no pickle); an unwritable directory just
    skips caching.
    """
    directory = Path(directory)
    paths = find_trial_bags(directory)
    cache = directory / CACHE_NAME
    signature = _bag_signature(paths)
    if use_cache and cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as data:
                index = json.loads(str(data["index"]))
                if index.get("format") == CACHE_FORMAT and index.get("signature") == signature:
                    return [
                        Trial(
                            shape=ObjectShape.from_dict(entry["shape"]),
                            finger_stamps_ns=data[f"fs{i}"],
                            finger_poses=data[f"fp{i}"],
                            object_stamps_ns=data[f"os{i}"],
                            object_poses=data[f"op{i}"],
                            name=entry["name"],
                        )
                        for i, entry in enumerate(index["trials"])
                    ]
        except Exception:
            pass
    trials = [read_trial(p, require_object_trajectory=True) for p in paths]
    if use_cache:
        arrays: dict[str, Any] = {}
        for i, t in enumerate(trials):
            arrays.update(
                {
                    f"fs{i}": t.finger_stamps_ns,
                    f"fp{i}": t.finger_poses,
                    f"os{i}": t.object_stamps_ns,
                    f"op{i}": t.object_poses,
                }
            )
        index = {
            "format": CACHE_FORMAT,
            "signature": signature,
            "trials": [{"name": t.name, "shape": t.shape.to_dict()} for t in trials],
        }
        try:
            tmp = cache.with_suffix(".tmp.npz")
            np.savez(tmp, index=np.array(json.dumps(index)), **arrays)
            os.replace(tmp, cache)
        except OSError:
            pass
    return trials
