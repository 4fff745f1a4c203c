"""`pushcell experiment` end to end at the smallest settings: real trial bags from `pushcell sim
pushes` (cached under cache/trials and reused), real predictors, real files; checks the outputs'
structure, not their accuracy. One run on local joblib workers, one on a local Dask cluster."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from poe_predictor.experiments import cli, runner
from poe_predictor.experiments.definitions import EXPERIMENTS
from poe_predictor.experiments.trials import default_cache_dir as trials_cache

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ARGS = ["1", "--quick", "--trials", "4", "--folds", "2", "--methods", "global", "lwpr", "--points", "200"]


def _check_outputs(out: Path, methods: list[str]) -> dict:
    with (out / "table.csv").open(newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        rows = list(reader)
    assert header == ["experiment", "method", "E_av", "E_f", "thesis_E_av", "thesis_E_f"]
    assert [r[1] for r in rows] == methods and all(r[0] == "1" for r in rows)
    for row in rows:
        assert float(row[2]) >= 0.0 and float(row[3]) >= 0.0  # every method produced numbers
    assert rows[0][4] == "0.0203" and rows[0][5] == "0.0638"  # Table 5.1, single expert
    table = (out / "table.md").read_text()
    assert "| 1 | `global` |" in table and "Experiment 1" in table
    payload = json.loads((out / "results.json").read_text())
    assert payload["experiments"]["1"]["folds"] == 2
    assert payload["experiments"]["1"]["sizes"] == [1, 2]  # a two-point convergence curve
    assert {u["method"] for u in payload["units"]} == set(methods)
    assert all(u["error"] is None for u in payload["units"]), [u["error"] for u in payload["units"]]
    assert len(payload["units"]) == 2 * 2 * len(methods)  # folds x sizes x methods
    assert payload["summary"]["1"]["global"]["2"]["E_av"]["n"] == 4  # every trial predicted once per size
    assert set(payload["plots"]) == {"fig_5_15.png", "exp1_prediction.png"}
    for name in payload["plots"]:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC and (out / name).stat().st_size > 5000
    assert payload["wall_s"] > 0 and payload["commit"]
    assert set(payload["machine"]) >= {"cpus", "platform", "cpu_model", "numpy_simd_dispatch"}
    return payload


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_quick_experiment_1_writes_table_plots_and_json(tmp_path):
    out = tmp_path / "exp"
    exe = Path(sys.executable).parent / "pushcell"
    done = subprocess.run(
        [str(exe), "experiment", *ARGS, "--out", str(out), "--jobs", "2"], capture_output=True, text=True, timeout=280
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "exp 1 [" in done.stderr and "8/8 100%" in done.stderr  # progress bar
    _check_outputs(out, ["global", "lwpr"])
    # Merging runs reproduces the same table from results.json alone.
    merged = tmp_path / "merged"
    assert cli.main(["merge", "--from", str(out), "--out", str(merged)]) == 0
    assert (merged / "table.csv").read_text() == (out / "table.csv").read_text()
    assert (merged / "fig_5_15.png").read_bytes()[:8] == PNG_MAGIC


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_quick_run_of_all_experiments_writes_every_table_row_plot_and_render(tmp_path):
    """`pushcell experiment all --quick` (the issue: at most 10 minutes; structure, not accuracy)."""
    out = tmp_path / "all"
    exe = Path(sys.executable).parent / "pushcell"
    done = subprocess.run(
        [str(exe), "experiment", "all", "--quick", "--jobs", "2", "--points", "200", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=880,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    payload = json.loads((out / "results.json").read_text())
    assert payload["complete"] is True and payload["quick"] is True
    assert sorted(payload["experiments"], key=int) == [str(i) for i in range(1, 10)]
    with (out / "table.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    for exp_id in range(1, 10):
        expected = set(EXPERIMENTS[exp_id].quick_methods)
        assert {r["method"] for r in rows if r["experiment"] == str(exp_id)} == expected, exp_id
    assert all(float(r["E_av"]) >= 0.0 and float(r["E_f"]) >= 0.0 for r in rows)
    assert all(u["error"] is None for u in payload["units"]), [u["error"] for u in payload["units"]]
    renders = {f"exp{i}_prediction.png" for i in range(1, 10)}
    assert renders <= set(payload["plots"]) and "fig_5_15.png" in payload["plots"]
    for name in payload["plots"]:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_an_interrupted_run_resumes_from_its_stored_units(tmp_path, capsys):
    out = tmp_path / "resume"
    assert cli.main([*ARGS, "--out", str(out), "--jobs", "1", "--resume"]) == 0
    first = (out / "table.csv").read_text()
    assert not (out / "units").exists()  # a complete run leaves no unit store behind
    # Interrupted run: the store holds finished units, one of them half written.

    exp = EXPERIMENTS[1]
    payload = json.loads((out / "results.json").read_text())
    pool = payload["experiments"]["1"]["train_pool"]
    cache = trials_cache()
    units, _ = runner.plan_units(exp, str(cache / pool), 4, str(cache / pool), 4, 2, ["global", "lwpr"], num_points=200)
    store = runner.UnitStore(out / "units")
    for unit in units[:3]:
        store.save(unit, runner.run_unit(unit))
    store.path(units[0]).write_text('{"experiment": 1, "per_')
    (out / "units" / "walls.json").write_text('{"1": 1000.0}')  # the interrupted invocation's time
    # Units of other code are not reused (their keys name a unit's inputs, not the code).
    (out / "units" / "code.json").write_text('{"commit": "0000000 (another commit)"}')
    capsys.readouterr()
    assert cli.main([*ARGS, "--out", str(out), "--jobs", "1", "--resume"]) == 2
    assert "computed by commit 0000000 (another commit)" in capsys.readouterr().err
    assert store.path(units[1]).is_file()  # the refusal kept the stored units
    (out / "units" / "code.json").unlink()  # a store without a record (an older run's) is taken
    assert cli.main([*ARGS, "--out", str(out), "--jobs", "1", "--resume"]) == 0
    log = capsys.readouterr().err
    assert log.count("(stored)") == 2  # the two intact units were not run again, the broken one was
    assert (out / "table.csv").read_text() == first  # and the table is the same as the uninterrupted run's
    resumed = json.loads((out / "results.json").read_text())
    assert resumed["complete"] is True
    # The experiment's wall adds this invocation's time to the interrupted one's.
    this = resumed["experiments"]["1"]["wall_s_this_invocation"]
    assert 0.0 < this < 1000.0 and resumed["experiments"]["1"]["wall_s"] == pytest.approx(1000.0 + this, abs=1.0)


def test_the_unit_store_sums_an_experiments_wall_over_invocations(tmp_path):
    store = runner.UnitStore(tmp_path / "units")
    assert store.walls() == {}
    store.begin(3)
    first = store.finish()
    assert first >= 0.0 and store.walls() == {3: first}
    store = runner.UnitStore(tmp_path / "units")  # a later invocation
    store.begin(3)
    time.sleep(0.05)
    second = store.finish()
    assert second >= first + 0.05 and store.walls() == {3: second}
    store.begin(4)
    store.finish()
    assert set(store.walls()) == {3, 4}
    (tmp_path / "units" / "walls.json").write_text("{not json")
    assert store.walls() == {}  # an unreadable record counts as none


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_quick_experiment_1_on_a_local_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None
    ) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        out = tmp_path / "dask"
        code = cli.main([*ARGS, "--out", str(out), "--scheduler", cluster.scheduler_address])
        assert code == 0
        payload = _check_outputs(out, ["global", "lwpr"])
        assert payload["scheduler"] == cluster.scheduler_address
        # The units really ran on the cluster's worker.
        workers = set(cluster.scheduler.workers)
        assert len(workers) == 1 and {u["worker"] for u in payload["units"]} == workers


def test_bad_arguments_are_refused_with_the_reason(tmp_path, capsys):
    assert cli.main(["42", "--out", str(tmp_path)]) == 2
    assert "experiment: unknown '42'" in capsys.readouterr().err
    assert cli.main(["1", "--methods", "magic", "--out", str(tmp_path)]) == 2
    assert "--methods: unknown ['magic']" in capsys.readouterr().err
    assert cli.main(["merge", "--from", str(tmp_path / "missing"), "--out", str(tmp_path)]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert set(EXPERIMENTS[1].quick_methods) <= set(EXPERIMENTS[1].methods)


def test_merged_notes_tell_runs_of_the_same_directory_name_apart(tmp_path):
    assert cli.run_labels(["/r/run8/e1", "/r/run9/e1", "/r/full-run"]) == ["run8/e1", "run9/e1", "full-run"]
    for run in ("run8", "run9"):
        (tmp_path / run / "e1").mkdir(parents=True)
        payload = {"command": "c", "commit": run, "wall_s": 1.0, "summary": {}, "notes": {"1": [f"from {run}"]}}
        (tmp_path / run / "e1" / "results.json").write_text(json.dumps(payload))
    merged = tmp_path / "merged"
    sources = [str(tmp_path / run / "e1") for run in ("run8", "run9")]
    assert cli.main(["merge", "--from", *sources, "--out", str(merged)]) == 0
    notes = json.loads((merged / "results.json").read_text())["notes"]["1"]
    assert notes == ["run8/e1: from run8", "run9/e1: from run9"]
