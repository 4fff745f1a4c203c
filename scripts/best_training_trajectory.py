"""How close do a pool's training pushes come to a test push? For each test trial of an
experiment's folds, the E_av (Eq. 5.27, pushcell_common.metrics) of the best-matching training
trajectory, chosen with the test trial's ground truth: every training trajectory, taken relative
to its start pose, is replayed from the test trial's start pose with its motion onset (first step
the object has moved 0.5 mm) shifted to the test trial's, and the lowest E_av of them is kept.

Not a predictor (it looks at the answer); a measure of how varied the cell's outcomes are: a
predictor that copies training outcomes cannot do better, one that composes steps can. Folds are
the experiments' (10 folds, seed 0, pools from the trial cache, which the experiment makes).

    .venv/bin/python scripts/best_training_trajectory.py 1 --folds 0 1 --per-fold 30
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from poe_predictor.experiments.definitions import DEFAULT_FOLDS, EXPERIMENTS
from poe_predictor.experiments.runner import fold_splits
from poe_predictor.experiments.trials import default_cache_dir, ensure_pool, load_pool
from pushcell_common.metrics import trajectory_errors
from pushcell_common.rigid_body import matrix_to_pose_vector, pose_vector_to_matrix

ONSET_DISTANCE = 5e-4  # m: the object has started to move


def motion_onset(relative: np.ndarray) -> int:
    """First step at which the origin of relative poses (T, 4, 4) has moved ONSET_DISTANCE."""
    moved = np.linalg.norm(relative[:, :3, 3] - relative[0, :3, 3], axis=-1) > ONSET_DISTANCE
    return int(np.argmax(moved)) if moved.any() else len(relative)


def shifted(relative: np.ndarray, steps: int) -> np.ndarray:
    """relative poses delayed by steps (> 0: hold the first pose; < 0: hold the last), same length."""
    if steps == 0 or abs(steps) >= len(relative):
        return relative
    if steps > 0:
        return np.concatenate([np.repeat(relative[:1], steps, 0), relative[:-steps]])
    return np.concatenate([relative[-steps:], np.repeat(relative[-1:], -steps, 0)])


def relative_poses(trial) -> np.ndarray:
    """The object's poses (T, 4, 4) relative to its start pose."""
    poses = pose_vector_to_matrix(np.asarray(trial.object_poses, float))
    return np.linalg.inv(poses[0]) @ poses


def best_training_errors(train: list, test: list, num_points: int) -> np.ndarray:
    """E_av of each test trial's best-matching training trajectory (see module docstring)."""
    relatives = [relative_poses(trial) for trial in train]
    onsets = [motion_onset(r) for r in relatives]
    best = np.empty(len(test))
    for k, trial in enumerate(test):
        truth = np.asarray(trial.object_poses, float)
        start = pose_vector_to_matrix(truth[0])
        onset = motion_onset(relative_poses(trial))
        errors = [
            trajectory_errors(
                truth,
                matrix_to_pose_vector(start @ shifted(rel, onset - rel_onset)),
                trial.shape,
                num_points=num_points,
                seed=0,
            )["E_av"]
            for rel, rel_onset in zip(relatives, onsets)
            if len(rel) == len(truth)
        ]
        best[k] = min(errors)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("experiment", type=int, choices=sorted(EXPERIMENTS))
    parser.add_argument("--folds", type=int, nargs="+", default=[0])
    parser.add_argument("--per-fold", type=int, default=30, help="test trials per fold (the first ones)")
    parser.add_argument("--points", type=int, default=100, help="points on the object (Eq. 5.25)")
    args = parser.parse_args()
    exp = EXPERIMENTS[args.experiment]
    cache = default_cache_dir()
    train_pool = load_pool(ensure_pool(exp.train, exp.trials, cache), exp.trials)
    if exp.test is None:
        test_pool = train_pool
    else:
        test_pool = load_pool(ensure_pool(exp.test, exp.test_trials, cache), exp.test_trials)
    splits = fold_splits(exp, exp.trials, exp.test_trials, DEFAULT_FOLDS)
    best = np.concatenate(
        [
            best_training_errors(
                [train_pool[i] for i in splits[f][0]],
                [test_pool[i] for i in splits[f][1][: args.per_fold]],
                args.points,
            )
            for f in args.folds
        ]
    )
    print(
        json.dumps(
            {
                "experiment": exp.id,
                "folds": args.folds,
                "test_trials": len(best),
                "best_training_E_av_mean": round(float(best.mean()), 4),
                "median": round(float(np.median(best)), 4),
                "p10": round(float(np.percentile(best, 10)), 4),
                "p90": round(float(np.percentile(best, 90)), 4),
            }
        )
    )


if __name__ == "__main__":
    main()
