"""`pushcell record` / `pushcell replay` over real DDS, with real MCAP bags."""

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pushcell_common.trial_bag import read_trial

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT.parent / "shared/examples/trial-bags/trial_0000"
PUSHCELL = [sys.executable, "-m", "pushcell_common.cli"]
pytestmark = pytest.mark.ros


def start_recorder(out: Path, topics: list[str], env: dict) -> subprocess.Popen:
    proc = subprocess.Popen(
        [*PUSHCELL, "record", "--out", str(out), *topics],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert "recording to" in proc.stdout.readline()
    return proc


def stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    return out


def test_replay_into_record_keeps_every_message(tmp_path, ros_env):
    if not EXAMPLE.is_dir():
        pytest.skip("example bags not available")
    out = tmp_path / "copy"
    recorder = start_recorder(out, ["/finger/pose", "/object/pose", "/object/shape"], ros_env)
    time.sleep(1.0)
    # The recorder subscribes once it has discovered a topic's publisher, so the replay waits for the
    # subscriptions to match; 2 s (the default) was once too short (the first 32 messages lost).
    replay = subprocess.run(
        [*PUSHCELL, "replay", str(EXAMPLE), "--rate", "5", "--wait", "20"],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert replay.returncode == 0, replay.stderr
    time.sleep(1.0)
    log = stop(recorder)
    assert "recorded 151 messages on /finger/pose" in log
    assert "recorded 151 messages on /object/pose" in log
    assert "recorded 1 messages on /object/shape" in log
    original, copy = read_trial(EXAMPLE), read_trial(out)
    assert copy.shape == original.shape
    assert np.array_equal(copy.finger_poses, original.finger_poses)
    assert np.array_equal(copy.object_stamps_ns, original.object_stamps_ns)


@pytest.mark.slow
def test_record_under_camera_rate_load(tmp_path, ros_env):
    out = tmp_path / "images"
    recorder = start_recorder(out, ["/camera/image_raw"], ros_env)
    pub = subprocess.run(
        [sys.executable, str(ROOT / "test/support/image_publisher.py"), "60", "15", "640", "480"],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "PUBLISHED 60" in pub.stdout, pub.stdout + pub.stderr
    log = stop(recorder)
    assert "recorded 60 messages on /camera/image_raw" in log


def test_replay_refuses_missing_topic_and_reports_truncation(tmp_path, ros_env):
    if not EXAMPLE.is_dir():
        pytest.skip("example bags not available")
    result = subprocess.run(
        [*PUSHCELL, "replay", str(EXAMPLE), "--topics", "/camera/image_raw"],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "no topic /camera/image_raw" in result.stderr
    bag = tmp_path / "trunc"
    shutil.copytree(EXAMPLE, bag)
    mcap = next(bag.glob("*.mcap"))
    mcap.chmod(0o644)
    mcap.write_bytes(mcap.read_bytes()[:20000])
    result = subprocess.run(
        [*PUSHCELL, "replay", str(bag), "--rate", "20", "--wait", "0"],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 1
    assert "bag truncated" in result.stderr and "file ends inside a record after" in result.stderr
    replayed = int(result.stdout.split("replaying ")[1].split()[0])
    assert 0 < replayed < 303
