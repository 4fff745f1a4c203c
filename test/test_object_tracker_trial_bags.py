"""`pushcell track`: the vision tracker over the camera images of simulated trial bags
(rendered by sim_bridge), writing valid trial bags of tracked poses; bags without images refused."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from object_tracker.edges import prepare_image
from object_tracker.model import body_symmetries, pose_errors
from object_tracker.tracker import EdgeTracker
from object_tracker.trial_tracking import offline_settings, poses_at, read_trial_images, track_images
from pushcell_common.rigid_body import pose_vector_to_matrix
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import read_trial, typestore
from sim_bridge.camera import TableCamera
from sim_bridge.physics import REALITY
from sim_bridge.pushes import sample_trial, simulate_push, trial_name, write_push_trial
from sim_bridge.scenarios import get_scenario, with_timing
from sim_bridge.world import CellWorld

PUSHCELL = [sys.executable, "-m", "pushcell_common.cli"]


def _write_pool(out: Path, count: int, camera: TableCamera | None) -> None:
    """Short (3 s) reality pushes of scenario mixed, with or without the camera's images."""
    scenario = with_timing(get_scenario("mixed"), duration=3.0, move_start=0.3, move_end=2.7)
    shape = ObjectShape.standard_polyflap()
    with CellWorld(REALITY) as world:
        for i in range(count):
            spec = sample_trial(scenario, shape, 5, i)
            result = simulate_push(world, spec.shape, spec.object_pose, spec.plan, camera)
            write_push_trial(out / trial_name(i), spec, result, camera)
    meta = {"scenario": "mixed", "trials": [{"index": i, "name": trial_name(i)} for i in range(count)]}
    (out / "pushes.json").write_text(json.dumps(meta))


def _topics(bag: Path) -> dict[str, int]:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag], default_typestore=typestore()) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


