"""Compare two experiment runs push by push: paired E_av and E_f differences.

`pushcell experiment` writes every unit (experiment, method, training size, fold) of a run with
the E_av and E_f of each held-out push (results.json, "units"). Two runs on the same pools hold
the same pushes in the same order, so the difference of a predictor between them can be measured
per push, which is far tighter than the difference of the two means: the spread between pushes
cancels. Units are matched by (experiment, method, size, fold); a unit missing from either run,
failed in either, drawn from other pools or holding another number of pushes is listed as unmatched and left out.

    .venv/bin/python scripts/compare_runs.py results/run28/all results/run30/all [--methods poe]

Per (experiment, method, size): the number of paired pushes, the mean E_av of each run, the mean
paired difference (second minus first; negative: the second run is better) and its standard error,
and the same for E_f. The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

UnitKey = tuple[int, str, int, int]


def load_units(run: Path) -> dict[UnitKey, dict[str, Any]]:
    """The units of a run directory (or its results.json), keyed (experiment, method, size, fold),
    each with its experiment's pools ("pools": training and test pool names)."""
    path = run / "results.json" if run.is_dir() else run
    try:
        results = json.loads(path.read_text())
        experiments = results["experiments"]
        units = {}
        for u in results["units"]:
            experiment = experiments[str(u["experiment"])]
            pools = (experiment.get("train_pool"), experiment.get("test_pool"))
            units[(int(u["experiment"]), str(u["method"]), int(u["size"]), int(u["fold"]))] = {**u, "pools": pools}
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{path}: not a run's results.json ({error!r})") from error
    return units


def _mean_sem(values: np.ndarray) -> tuple[float, float]:
    sem = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else float("nan")
    return float(values.mean()), sem


def compare_units(
    first: dict[UnitKey, dict[str, Any]],
    second: dict[UnitKey, dict[str, Any]],
    methods: list[str] | None = None,
) -> dict[str, Any]:
    """Paired per-push differences (second - first) per (experiment, method, size), and the units
    that could not be paired."""
    pairs: dict[tuple[int, str, int], dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
    unmatched = []
    for key in sorted(set(first) | set(second)):
        if methods and key[1] not in methods:
            continue
        a, b = first.get(key), second.get(key)
        if (
            a is None
            or b is None
            or a.get("error")
            or b.get("error")
            or a["pools"] != b["pools"]  # other pushes: nothing to pair
            or len(a["E_av"]) != len(b["E_av"])
        ):
            unmatched.append(list(key))
            continue
        for metric in ("E_av", "E_f"):
            pairs[key[:3]][metric + "_first"].append(np.asarray(a[metric], float))
            pairs[key[:3]][metric + "_second"].append(np.asarray(b[metric], float))
    rows = []
    for (experiment, method, size), lists in sorted(pairs.items()):
        row: dict[str, Any] = {"experiment": experiment, "method": method, "size": size}
        for metric in ("E_av", "E_f"):
            a = np.concatenate(lists[metric + "_first"])
            b = np.concatenate(lists[metric + "_second"])
            # Pushes a predictor failed on (NaN in either run) cannot be paired.
            both = np.isfinite(a) & np.isfinite(b)
            if metric == "E_av":
                row["pushes"] = int(both.sum())
            diff, sem = _mean_sem(b[both] - a[both])
            row[metric + "_first"] = float(a[both].mean())
            row[metric + "_second"] = float(b[both].mean())
            row[metric + "_diff"] = diff
            row[metric + "_diff_sem"] = sem
        rows.append(row)
    return {"rows": rows, "unmatched": unmatched}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", type=Path, help="run directory (or results.json) to compare against")
    parser.add_argument("second", type=Path, help="run directory (or results.json) compared")
    parser.add_argument("--methods", nargs="+", help="only these methods")
    args = parser.parse_args(argv)
    try:
        comparison = compare_units(load_units(args.first), load_units(args.second), args.methods)
    except ValueError as error:
        parser.error(str(error))
    print(f"{'exp':>3} {'method':<20} {'size':>5} {'n':>5} {'E_av 1st':>9} {'2nd':>8} {'diff':>9} {'sem':>7}")
    for r in comparison["rows"]:
        print(
            f"{r['experiment']:>3} {r['method']:<20} {r['size']:>5} {r['pushes']:>5} {r['E_av_first']:>9.4f} "
            f"{r['E_av_second']:>8.4f} {r['E_av_diff']:>+9.4f} {r['E_av_diff_sem']:>7.4f}"
        )
    if comparison["unmatched"]:
        print(f"unmatched units (left out): {len(comparison['unmatched'])}")
    print(json.dumps({"first": str(args.first), "second": str(args.second), **comparison}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
