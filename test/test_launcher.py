"""`pushcell launch` / `pushcell run`: real node processes over DDS on loopback."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SUPPORT = Path(__file__).parent / "support"
PUSHCELL = [sys.executable, "-m", "pushcell_common.cli"]

pytestmark = pytest.mark.ros


def write_launch(tmp_path: Path) -> Path:
    path = tmp_path / "pair.yaml"
    path.write_text(
        f"""
nodes:
  - name: server
    command: [{sys.executable}, {SUPPORT / "shape_echo_server.py"}]
    ready_pattern: ready
  - name: client
    command: [{sys.executable}, {SUPPORT / "shape_echo_client.py"}]
"""
    )
    return path


def start_launch(path: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [*PUSHCELL, "launch", str(path)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def read_until(proc: subprocess.Popen, needle: str, timeout: float = 60.0) -> list[str]:
    lines = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip())
        if needle in line:
            return lines
    raise AssertionError(f"{needle!r} not seen; output:\n" + "\n".join(lines))


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def node_pids(lines: list[str]) -> dict[str, int]:
    pids = {}
    for line in lines:
        if line.startswith("[launch] started "):
            name = line.split()[2]
            pids[name] = int(line.split("(pid ")[1].split(")")[0])
    return pids


def test_service_round_trip_and_ctrl_c(tmp_path, ros_env):
    proc = start_launch(write_launch(tmp_path), ros_env)
    try:
        lines = read_until(proc, "RESULT")
        assert any(
            "[client] RESULT True polyflap [0.1, 0.1, 0.1, 0.1, 0.004, 1.5707963267948966, 0.0, 0.0] 0.1" in line
            for line in lines
        )
        pids = node_pids(lines)
        assert set(pids) == {"server", "client"}
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        assert proc.returncode == 0
        time.sleep(0.2)
        assert not any(pid_alive(p) for p in pids.values())
    finally:
        if proc.poll() is None:
            proc.kill()


def test_killing_one_node_stops_the_other(tmp_path, ros_env):
    proc = start_launch(write_launch(tmp_path), ros_env)
    try:
        lines = read_until(proc, "RESULT")
        pids = node_pids(lines)
        os.kill(pids["server"], signal.SIGKILL)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode != 0
        assert "server exited with code -9" in out
        time.sleep(0.2)
        assert not pid_alive(pids["client"])
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "launch file not found"),
        ("nodes: [unclosed", "malformed YAML"),
        ("just: text", "non-empty list 'nodes'"),
        ("nodes:\n  - package: no_such_package\n    executable: x\n", "unknown package 'no_such_package'"),
        ("nodes:\n  - package: pushcell_common\n    executable: no_such_exe\n", "has no executable 'no_such_exe'"),
        ("nodes:\n  - executable: x\n", "needs 'package' and 'executable'"),
    ],
)
def test_bad_launch_files_are_refused(tmp_path, ros_env, content, message):
    path = tmp_path / "bad.yaml"
    if content is not None:
        path.write_text(content)
    result = subprocess.run([*PUSHCELL, "launch", str(path)], env=ros_env, capture_output=True, text=True, timeout=60)
    assert result.returncode != 0
    assert message in result.stderr
    assert str(path) in result.stderr or "no_such" in result.stderr


def test_run_unknown_package(ros_env):
    result = subprocess.run(
        [*PUSHCELL, "run", "nope_pkg", "node"], env=ros_env, capture_output=True, text=True, timeout=60
    )
    assert result.returncode != 0 and "unknown package 'nope_pkg'" in result.stderr


def test_run_finds_installed_executable(ros_env):
    result = subprocess.run(
        [*PUSHCELL, "run", "pushcell_common", "pushcell", "--help"],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "launch" in result.stdout and "bench" in result.stdout


def test_oneshot_task_may_finish(tmp_path, ros_env):
    path = tmp_path / "oneshot.yaml"
    path.write_text(
        f"""
nodes:
  - name: server
    command: [{sys.executable}, {SUPPORT / "shape_echo_server.py"}]
    ready_pattern: ready
  - name: task
    command: [{sys.executable}, -c, "print('task done')"]
    oneshot: true
  - name: failing
    command: [{sys.executable}, -c, "import time, sys; time.sleep(3); sys.exit(4)"]
    oneshot: true
"""
    )
    proc = start_launch(path, ros_env)
    out, _ = proc.communicate(timeout=60)
    assert "[launch] task finished" in out
    assert "failing exited with code 4" in out
    assert proc.returncode == 1


def test_health_check_waits_for_service(tmp_path, ros_env):
    path = tmp_path / "health.yaml"
    path.write_text(
        f"""
nodes:
  - name: server
    command: [{sys.executable}, {SUPPORT / "shape_echo_server.py"}]
  - name: health
    command: [{sys.executable}, -m, pushcell_common.cli, health, --services, /spawn_object, --timeout, "30"]
    oneshot: true
"""
    )
    proc = start_launch(path, ros_env)
    try:
        lines = read_until(proc, "[health] cell ready")
        assert any("health finished" in line for line in read_until(proc, "health finished"))
        assert lines
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    assert proc.returncode == 0
    missing = subprocess.run(
        [*PUSHCELL, "health", "--services", "/nope", "--topics", "/nothing", "--timeout", "1"],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode == 1
    assert "service /nope" in missing.stderr and "topic /nothing" in missing.stderr
