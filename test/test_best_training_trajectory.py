"""scripts/best_training_trajectory.py: the best-matching training trajectory of a test push."""

import runpy
from dataclasses import replace
from pathlib import Path

import numpy as np

from poe_predictor.synthetic_pushes import generate_pushes
from pushcell_common import rigid_body as rb

SCRIPT = runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts/best_training_trajectory.py"))


def moved_to(trial, transform: np.ndarray, delay: int = 0):
    """The trial's object trajectory carried by a world transform and delayed by `delay` steps."""
    poses = transform @ rb.pose_vector_to_matrix(trial.object_poses)
    poses = SCRIPT["shifted"](poses, delay)
    return replace(trial, object_poses=rb.matrix_to_pose_vector(poses), name=trial.name + "_moved")


def test_shifted_holds_the_first_or_last_pose():
    poses = np.tile(np.eye(4), (6, 1, 1))
    poses[:, 0, 3] = np.arange(6)
    assert SCRIPT["shifted"](poses, 2)[:, 0, 3].tolist() == [0, 0, 0, 1, 2, 3]
    assert SCRIPT["shifted"](poses, -2)[:, 0, 3].tolist() == [2, 3, 4, 5, 5, 5]
    assert SCRIPT["motion_onset"](SCRIPT["shifted"](poses, 2)) == 3
    assert SCRIPT["motion_onset"](np.tile(np.eye(4), (4, 1, 1))) == 4  # never moves


def test_a_training_outcome_replayed_elsewhere_and_later_is_found():
    trials = generate_pushes(6, seed=3)
    train, other = trials[:5], trials[5]
    elsewhere = rb.make_transform(rb.so3_exp([0.0, 0.0, 0.7]), [0.3, -0.2, 0.0])
    copy = moved_to(train[2], elsewhere, delay=4)
    best = SCRIPT["best_training_errors"](train, [copy, other], num_points=50)
    assert best[0] < 1e-6  # the same relative motion, its onset aligned
    assert best[1] > 0.01  # a push of its own matches none exactly
    without = SCRIPT["best_training_errors"](train[:2] + train[3:], [copy], num_points=50)
    assert without[0] > best[0]
