"""k-fold cross-validation over trials (thesis Sec. 5.4.1.1: trials randomly partitioned into
10 subsets; predict each subset with a model learned on the other nine; average the results)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from poe_predictor.metrics import evaluate_predictor
from pushcell_common.trial_bag import Trial


def k_fold_splits(n_trials: int, k: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """k (train_idx, test_idx) pairs: a seeded random partition of range(n_trials) into k
    test folds of sizes differing by at most one; each train set is the complement."""
    if int(n_trials) != n_trials or n_trials < 2:
        raise ValueError(f"n_trials: need at least 2 trials, got {n_trials}")
    if int(k) != k or not 2 <= k <= n_trials:
        raise ValueError(f"k: must be an integer in [2, n_trials={n_trials}], got {k}")
    order = np.random.default_rng(seed).permutation(int(n_trials))
    folds = np.array_split(order, int(k))
    splits = []
    for i, test in enumerate(folds):
        train = np.concatenate([f for j, f in enumerate(folds) if j != i])
        splits.append((np.sort(train), np.sort(test)))
    return splits


def cross_validate(
    make_predictor: Callable[[], Any],
    trials: Sequence[Trial],
    k: int = 10,
    seed: int = 0,
    **error_kwargs: Any,
) -> dict[str, Any]:
    """k-fold cross-validation: fit a fresh predictor (make_predictor()) on k-1 folds, evaluate
    on the held-out fold; returns the mean E_av, E_f over all held-out trials and per-fold results."""
    trials = list(trials)
    folds = []
    per_trial: list[dict] = []
    for train_idx, test_idx in k_fold_splits(len(trials), k, seed):
        predictor = make_predictor().fit([trials[i] for i in train_idx])
        result = evaluate_predictor(predictor, [trials[i] for i in test_idx], **error_kwargs)
        folds.append({key: result[key] for key in ("E_av", "E_f", "E_av_m", "E_f_m", "trials")})
        per_trial.extend(result["per_trial"])
    return {
        "E_av": float(np.mean([t["E_av"] for t in per_trial])),
        "E_f": float(np.mean([t["E_f"] for t in per_trial])),
        "E_av_m": float(np.mean([t["E_av_m"] for t in per_trial])),
        "E_f_m": float(np.mean([t["E_f_m"] for t in per_trial])),
        "trials": len(per_trial),
        "folds": folds,
    }
