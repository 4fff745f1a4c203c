"""`pushcell record` and `pushcell replay`: rosbag2 (MCAP) recording and replay of live topics.

They stand in for `ros2 bag record/play`, which are not installable from PyPI. Messages stay
serialized end to end (rclpy raw subscriptions and raw publishing), so any message type with
Python bindings in the install can be recorded and replayed.

Record writes with rosbags in a writer thread (callbacks only queue bytes), subscribing with
reliable QoS and a deep history so that under camera-rate load every published message is
written. Replay reads the MCAP files record by record (mcap's stream reader), so a truncated
bag replays up to its last readable message and says where it stopped.
"""

from __future__ import annotations

import argparse
import importlib
import queue
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from pushcell_common.ros_env import ensure_localhost_discovery

# Topics whose messages are published once and kept for late joiners.
_LATCHED_TOPICS = ("/object/shape", "/sim/object_shape", "/sim/firmware_device", "/camera/pose", "/robot_description")


class BagError(RuntimeError):
    """A bag that cannot be recorded to or replayed; the message names the problem."""


def message_class(msgtype: str) -> Any:
    """'pkg/msg/Name' -> the rclpy message class."""
    match = re.fullmatch(r"([A-Za-z0-9_]+)/msg/([A-Za-z0-9_]+)", msgtype)
    if not match:
        raise BagError(f"unsupported message type {msgtype!r}")
    try:
        return getattr(importlib.import_module(f"{match[1]}.msg"), match[2])
    except (ImportError, AttributeError) as exc:
        raise BagError(f"message type {msgtype!r} is not installed: {exc}") from exc


def _register_type(store: Any, msgtype: str) -> None:
    """Register a message type (and its nested types) in a rosbags typestore from its .msg file."""
    if msgtype in store.types:
        return
    from ament_index_python.packages import get_package_share_directory
    from rosbags.typesys import get_types_from_msg

    pkg, _, name = msgtype.split("/")
    path = Path(get_package_share_directory(pkg)) / "msg" / f"{name}.msg"
    text = path.read_text()
    store.register(get_types_from_msg(text, msgtype))
    for line in text.splitlines():
        field_type = line.split("#")[0].strip().split(" ")[0].split("[")[0]
        if "/" in field_type:
            dep_pkg, dep_name = field_type.split("/")[0], field_type.split("/")[-1]
            _register_type(store, f"{dep_pkg}/msg/{dep_name}")


def qos_for(topic: str, depth: int = 1000) -> Any:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    durability = DurabilityPolicy.TRANSIENT_LOCAL if topic in _LATCHED_TOPICS else DurabilityPolicy.VOLATILE
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=durability)


class Recorder:
    """Subscribes to topics (all, or the ones named) and writes every message to an MCAP bag."""

    def __init__(self, node: Any, out: Path, topics: list[str], compress: bool = False) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        from pushcell_common.trial_bag import typestore

        if out.exists():
            raise BagError(f"{out}: already exists")
        self.node = node
        self.wanted = topics
        self.store = typestore()
        self.writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:  # rosbag2's per-message zstd compression (metadata says so; readers undo it)
            self.writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
        self.writer.open()
        self.queue: queue.Queue = queue.Queue()
        self.subscriptions: dict[str, Any] = {}
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.thread = threading.Thread(target=self._write_loop, daemon=True)
        self.thread.start()
        self.timer = node.create_timer(0.2, self.discover)
        self.discover()

    def discover(self) -> None:
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self.subscriptions or (self.wanted and topic not in self.wanted):
                continue
            if not self.wanted and topic in ("/rosout", "/parameter_events"):
                continue
            if not self.node.get_publishers_info_by_topic(topic):
                continue  # known only from subscribers so far: subscribe once its publisher's QoS is known
            msgtype = types[0]
            try:
                cls = message_class(msgtype)
            except BagError as exc:
                self.node.get_logger().warning(f"not recording {topic}: {exc}")
                self.subscriptions[topic] = None
                continue
            self.subscriptions[topic] = self.node.create_subscription(
                cls,
                topic,
                lambda data, t=topic, m=msgtype: self.queue.put((t, m, time.time_ns(), data)),
                self._subscription_qos(topic),
                raw=True,
            )
            self.node.get_logger().info(f"recording {topic} [{msgtype}]")

    def _subscription_qos(self, topic: str) -> Any:
        """Reliable, deep history; transient-local when every publisher offers it (latched topics)."""
        from rclpy.qos import DurabilityPolicy

        qos = qos_for(topic)
        offered = [info.qos_profile.durability for info in self.node.get_publishers_info_by_topic(topic)]
        if offered and all(d == DurabilityPolicy.TRANSIENT_LOCAL for d in offered):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        else:
            qos.durability = DurabilityPolicy.VOLATILE
        return qos

    def _write_loop(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                return
            topic, msgtype, stamp, data = item
            if topic not in self.connections:
                _register_type(self.store, msgtype)
                self.connections[topic] = self.writer.add_connection(
                    topic, msgtype, typestore=self.store, offered_qos_profiles=()
                )
            self.writer.write(self.connections[topic], stamp, data)
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> dict[str, int]:
        self.queue.put(None)
        self.thread.join()
        self.writer.close()
        return dict(self.counts)


def record(out: Path, topics: list[str], duration: float | None, compress: bool = False) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    ensure_localhost_discovery()
    rclpy.init()
    node = rclpy.create_node("pushcell_record")
    try:
        recorder = Recorder(node, out, topics, compress)
    except BagError as exc:
        print(f"pushcell record: error: {exc}", file=sys.stderr)
        node.destroy_node()
        rclpy.shutdown()
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(f"recording to {out}", flush=True)
    deadline = None if duration is None else time.monotonic() + duration
    try:
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.05)
        # Drain what has already arrived before closing.
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
    except ExternalShutdownException:
        pass
    counts = recorder.close()
    executor.shutdown(timeout_sec=0.0)  # its SIGINT guard condition goes while the context lives (sim_node)
    node.destroy_node()
    rclpy.try_shutdown()
    for topic, n in sorted(counts.items()):
        print(f"recorded {n} messages on {topic}", flush=True)
    missing = [t for t in topics if t not in counts]
    if missing:
        print(f"pushcell record: warning: no message on {', '.join(missing)}", file=sys.stderr)
    return 0


