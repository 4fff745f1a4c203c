"""Planning and running the work units of the experiments: one unit = (experiment, method,
training size, fold): fit on the fold's training trials, predict every trial of the fold's test
set open loop (initial object pose, shape and finger trajectory only), score it with Eqs.
5.25-5.28. Units run on local cores (joblib) or on a Dask cluster; each unit loads its trials from
the cached pool directories, so workers need only the shared file system.

Models are fitted once per (method, hyper-parameters, seed, training pool, training trials): a
unit saves its model (model_io, npz + JSON) under the run's model directory, and a later unit with
the same key loads it instead of fitting again (Experiments 1, 4 and 5 learn on the same folds of
the same pool). A worker that cannot see the directory just fits.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from poe_predictor.cross_validation import k_fold_splits
from poe_predictor.experiments.definitions import METHODS, Experiment, MethodVariant
from poe_predictor.methods import make_predictor
from poe_predictor.model_io import ModelFormatError, load_model, save_model
from poe_predictor.prediction import predict_trials


@dataclass(frozen=True)
class Unit:
    """One fit + predictions; everything a worker needs, as plain values."""

    experiment: int
    method: str  # table name (METHODS key)
    size: int
    fold: int
    train_dir: str
    train_count: int
    train_idx: tuple[int, ...]
    test_dir: str
    test_count: int
    test_idx: tuple[int, ...]
    seed: int
    num_points: int
    render_trial: int  # index into test_idx whose poses are returned for the picture, -1 = none
    allow_other_kind: bool = False  # predict test objects of another kind than the training's (Exp. 5)
    model_dir: str = ""  # where fitted models are shared between units ("" = never saved)
    physics_weights: tuple[tuple[str, float], ...] = ()  # the experiment's C_* for the simplified physics


def fold_splits(
    experiment: Experiment, train_count: int, test_count: int, folds: int, seed: int = 0
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(training indices, test indices) of each fold (definitions module docstring): one pool
    partitioned into the folds, or, with a separate test pool, fold k's test trials of that pool
    and the training pool without its fold k (both partitioned with the same seed)."""
    if experiment.test is None:
        return k_fold_splits(train_count, folds, seed)
    train_splits = k_fold_splits(train_count, folds, seed)
    test_splits = k_fold_splits(test_count, folds, seed)
    return [(tr, te) for (tr, _), (_, te) in zip(train_splits, test_splits)]


