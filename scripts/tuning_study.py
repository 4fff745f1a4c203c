"""Score predictor hyper-parameters on tuning pools that share no trial with any experiment pool.

Each of Experiments 1-7 is mirrored by a pair of pools of its own scenarios: training pushes of
seed 11 (the first --train trials) and held-out test pushes of seed 12 (the experiments use seeds 1
and 2). An experiment with K-fold CV inside one pool (1, 6, 7) takes both from its scenario; one with
a separate test pool (2-5) takes the test pool's scenario for the held-out pushes. Pools are made
by `pushcell sim pushes` through the experiments' trial cache (cache/trials/, reused when present).

Every SPEC (comma-separated name=value constructor overrides; "default" for none) is fitted on the
training pushes and scored on the held-out ones with the experiments' metric (Eq. 5.27, 5.28); the
defaults are always scored too, and each SPEC is compared with them push by push (the mean of the
per-push E_av differences and its standard error). This is how the defaults documented in
PoEPredictor's docstring were chosen (session 27: bandwidth_scale).

    .venv/bin/python scripts/tuning_study.py --experiments 1 3 6 --jobs 2 bandwidth_scale=0.07 \\
        bandwidth_scale=0.04,d_max=9

The last line printed is one JSON object with every figure; --out also writes it, with the per-push
E_av, to DIR/study.json.
"""

from __future__ import annotations

import argparse
import inspect
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from joblib import Parallel, delayed

from poe_predictor.experiments.definitions import EXPERIMENTS, TrialPool
from poe_predictor.experiments.trials import ensure_pool, load_pool
from poe_predictor.methods import make_predictor, predictor_class
from poe_predictor.metrics import evaluate_predictions
from poe_predictor.prediction import predict_trials

TRAIN_SEED = 11
HELD_OUT_SEED = 12
# Held-out pushes per experiment: more where CV experiments have many test pushes.
HELD_OUT_COUNTS = {1: 300, 2: 200, 3: 200, 4: 200, 5: 200, 6: 300, 7: 200}
DEFAULT_SPEC = "default"


def tuning_pools(experiment_id: int) -> tuple[TrialPool, TrialPool]:
    """(training pool of seed 11, held-out pool of seed 12) mirroring an experiment's pools."""
    experiment = EXPERIMENTS[experiment_id]
    test = experiment.test if experiment.test is not None else experiment.train
    return replace(experiment.train, seed=TRAIN_SEED), replace(test, seed=HELD_OUT_SEED)


def _value(text: str) -> Any:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"None": None, "True": True, "False": False}.get(text, text)


def parse_spec(spec: str, method: str) -> dict[str, Any]:
    """'name=value,name=value' -> constructor overrides, checked against the method's constructor
    (make_predictor drops names it does not take; a study must not silently score the defaults)."""
    if spec == DEFAULT_SPEC:
        return {}
    accepted = set(inspect.signature(predictor_class(method).__init__).parameters) - {"self"}
    params = {}
    for item in spec.split(","):
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise ValueError(f"spec {spec!r}: expected name=value items, got {item!r}")
        if name not in accepted:
            raise ValueError(f"spec {spec!r}: {method} takes no {name!r} (it takes {', '.join(sorted(accepted))})")
        params[name] = _value(text)
    return params


def score_trials(method: str, params: dict[str, Any], train: list, test: list, allow_other_kind: bool = False):
    """(per-push E_av, mean E_f, seconds) of a predictor fitted on the train trials and run on the
    test trials' pushes."""
    start = time.perf_counter()
    predictor = make_predictor(method, **params).fit(train)
    predictions = predict_trials(predictor, test, allow_other_kind)
    evaluation = evaluate_predictions(test, [p.object_poses for p in predictions])
    per_push = [t["E_av"] for t in evaluation["per_trial"]]
    return per_push, evaluation["E_f"], time.perf_counter() - start


