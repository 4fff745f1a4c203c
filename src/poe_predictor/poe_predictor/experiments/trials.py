"""Trial pools on disk: generated once by `pushcell sim pushes` (a subprocess: the experiments meet
the simulator only through its CLI and its trial bags) and cached under
`cache/trials/<scenario>-<physics>-<seed>-<count>-sim<version>/` at the repository root.

Trial i of a (scenario, seed) does not depend on the count, so a cached pool with more trials
serves any smaller request (its first `count` trials). The simulation version (`pushcell sim
version`, recorded in each pool's pushes.json) changes whenever the simulator would write other
trials, so pools of an older simulator are never reused: they are left alone and regenerated.

A tracked pool (TrialPool.tracked) is cached as `...-sim<version>-tracked<W>x<H>-tracker<T>/`:
generated with the camera's images into a scratch directory, tracked from there by `pushcell
track` (a subprocess: object_tracker's CLI) into the pool directory, the images deleted
afterwards. T is the tracker version (`pushcell track --version`, recorded in pushes.json's
"tracking" section): pools tracked by another tracker are not reused either.
"""

from __future__ import annotations

import functools
import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

from poe_predictor.experiments.definitions import TrialPool
from pushcell_common.cli import VersionQueryError, pushcell_command, query_version
from pushcell_common.trial_bag import Trial, load_trials


class TrialGenerationError(RuntimeError):
    """`pushcell sim pushes` failed; the message carries its error output."""


def repository_root() -> Path:
    """The checkout this package lives in (src/poe_predictor/poe_predictor/experiments -> root)."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / ".git").exists():
            return parent
    return Path.cwd()


def default_cache_dir() -> Path:
    env = os.environ.get("PUSHCELL_TRIAL_CACHE")
    return Path(env) if env else repository_root() / "cache" / "trials"


def shape_file(name: str) -> Path:
    """share/sim_bridge/config/<name>.yaml (the sim's own shape files), via the ament index."""
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory("sim_bridge")) / "config" / f"{name}.yaml"
        if path.exists():
            return path
    except Exception:  # noqa: BLE001 - fall back to the source tree
        pass
    path = repository_root() / "src" / "sim_bridge" / "config" / f"{name}.yaml"
    if not path.exists():
        raise FileNotFoundError(f"shape: no sim_bridge config {name}.yaml")
    return path


@functools.lru_cache(maxsize=1)
def simulator_version() -> str:
    """The simulation version of the installed simulator (`pushcell sim version`, asked once)."""
    try:
        return query_version("sim", "version")
    except VersionQueryError as exc:
        raise TrialGenerationError(str(exc)) from exc


@functools.lru_cache(maxsize=1)
def tracker_version() -> str:
    """The installed vision tracker's version (`pushcell track --version`, asked once)."""
    try:
        return query_version("track", "--version")
    except VersionQueryError as exc:
        raise TrialGenerationError(str(exc)) from exc


def _tracked_suffix(pool: TrialPool, tracker: str | None) -> str:
    if not pool.tracked:
        return ""
    if tracker is None:
        raise ValueError(f"pool {pool.scenario}-{pool.physics}-{pool.seed}: a tracked pool needs the tracker version")
    return f"-tracked{pool.camera_size[0]}x{pool.camera_size[1]}-tracker{tracker}"


def pool_dir_name(pool: TrialPool, count: int, sim_version: str, tracker: str | None = None) -> str:
    """The cache directory name; tracker: the tracker version (tracked pools only)."""
    suffix = _tracked_suffix(pool, tracker)
    return f"{pool.scenario}-{pool.physics}-{pool.seed}-{count}-sim{sim_version}{suffix}"