@pytest.mark.slow
def test_rendered_pushes_are_tracked_into_valid_trial_bags_close_to_ground_truth(tmp_path):
    images, tracked = tmp_path / "images", tmp_path / "tracked"
    _write_pool(images, 2, TableCamera(320, 240))
    done = subprocess.run(
        [*PUSHCELL, "track", str(images), "--out", str(tracked), "--jobs", "2"], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    meta = json.loads((tracked / "pushes.json").read_text())
    assert meta["scenario"] == "mixed" and meta["tracking"]["init"] == "image"
    assert meta["tracking"]["settings"]["radii"] and meta["tracking"]["camera"]["width"] == 320
    assert isinstance(meta["tracking"]["machine"]["numpy_simd_dispatch"], list)
    for i in range(2):
        source = read_trial(images / trial_name(i), require_object_trajectory=True)
        out = read_trial(tracked / trial_name(i), require_object_trajectory=True)
        topics = _topics(tracked / trial_name(i))
        assert "/camera/image_raw" not in topics and "/camera/camera_info" not in topics
        assert topics["/object/true_pose"] == topics["/object/pose"] == topics["/object/confidence"] == 46
        assert topics["/sim/object_pose"] == 46 and topics["/camera/pose"] == 1  # copied through
        assert np.array_equal(out.finger_poses, source.finger_poses)
        assert np.array_equal(out.object_stamps_ns, source.finger_stamps_ns)
        # The poses are the tracker's, not the simulator's: they differ from the truth, by little.
        assert not np.array_equal(out.object_poses, source.object_poses)
        symmetries = body_symmetries(out.shape)
        first = pose_vector_to_matrix(source.object_poses[0])
        held = [pose_errors(first, pose_vector_to_matrix(b), symmetries) for b in source.object_poses]
        assert max(p for p, _ in held) > 15.0  # the object moves: holding the first pose would fail
        errors = [
            pose_errors(pose_vector_to_matrix(a), pose_vector_to_matrix(b), symmetries)
            for a, b in zip(out.object_poses, source.object_poses)
        ]
        pos, rot = np.array(errors).T
        assert pos.max() < 4.0 and pos.mean() < 2.0 and rot.mean() < 2.0, (pos.max(), pos.mean(), rot.mean())
        # In the object's own frame too (not a look-alike flange-swapped pose).
        plain = [
            pose_errors(pose_vector_to_matrix(a), pose_vector_to_matrix(b), [np.eye(4)])[1]
            for a, b in zip(out.object_poses, source.object_poses)
        ]
        assert np.mean(plain) < 2.0
        row = meta["trials"][i]["tracking"]
        assert row["pos_err_mm_mean"] == pytest.approx(pos.mean()) and row["frames"] == 46
        assert 0.0 < row["confidence_min"] <= row["confidence_mean"] and row["redetections"] >= 0
    size = {d: sum(f.stat().st_size for f in (d / trial_name(0)).iterdir()) for d in (images, tracked)}
    assert size[tracked] < size[images], size  # the images are gone
    # Same output for one or two worker processes.
    again = tmp_path / "again"
    done = subprocess.run([*PUSHCELL, "track", str(images), "--out", str(again)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    a, b = read_trial(tracked / trial_name(1)), read_trial(again / trial_name(1))
    assert np.array_equal(a.object_poses, b.object_poses)


def test_a_bag_without_images_is_refused_naming_the_file(tmp_path):
    pool = tmp_path / "pool"
    _write_pool(pool, 1, None)
    done = subprocess.run(
        [*PUSHCELL, "track", str(pool), "--out", str(tmp_path / "out")], capture_output=True, text=True
    )
    assert done.returncode == 2
    assert str(pool / "trial_0000") in done.stderr and "/camera/image_raw" in done.stderr
    assert not (tmp_path / "out").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    done = subprocess.run(
        [*PUSHCELL, "track", str(empty), "--out", str(tmp_path / "o2")], capture_output=True, text=True
    )
    assert done.returncode == 2 and "no trial bags" in done.stderr


@pytest.mark.slow
def test_a_flap_lying_on_its_flange_is_not_initialised_standing_on_its_edges(tmp_path):
    # Reality trial 189 of the mixed pool (seed 1): from the cell camera at 320x240 the polyflap
    # lying on its bottom flange (the truth) fits the edges with confidence 0.966, the same flap
    # standing on both flanges' edges with 0.987; tracker version 2 took the latter and held it
    # for 110 frames, 64-76 mm off. Every push starts from the upright resting pose.
    scenario = with_timing(get_scenario("mixed"), duration=2.0, move_start=0.3, move_end=1.7)
    spec = sample_trial(scenario, ObjectShape.standard_polyflap(), 1, 189)
    camera = TableCamera(320, 240)
    with CellWorld(REALITY) as world:
        result = simulate_push(world, spec.shape, spec.object_pose, spec.plan, camera)
    write_push_trial(tmp_path / "trial", spec, result, camera)
    data = read_trial_images(tmp_path / "trial")
    tracked = track_images(data)
    truth = poses_at(data.image_stamps_ns, data.trial.object_stamps_ns, data.trial.object_poses)
    errors = [
        pose_errors(pose_vector_to_matrix(a), pose_vector_to_matrix(b), body_symmetries(data.trial.shape))
        for a, b in zip(tracked.poses, truth)
    ]
    pos, rot = np.array(errors).T
    assert pos.max() < 5.0 and rot.max() < 5.0, (pos.max(), rot.max())
    # It is the alike-looking pose that was rejected, not an easy first frame.
    search = EdgeTracker(data.trial.shape, data.camera, data.world_from_camera).initializer()
    lying, standing = (search.search(prepare_image(data.rgb(0)), data.rgb(0), upright_only=u) for u in (True, False))
    assert standing[1] > lying[1] and standing[0][2, 2] < 0.2 < 0.98 < lying[0][2, 2]


def _first_frame(index: int):
    """The first camera frame of reality trial index of the mixed pool (seed 1), as a TrialImages."""
    import tempfile

    scenario = with_timing(get_scenario("mixed"), duration=1.0, move_start=0.3, move_end=0.7)
    spec = sample_trial(scenario, ObjectShape.standard_polyflap(), 1, index)
    camera = TableCamera(320, 240)
    with CellWorld(REALITY) as world:
        result = simulate_push(world, spec.shape, spec.object_pose, spec.plan, camera)
    with tempfile.TemporaryDirectory() as tmp:
        write_push_trial(Path(tmp) / "trial", spec, result, camera)
        return read_trial_images(Path(tmp) / "trial")


@pytest.mark.slow
@pytest.mark.parametrize("index", [462, 624, 791])
def test_the_resting_pose_search_finds_a_flap_whose_upright_flange_is_seen_edge_on(index):
    # Tracker version 2 initialised these three reality trials 69-71 mm off (a wrong yaw, the
    # upright flange on another edge): 462 and 624 because candidates a yaw step apart were merged
    # before refinement, 791 because the wrong pose's edges fit better (0.980 against 0.971).
    data = _first_frame(index)
    tracker = EdgeTracker(data.trial.shape, data.camera, data.world_from_camera)
    found = tracker.initialize(data.rgb(0))
    truth = pose_vector_to_matrix(data.trial.object_poses[0])
    pos, rot = pose_errors(found.pose, truth, body_symmetries(data.trial.shape))
    assert pos < 3.0 and rot < 3.0, (pos, rot)
    if index == 791:  # edges alone would not do
        tracker = EdgeTracker(data.trial.shape, data.camera, data.world_from_camera)
        tracker.initializer().silhouette_weight = 0.0
        pos, _ = pose_errors(tracker.initialize(data.rgb(0)).pose, truth, body_symmetries(data.trial.shape))
        assert pos > 50.0


@pytest.mark.slow
def test_after_a_topple_the_track_does_not_settle_on_a_look_alike_pose(tmp_path):
    # Reality trial 741 of the mixed pool (seed 1): the flap topples at frames 86-89; tracker
    # version 3 settled on a pose 6 mm and 85 degrees off with edge confidence 0.93-1.00 for the
    # last 60 frames. The re-check at rest (settle_recheck_deg) finds the lying flap.
    spec = sample_trial(get_scenario("mixed"), ObjectShape.standard_polyflap(), 1, 741)
    camera = TableCamera(320, 240)
    with CellWorld(REALITY) as world:
        result = simulate_push(world, spec.shape, spec.object_pose, spec.plan, camera)
    write_push_trial(tmp_path / "trial", spec, result, camera)
    data = read_trial_images(tmp_path / "trial")
    truth = pose_vector_to_matrix(poses_at(data.image_stamps_ns, data.trial.object_stamps_ns, data.trial.object_poses))
    symmetries = body_symmetries(data.trial.shape)
    late, redetected = {}, {}
    for settle in (10.0, None):
        tracked = track_images(data, settings=offline_settings(settle_recheck_deg=settle))
        pos, rot = pose_errors(pose_vector_to_matrix(tracked.poses), truth, symmetries)
        late[settle] = (pos[100:].max(), rot[100:].max())
        redetected[settle] = np.nonzero(tracked.redetected)[0]
    assert late[10.0][0] < 5.0 and late[10.0][1] < 5.0, late
    assert late[None][1] > 45.0, late  # without it the look-alike pose stays
    # The re-detection is recorded (what a real cell can see of a doubtful track), after the fall.
    assert len(redetected[10.0]) >= 1 and 86 < redetected[10.0][-1] < 100, redetected
