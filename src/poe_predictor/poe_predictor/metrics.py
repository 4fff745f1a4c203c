"""Prediction error measures of thesis Sec. 5.4.1.3 (Eqs. 5.25-5.28).

N random points are rigidly attached to the object (Fig. 5.13). At every step t the points are
placed at the ground-truth pose (p^{1,t}) and at the predicted pose (p^{2,t}):

- E_t = 1/N sum_n |p_n^{2,t} - p_n^{1,t}|                                   (Eq. 5.25)
- R_t = 1/N sum_n |p_n^{1,t} - p_n^{1,0}|  (the "average range" travelled)   (Eq. 5.26)
- E_av = 1/K sum_k 1/T sum_{t=1..T} E_t / R_t                                (Eq. 5.27)
- E_f  = 1/K sum_k E_T / R_T                                                 (Eq. 5.28)

Step 0 is the initial pose that every predictor is given, so the sums run over t = 1..T, where
T + 1 is the number of poses of the trial.

Normalisation. The thesis divides by R_t but leaves R_t = 0 undefined (the object rests before
the finger touches it, so R_t = 0 for the whole approach phase). Here the denominator is
max(R_t, min_range) with min_range = 0.01 m by default (a tenth of the standard polyflap's size):
a correct "at rest" prediction scores 0, a spurious motion of d metres before the object moves
scores d / min_range instead of infinity, and once the object has travelled more than min_range
the ratio is exactly the thesis's E_t / R_t. With normalise=False E_av and E_f are the plain
mean E_t and the final E_T in metres. E_f is Eq. 5.28 read with the mean over the N points (its
index n is left free in the thesis) i.e. E_T / R_T.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pushcell_common.rigid_body import Array, is_unit_quaternion, pose_vector_to_matrix, transform_points
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import Trial

DEFAULT_NUM_POINTS = 1000
DEFAULT_MIN_RANGE = 0.01
POINT_PLACEMENTS = ("surface", "volume")


def sample_volume(shape: ObjectShape, count: int, rng: np.random.Generator) -> Array:
    """Points (count, 3) uniformly distributed over the solid's volume (body frame).

    Each point falls in a plate chosen with probability proportional to its volume; the small
    hinge overlap of a polyflap's two flanges is sampled twice as densely (see shapes.py).
    """
    if count < 0:
        raise ValueError(f"count: must be non-negative, got {count}")
    volumes = np.array([p.volume for p in shape.plates])
    choice = rng.choice(len(volumes), size=count, p=volumes / volumes.sum())
    unit = rng.uniform(-1.0, 1.0, size=(count, 3))
    out = np.empty((count, 3))
    for k, plate in enumerate(shape.plates):
        mask = choice == k
        out[mask] = (unit[mask] * plate.half_extents) @ plate.rotation.T + plate.center
    return out


def sample_object_points(
    shape: ObjectShape, num_points: int = DEFAULT_NUM_POINTS, seed: int = 0, placement: str = "surface"
) -> Array:
    """The N body-frame points rigidly attached to the object (Fig. 5.13), reproducible by seed.

    placement "surface": uniform by area over the plates' faces (the white dots of Fig. 5.13);
    "volume": uniform inside the solid.
    """
    if num_points < 1:
        raise ValueError(f"num_points: must be at least 1, got {num_points}")
    rng = np.random.default_rng(seed)
    if placement == "surface":
        return shape.sample_surface(num_points, rng)
    if placement == "volume":
        return sample_volume(shape, num_points, rng)
    raise ValueError(f"placement: unknown {placement!r} (expected one of {POINT_PLACEMENTS})")


def _check_poses(name: str, poses: Array) -> Array:
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 7:
        raise ValueError(f"{name}: expected an array of shape (T, 7), got {p.shape}")
    if len(p) < 1:
        raise ValueError(f"{name}: empty trajectory")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    if not is_unit_quaternion(p[:, 3:7], tolerance=1e-2):
        raise ValueError(f"{name}: quaternions are not of unit norm")
    return p


def point_trajectories(poses: Array, body_points: Array) -> Array:
    """World positions (T, N, 3) of body-frame points (N, 3) carried by object poses (T, 7)."""
    return transform_points(pose_vector_to_matrix(poses), body_points)


def trajectory_errors(
    true_poses: Array,
    predicted_poses: Array,
    shape: ObjectShape,
    *,
    num_points: int = DEFAULT_NUM_POINTS,
    seed: int = 0,
    normalise: bool = True,
    min_range: float = DEFAULT_MIN_RANGE,
    placement: str = "surface",
) -> dict[str, Any]:
    """Errors of one predicted trajectory (Eqs. 5.25-5.28, one push: K = 1).

    Returns a dict with arrays "E_t" and "R_t" (T+1,) in metres (index 0 = the initial pose),
    "ratio_t" (E_t / max(R_t, min_range)), and scalars "E_av", "E_f" (normalised unless
    normalise=False, see the module docstring), "E_av_m" (mean E_t, m), "E_f_m" (E_T, m),
    "steps" (T) and "steps_below_min_range".
    """
    truth = _check_poses("true_poses", true_poses)
    pred = _check_poses("predicted_poses", predicted_poses)
    if truth.shape != pred.shape:
        raise ValueError(f"predicted_poses: shape {pred.shape} does not match true_poses {truth.shape}")
    if not min_range > 0.0:
        raise ValueError(f"min_range: must be positive, got {min_range}")
    points = sample_object_points(shape, num_points, seed, placement)
    p1 = point_trajectories(truth, points)  # (T+1, N, 3), ground truth
    p2 = point_trajectories(pred, points)  # predicted
    e_t = np.linalg.norm(p2 - p1, axis=-1).mean(axis=-1)  # Eq. 5.25
    r_t = np.linalg.norm(p1 - p1[0], axis=-1).mean(axis=-1)  # Eq. 5.26
    ratio = e_t / np.maximum(r_t, min_range)
    steps = len(truth) - 1
    if steps == 0:
        e_av_n = e_f_n = e_av_m = e_f_m = 0.0
    else:
        e_av_n = float(ratio[1:].mean())  # inner sums of Eq. 5.27
        e_f_n = float(ratio[-1])  # Eq. 5.28
        e_av_m = float(e_t[1:].mean())
        e_f_m = float(e_t[-1])
    return {
        "E_t": e_t,
        "R_t": r_t,
        "ratio_t": ratio,
        "E_av": e_av_n if normalise else e_av_m,
        "E_f": e_f_n if normalise else e_f_m,
        "E_av_m": e_av_m,
        "E_f_m": e_f_m,
        "steps": steps,
        "steps_below_min_range": int(np.count_nonzero(r_t[1:] < min_range)),
    }


def evaluate_predictions(trials: Sequence[Trial], predicted: Sequence[Array], **error_kwargs: Any) -> dict[str, Any]:
    """E_av and E_f averaged over K pushes (the outer sums of Eqs. 5.27, 5.28).

    predicted[k] are the poses (T_k, 7) predicted at the finger stamps of trials[k].
    """
    if len(trials) != len(predicted):
        raise ValueError(f"predicted: {len(predicted)} trajectories for {len(trials)} trials")
    if not trials:
        raise ValueError("trials: empty")
    per_trial = []
    for trial, poses in zip(trials, predicted):
        if not trial.has_object_trajectory:
            raise ValueError(f"trial {trial.name!r}: /object/pose does not cover every finger stamp")
        errs = trajectory_errors(trial.object_poses, poses, trial.shape, **error_kwargs)
        per_trial.append(
            {
                "name": trial.name,
                "E_av": errs["E_av"],
                "E_f": errs["E_f"],
                "E_av_m": errs["E_av_m"],
                "E_f_m": errs["E_f_m"],
                "steps": errs["steps"],
            }
        )
    return {
        "E_av": float(np.mean([t["E_av"] for t in per_trial])),
        "E_f": float(np.mean([t["E_f"] for t in per_trial])),
        "E_av_m": float(np.mean([t["E_av_m"] for t in per_trial])),
        "E_f_m": float(np.mean([t["E_f_m"] for t in per_trial])),
        "trials": len(per_trial),
        "per_trial": per_trial,
    }


def evaluate_predictor(predictor: Any, trials: Sequence[Trial], **error_kwargs: Any) -> dict[str, Any]:
    """Predict every trial open loop from its initial object pose, shape and finger trajectory
    (nothing else) and average the errors (Eqs. 5.27, 5.28). Returns "E_av", "E_f", "E_av_m",
    "E_f_m", "trials", "per_trial" and "seconds" (wall time spent predicting)."""
    import time

    predicted = []
    seconds = 0.0
    for trial in trials:
        if not trial.has_object_trajectory:
            raise ValueError(f"trial {trial.name!r}: /object/pose does not cover every finger stamp")
        start = time.perf_counter()
        prediction = predictor.predict(trial.shape, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses)
        seconds += time.perf_counter() - start
        predicted.append(np.asarray(prediction.object_poses, dtype=float))
    result = evaluate_predictions(trials, predicted, **error_kwargs)
    result["seconds"] = seconds
    return result
