"""`pushcell bench predictor`: prediction speed, memory and DE quality (last line one JSON object).

Data: simulated pushes of the standard polyflap (`pushcell sim pushes --scenario mixed`, the
thesis' Experiment 1), 1000 by default, cached under cache/ at the repository root (git-ignored)
and generated when missing if the sim CLI is installed; otherwise the synthetic planar push
scenario of poe_predictor.synthetic_pushes (the JSON says which under "data").
Figures, on one core (BLAS threads limited to 1):
- ms_per_step_median, ms_per_push_median (a push = 150 steps; wall clock) of poe, global, lwpr,
  physics on held-out pushes, cpu_ms_per_step_median (process CPU time, one thread: the
  single-core cost even when the machine is shared), and their E_av, E_f;
- realtime_factor of poe: seconds of push predicted per second of computing;
- peak_rss_mb: the process' peak resident memory;
- de_gap: fraction of contact steps (on the true trajectories of held-out pushes) where the
  optimiser's log product density is more than 1 % (of |log p|) below that of a 20x longer DE run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
CACHE = REPO / "cache"
TARGETS = {"poe_ms_per_step_median": 5.0, "peak_rss_mb": 2000.0, "de_gap": 0.05}


def _sim_available() -> bool:
    exe = shutil.which("pushcell") or str(Path(sys.executable).with_name("pushcell"))
    try:
        r = subprocess.run([exe, "sim", "pushes", "--help"], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def _shape_yaml() -> Path | None:
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory("sim_bridge")) / "config" / "standard_polyflap.yaml"
        return path if path.is_file() else None
    except Exception:
        return None


def load_bench_trials(count: int, seed: int = 7) -> tuple[list, str]:
    """(trials, description of the data)."""
    from pushcell_common.trial_bag import find_trial_bags, load_trials, read_trial

    directory = CACHE / f"poe_bench_polyflap_mixed_{count}"
    for other in sorted(CACHE.glob("poe_bench_polyflap_mixed_*")):
        # A complete larger set serves a smaller request (its first `count` trials).
        size = other.name.rsplit("_", 1)[-1]
        if size.isdigit() and int(size) >= count and (other / "pushes.json").is_file():
            directory = other
            break
    if not directory.exists() and _sim_available() and _shape_yaml() is not None:
        exe = shutil.which("pushcell") or str(Path(sys.executable).with_name("pushcell"))
        cmd = [exe, "sim", "pushes", "--shape", str(_shape_yaml()), "--scenario", "mixed", "--count", str(count)]
        cmd += ["--seed", str(seed), "--out", str(directory), "--jobs", "1"]
        print(f"bench predictor: generating {count} simulated pushes into {directory}", file=sys.stderr)
        subprocess.run(cmd, check=True, stdout=sys.stderr)
    if (directory / "pushes.json").is_file() and len(find_trial_bags(directory)) >= count:
        bags = find_trial_bags(directory)
        trials = load_trials(directory)[:count] if len(bags) == count else [read_trial(b) for b in bags[:count]]
        return trials, f"sim_bridge 'pushcell sim pushes --scenario mixed' x{len(trials)} (standard polyflap)"
    from poe_predictor.synthetic_pushes import generate_pushes

    return generate_pushes(count, seed=seed), f"SYNTHETIC planar pushes x{count} (sim trials not available)"


def _time_predictions(predictor, trials) -> dict:
    from poe_predictor.metrics import trajectory_errors

    per_push, per_step, cpu_step, errors = [], [], [], []
    for trial in trials:
        start, cpu = time.perf_counter(), time.process_time()
        prediction = predictor.predict(trial.shape, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses)
        seconds = time.perf_counter() - start
        steps = len(trial.finger_poses) - 1
        cpu_step.append(1000.0 * (time.process_time() - cpu) / steps)
        per_push.append(1000.0 * seconds * 150.0 / steps)
        per_step.append(1000.0 * seconds / steps)
        e = trajectory_errors(trial.object_poses, prediction.object_poses, trial.shape, num_points=300)
        errors.append((e["E_av"], e["E_f"]))
    err = np.mean(errors, axis=0)
    return {
        "ms_per_step_median": float(np.median(per_step)),
        "ms_per_push_median": float(np.median(per_push)),
        "cpu_ms_per_step_median": float(np.median(cpu_step)),
        "E_av": float(err[0]),
        "E_f": float(err[1]),
        "pushes": len(trials),
    }


def de_gap(predictor, trials, max_steps: int, seed: int = 0) -> dict:
    """Fraction of contact steps where the DE result is > 1 % below a 20x longer DE run."""
    from poe_predictor import representation as rep
    from poe_predictor.experts import StepContext

    longer = type(predictor).from_state(*predictor.get_state())
    longer.generations = predictor.generations * 20
    contexts = []
    for trial in trials:
        a = rep.as_matrices(trial.finger_poses)
        b = rep.as_matrices(trial.object_poses)
        start = rep.split_contact_phase(trial)
        contexts += [StepContext(trial.shape, b[t], a[t], a[t + 1]) for t in range(start, len(a) - 1)]
    rng = np.random.default_rng(seed)
    if len(contexts) > max_steps:
        contexts = [contexts[i] for i in np.sort(rng.choice(len(contexts), max_steps, replace=False))]
    gaps, diffs = [], []
    for i, context in enumerate(contexts):
        product = predictor.step_product(context)
        if product is None:
            continue
        _, fast, _ = predictor.maximise(product, np.random.default_rng([seed, i]))
        _, slow, _ = longer.maximise(product, np.random.default_rng([seed, i, 1]))
        diffs.append(slow - fast)
        gaps.append(slow - fast > 0.01 * max(abs(slow), 1e-12))
    return {
        "de_gap": float(np.mean(gaps)) if gaps else float("nan"),
        "de_gap_steps": len(gaps),
        "de_log_density_shortfall_median": float(np.median(diffs)) if diffs else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pushcell bench predictor")
    parser.add_argument("--quick", action="store_true", help="200 trials, few test pushes")
    parser.add_argument("--trials", type=int, default=None, help="training + test trials (default 1000)")
    parser.add_argument("--test", type=int, default=None, help="held-out pushes (default 20, quick 5)")
    parser.add_argument("--methods", default="poe,global,lwpr,physics")
    args = parser.parse_args(argv)
    count = args.trials or (1000 if not args.quick else 200)
    n_test = args.test or (5 if args.quick else 20)

    from threadpoolctl import threadpool_limits

    from poe_predictor.methods import make_predictor

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    results: dict = {"benchmark": "predictor", "quick": bool(args.quick)}
    with threadpool_limits(1):
        trials, data = load_bench_trials(count)
        results["data"] = data
        # The held-out pushes: the last n_test among those in which the object moves.
        moving = [t for t in trials if np.linalg.norm(t.object_poses[-1, :3] - t.object_poses[0, :3]) > 0.01]
        test = moving[-n_test:]
        names = {t.name for t in test}
        train = [t for t in trials if t.name not in names]
        results["train_trials"], results["test_pushes"] = len(train), len(test)
        models = {}
        for method in args.methods.split(","):
            start = time.perf_counter()
            try:
                model = make_predictor(method).fit(train)
            except Exception as exc:
                results[method] = {"error": f"{type(exc).__name__}: {exc}"}
                continue
            fit_s = time.perf_counter() - start
            subset = test if method != "physics" else test[: max(2, n_test // 4)]
            results[method] = {"fit_s": fit_s, **_time_predictions(model, subset)}
            models[method] = model
            print(f"bench predictor: {method}: {json.dumps(results[method])}", file=sys.stderr)
        if "poe" in models:
            poe = results["poe"]
            results["realtime_factor"] = (150 / 15.0) / (poe["ms_per_push_median"] / 1000.0)
            results["realtime_factor_cpu"] = (150 / 15.0) / (poe["cpu_ms_per_step_median"] * 150 / 1000.0)
            results.update(de_gap(models["poe"], test, max_steps=60 if args.quick else 300))
    results["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    results["load_average_1min"] = os.getloadavg()[0]  # a shared machine inflates the wall-clock figures
    results["cpu_count"] = os.cpu_count()
    for method in ("poe", "global", "lwpr", "physics"):
        if isinstance(results.get(method), dict) and "ms_per_step_median" in results[method]:
            results[f"{method}_ms_per_step_median"] = results[method]["ms_per_step_median"]
            results[f"{method}_ms_per_push_median"] = results[method]["ms_per_push_median"]
            results[f"{method}_cpu_ms_per_step_median"] = results[method]["cpu_ms_per_step_median"]
    results["targets"] = TARGETS
    results["targets_met"] = {
        "poe_ms_per_step_median": results.get("poe_ms_per_step_median", float("inf"))
        <= TARGETS["poe_ms_per_step_median"],
        "poe_cpu_ms_per_step_median": results.get("poe_cpu_ms_per_step_median", float("inf"))
        <= TARGETS["poe_ms_per_step_median"],
        "peak_rss_mb": results["peak_rss_mb"] <= TARGETS["peak_rss_mb"],
        "de_gap": results.get("de_gap", float("inf")) <= TARGETS["de_gap"],
    }
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
