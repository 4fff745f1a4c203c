"""Ctrl-C on a node of the cell: it stops spinning, releases what it holds and exits 0, with no
traceback (every node's main ends in pushcell_common.ros_env.spin_node)."""

import subprocess
import sys
import time

import pytest
from node_support import start_node

from pushcell_common.launcher import find_executable

pytestmark = pytest.mark.ros

NODES = [
    ("poe_predictor", "predictor_node", "models loaded"),
    ("push_planner", "planner_node", "planner_node ready"),
    ("object_tracker", "tracker_node", "tracker_node ready"),
    # No firmware on the other end: the driver keeps retrying its link until it is stopped.
    ("katana_driver", "katana_driver_node", "katana driver ready"),
]


@pytest.mark.parametrize(("package", "executable", "ready"), NODES, ids=[n[1] for n in NODES])
def test_ctrl_c_stops_the_node_cleanly(package, executable, ready, ros_env):
    log: list[str] = []
    proc = start_node(find_executable(package, executable), ros_env, log)
    try:
        deadline = time.monotonic() + 60
        while not any(ready in line for line in log) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert any(ready in line for line in log), f"{executable} did not come up:\n" + "".join(log)
        proc.send_signal(2)
        code = proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise AssertionError(f"{executable} ignored Ctrl-C:\n" + "".join(log)) from None
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    time.sleep(0.2)  # the reader thread takes the last lines
    output = "".join(log)
    assert code == 0, output
    assert "Traceback" not in output, output


def test_bad_parameters_stop_the_node_with_a_reason(ros_env):
    argv = [*find_executable("object_tracker", "tracker_node"), "--ros-args", "-p", "camera_pose:=[0.0, 0.0, 1.0]"]
    done = subprocess.run(argv, env=ros_env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "tracker_node: error: camera_pose" in done.stderr and "Traceback" not in done.stderr, done.stderr


STARTING_NODE = """
import sys
import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from pushcell_common.ros_env import spin_node

class Starting(Node):
    def __init__(self):
        super().__init__("starting_node")
        if sys.argv[1] == "interrupted":
            rclpy.shutdown()  # what rclpy's SIGINT handler does to a node still starting
        else:
            raise ValueError("a fault of the node's own")
        self.create_publisher(String, "/starting", 10)

rclpy.init()
sys.exit(spin_node(Starting))
"""


def test_ctrl_c_while_a_node_starts_stops_it_quietly_but_its_own_faults_propagate(ros_env):
    interrupted = subprocess.run(
        [sys.executable, "-c", STARTING_NODE, "interrupted"], env=ros_env, capture_output=True, text=True, timeout=60
    )
    assert interrupted.returncode == 0, interrupted.stdout + interrupted.stderr
    assert "Traceback" not in interrupted.stderr, interrupted.stderr
    faulty = subprocess.run(
        [sys.executable, "-c", STARTING_NODE, "faulty"], env=ros_env, capture_output=True, text=True, timeout=60
    )
    assert faulty.returncode == 1 and "ValueError: a fault of the node's own" in faulty.stderr, faulty.stderr
