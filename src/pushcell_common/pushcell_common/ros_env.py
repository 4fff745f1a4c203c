"""Networking rule of the cell: DDS discovery on loopback only, one ROS_DOMAIN_ID per run.

Every entry point that starts rclpy calls `ensure_localhost_discovery()` before rclpy.init.
Tests and tools that start a cell of their own call `claim_domain_id()` to get a domain no
other concurrent run on this machine holds (a lock file per domain). A node's `main` ends in
`spin_node()`, the one way the cell's nodes spin and shut down.
"""

from __future__ import annotations

import fcntl
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

DISCOVERY_VARIABLE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DOMAIN_VARIABLE = "ROS_DOMAIN_ID"
# Domains 1..100: with LOCALHOST discovery every domain's ports stay below 65535.
_FIRST_DOMAIN = 1
_LAST_DOMAIN = 100
_held_locks: list[int] = []


def ensure_localhost_discovery(environ: dict[str, str] | None = None) -> dict[str, str]:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless the user set it; returns environ."""
    env = os.environ if environ is None else environ
    env.setdefault(DISCOVERY_VARIABLE, "LOCALHOST")
    return env


def claim_domain_id(start: int | None = None) -> int:
    """Lock and return a ROS domain id no other process on this machine holds.

    The lock lives as long as this process (it is released when the process exits), so child
    processes started with the id share it safely.
    """
    lock_dir = Path(tempfile.gettempdir()) / "pushcell-ros-domains"
    lock_dir.mkdir(exist_ok=True)
    span = _LAST_DOMAIN - _FIRST_DOMAIN + 1
    first = (os.getpid() if start is None else start) % span
    for k in range(span):
        domain = _FIRST_DOMAIN + (first + k) % span
        fd = os.open(lock_dir / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _held_locks.append(fd)
        return domain
    raise RuntimeError("no free ROS domain id in 1..100 (too many concurrent runs)")


def isolated_ros_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """A copy of the environment with loopback discovery and a freshly claimed domain id."""
    env = dict(os.environ if base is None else base)
    env[DISCOVERY_VARIABLE] = "LOCALHOST"
    env[DOMAIN_VARIABLE] = str(claim_domain_id())
    return env


def spin_node(
    make_node: Callable[[], Any],
    threads: int = 1,
    start_errors: tuple[type[Exception], ...] = (),
    program: str = "node",
) -> int:
    """Make an rclpy node and spin it until Ctrl-C or an external shutdown, then release everything.

    make_node: the node class (or any factory); it is called here, so a Ctrl-C while the node is
    still starting stops it as quietly as one while it spins. threads > 1: a
    MultiThreadedExecutor (a service or action that waits on other callbacks of the same node);
    1: a single-threaded one. On the way out the executor is shut down while the context lives
    (left to the garbage collector during a KeyboardInterrupt, its SIGINT guard condition crashed
    a process at exit), the node is destroyed (a node that holds more, e.g. a serial link,
    releases it in its destroy_node) and rclpy shut down unless already done.

    start_errors: exceptions that, raised by make_node, mean bad parameters: said on stderr as
    `<program>: error: ...` (program: the executable's name) and the exit code is 2. Returns the
    exit code (0 after Ctrl-C). Other exceptions propagate after the same clean-up. rclpy is
    imported here, so this module stays importable without ROS.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    node = None
    try:
        try:
            node = make_node()
        except start_errors as exc:
            print(f"{program}: error: {exc}", file=sys.stderr, flush=True)
            return 2
        except Exception:
            if rclpy.ok():
                raise
            # Ctrl-C while the node was starting: rclpy's SIGINT handler shut the context down,
            # and the node's next rcl call (creating a publisher, ...) failed on it.
            return 0
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=0.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
