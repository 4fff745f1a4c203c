"""Shared pieces of the tests that run real nodes: starting and stopping node processes, service
calls, a test-side rclpy node that collects what the node under test publishes, and, for the
rosbag-driven replay tests, the committed bags and pose streams from them."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from pushcell_bringup.recording import read_topic_messages
from pushcell_common.msg_conversions import pose_stamped_list_to_arrays

DATA = Path(__file__).parent / "data" / "replay"
PUSHCELL = [sys.executable, "-m", "pushcell_common.cli"]


def bag_poses(bag: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """(stamps ns, poses (N, 7)) of a PoseStamped topic of a bag, in stamp order."""
    stamps, poses = pose_stamped_list_to_arrays([m for _, m in read_topic_messages(bag, topic)])
    order = np.argsort(stamps, kind="stable")
    return stamps[order], poses[order]


def at_stamps(stamps: np.ndarray, poses: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """The latest pose at or before each target stamp (the first pose before the stream starts)."""
    idx = np.clip(np.searchsorted(stamps, targets, side="right") - 1, 0, len(stamps) - 1)
    return poses[idx]


def replay(bag: Path, env: dict, topics: list[str], rate: float = 1.0, timeout: float = 120.0) -> None:
    """`pushcell replay` of a bag's topics; fails the test if the replay fails."""
    result = subprocess.run(
        [*PUSHCELL, "replay", str(bag), "--rate", str(rate), "--wait", "10", "--topics", *topics],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def start_node(argv: list[str], env: dict, log: list[str]) -> subprocess.Popen:
    """A node subprocess whose output is collected into log."""
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    threading.Thread(target=lambda: log.extend(iter(proc.stdout.readline, "")), daemon=True).start()
    return proc


def call_service(executor, client, request, timeout: float = 60.0):
    """Call a service, spinning executor until the answer arrives; fails the test on a timeout."""
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    assert future.done(), "service call timed out"
    return future.result()


def stop_node(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Listener:
    """rclpy node in its own context (the test's domain) spinning in a thread."""

    def __init__(self, env: dict, name: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutdown race
                return

    def wait_for(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            time.sleep(0.05)

    def close(self) -> None:
        import rclpy

        self._stop = True
        self._thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
