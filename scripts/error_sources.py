"""Where a predictor's E_av comes from: its share by what the pushed object did.

Each held-out push of the tuning pools (scripts/tuning_study.py: training seed 11, held-out seed
12, mirroring Experiments 1-7) is classed by its ground-truth outcome, and by the outcome of the
prediction, with the experiments' metric's own terms (pushcell_common.metrics: R_t is the mean
distance the object's points travelled from the start, min_range its normalisation floor):

- rest: R_t stays below min_range (the object hardly moves);
- topple: the object's initially upward body axis ends more than TOPPLE_TILT from upward;
- rock_back: not toppled, moved more than min_range and ended within min_range of the start
  (e.g. a flap tipped by the finger that falls back once the finger has passed over it);
- slide: the rest (pushed along, turned, tipped and left tipped).

Per experiment and class: the number of pushes, their mean E_av and their share of the sum of
E_av (the experiments' E_av is that sum over the number of pushes), and the share of the sum from
pushes whose predicted outcome is another class, and how many pushes of each class were predicted
as which. The rock_back pushes end with R_T below
min_range, so every step after the fall is divided by min_range (1 cm): a prediction that leaves
the flap 3 cm away scores 3 at those steps.

    .venv/bin/python scripts/error_sources.py --experiments 1 4 6 --method poe --jobs 2

The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import runpy
from pathlib import Path
from typing import Any

import numpy as np
from joblib import Parallel, delayed

from poe_predictor.experiments.definitions import EXPERIMENTS
from poe_predictor.experiments.trials import ensure_pool, load_pool
from poe_predictor.methods import make_predictor
from poe_predictor.prediction import predict_trials
from pushcell_common.metrics import DEFAULT_MIN_RANGE, trajectory_errors
from pushcell_common.rigid_body import Array, pose_vector_to_matrix

TUNING = runpy.run_path(str(Path(__file__).resolve().parent / "tuning_study.py"))
OUTCOMES = ("rest", "topple", "rock_back", "slide")
TOPPLE_TILT = np.radians(45.0)


def push_outcome(poses: Array, range_t: Array, min_range: float = DEFAULT_MIN_RANGE) -> str:
    """The outcome class (OUTCOMES) of an object trajectory, poses (T,7), with its R_t (T,)."""
    rotations = pose_vector_to_matrix(np.asarray(poses, float))[..., :3, :3]
    up_in_body = rotations[0].T @ np.array([0.0, 0.0, 1.0])
    tilt = float(np.arccos(np.clip((rotations[-1] @ up_in_body)[2], -1.0, 1.0)))
    if np.max(range_t) < min_range:
        return "rest"
    if tilt > TOPPLE_TILT:
        return "topple"
    if range_t[-1] < min_range:
        return "rock_back"
    return "slide"


def classified_errors(trials: list, predicted: list[Array]) -> list[tuple[str, str, float]]:
    """(true outcome, predicted outcome, E_av) of each push."""
    out = []
    for trial, poses in zip(trials, predicted):
        truth = np.asarray(trial.object_poses, float)
        errors = trajectory_errors(truth, poses, trial.shape)
        predicted_range = trajectory_errors(poses, poses, trial.shape)["R_t"]  # R_t of the prediction
        out.append((push_outcome(truth, errors["R_t"]), push_outcome(poses, predicted_range), errors["E_av"]))
    return out


def outcome_table(rows: list[tuple[str, str, float]]) -> dict[str, dict[str, float]]:
    """Per true outcome: pushes, mean E_av, share of the E_av sum, share from mispredicted outcomes."""
    total = sum(e for _, _, e in rows) or 1.0
    table = {}
    for outcome in OUTCOMES:
        mine = [(p, e) for t, p, e in rows if t == outcome]
        table[outcome] = {
            "pushes": len(mine),
            "mean_E_av": float(np.mean([e for _, e in mine])) if mine else 0.0,
            "share": float(sum(e for _, e in mine) / total),
            "mispredicted_share": float(sum(e for p, e in mine if p != outcome) / total),
            "predicted": {o: sum(1 for p, _ in mine if p == o) for o in OUTCOMES},
        }
    return table


def analyse(method: str, experiment_id: int, train_dir: Path, test_dir: Path, train: int, held_out: int):
    trials = load_pool(test_dir, held_out)
    predictor = make_predictor(method).fit(load_pool(train_dir, train))
    predictions = predict_trials(predictor, trials, EXPERIMENTS[experiment_id].allow_other_kind)
    return classified_errors(trials, [p.object_poses for p in predictions])


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    counts = TUNING["HELD_OUT_COUNTS"]
    parser.add_argument("--method", default="poe", help="predictor CLI method name (default poe)")
    parser.add_argument("--experiments", type=int, nargs="+", default=sorted(counts))
    parser.add_argument("--train", type=int, default=1000, help="training pushes (first N of seed 11)")
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args(argv)
    unknown = sorted(set(args.experiments) - set(counts))
    if unknown:
        parser.error(f"--experiments: no tuning pools for {unknown} (only Experiments 1-7)")
    pools = {}
    for e in args.experiments:
        train_pool, test_pool = TUNING["tuning_pools"](e)
        pools[e] = (
            ensure_pool(train_pool, args.train, jobs=args.jobs),
            ensure_pool(test_pool, counts[e], jobs=args.jobs),
        )
    results = Parallel(n_jobs=args.jobs)(
        delayed(analyse)(args.method, e, pools[e][0], pools[e][1], args.train, counts[e]) for e in args.experiments
    )
    report: dict[str, Any] = {"method": args.method, "train": args.train, "experiments": {}}
    for e, rows in zip(args.experiments, results):
        table = outcome_table(rows)
        e_av = float(np.mean([r[2] for r in rows]))
        report["experiments"][str(e)] = {"E_av": e_av, "pushes": len(rows), "outcomes": table}
        print(f"Exp. {e} {args.method}: E_av {e_av:.4f} over {len(rows)} held-out pushes")
        for outcome, row in table.items():
            print(
                f"  {outcome:9s} {row['pushes']:4d} pushes, mean E_av {row['mean_E_av']:.3f}, "
                f"{100 * row['share']:3.0f} % of the sum "
                f"({100 * row['mispredicted_share']:.0f} % mispredicted outcome);"
                " predicted " + " ".join(f"{o} {n}" for o, n in row["predicted"].items() if n)
            )
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
