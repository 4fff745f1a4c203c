"""The experiment table, the thesis numbers, the fold plan and the trial cache lookup (fast, no sim)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from poe_predictor.experiments import report, runner, trials
from poe_predictor.experiments.definitions import EXPERIMENTS, FIGURES, METHODS, TrialPool, experiment_ids
from pushcell_common.cli import VersionQueryError, query_version


def test_every_experiment_1_to_9_is_defined_with_known_methods():
    assert sorted(EXPERIMENTS) == list(range(1, 10))
    for exp in EXPERIMENTS.values():
        assert set(exp.methods) <= set(METHODS), exp.id
        assert set(exp.quick_methods) <= set(METHODS), exp.id
        assert exp.trials >= 10
    assert EXPERIMENTS[1].sizes == (10, 30, 100, 300, 1000)
    assert EXPERIMENTS[8].sizes == (9, 90, 900)
    assert EXPERIMENTS[8].train.physics == "reality" and EXPERIMENTS[9].test.physics == "reality"
    assert EXPERIMENTS[9].train.physics == "nominal"
    for _title, exps, kind in FIGURES.values():
        assert set(exps) <= set(EXPERIMENTS) and kind in ("bars", "curve")


def test_thesis_numbers_are_the_tables_and_belong_to_run_methods():
    thesis = report.thesis_results()
    assert thesis[(1, "global")]["E_av"] == pytest.approx(0.0203)
    assert thesis[(3, "poe")]["E_f"] == pytest.approx(0.0393)
    assert thesis[(7, "poe_param")]["E_av"] == pytest.approx(0.0286)
    assert thesis[(5, "physics_poe:high_t")]["E_av"] == pytest.approx(0.1180)
    assert thesis[(9, "lwpr")]["E_f"] == pytest.approx(0.3281)
    assert len(thesis) == 38
    for exp_id, method in thesis:
        assert method in EXPERIMENTS[exp_id].methods, (exp_id, method)


def test_experiment_ids_and_bad_id():
    assert experiment_ids("all") == list(range(1, 10))
    assert experiment_ids("4") == [4]
    assert experiment_ids("3,1,3") == [3, 1]
    with pytest.raises(ValueError, match="experiment: unknown '42'"):
        experiment_ids("42")


def test_fold_plan_separate_pools_and_nested_training_sizes():
    exp = EXPERIMENTS[2]
    units, sizes = runner.plan_units(exp, "train", 40, "test", 10, 5, ["global", "lwpr"], seed=3)
    assert sizes == [32]
    assert len(units) == 5 * 2
    tests = [set(u.test_idx) for u in units if u.method == "global"]
    assert set().union(*tests) == set(range(10)) and sum(map(len, tests)) == 10  # a partition
    assert all(len(u.train_idx) == 32 and max(u.train_idx) < 40 for u in units)
    curve = EXPERIMENTS[1]
    units, sizes = runner.plan_units(curve, "pool", 60, "pool", 60, 3, ["global"], seed=0)
    assert sizes == [10, 30, 40]
    for fold in range(3):
        per = sorted((u for u in units if u.fold == fold), key=lambda u: u.size)
        assert set(per[0].train_idx) < set(per[1].train_idx) < set(per[2].train_idx)  # nested subsets
        assert not set(per[-1].train_idx) & set(per[-1].test_idx)
    assert sum(u.render_trial == 0 for u in units) == 1
    # The smaller sizes of a curve on the first curve_folds folds only, the largest on all.
    units, _ = runner.plan_units(curve, "pool", 60, "pool", 60, 3, ["global"], seed=0, curve_folds=1)
    assert sorted(u.size for u in units if u.fold == 0) == [10, 30, 40]
    assert [u.size for u in units if u.fold > 0] == [40, 40]
    assert sum(len(u.test_idx) for u in units if u.size == 40) == 60  # every trial predicted at full size


def test_cache_lookup_takes_the_smallest_complete_pool_of_this_sim_version(tmp_path):
    pool = TrialPool("mixed", "reality", 7)
    for count, complete in [(5, True), (50, True), (20, True), (30, False)]:
        d = tmp_path / trials.pool_dir_name(pool, count, "3")
        d.mkdir()
        if complete:
            (d / "pushes.json").write_text(json.dumps({"count": count, "sim_version": 3}))
    assert trials.find_cached_pool(tmp_path, pool, 10, "3").name == "mixed-reality-7-20-sim3"
    assert trials.find_cached_pool(tmp_path, pool, 5, "3").name == "mixed-reality-7-5-sim3"
    assert trials.find_cached_pool(tmp_path, pool, 60, "3") is None
    assert trials.find_cached_pool(tmp_path, TrialPool("mixed", "nominal", 7), 1, "3") is None
    # Pools of another simulation version are never reused: older ones (named without a version,
    # or recording another one in pushes.json) and newer ones alike.
    assert trials.find_cached_pool(tmp_path, pool, 10, "4") is None
    legacy = tmp_path / "mixed-reality-7-100"
    legacy.mkdir()
    (legacy / "pushes.json").write_text(json.dumps({"count": 100}))
    assert trials.find_cached_pool(tmp_path, pool, 60, "3") is None
    misnamed = tmp_path / trials.pool_dir_name(pool, 200, "3")
    misnamed.mkdir()
    (misnamed / "pushes.json").write_text(json.dumps({"count": 200, "sim_version": 2}))
    assert trials.find_cached_pool(tmp_path, pool, 60, "3") is None
    assert trials.pool_sim_version(misnamed) == "2" and trials.pool_sim_version(legacy) is None


def test_sim_version_comes_from_the_simulator_cli_and_names_new_pools():
    version = trials.simulator_version()
    assert version.isdigit() and int(version) >= 2
    assert trials.pool_dir_name(TrialPool("box", "nominal", 2), 12, version) == f"box-nominal-2-12-sim{version}"
    assert query_version("sim", "version") == version


def test_a_component_that_cannot_say_its_version_is_an_error_naming_the_command():
    with pytest.raises(VersionQueryError, match=r"pushcell sim no-such-command failed \(exit 2\)"):
        query_version("sim", "no-such-command")


def test_aggregate_means_and_failures():
    results = [
        {
            "experiment": 1,
            "method": "global",
            "size": 4,
            "fold": f,
            "fit_s": 0.1,
            "predict_s": 0.2,
            "error": None,
            "per_trial": [{"name": f"t{f}{i}", "E_av": 0.1 * (f + 1), "E_f": 0.2 * (f + 1)} for i in range(2)],
        }
        for f in range(2)
    ]
    results.append(
        {
            "experiment": 1,
            "method": "lwpr",
            "size": 4,
            "fold": 0,
            "fit_s": 0,
            "predict_s": 0,
            "error": "ValueError: no",
            "per_trial": [],
        }
    )
    summary = report.aggregate(results)
    cell = summary[1]["global"][4]
    assert cell["E_av"]["mean"] == pytest.approx(0.15) and cell["E_av"]["n"] == 4
    assert cell["E_f"]["sem"] == pytest.approx(np.std([0.2, 0.2, 0.4, 0.4], ddof=1) / 2)
    rows = report.table_rows(summary, {1: ["global", "lwpr"]})
    assert rows[0]["thesis_E_av"] == pytest.approx(0.0203)
    assert np.isnan(rows[1]["E_av"]) and rows[1]["_errors"] == ["fold 0: ValueError: no"]


def test_physics_constants_are_the_experiments_own():
    # Thesis Sec. 6.3: C_* tuned to the data predicted (reality in Exps. 8, 9); defaults elsewhere.
    reality = runner.plan_units(EXPERIMENTS[9], "train", 20, "test", 20, 2, ["physics_poe:low_t", "poe"])[0]
    nominal = runner.plan_units(EXPERIMENTS[5], "train", 20, "test", 20, 2, ["physics_poe:low_t"])[0]
    tuned = runner.predictor_params(reality[0], METHODS["physics_poe:low_t"])
    assert tuned["weights"]["finger_friction"] > 0.0 and tuned["weights"]["penetration"] == 1000.0
    assert tuned["temperature"] == METHODS["physics_poe:low_t"].params["temperature"]
    assert "weights" not in runner.predictor_params(nominal[0], METHODS["physics_poe:low_t"])
    assert "weights" not in runner.predictor_params(reality[1], METHODS["poe"])  # learned methods untouched
    same_inputs = runner.Unit(**{**vars(reality[0]), "physics_weights": ()})
    variant = METHODS["physics_poe:low_t"]
    assert runner.model_key(same_inputs, variant) != runner.model_key(reality[0], variant)
    assert runner.unit_key(same_inputs) != runner.unit_key(reality[0])
