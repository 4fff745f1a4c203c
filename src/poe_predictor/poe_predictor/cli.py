"""`pushcell train`, `pushcell predict`, `pushcell evaluate` (entry-point group pushcell.commands).

- train --bags DIR [--method M] --out MODEL: learn from the full trials in DIR and save the model;
- predict --model MODEL --bag TRIAL --out PREDICTED: TRIAL is a trial bag or a directory of them;
  only the initial object pose, the shape and the finger trajectory are used. PREDICTED is a
  trial bag (or a directory of them under the same names) whose /object/pose holds the
  predicted poses at the /finger/pose stamps (the first the initial pose); every other topic
  is copied from the input;
- evaluate --model MODEL --bags DIR: E_av, E_f (Eqs. 5.27, 5.28) over the trials in DIR; the
  last output line is one JSON object with E_av, E_f and trials.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from poe_predictor.methods import DEFAULT_METHOD, UnknownMethodError, make_predictor, method_names
from poe_predictor.model_io import ModelFormatError, load_model, save_model
from poe_predictor.prediction import PredictionInputError
from pushcell_common.trial_bag import (
    FINGER_TOPIC,
    OBJECT_TOPIC,
    SHAPE_TOPIC,
    ExtraTopic,
    Trial,
    TrialFormatError,
    find_trial_bags,
    load_trials,
    read_trial,
    write_trial,
)


def _error(command: str, message: str) -> int:
    print(f"pushcell {command}: error: {message}", file=sys.stderr)
    return 2


# train


def register_train(subparsers: Any) -> None:
    p = subparsers.add_parser("train", help="learn a push predictor from trial bags and save it")
    p.add_argument("--bags", required=True, help="directory of trial bags (full object trajectories)")
    p.add_argument("--method", default=DEFAULT_METHOD, help=f"one of {', '.join(method_names())}")
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    p.add_argument("--temperature", type=float, default=None, help="Boltzmann temperature (physics, physics_poe)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--bandwidth-scale", type=float, default=None, help="KDE bandwidth scale (PoE methods)")
    p.add_argument("--max-trials", type=int, default=None, help="use only the first N trials")
    p.add_argument("--no-cache", action="store_true", help="do not write the trials' npz cache beside the bags")
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    try:
        predictor = make_predictor(
            args.method, temperature=args.temperature, seed=args.seed, bandwidth_scale=args.bandwidth_scale
        )
    except UnknownMethodError as exc:
        return _error("train", str(exc))
    try:
        trials = load_trials(args.bags, use_cache=not args.no_cache)
    except (TrialFormatError, OSError) as exc:
        return _error("train", str(exc))
    if args.max_trials is not None:
        trials = trials[: args.max_trials]
    if not trials:
        return _error("train", f"{args.bags}: no trial bags")
    start = time.perf_counter()
    try:
        predictor.fit(trials)
    except ValueError as exc:
        return _error("train", str(exc))
    seconds = time.perf_counter() - start
    path = save_model(args.out, predictor)
    print(json.dumps({"model": str(path), "method": args.method, "trials": len(trials), "fit_seconds": seconds}))
    return 0


# predict


def _extra_topics(path: Path) -> list[ExtraTopic]:
    """Every topic of a bag other than the trial topics, as raw CDR copies."""
    from rosbags.rosbag2 import Reader

    extras: dict[int, ExtraTopic] = {}
    with Reader(path) as reader:
        for conn in reader.connections:
            if conn.topic in (FINGER_TOPIC, OBJECT_TOPIC, SHAPE_TOPIC):
                continue
            extras[conn.id] = ExtraTopic(
                conn.topic, conn.msgtype, [], raw=True, msgdef=conn.msgdef.data, rihs01=conn.digest
            )
        wanted = [c for c in reader.connections if c.id in extras]
        if wanted:
            for conn, timestamp, raw in reader.messages(connections=wanted):
                extras[conn.id].messages.append((int(timestamp), bytes(raw)))
    return list(extras.values())


def predict_trial(predictor: Any, trial: Trial, num_modes: int = 0) -> Trial:
    """A trial whose object poses are the prediction at the finger stamps (the first the initial pose)."""
    prediction = predictor.predict(
        trial.shape, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses, num_modes=num_modes
    )
    return Trial(
        shape=trial.shape,
        finger_stamps_ns=trial.finger_stamps_ns,
        finger_poses=trial.finger_poses,
        object_stamps_ns=trial.finger_stamps_ns,
        object_poses=np.asarray(prediction.object_poses, float),
        name=trial.name,
    )


def register_predict(subparsers: Any) -> None:
    p = subparsers.add_parser("predict", help="predict pushes open loop from a model into trial bags")
    p.add_argument("--model", required=True)
    p.add_argument("--bag", required=True, help="a trial bag or a directory of trial bags")
    p.add_argument("--out", required=True, help="predicted trial bag (or directory) to write")
    p.set_defaults(func=_cmd_predict)


def _cmd_predict(args: argparse.Namespace) -> int:
    try:
        predictor = load_model(args.model)
    except ModelFormatError as exc:
        return _error("predict", str(exc))
    source = Path(args.bag)
    out = Path(args.out)
    try:
        bags = find_trial_bags(source)
    except TrialFormatError as exc:
        return _error("predict", str(exc))
    if not bags:
        return _error("predict", f"{source}: no trial bags")
    single = bags == [source]
    targets = [out] if single else [out / b.name for b in bags]
    existing = [str(t) for t in targets if t.exists()]
    if existing:
        return _error("predict", f"{existing[0]}: already exists")
    steps = 0
    start = time.perf_counter()
    for bag, target in zip(bags, targets):
        try:
            trial = read_trial(bag)
            predicted = predict_trial(predictor, trial)
        except (TrialFormatError, PredictionInputError, ValueError) as exc:
            return _error("predict", f"{bag}: {exc}")
        write_trial(target, predicted, extra_topics=_extra_topics(bag))
        steps += len(trial.finger_poses)
    seconds = time.perf_counter() - start
    print(json.dumps({"predicted": len(bags), "out": str(out), "steps": steps, "seconds": seconds}))
    return 0


# evaluate


def register_evaluate(subparsers: Any) -> None:
    p = subparsers.add_parser("evaluate", help="E_av and E_f of a model on trial bags (last line JSON)")
    p.add_argument("--model", required=True)
    p.add_argument("--bags", required=True, help="directory of trial bags with full object trajectories")
    p.add_argument("--points", type=int, default=1000, help="points attached to the object (Sec. 5.4.1.3)")
    p.add_argument("--no-cache", action="store_true", help="do not write the trials' npz cache beside the bags")
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from poe_predictor.metrics import evaluate_predictor

    try:
        predictor = load_model(args.model)
        trials = load_trials(args.bags, use_cache=not args.no_cache)
    except (ModelFormatError, TrialFormatError, OSError) as exc:
        return _error("evaluate", str(exc))
    if not trials:
        return _error("evaluate", f"{args.bags}: no trial bags")
    try:
        result = evaluate_predictor(predictor, trials, num_points=args.points)
    except (PredictionInputError, ValueError) as exc:
        return _error("evaluate", str(exc))
    steps = sum(len(t.finger_poses) - 1 for t in trials)
    summary = {
        "E_av": float(result["E_av"]),
        "E_f": float(result["E_f"]),
        "trials": int(result["trials"]),
        "method": predictor.method,
        "ms_per_step": 1000.0 * float(result.get("seconds", 0.0)) / max(steps, 1),
    }
    print(json.dumps(summary))
    return 0
