"""Shared pieces of the tests that run real nodes: starting and stopping node processes, service
calls, a test-side rclpy node that collects what the node under test publishes, and, for the
rosbag-driven replay tests, the committed bags and pose streams from them."""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

from pushcell_common.cli import pushcell_command

DATA = Path(__file__).parent / "data" / "replay"
PUSHCELL = pushcell_command()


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


def call_in_executor(node, fn, timeout: float = 10.0):
    """fn() run by the thread that spins the node's executor (a one-shot timer), its result returned.

    rclpy's action client drops a goal response that arrives before a goal sent from another
    thread is registered ("Ignoring unexpected goal response"); sending from the spinning thread
    closes that race.
    """
    done = threading.Event()
    box: dict = {}

    def once() -> None:
        timer.cancel()
        if done.is_set():
            return
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            box["error"] = exc
        done.set()

    timer = node.create_timer(0.001, once)
    finished = done.wait(timeout)
    node.destroy_timer(timer)
    assert finished, "the executor did not run the call in time"
    if "error" in box:
        raise box["error"]
    return box["value"]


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