def plan_units(
    experiment: Experiment,
    train_dir: str,
    train_count: int,
    test_dir: str,
    test_count: int,
    folds: int,
    methods: list[str],
    seed: int = 0,
    num_points: int = 500,
    sizes: list[int] | None = None,
    model_dir: str = "",
    curve_folds: int | None = None,
) -> tuple[list[Unit], list[int]]:
    """Units of one experiment and the effective training sizes (see definitions module docstring):
    the largest size on every fold, smaller sizes on the first curve_folds folds (default the
    experiment's; at least one)."""
    splits = fold_splits(experiment, train_count, test_count, folds, seed)
    n_train = min(len(tr) for tr, _ in splits)
    wanted = list(sizes if sizes is not None else experiment.sizes)
    if wanted:
        eff = sorted({s for s in wanted if s < n_train} | {n_train})
        if len(eff) < 2 and n_train >= 2:
            eff = [max(1, n_train // 2), n_train]
    else:
        eff = [n_train]
    curve_folds = max(1, experiment.curve_folds if curve_folds is None else curve_folds)
    units = []
    for fold, (train_idx, test_idx) in enumerate(splits):
        order = np.random.default_rng([seed, fold]).permutation(train_idx)
        for size in eff if fold < curve_folds else eff[-1:]:
            for method in methods:
                units.append(
                    Unit(
                        experiment=experiment.id,
                        method=method,
                        size=int(size),
                        fold=fold,
                        train_dir=train_dir,
                        train_count=train_count,
                        train_idx=tuple(int(i) for i in np.sort(order[:size])),
                        test_dir=test_dir,
                        test_count=test_count,
                        test_idx=tuple(int(i) for i in test_idx),
                        seed=seed,
                        num_points=num_points,
                        render_trial=0 if fold == 0 and size == eff[-1] else -1,
                        allow_other_kind=experiment.allow_other_kind,
                        model_dir=model_dir,
                        physics_weights=experiment.physics_weights,
                    )
                )
    return units, eff


def _digest(document: dict) -> str:
    return hashlib.sha256(json.dumps(document, sort_keys=True).encode()).hexdigest()[:32]


def unit_key(unit: Unit) -> str:
    """What determines a unit's result (everything but where models are shared)."""
    document = {k: v for k, v in asdict(unit).items() if k != "model_dir"}
    document["train_dir"] = Path(unit.train_dir).name
    document["test_dir"] = Path(unit.test_dir).name
    return _digest(document)


class UnitStore:
    """Finished units' results, one JSON file each (written as they arrive), so that an interrupted
    run resumes where it stopped (`pushcell experiment --resume`). Failed units are not kept.

    The store also keeps each experiment's wall time summed over the invocations that worked on it
    (walls.json): begin(experiment) starts this invocation's clock, every saved unit and finish()
    record earlier + elapsed, so a run resumed after a crash still reports the time its experiments
    took (an invocation's time after its last stored unit is lost with it).
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self._clock: tuple[int, float, float] | None = None  # (experiment, earlier wall, start)
        self._recorded: dict[int, float] = {}  # walls.json as last written

    def walls(self) -> dict[int, float]:
        """Accumulated wall seconds per experiment ({} when none recorded or the file is unreadable)."""
        try:
            data = json.loads((self.directory / "walls.json").read_text())
            return {int(k): float(v) for k, v in data.items()}
        except (OSError, ValueError, TypeError, AttributeError):
            return {}

    def code(self) -> str | None:
        """The commit recorded by the invocation that started the store (None: none recorded)."""
        try:
            return str(json.loads((self.directory / "code.json").read_text())["commit"])
        except (OSError, ValueError, TypeError, KeyError):
            return None

    def claim(self, commit: str) -> None:
        """Record the code of this invocation; refuse a store that other code started, since unit
        keys name the inputs of a unit but not the code that computes it."""
        recorded = self.code()
        if recorded is not None and recorded != commit:
            raise ValueError(
                f"{self.directory}: its units were computed by commit {recorded}, this code is {commit}; "
                "run without --resume, or resume from that commit (scripts/experiment_snapshot.sh)"
            )
        self._write(self.directory / "code.json", json.dumps({"commit": commit}))

    def begin(self, experiment: int) -> None:
        self._recorded = self.walls()  # read once: only this invocation writes it from now on
        self._clock = (experiment, self._recorded.get(experiment, 0.0), time.perf_counter())

    def finish(self) -> float:
        """Record and return the running experiment's accumulated wall (s)."""
        wall = self._record()
        self._clock = None
        return wall

    def _record(self) -> float:
        if self._clock is None:
            return 0.0
        experiment, earlier, start = self._clock
        wall = earlier + time.perf_counter() - start
        self._recorded[experiment] = wall
        self._write(self.directory / "walls.json", json.dumps({str(k): v for k, v in sorted(self._recorded.items())}))
        return wall

    def _write(self, path: Path, text: str) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        temporary = path.with_suffix(f".tmp-{os.getpid()}")
        temporary.write_text(text)
        temporary.replace(path)  # atomic: a crash leaves the old file or none

    def path(self, unit: Unit) -> Path:
        return self.directory / f"exp{unit.experiment}-{unit.method.replace(':', '_')}-{unit_key(unit)}.json"

    def load(self, unit: Unit) -> dict[str, Any] | None:
        """The stored result of this unit, None when absent, unreadable or of another unit."""
        try:
            result = json.loads(self.path(unit).read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(result, dict) or result.get("unit_key") != unit_key(unit) or result.get("error"):
            return None
        return result

    def save(self, unit: Unit, result: dict[str, Any]) -> None:
        if result.get("error"):
            return
        self._write(self.path(unit), json.dumps(result | {"unit_key": unit_key(unit)}))
        self._record()


PHYSICS_METHODS = ("physics", "physics_poe")


def predictor_params(unit: Unit, variant: MethodVariant) -> dict[str, Any]:
    """The variant's hyper-parameters, with the experiment's C_* for the simplified physics."""
    params = dict(variant.params)
    if variant.method in PHYSICS_METHODS and unit.physics_weights:
        from poe_predictor.physics import EnergyWeights

        params["weights"] = asdict(EnergyWeights()) | dict(unit.physics_weights)
    return params


def model_key(unit: Unit, variant: MethodVariant) -> str:
    """What determines a fitted model: method, hyper-parameters, seed, training pool and trials."""
    document = {
        "method": variant.method,
        "params": predictor_params(unit, variant),
        "seed": unit.seed,
        "train": Path(unit.train_dir).name,
        "train_count": unit.train_count,
        "train_idx": list(unit.train_idx),
    }
    return _digest(document)


def fitted_predictor(unit: Unit, variant: MethodVariant, train_pool: list) -> tuple[Any, bool]:
    """(the unit's fitted predictor, whether it was loaded from the run's model directory)."""
    path = Path(unit.model_dir) / f"{variant.method}-{model_key(unit, variant)}.npz" if unit.model_dir else None
    if path is not None and path.is_file():
        try:
            return load_model(path, expected_method=variant.method), True
        except ModelFormatError:
            pass  # e.g. a half-written file of a crashed run: fit again
    predictor = make_predictor(variant.method, seed=unit.seed, **predictor_params(unit, variant)).fit(
        [train_pool[i] for i in unit.train_idx]
    )
    if path is not None:
        try:
            save_model(path, predictor)
        except OSError:
            pass  # a worker without the shared directory
    return predictor, False


def run_unit(unit: Unit) -> dict[str, Any]:
    """Fit and predict one unit; never raises: a failure is reported in "error"."""
    from poe_predictor.experiments.trials import load_pool
    from poe_predictor.metrics import trajectory_errors

    result: dict[str, Any] = {
        "experiment": unit.experiment,
        "method": unit.method,
        "size": unit.size,
        "fold": unit.fold,
        "per_trial": [],
        "fit_s": 0.0,
        "model_reused": False,
        "predict_s": 0.0,
        "error": None,
        "render": None,
        "worker": _where(),
    }
    try:
        train_pool = load_pool(unit.train_dir, unit.train_count)
        test_pool = load_pool(unit.test_dir, unit.test_count)
        test = [test_pool[i] for i in unit.test_idx]
        variant = METHODS[unit.method]
        start = time.perf_counter()
        if variant.method == "sim_nominal":
            # The nominal physics engine's trajectory of the same sampled push (same seed and index).
            predictor = None
        else:
            predictor, result["model_reused"] = fitted_predictor(unit, variant, train_pool)
        result["fit_s"] = time.perf_counter() - start
        start = time.perf_counter()
        predictions = None if predictor is None else predict_trials(predictor, test, unit.allow_other_kind)
        for k, (index, trial) in enumerate(zip(unit.test_idx, test)):
            if predictions is not None:
                predicted = np.asarray(predictions[k].object_poses, dtype=float)
                finger_gap = None
            else:
                replay = train_pool[index]
                if len(replay.object_poses) != len(trial.object_poses):
                    raise ValueError(
                        f"sim_nominal: trial {trial.name} has {len(trial.object_poses)} steps, nominal "
                        f"{len(replay.object_poses)}"
                    )
                predicted = np.asarray(replay.object_poses, dtype=float)
                finger_gap = float(np.abs(replay.finger_poses[:, :3] - trial.finger_poses[:, :3]).max())
            errs = trajectory_errors(trial.object_poses, predicted, trial.shape, num_points=unit.num_points, seed=0)
            row = {
                "name": trial.name,
                "E_av": float(errs["E_av"]),
                "E_f": float(errs["E_f"]),
                "E_av_m": float(errs["E_av_m"]),
                "E_f_m": float(errs["E_f_m"]),
                "range_m": float(errs["R_t"][-1]),
            }
            if finger_gap is not None:
                row["finger_gap_m"] = finger_gap
            result["per_trial"].append(row)
            if k == unit.render_trial:
                result["render"] = {
                    "trial": trial.name,
                    "shape": trial.shape.to_dict(),
                    "finger": np.asarray(trial.finger_poses, dtype=float).tolist(),
                    "truth": np.asarray(trial.object_poses, dtype=float).tolist(),
                    "predicted": predicted.tolist(),
                }
        result["predict_s"] = time.perf_counter() - start
    except Exception as exc:  # noqa: BLE001 - a failing method must not stop the other units
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["traceback"] = traceback.format_exc(limit=4)
    return result


def _where() -> str:
    """The Dask worker address running this unit, else the local process id."""
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


class Progress:
    """Plain-text progress bar (one line per finished unit, to stderr)."""

    def __init__(self, total: int, label: str, stream=None, width: int = 30) -> None:
        self.total, self.label, self.width = max(total, 1), label, width
        self.stream = stream or sys.stderr  # looked up now: tests and callers may redirect stderr
        self.done = 0
        self.start = time.perf_counter()

    def update(self, text: str = "") -> None:
        self.done += 1
        frac = self.done / self.total
        elapsed = time.perf_counter() - self.start
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        bar = "#" * round(frac * self.width)
        self.stream.write(
            f"{self.label} [{bar:<{self.width}}] {self.done}/{self.total} {frac:4.0%} "
            f"{elapsed:5.0f} s elapsed, eta {eta:4.0f} s  {text}\n"
        )
        self.stream.flush()


def _describe(result: dict[str, Any]) -> str:
    tag = f"exp {result['experiment']} {result['method']} n={result['size']} fold {result['fold']}"
    if result["error"]:
        return tag + f" FAILED: {result['error'][:120]}"
    if result["per_trial"]:
        return tag + f" E_av {np.mean([t['E_av'] for t in result['per_trial']]):.4f}"
    return tag


def execute(
    units: list[Unit],
    jobs: int = 1,
    scheduler: str | None = None,
    label: str = "units",
    store: UnitStore | None = None,
) -> list[dict]:
    """Run units on joblib workers (jobs) or on the Dask scheduler at `scheduler`; results in unit
    order. With a store, units it already holds are not run again and new results are saved to it
    as they arrive."""
    progress = Progress(len(units), label)
    results: list[dict | None] = [None] * len(units)
    if store is not None:
        for i, unit in enumerate(units):
            results[i] = store.load(unit)
            if results[i] is not None:
                progress.update(_describe(results[i]) + " (stored)")
    todo = [i for i, r in enumerate(results) if r is None]

    def finished(i: int, res: dict) -> None:
        results[i] = res
        if store is not None:
            store.save(units[i], res)
        progress.update(_describe(res))

    if not todo:
        return [r for r in results if r is not None]
    if scheduler:
        from distributed import Client, as_completed

        with Client(scheduler, timeout="30s") as client:
            futures = client.map(run_unit, [units[i] for i in todo], pure=False)
            index = {f.key: i for i, f in zip(todo, futures)}
            for future in as_completed(futures):
                finished(index[future.key], future.result())
    elif jobs == 1:
        for i in todo:
            finished(i, run_unit(units[i]))
    else:
        from joblib import Parallel, delayed

        # Longest first would be better balanced; keep the planned order for reproducible logs.
        parallel = Parallel(n_jobs=jobs, return_as="generator_unordered")
        for i, res in parallel(delayed(_tagged)(i, units[i]) for i in todo):
            finished(i, res)
    return [r for r in results if r is not None]


def _tagged(i: int, unit: Unit) -> tuple[int, dict]:
    return i, run_unit(unit)
