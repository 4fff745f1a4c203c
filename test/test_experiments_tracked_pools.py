"""Tracked trial pools of the 'real' experiments (8, 9): rendered by `pushcell sim pushes
--camera-size`, tracked by `pushcell track`, cached under their own directory name."""

from __future__ import annotations

import json

import numpy as np
import pytest

from object_tracker import TRACKER_VERSION
from poe_predictor.experiments import trials
from poe_predictor.experiments.definitions import EXPERIMENTS, TrialPool
from pushcell_common.trial_bag import find_trial_bags, load_trials, read_trial


def test_the_real_experiments_use_tracked_reality_poses():
    eight, nine = EXPERIMENTS[8], EXPERIMENTS[9]
    assert eight.train.tracked and eight.train.physics == "reality" and eight.test is None
    assert not nine.train.tracked and nine.train.physics == "nominal"
    assert nine.test.tracked and nine.test.physics == "reality"
    assert "tracker" in eight.notes and "tracker" in nine.notes
    assert all(not e.train.tracked and (e.test is None or not e.test.tracked) for i, e in EXPERIMENTS.items() if i < 8)


def test_tracked_and_ground_truth_pools_are_cached_apart(tmp_path):
    truth, tracked = TrialPool("mixed", "reality", 7), TrialPool("mixed", "reality", 7, tracked=True)
    small = TrialPool("mixed", "reality", 7, tracked=True, camera_size=(160, 120))
    assert trials.pool_dir_name(tracked, 20, "3", "1") == "mixed-reality-7-20-sim3-tracked320x240-tracker1"
    with pytest.raises(ValueError, match="tracker version"):
        trials.pool_dir_name(tracked, 20, "3")
    for pool, meta in ((truth, {}), (tracked, {"tracking": {"tracker_version": 1}})):
        d = tmp_path / trials.pool_dir_name(pool, 20, "3", "1")
        d.mkdir()
        (d / "pushes.json").write_text(json.dumps({"count": 20, "sim_version": 3} | meta))
    assert trials.find_cached_pool(tmp_path, truth, 10, "3").name == "mixed-reality-7-20-sim3"
    found = trials.find_cached_pool(tmp_path, tracked, 10, "3", "1")
    assert found.name == "mixed-reality-7-20-sim3-tracked320x240-tracker1"
    assert trials.find_cached_pool(tmp_path, small, 10, "3", "1") is None
    # Another tracker's pools are not reused, nor a pool that does not record the version it names.
    assert trials.find_cached_pool(tmp_path, tracked, 10, "3", "2") is None
    (found / "pushes.json").write_text(json.dumps({"count": 20, "sim_version": 3}))
    assert trials.find_cached_pool(tmp_path, tracked, 10, "3", "1") is None


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_ensure_pool_renders_tracks_and_caches_a_tracked_pool(tmp_path):
    pool = TrialPool("mixed", "reality", 3, tracked=True, camera_size=(320, 240))
    lines: list[str] = []
    directory = trials.ensure_pool(pool, 2, cache=tmp_path, jobs=1, log=lines.append)
    assert directory.name == trials.pool_dir_name(pool, 2, trials.simulator_version(), trials.tracker_version())
    assert trials.tracker_version() == str(TRACKER_VERSION)
    assert [p.name for p in tmp_path.iterdir()] == [directory.name]  # the images are gone
    assert any(line.startswith("tracking:") for line in lines)
    meta = json.loads((directory / "pushes.json").read_text())
    assert meta["physics"] == "reality" and meta["tracking"]["camera"]["width"] == 320
    assert meta["tracking"]["pos_err_mm_mean"] < 3.0 and meta["tracking"]["tracker_version"] == TRACKER_VERSION
    loaded = load_trials(directory)
    assert len(loaded) == 2 and all(t.has_object_trajectory for t in loaded)
    for bag in find_trial_bags(directory):
        tracked = read_trial(bag)
        assert meta["trials"][int(bag.name[-4:])]["tracking"]["frames"] == len(tracked.finger_poses)
    # Served from the cache the second time (no new generation).
    lines.clear()
    assert trials.ensure_pool(pool, 1, cache=tmp_path, log=lines.append) == directory and not lines
    assert np.all(np.isfinite(loaded[0].object_poses))
    # What results.json records of it, and the table's notes.
    made = trials.pool_provenance(directory)
    assert made["name"] == directory.name and made["count"] == 2 and made["machine"]["cpu_model"] is not None
    assert made["tracking"]["tracker_version"] == TRACKER_VERSION
    assert made["tracking"]["pos_err_mm_mean"] == meta["tracking"]["pos_err_mm_mean"]
    assert made["tracking"]["trials_with_a_frame_over_10mm"] in (0, 1, 2)
    here = trials.pool_notes(made, made["machine"])
    assert len(here) == 1 and "tracked poses against the simulator's ground truth" in here[0]


def test_pool_notes_say_when_a_pool_was_made_on_another_machine(tmp_path):
    machine = {"cpu_model": "A", "numpy_simd_dispatch": ["X86_V3"], "npy_disable_cpu_features": None}
    other = machine | {"numpy_simd_dispatch": ["X86_V3", "X86_V4"]}
    rows = [{"name": f"trial_{i:04d}", "tracking": {"pos_err_mm_max": m}} for i, m in enumerate((3.0, 12.5, 40.0))]
    summary = {"pos_err_mm_mean": 1.5, "pos_err_mm_max": 40.0, "rot_err_deg_mean": 0.9, "rot_err_deg_max": 30.0}
    meta = {"sim_version": 7, "count": 3, "machine": machine, "trials": rows}
    meta["tracking"] = {"tracker_version": 3, "machine": other, **summary}
    (tmp_path / "pushes.json").write_text(json.dumps(meta))
    made = trials.pool_provenance(tmp_path)
    assert made["tracking"]["trials_with_a_frame_over_10mm"] == 2
    notes = trials.pool_notes(made, machine)
    assert len(notes) == 2 and notes[0].startswith(f"{tmp_path.name}: tracked on another machine")
    assert "worst frame 40.0 mm, 30.0 deg; 2 trial(s)" in notes[1]
    # A pool that records no machine (made before they did) is not called foreign.
    (tmp_path / "pushes.json").write_text(json.dumps({"sim_version": 7, "count": 3}))
    assert trials.pool_notes(trials.pool_provenance(tmp_path), machine) == []