def _mcap_files(bag: Path) -> list[Path]:
    if bag.is_file() and bag.suffix == ".mcap":
        return [bag]
    if not bag.is_dir():
        raise BagError(f"{bag}: no such bag")
    files = sorted(bag.glob("*.mcap"))
    if not files:
        raise BagError(f"{bag}: no MCAP file in the bag (only MCAP storage is supported)")
    return files


class _TruncatedError(Exception):
    """The file ends inside a record."""


def _take(buf: memoryview, pos: int, n: int) -> tuple[memoryview, int]:
    if pos + n > len(buf):
        raise _TruncatedError
    return buf[pos : pos + n], pos + n


def _u(buf: memoryview, pos: int, n: int) -> tuple[int, int]:
    raw, pos = _take(buf, pos, n)
    return int.from_bytes(raw, "little"), pos


def _string(buf: memoryview, pos: int) -> tuple[str, int]:
    n, pos = _u(buf, pos, 4)
    raw, pos = _take(buf, pos, n)
    return bytes(raw).decode(), pos


_MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_FOOTER = 0x03, 0x04, 0x05, 0x06, 0x02


def _parse_records(buf: memoryview, schemas: dict, channels: dict, messages: list) -> None:
    """Parse MCAP records (Schema, Channel, Message, Chunk) of buf in order, as far as they are complete.

    Written here rather than using mcap's readers because those drop a whole chunk when the file
    ends inside it; uncompressed chunks are parsed record by record, so a truncated bag still
    yields every message before the cut.
    """
    pos = 0
    while pos < len(buf):
        opcode, pos = _u(buf, pos, 1)
        length, pos = _u(buf, pos, 8)
        if opcode == _OP_CHUNK:
            header_pos = pos
            _, header_pos = _take(buf, header_pos, 8 + 8 + 8 + 4)
            compression, header_pos = _string(buf, header_pos)
            size, header_pos = _u(buf, header_pos, 8)
            if compression == "":
                inner = buf[header_pos : min(header_pos + size, len(buf))]
                _parse_records(inner, schemas, channels, messages)
                if header_pos + size > len(buf):
                    raise _TruncatedError
            else:
                data, _ = _take(buf, header_pos, size)
                if compression == "zstd":
                    import zstandard

                    _parse_records(
                        memoryview(zstandard.ZstdDecompressor().decompressobj().decompress(bytes(data))),
                        schemas,
                        channels,
                        messages,
                    )
                elif compression == "lz4":
                    import lz4.frame

                    _parse_records(memoryview(lz4.frame.decompress(bytes(data))), schemas, channels, messages)
                else:
                    raise BagError(f"unsupported MCAP chunk compression {compression!r}")
            pos += length
            continue
        body, pos = _take(buf, pos, length)
        if opcode == _OP_SCHEMA:
            sid, p = _u(body, 0, 2)
            schemas[sid], _ = _string(body, p)
        elif opcode == _OP_CHANNEL:
            cid, p = _u(body, 0, 2)
            sid, p = _u(body, p, 2)
            topic, p = _string(body, p)
            channels[cid] = (topic, schemas.get(sid, ""))
        elif opcode == _OP_MESSAGE:
            cid, p = _u(body, 0, 2)
            _, p = _u(body, p, 4)
            log_time, p = _u(body, p, 8)
            messages.append((log_time, cid, bytes(body[p + 8 :])))
        elif opcode == _OP_FOOTER:
            return


def _message_decompressor(bag: Path):
    """zstd decompression of each message when the bag's metadata says 'message' compression."""
    metadata = bag / "metadata.yaml"
    if not metadata.is_file():
        return None
    import yaml

    info = (yaml.safe_load(metadata.read_text()) or {}).get("rosbag2_bagfile_information", {})
    if info.get("compression_mode", "").lower() != "message":
        return None
    if info.get("compression_format", "").lower() != "zstd":
        raise BagError(f"{bag}: unsupported message compression {info.get('compression_format')!r}")
    import zstandard

    decompressor = zstandard.ZstdDecompressor()
    return lambda data: decompressor.decompress(data, max_output_size=1 << 28)


