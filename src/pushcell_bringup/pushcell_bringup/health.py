"""`pushcell health`: wait until the cell's topics, services and actions are up.

Used as the last, oneshot entry of a launch file (it prints "cell ready" and exits 0) and by
the demo. A topic counts as up when it has a publisher, a service or action when its server
is advertised.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from pushcell_common.ros_env import ensure_localhost_discovery


def missing_endpoints(node, topics: Sequence[str], services: Sequence[str], actions: Sequence[str]) -> list[str]:
    """Names among topics/services/actions that the ROS graph does not offer yet."""
    service_names = {name for name, _ in node.get_service_names_and_types()}
    missing = [f"topic {t}" for t in topics if node.count_publishers(t) == 0]
    missing += [f"service {s}" for s in services if s not in service_names]
    missing += [f"action {a}" for a in actions if f"{a}/_action/send_goal" not in service_names]
    return missing


def wait_for_cell(
    node, topics: Sequence[str], services: Sequence[str], actions: Sequence[str], timeout_s: float
) -> list[str]:
    """Poll the graph until everything is up or the timeout passes; returns what is still missing."""
    deadline = time.monotonic() + timeout_s
    while True:
        missing = missing_endpoints(node, topics, services, actions)
        if not missing or time.monotonic() > deadline:
            return missing
        time.sleep(0.2)


def _handle(args: argparse.Namespace) -> int:
    import rclpy

    ensure_localhost_discovery()
    rclpy.init()
    node = rclpy.create_node("pushcell_health")
    try:
        missing = wait_for_cell(node, args.topics, args.services, args.actions, args.timeout)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if missing:
        print(f"pushcell health: not up after {args.timeout:.0f} s: {', '.join(missing)}", file=sys.stderr, flush=True)
        return 1
    print("cell ready", flush=True)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("health", help="wait until topics, services and actions are up")
    p.add_argument("--topics", nargs="*", default=[])
    p.add_argument("--services", nargs="*", default=[])
    p.add_argument("--actions", nargs="*", default=[])
    p.add_argument("--timeout", type=float, default=60.0)
    p.set_defaults(func=_handle)
