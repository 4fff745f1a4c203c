"""object_tracker on rendered pybullet images: tracking, occlusion, initialisation."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

import tracker_scenes as ts  # noqa: E402

from object_tracker.model import body_symmetries  # noqa: E402
from object_tracker.tracker import EdgeTracker  # noqa: E402
from pushcell_common.rigid_body import euler_to_matrix, make_transform  # noqa: E402


@pytest.fixture(scope="module")
def scene640():
    scene = ts.renderer(width=640, height=480)
    yield scene
    scene.close()


@pytest.fixture(scope="module")
def scene320():
    scene = ts.renderer(width=320, height=240)
    yield scene
    scene.close()


def test_tracking_a_rendered_slide_stays_within_2mm(scene640):
    seq = ts.rendered_slide(scene640, duration=2.0)
    tracker = EdgeTracker(ts.FLAP, ts.camera_of(scene640), scene640.world_from_camera)
    first = tracker.initialize(seq.images[0], seq.object_poses[0])
    assert not first.lost
    moved = np.linalg.norm(seq.object_poses[-1][:3, 3] - seq.object_poses[0][:3, 3])
    assert moved > 0.05  # the object really slides
    worst = 0.0
    for image, truth in zip(seq.images[1:], seq.object_poses[1:]):
        result = tracker.update(image)
        assert result.pose is not None and not result.lost
        mm, deg = ts.errors(result.pose, truth)
        worst = max(worst, mm)
        assert deg < 1.5
    assert worst < 2.0


def test_partially_occluded_frame_keeps_the_track(scene320):
    truth = ts.resting_pose(ts.FLAP, -0.03, 0.36, 0.5)
    tracker = EdgeTracker(ts.FLAP, ts.camera_of(scene320), scene320.world_from_camera)
    tracker.initialize(scene320.render(truth, None), truth)
    clear = scene320.render(truth, None)
    occluded = scene320.render(truth, ts.occluding_finger(scene320, truth))
    # The finger really hides part of the object: the images differ over many pixels.
    assert np.count_nonzero(np.any(clear != occluded, axis=2)) > 150
    result = tracker.update(occluded)
    assert result.pose is not None and not result.lost
    mm, deg = ts.errors(result.pose, truth)
    assert mm < 3.0 and deg < 2.0
    after = tracker.update(clear)
    mm, deg = ts.errors(after.pose, truth)
    assert mm < 2.0 and deg < 1.5


def test_initialisation_finds_a_randomly_placed_polyflap(scene320):
    rng = np.random.default_rng(7)
    symmetries = body_symmetries(ts.FLAP)
    for _ in range(3):
        truth = ts.random_placement(rng)
        finger = make_transform(np.eye(3), truth[:3, 3] + np.array([0.12, -0.05, 0.04]))
        image = scene320.render(truth, finger)
        tracker = EdgeTracker(ts.FLAP, ts.camera_of(scene320), scene320.world_from_camera)
        result = tracker.initialize(image)
        assert result.pose is not None, "object not found"
        mm, deg = ts.errors(result.pose, truth, symmetries)
        assert mm < 5.0 and deg < 5.0, (mm, deg)


def test_given_initial_pose_is_refined(scene640):
    truth = ts.resting_pose(ts.FLAP, 0.0, 0.34, -0.4)
    image = scene640.render(truth, None)
    guess = make_transform(euler_to_matrix([0.02, -0.03, 0.06]) @ truth[:3, :3], truth[:3, 3] + [0.006, -0.004, 0.003])
    tracker = EdgeTracker(ts.FLAP, ts.camera_of(scene640), scene640.world_from_camera)
    assert ts.errors(guess, truth)[0] > 7.0
    result = tracker.initialize(image, guess)
    mm, deg = ts.errors(result.pose, truth)
    assert mm < 2.0 and deg < 1.5


def test_empty_table_is_not_an_object(scene320):
    away = make_transform(np.eye(3), [3.0, 3.0, -1.0])  # far outside the view
    image = scene320.render(away, None)
    tracker = EdgeTracker(ts.FLAP, ts.camera_of(scene320), scene320.world_from_camera)
    result = tracker.initialize(image)
    assert result.pose is None and result.lost


def test_loss_is_detected_and_the_object_redetected(scene320):
    symmetries = body_symmetries(ts.FLAP)
    before = ts.resting_pose(ts.FLAP, -0.03, 0.35, 0.2)
    tracker = EdgeTracker(ts.FLAP, ts.camera_of(scene320), scene320.world_from_camera)
    tracker.initialize(scene320.render(before, None), before)
    assert not tracker.update(scene320.render(before, None)).lost
    gone = scene320.render(make_transform(np.eye(3), [3.0, 3.0, -1.0]), None)
    results = [tracker.update(gone) for _ in range(3)]
    assert results[-1].lost and results[-1].pose is None
    assert results[-1].confidence < tracker.settings.lost_confidence
    # It comes back elsewhere (moved 5 cm, turned 40 degrees, now lying on its upright flange).
    after = ts.resting_pose(ts.FLAP, 0.02, 0.36, 0.9, index=0)
    image = scene320.render(after, None)
    found = None
    for _ in range(3):
        result = tracker.update(image)
        if result.pose is not None:
            found = result
            break
    assert found is not None and found.redetected
    mm, deg = ts.errors(found.pose, after, symmetries)
    assert mm < 5.0 and deg < 5.0


def test_a_supplied_prior_pose_carries_a_jump(scene320):
    start = ts.resting_pose(ts.FLAP, -0.03, 0.35, 0.2)
    jumped = ts.resting_pose(ts.FLAP, 0.01, 0.37, 0.55)
    tracker = EdgeTracker(ts.FLAP, ts.camera_of(scene320), scene320.world_from_camera)
    tracker.initialize(scene320.render(start, None), start)
    guess = make_transform(euler_to_matrix([0.0, 0.0, 0.03]) @ jumped[:3, :3], jumped[:3, 3] + [0.003, -0.002, 0.0])
    result = tracker.update(scene320.render(jumped, None), prior_pose=guess)
    assert result.pose is not None and not result.redetected
    mm, deg = ts.errors(result.pose, jumped)
    assert mm < 2.5 and deg < 1.5
