"""`pushcell sim pushes --camera-size`: the cell camera rendered at every sample into the trial
bag (sensor_msgs/Image + CameraInfo + the camera pose), without changing the simulated push."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from pushcell_common.rigid_body import pose_vector_to_matrix
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import read_trial, typestore
from sim_bridge.camera import TableCamera
from sim_bridge.physics import REALITY
from sim_bridge.pushes import sample_trial, simulate_push
from sim_bridge.scenarios import get_scenario, with_timing
from sim_bridge.world import OBJECT_RGBA, CellWorld

CONFIG = Path(__file__).resolve().parents[1] / "config"


def test_rendering_every_sample_leaves_the_push_unchanged_and_shows_the_object():
    scenario = with_timing(get_scenario("mixed"), duration=2.0, move_start=0.3, move_end=1.8)
    spec = sample_trial(scenario, ObjectShape.standard_polyflap(), 3, 0)
    camera = TableCamera(160, 120)
    with CellWorld(REALITY) as world:
        plain = simulate_push(world, spec.shape, spec.object_pose, spec.plan)
        rendered = simulate_push(world, spec.shape, spec.object_pose, spec.plan, camera)
    assert plain.images is None
    assert np.array_equal(plain.object_poses, rendered.object_poses)
    assert np.array_equal(plain.finger_poses, rendered.finger_poses)
    assert len(rendered.images) == len(rendered.stamps_ns) == 31
    orange = np.array(OBJECT_RGBA[:3]) * 255
    for k in (0, 30):
        pose = pose_vector_to_matrix(rendered.object_poses[k])
        centre = pose[:3, :3] @ spec.shape.center_of_mass() + pose[:3, 3]
        u, v = np.round(camera.project(centre)).astype(int)
        window = rendered.images[k][v - 3 : v + 4, u - 3 : u + 4].reshape(-1, 3).astype(float)
        # Lit or shaded, some pixel near the projected centre of mass is the object's orange hue.
        hue = window / np.maximum(window.max(axis=1, keepdims=True), 1.0)
        assert np.min(np.linalg.norm(hue - orange / orange.max(), axis=1)) < 0.15


def test_cli_writes_images_camera_info_and_pose_into_a_valid_trial_bag(tmp_path):
    out = tmp_path / "pool"
    cmd = [sys.executable, "-m", "pushcell_common.cli", "sim", "pushes", "--shape", str(CONFIG / "box.yaml")]
    cmd += ["--scenario", "box", "--count", "1", "--seed", "2", "--out", str(out), "--camera-size", "96x72"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    trial = read_trial(out / "trial_0000", require_object_trajectory=True)
    from rosbags.highlevel import AnyReader

    with AnyReader([out / "trial_0000"], default_typestore=typestore()) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        images = [c for c in reader.connections if c.topic == "/camera/image_raw"]
        stamps, first = [], None
        for conn, _t, raw in reader.messages(connections=images):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            first = first or msg
    assert counts["/camera/image_raw"] == counts["/camera/camera_info"] == len(trial.finger_poses)
    assert counts["/camera/pose"] == 1
    assert np.array_equal(stamps, trial.finger_stamps_ns)
    assert (first.width, first.height, first.encoding, len(first.data)) == (96, 72, "rgb8", 96 * 72 * 3)
    bad = subprocess.run([*cmd[:-1], "320by240"], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "--camera-size" in bad.stderr