def read_bag_records(bag: Path) -> tuple[dict[int, tuple[str, str]], list[tuple[int, int, bytes]], str | None]:
    """(channels id -> (topic, type), messages (log_time, channel_id, data) by time, where reading stopped or None)."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    messages: list[tuple[int, int, bytes]] = []
    stopped = None
    decompress = _message_decompressor(bag)
    for path in _mcap_files(bag):
        data = memoryview(path.read_bytes())
        if bytes(data[:8]) != _MCAP_MAGIC:
            raise BagError(f"{path}: not an MCAP file")
        try:
            _parse_records(data[8:], schemas, channels, messages)
        except _TruncatedError:
            last = f"{messages[-1][0] * 1e-9:.3f} s" if messages else "the start"
            stopped = f"{path.name}: file ends inside a record after {len(messages)} messages (last at {last})"
            break
    messages.sort(key=lambda m: m[0])
    if decompress is not None:
        messages = [(t, cid, decompress(data)) for t, cid, data in messages]
    return channels, messages, stopped


def read_topic_messages(bag: Path, topic: str) -> list[tuple[int, Any]]:
    """(bag time ns, message) of one topic, deserialised with the rosbags type store; BagError
    when the bag lacks the topic or is truncated."""
    from pushcell_common.trial_bag import typestore

    store = typestore()
    channels, messages, stopped = read_bag_records(bag)
    if stopped:
        raise BagError(f"{bag}: {stopped}")
    types = {cid: msgtype for cid, (name, msgtype) in channels.items() if name == topic}
    if not types:
        raise BagError(f"{bag}: bag has no topic {topic}")
    return [(t, store.deserialize_cdr(data, types[cid])) for t, cid, data in messages if cid in types]


def read_pose_topic(bag: Path, topic: str) -> tuple[Any, Any]:
    """(stamps ns (N,), poses (N, 7)) of a PoseStamped topic of a bag, in stamp order."""
    import numpy as np

    from pushcell_common.msg_conversions import pose_stamped_list_to_arrays

    stamps, poses = pose_stamped_list_to_arrays([m for _, m in read_topic_messages(bag, topic)])
    order = np.argsort(stamps, kind="stable")
    return stamps[order], poses[order]


def replay(bag: Path, rate: float, topics: list[str], wait_s: float) -> int:
    import rclpy

    try:
        channels, messages, stopped = read_bag_records(bag)
    except BagError as exc:
        print(f"pushcell replay: error: {exc}", file=sys.stderr)
        return 2
    present = {topic for topic, _ in channels.values()}
    missing = [t for t in topics if t not in present]
    if missing:
        print(f"pushcell replay: error: {bag}: bag has no topic {', '.join(missing)}", file=sys.stderr)
        return 2
    if rate <= 0:
        print("pushcell replay: error: --rate must be positive", file=sys.stderr)
        return 2
    ensure_localhost_discovery()
    rclpy.init()
    node = rclpy.create_node("pushcell_replay")
    publishers: dict[int, Any] = {}
    try:
        for cid, (topic, msgtype) in channels.items():
            if topics and topic not in topics:
                continue
            try:
                publishers[cid] = node.create_publisher(message_class(msgtype), topic, qos_for(topic, depth=100))
            except BagError as exc:
                print(f"pushcell replay: skipping {topic}: {exc}", file=sys.stderr)
        # Give subscribers time to match, so the first messages are not lost.
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in publishers.values()):
            time.sleep(0.05)
        selected = [m for m in messages if m[1] in publishers]
        print(f"replaying {len(selected)} messages from {bag} at rate {rate}", flush=True)
        if selected:
            t0, wall0 = selected[0][0], time.monotonic()
            for log_time, cid, data in selected:
                delay = wall0 + (log_time - t0) * 1e-9 / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                publishers[cid].publish(data)
        time.sleep(0.5)  # let the last messages leave before the publishers go
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if stopped:
        print(f"pushcell replay: bag truncated: {stopped}; replayed what was readable", file=sys.stderr)
        return 1
    return 0


def _handle_record(args: argparse.Namespace) -> int:
    return record(Path(args.out), list(args.topics), args.duration, args.compress)


def _handle_replay(args: argparse.Namespace) -> int:
    return replay(Path(args.bag), args.rate, list(args.topics or []), args.wait)


def register_record(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("record", help="record live topics to a rosbag2 (MCAP)")
    p.add_argument("--out", required=True, help="bag directory to create")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--compress", action="store_true", help="zstd-compress each message (rosbag2 'message' mode)")
    p.add_argument("topics", nargs="*", help="topics to record (default: all)")
    p.set_defaults(func=_handle_record)


def register_replay(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("replay", help="publish a bag's messages on live topics with their timing")
    p.add_argument("bag")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    p.add_argument("--topics", nargs="+", help="only these topics")
    p.add_argument("--wait", type=float, default=2.0, help="seconds to wait for subscribers first")
    p.set_defaults(func=_handle_replay)
