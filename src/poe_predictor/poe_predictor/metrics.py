"""Prediction error measures of thesis Sec. 5.4.1.3 (Eqs. 5.25-5.28) over sets of pushes.

The per-trajectory errors (E_t, R_t, E_av, E_f of one push, the points rigidly attached to the
object and the normalisation floor) live in pushcell_common.metrics, shared with the demo and the
experiments; see its docstring for the definitions. This module averages them over K pushes (the
outer sums of Eqs. 5.27, 5.28) and evaluates predictors.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pushcell_common.metrics import (  # one implementation, shared with the demo and experiments
    DEFAULT_MIN_RANGE,
    DEFAULT_NUM_POINTS,
    POINT_PLACEMENTS,
    point_trajectories,
    sample_object_points,
    sample_volume,
    trajectory_errors,
)
from pushcell_common.rigid_body import Array
from pushcell_common.trial_bag import Trial

from .prediction import predict_trials

__all__ = [
    "DEFAULT_MIN_RANGE",
    "DEFAULT_NUM_POINTS",
    "POINT_PLACEMENTS",
    "evaluate_predictions",
    "evaluate_predictor",
    "point_trajectories",
    "sample_object_points",
    "sample_volume",
    "trajectory_errors",
]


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

    for trial in trials:
        if not trial.has_object_trajectory:
            raise ValueError(f"trial {trial.name!r}: /object/pose does not cover every finger stamp")
    start = time.perf_counter()
    predictions = predict_trials(predictor, list(trials))
    seconds = time.perf_counter() - start
    predicted = [np.asarray(p.object_poses, dtype=float) for p in predictions]
    result = evaluate_predictions(trials, predicted, **error_kwargs)
    result["seconds"] = seconds
    return result
