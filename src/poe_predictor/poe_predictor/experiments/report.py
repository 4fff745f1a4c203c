"""Aggregating unit results into the table (table.csv, table.md) and the figures JSON."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from poe_predictor.experiments.definitions import EXPERIMENTS, METHODS

TABLE_COLUMNS = ["experiment", "method", "E_av", "E_f", "thesis_E_av", "thesis_E_f"]
THESIS_FILE = Path(__file__).with_name("thesis_results.csv")


def thesis_results() -> dict[tuple[int, str], dict[str, Any]]:
    """(experiment, method) -> {"E_av", "E_f", "source"} transcribed from Tables 5.1 and 6.1."""
    out = {}
    with THESIS_FILE.open(newline="") as handle:
        for row in csv.DictReader(handle):
            out[(int(row["experiment"]), row["method"])] = {
                "E_av": float(row["E_av"]),
                "E_f": float(row["E_f"]),
                "source": row["source"],
            }
    return out


def _stats(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return {"mean": math.nan, "sem": math.nan, "n": 0}
    sem = float(arr.std(ddof=1) / math.sqrt(arr.size)) if arr.size > 1 else 0.0
    return {"mean": float(arr.mean()), "sem": sem, "n": int(arr.size)}


def aggregate(results: list[dict]) -> dict[int, dict[str, dict[int, dict[str, Any]]]]:
    """experiment -> method -> training size -> {E_av, E_f (mean, sem, n), errors, fit_s, predict_s}."""
    out: dict[int, dict[str, dict[int, dict[str, Any]]]] = {}
    for res in results:
        cell = (
            out.setdefault(res["experiment"], {})
            .setdefault(res["method"], {})
            .setdefault(
                res["size"],
                {
                    "e_av": [],
                    "e_f": [],
                    "m_av": [],
                    "m_f": [],
                    "range": [],
                    "errors": [],
                    "fit_s": 0.0,
                    "predict_s": 0.0,
                    "finger_gap_m": [],
                },
            )
        )
        cell["e_av"] += [t["E_av"] for t in res["per_trial"]]
        cell["e_f"] += [t["E_f"] for t in res["per_trial"]]
        cell["finger_gap_m"] += [t["finger_gap_m"] for t in res["per_trial"] if "finger_gap_m" in t]
        cell["m_av"] += [t["E_av_m"] for t in res["per_trial"] if "E_av_m" in t]
        cell["m_f"] += [t["E_f_m"] for t in res["per_trial"] if "E_f_m" in t]
        cell["range"] += [t["range_m"] for t in res["per_trial"] if "range_m" in t]
        cell["fit_s"] += res["fit_s"]
        cell["predict_s"] += res["predict_s"]
        if res["error"]:
            cell["errors"].append(f"fold {res['fold']}: {res['error']}")
    for methods in out.values():
        for sizes in methods.values():
            for size, cell in sizes.items():
                gaps = cell.pop("finger_gap_m")
                sizes[size] = {
                    "E_av": _stats(cell.pop("e_av")),
                    "E_f": _stats(cell.pop("e_f")),
                    "E_av_m": _stats(cell.pop("m_av")),
                    "E_f_m": _stats(cell.pop("m_f")),
                    "final_range_m": _stats(cell.pop("range")),
                    **cell,
                    **({"finger_gap_max_m": float(max(gaps))} if gaps else {}),
                }
    return out


def _fmt(value: float | None) -> str:
    return "" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.4f}"


def table_rows(summary: dict, methods_run: dict[int, list[str]]) -> list[dict[str, Any]]:
    """One row per (experiment, method) at the largest training size, thesis numbers beside."""
    thesis = thesis_results()
    rows = []
    for exp_id in sorted(methods_run):
        for method in methods_run[exp_id]:
            sizes = summary.get(exp_id, {}).get(method, {})
            cell = sizes[max(sizes)] if sizes else None
            ref = thesis.get((exp_id, method), {})
            rows.append(
                {
                    "experiment": exp_id,
                    "method": method,
                    "E_av": cell["E_av"]["mean"] if cell else math.nan,
                    "E_f": cell["E_f"]["mean"] if cell else math.nan,
                    "thesis_E_av": ref.get("E_av"),
                    "thesis_E_f": ref.get("E_f"),
                    "_n": cell["E_av"]["n"] if cell else 0,
                    "_size": max(sizes) if sizes else 0,
                    "_errors": cell["errors"] if cell else ["not run"],
                    "_sem": (cell["E_av"]["sem"], cell["E_f"]["sem"]) if cell else (math.nan, math.nan),
                    "_metres": (
                        cell.get("E_av_m", {}).get("mean", math.nan),
                        cell.get("E_f_m", {}).get("mean", math.nan),
                        cell.get("final_range_m", {}).get("mean", math.nan),
                    )
                    if cell
                    else (math.nan, math.nan, math.nan),
                }
            )
    return rows


def write_table(out: Path, rows: list[dict[str, Any]], notes: dict[int, list[str]]) -> None:
    with (out / "table.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(TABLE_COLUMNS)
        for r in rows:
            writer.writerow(
                [
                    r["experiment"],
                    r["method"],
                    _fmt(r["E_av"]),
                    _fmt(r["E_f"]),
                    _fmt(r["thesis_E_av"]),
                    _fmt(r["thesis_E_f"]),
                ]
            )
    lines = [
        "| Experiment | Method | Thesis label | E_av | E_f | thesis E_av | thesis E_f "
        "| training trials | test trials | mean E_t (m) | E_T (m) | R_T (m) |",
        "| :--- | :--- | :--- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        e_av = _fmt(r["E_av"]) + (f" ± {r['_sem'][0]:.4f}" if r["_n"] > 1 else "")
        e_f = _fmt(r["E_f"]) + (f" ± {r['_sem'][1]:.4f}" if r["_n"] > 1 else "")
        if r["_errors"] and not r["_n"]:
            e_av, e_f = "failed", "failed"
        lines.append(
            f"| {r['experiment']} | `{r['method']}` | {METHODS[r['method']].label} | {e_av} | {e_f} | "
            f"{_fmt(r['thesis_E_av'])} | {_fmt(r['thesis_E_f'])} | {r['_size']} | {r['_n']} | "
            + " | ".join(_fmt(v) for v in r["_metres"])
            + " |"
        )
    lines += [
        "",
        "E_av, E_f: mean ± standard error over the test trials of all folds (Eqs. 5.27, 5.28). mean E_t, E_T: the "
        "same errors unnormalised, in metres; R_T: the object's average range at the end of the push (Eq. 5.26).",
        "",
    ]
    for exp_id in sorted({r["experiment"] for r in rows}):
        exp = EXPERIMENTS[exp_id]
        lines.append(f"- **Experiment {exp_id}**: {exp.title}.")
        for note in notes.get(exp_id, []):
            lines.append(f"  - {note}")
        for r in rows:
            if r["experiment"] == exp_id and r["_errors"]:
                first = r["_errors"][0]
                lines.append(f"  - `{r['method']}`: {len(r['_errors'])} unit(s) failed, e.g. {first[:300]}")
    (out / "table.md").write_text("\n".join(lines) + "\n")


def write_json(out: Path, payload: dict[str, Any]) -> None:
    def clean(obj):
        if isinstance(obj, dict):
            return {str(k): clean(v) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return [clean(v) for v in obj]
        if isinstance(obj, float) and math.isnan(obj):
            return None
        if isinstance(obj, np.generic):
            return obj.item()
        return obj

    (out / "results.json").write_text(json.dumps(clean(payload), indent=1))