def score(method: str, params: dict[str, Any], train_dir: Path, test_dir: Path, train: int, test: int, kind: bool):
    """score_trials on the first `train` trials of train_dir and the first `test` of test_dir."""
    return score_trials(method, params, load_pool(train_dir, train), load_pool(test_dir, test), kind)


def summary(per_push: list[float], baseline: list[float], e_f: float, seconds: float) -> dict[str, float]:
    e, b = np.asarray(per_push), np.asarray(baseline)
    d = e - b
    return {
        "E_av": float(e.mean()),
        "E_av_se": float(e.std(ddof=1) / np.sqrt(len(e))),
        "median": float(np.median(e)),
        "E_f": float(e_f),
        "paired_difference": float(d.mean()),
        "paired_se": float(d.std(ddof=1) / np.sqrt(len(d))),
        "better_share": float(np.mean(d < 0)),
        "seconds": round(seconds, 1),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("specs", nargs="*", help='name=value[,name=value...] overrides, or "default"')
    parser.add_argument("--method", default="poe", help="predictor CLI method name (default poe)")
    parser.add_argument("--experiments", type=int, nargs="+", default=sorted(HELD_OUT_COUNTS))
    parser.add_argument("--train", type=int, default=1000, help="training pushes (first N of seed 11)")
    parser.add_argument("--held-out", type=int, default=None, help="held-out pushes (default per experiment)")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    unknown = sorted(set(args.experiments) - set(HELD_OUT_COUNTS))
    if unknown:
        parser.error(f"--experiments: no tuning pools for {unknown} (only Experiments 1-7)")
    specs = [DEFAULT_SPEC, *[s for s in dict.fromkeys(args.specs) if s != DEFAULT_SPEC]]
    try:
        params = {spec: parse_spec(spec, args.method) for spec in specs}
    except ValueError as error:
        parser.error(str(error))

    pools = {}
    for e in args.experiments:
        train_pool, test_pool = tuning_pools(e)
        held_out = args.held_out or HELD_OUT_COUNTS[e]
        pools[e] = (
            ensure_pool(train_pool, args.train, jobs=args.jobs),
            ensure_pool(test_pool, held_out, jobs=args.jobs),
            held_out,
        )
    tasks = [(spec, e) for e in args.experiments for spec in specs]
    outcomes = Parallel(n_jobs=args.jobs, return_as="generator")(
        delayed(score)(
            args.method,
            params[spec],
            pools[e][0],
            pools[e][1],
            args.train,
            pools[e][2],
            EXPERIMENTS[e].allow_other_kind,
        )
        for spec, e in tasks
    )
    done = {}
    for (spec, e), outcome in zip(tasks, outcomes):  # progress: each score as it arrives, in order
        done[(spec, e)] = outcome
        print(
            f"[{len(done)}/{len(tasks)}] Exp. {e} {spec}: E_av {np.mean(outcome[0]):.4f} ({outcome[2]:.0f} s)",
            flush=True,
        )
    report: dict[str, Any] = {"method": args.method, "train": args.train, "results": {}}
    per_push: dict[str, dict[str, list[float]]] = {}
    for spec in specs:
        report["results"][spec] = {}
        per_push[spec] = {}
        for e in args.experiments:
            errors, e_f, seconds = done[(spec, e)]
            row = summary(errors, done[(DEFAULT_SPEC, e)][0], e_f, seconds)
            report["results"][spec][str(e)] = row
            per_push[spec][str(e)] = errors
            print(
                f"Exp. {e} {spec}: E_av {row['E_av']:.4f} +- {row['E_av_se']:.4f} (median {row['median']:.4f}), "
                f"E_f {row['E_f']:.4f}; vs default {row['paired_difference']:+.4f} +- {row['paired_se']:.4f}, "
                f"better on {100 * row['better_share']:.0f} % ({row['seconds']:.0f} s)",
                flush=True,
            )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "study.json").write_text(json.dumps({**report, "per_push_E_av": per_push}, indent=1) + "\n")
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