def _pool_meta(directory: Path) -> dict:
    try:
        meta = json.loads((Path(directory) / "pushes.json").read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def pool_sim_version(directory: Path) -> str | None:
    """The simulation version a pool's pushes.json records (None: unreadable or not recorded)."""
    version = _pool_meta(directory).get("sim_version")
    return None if version is None else str(version)


def pool_tracker_version(directory: Path) -> str | None:
    """The tracker version a tracked pool's pushes.json records (None: not recorded)."""
    tracking = _pool_meta(directory).get("tracking")
    version = tracking.get("tracker_version") if isinstance(tracking, dict) else None
    return None if version is None else str(version)


TRACKING_SUMMARY_KEYS = ("pos_err_mm_mean", "pos_err_mm_max", "rot_err_deg_mean", "rot_err_deg_max")


def pool_provenance(directory: str | Path) -> dict:
    """What a pool's pushes.json says about how it was made, for results.json: its name, simulation
    version, trial count, the machine that simulated it and, if tracked, the tracker's version,
    machine and error against the simulator's ground truth (means and worst frame over the pool,
    and how many trials had a frame more than 10 mm off), and how many trials it re-detected. None
    where pushes.json does not say (pools made before d209399 record no machine)."""
    meta = _pool_meta(Path(directory))
    out: dict = {
        "name": Path(directory).name,
        "sim_version": meta.get("sim_version"),
        "count": meta.get("count"),
        "machine": meta.get("machine"),
    }
    tracking = meta.get("tracking")
    if isinstance(tracking, dict):
        rows = [t.get("tracking") for t in meta.get("trials", []) if isinstance(t, dict)]
        maxima = [r["pos_err_mm_max"] for r in rows if isinstance(r, dict) and "pos_err_mm_max" in r]
        out["tracking"] = {
            "tracker_version": tracking.get("tracker_version"),
            "machine": tracking.get("machine"),
            **{key: tracking.get(key) for key in TRACKING_SUMMARY_KEYS},
            "trials_with_a_frame_over_10mm": sum(1 for m in maxima if m > 10.0) if maxima else None,
            "trials_redetected": tracking.get("trials_redetected"),  # what a cell sees without ground truth
        }
    return out


def other_machine(pool_machine: dict | None, machine: dict) -> bool:
    """Whether a pool's recorded machine differs from this one in what decides the last bits (CPU
    model, numpy's SIMD paths, NPY_DISABLE_CPU_FEATURES); False when the pool records none."""
    if not isinstance(pool_machine, dict):
        return False
    keys = ("cpu_model", "numpy_simd_dispatch", "npy_disable_cpu_features")
    return any(pool_machine.get(k) != machine.get(k) for k in keys)


def pool_notes(pool: dict, machine: dict) -> list[str]:
    """The table's notes on a pool (pool_provenance): made on another machine than `machine`, and
    a tracked pool's error against the ground truth."""
    notes = []
    made = [("simulated", pool.get("machine"))]
    tracking = pool.get("tracking")
    if tracking:
        made.append(("tracked", tracking.get("machine")))
    for verb, other in made:
        if other_machine(other, machine):
            notes.append(
                f"{pool['name']}: {verb} on another machine ({other.get('cpu_model')}, numpy SIMD "
                f"{other.get('numpy_simd_dispatch')}): its trials may differ from this machine's in the last bits"
            )
    if tracking and all(tracking.get(k) is not None for k in TRACKING_SUMMARY_KEYS):
        notes.append(
            f"{pool['name']}: tracked poses against the simulator's ground truth: mean "
            f"{tracking['pos_err_mm_mean']:.2f} mm, {tracking['rot_err_deg_mean']:.2f} deg; worst frame "
            f"{tracking['pos_err_mm_max']:.1f} mm, {tracking['rot_err_deg_max']:.1f} deg; "
            f"{tracking['trials_with_a_frame_over_10mm']} trial(s) with a frame more than 10 mm off"
        )
    return notes


def find_cached_pool(
    cache: Path, pool: TrialPool, count: int, sim_version: str, tracker: str | None = None
) -> Path | None:
    """The smallest complete cached pool of this scenario/physics/seed with >= count trials made
    by simulation version sim_version (and, if tracked, by tracker version `tracker`), named so and
    recorded so in its pushes.json."""
    if not cache.is_dir():
        return None
    prefix = rf"{re.escape(pool.scenario)}-{re.escape(pool.physics)}-{pool.seed}"
    suffix = re.escape(_tracked_suffix(pool, tracker))
    pattern = re.compile(rf"^{prefix}-(\d+)-sim{re.escape(str(sim_version))}{suffix}$")
    best: tuple[int, Path] | None = None
    for entry in cache.iterdir():
        m = pattern.match(entry.name)
        if not m or int(m.group(1)) < count or pool_sim_version(entry) != str(sim_version):
            continue
        if pool.tracked and pool_tracker_version(entry) != str(tracker):
            continue
        if best is None or int(m.group(1)) < best[0]:
            best = (int(m.group(1)), entry)
    return best[1] if best else None


def ensure_pool(pool: TrialPool, count: int, cache: Path | None = None, jobs: int = 1, log=print) -> Path:
    """The directory of a cached pool with >= count trials of the installed simulator's version,
    generating it if needed."""
    cache = Path(cache) if cache else default_cache_dir()
    version = simulator_version()
    tracker = tracker_version() if pool.tracked else None
    found = find_cached_pool(cache, pool, count, version, tracker)
    if found is not None:
        return found
    cache.mkdir(parents=True, exist_ok=True)
    final = cache / pool_dir_name(pool, count, version, tracker)
    partial = cache / (final.name + f".partial-{os.getpid()}")
    if partial.exists():
        shutil.rmtree(partial)
    # A tracked pool's bags with images go to a scratch directory first.
    generated = cache / (final.name + f".images-{os.getpid()}") if pool.tracked else partial
    if generated.exists():
        shutil.rmtree(generated)
    command = [
        *pushcell_command(),
        "sim",
        "pushes",
        "--shape",
        str(shape_file(pool.shape)),
        "--scenario",
        pool.scenario,
        "--count",
        str(count),
        "--seed",
        str(pool.seed),
        "--out",
        str(generated),
        "--jobs",
        str(max(1, jobs)),
        "--physics",
        pool.physics,
    ]
    if pool.tracked:
        command += ["--camera-size", f"{pool.camera_size[0]}x{pool.camera_size[1]}"]
    log(f"generating {count} trials: {' '.join(command[1:])}")
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        shutil.rmtree(generated, ignore_errors=True)
        raise TrialGenerationError(f"pushcell sim pushes failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    if pool.tracked:
        _track_pool(generated, partial, jobs, log)
    if pool.tracked and pool_tracker_version(partial) != tracker:
        shutil.rmtree(partial, ignore_errors=True)
        raise TrialGenerationError(
            f"pushcell track recorded tracker version {pool_tracker_version(partial)!r}, "
            f"`pushcell track --version` said {tracker!r}"
        )
    written = pool_sim_version(partial)
    if written != version:
        shutil.rmtree(partial, ignore_errors=True)
        raise TrialGenerationError(
            f"pushcell sim pushes wrote simulation version {written!r}, `pushcell sim version` said {version!r}"
        )
    try:
        partial.rename(final)
    except OSError:  # another process finished the same pool first
        shutil.rmtree(partial, ignore_errors=True)
    log(f"  {count} trials in {time.perf_counter() - start:.0f} s -> {final}")
    return final


def _track_pool(images: Path, out: Path, jobs: int, log) -> None:
    """`pushcell track images --out out`, then delete images (also when tracking fails)."""
    command = [*pushcell_command(), "track", str(images), "--out", str(out), "--jobs", str(max(1, jobs))]
    log(f"tracking: {' '.join(command[1:])}")
    try:
        done = subprocess.run(command, capture_output=True, text=True)
    finally:
        shutil.rmtree(images, ignore_errors=True)
    if done.returncode != 0:
        shutil.rmtree(out, ignore_errors=True)
        raise TrialGenerationError(f"pushcell track failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    log(f"  {done.stdout.strip()}")


@functools.lru_cache(maxsize=16)
def _load_all(directory: str) -> tuple[Trial, ...]:
    return tuple(load_trials(directory))


def load_pool(directory: str | Path, count: int) -> list[Trial]:
    """The first `count` trials (by bag name) of a cached pool (loaded once per process)."""
    trials = _load_all(str(directory))
    if len(trials) < count:
        raise ValueError(f"{directory}: {len(trials)} trials, {count} requested")
    return list(trials[:count])  # load_trials keeps find_trial_bags' sorted order: trial_0000, ...


def implausible_trials(directory: str | Path, count: int, max_travel: float = 1.0) -> list[str]:
    """Names of trials whose object ends more than max_travel metres from its start or below the
    table (a simulator blow-up); reported in the notes, never dropped silently."""
    bad = []
    for trial in load_pool(directory, count):
        poses = trial.object_poses
        travel = float(((poses[-1, :3] - poses[0, :3]) ** 2).sum() ** 0.5)
        if travel > max_travel or float(poses[:, 2].min()) < -0.05:
            bad.append(f"{trial.name} ({travel:.2f} m)")
    return bad
