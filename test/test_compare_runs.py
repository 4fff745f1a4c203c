"""scripts/compare_runs.py: paired per-push differences between two runs' results.json."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import numpy as np
import pytest

COMPARE = runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts" / "compare_runs.py"))


def _write_run(path: Path, units: list[dict], test_pool: str = "pool-b") -> Path:
    path.mkdir()
    experiments = {"2": {"train_pool": "pool-a", "test_pool": test_pool}}
    (path / "results.json").write_text(json.dumps({"experiments": experiments, "units": units}))
    return path


def _unit(method: str, fold: int, e_av: list[float], error: str | None = None) -> dict:
    return {"experiment": 2, "method": method, "size": 100, "fold": fold, "error": error, "E_av": e_av, "E_f": e_av}


def test_paired_difference_and_its_standard_error(tmp_path: Path) -> None:
    first = _write_run(tmp_path / "a", [_unit("poe", 0, [1.0, 2.0]), _unit("poe", 1, [3.0, 4.0])])
    second = _write_run(tmp_path / "b", [_unit("poe", 0, [0.5, 2.0]), _unit("poe", 1, [3.0, 3.0])])
    comparison = COMPARE["compare_units"](COMPARE["load_units"](first), COMPARE["load_units"](second))
    (row,) = comparison["rows"]
    diffs = np.array([-0.5, 0.0, 0.0, -1.0])
    assert row["pushes"] == 4
    assert row["E_av_first"] == pytest.approx(2.5) and row["E_av_second"] == pytest.approx(2.125)
    assert row["E_av_diff"] == pytest.approx(diffs.mean())
    assert row["E_av_diff_sem"] == pytest.approx(diffs.std(ddof=1) / 2.0)
    assert comparison["unmatched"] == []


def test_units_that_cannot_be_paired_are_left_out(tmp_path: Path) -> None:
    first = _write_run(tmp_path / "a", [_unit("poe", 0, [1.0]), _unit("poe", 1, [1.0]), _unit("lwpr", 0, [1.0])])
    second = _write_run(tmp_path / "b", [_unit("poe", 0, [2.0]), _unit("poe", 1, [1.0], error="boom")])
    comparison = COMPARE["compare_units"](COMPARE["load_units"](first), COMPARE["load_units"](second))
    assert [r["method"] for r in comparison["rows"]] == ["poe"]
    assert comparison["rows"][0]["E_av_diff"] == pytest.approx(1.0)
    assert sorted(comparison["unmatched"]) == [[2, "lwpr", 100, 0], [2, "poe", 100, 1]]
    other_pool = _write_run(tmp_path / "c", [_unit("poe", 0, [2.0])], test_pool="pool-c")
    assert COMPARE["compare_units"](COMPARE["load_units"](first), COMPARE["load_units"](other_pool))["rows"] == []


def test_a_file_that_is_not_a_run_is_rejected_by_name(tmp_path: Path) -> None:
    bad = tmp_path / "results.json"
    bad.write_text('{"experiments": {}}')
    with pytest.raises(ValueError, match=r"results\.json"):
        COMPARE["load_units"](bad)
