"""The demo's cell supervisor: a node that dies stops the cell and is named."""

import os
import signal
import sys
import time
from pathlib import Path

import pytest

from pushcell_bringup.demo import CellSupervisor, DemoError

SUPPORT = Path(__file__).parent / "support"
pytestmark = pytest.mark.ros


def test_a_dying_node_stops_the_cell_and_is_named(tmp_path, ros_env, monkeypatch):
    launch = tmp_path / "cell.yaml"
    launch.write_text(
        f"""
nodes:
  - name: server
    command: [{sys.executable}, {SUPPORT / "shape_echo_server.py"}]
    ready_pattern: ready
  - name: client
    command: [{sys.executable}, {SUPPORT / "shape_echo_client.py"}]
  - name: health
    command: [{sys.executable}, -m, pushcell_common.cli, health, --services, /spawn_object, --timeout, "60"]
    oneshot: true
"""
    )
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(key, ros_env[key])
    supervisor = CellSupervisor(launch, {}, tmp_path / "cell.log")
    try:
        supervisor.wait_healthy(90.0)
        supervisor.check()  # all up, nothing died
        server = supervisor.launcher.processes["server"]
        os.kill(server.pid, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while not supervisor.died and time.monotonic() < deadline:
            time.sleep(0.1)
        with pytest.raises(DemoError, match=r"cell node died: server \(exit code -9\)"):
            supervisor.check()
    finally:
        supervisor.stop()
    client = supervisor.launcher.processes["client"]
    assert client.poll() is not None  # the rest of the cell was stopped too
