"""`pushcell experiment ID [--trials N] [--folds K] [--quick] [--out DIR] [--jobs J] [--scheduler ADDR]
[--methods M ...]`: reproduce the thesis experiments (Sec. 5.4, Tables 5.1 and 6.1).

Writes to DIR: table.csv (experiment,method,E_av,E_f,thesis_E_av,thesis_E_f), table.md, results.json
(every figure: settings, per method and training size mean/sem/n, failures, wall times), fig_*.png
(like the thesis's Figs. 5.15, 5.17, 5.20, 5.21, 5.23, 5.24, 6.2, 6.4) and exp<N>_prediction.png
(ground truth solid vs prediction wire frame, like Fig. 5.16).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

from poe_predictor.experiments import plots, report, runner, trials
from poe_predictor.experiments.definitions import DEFAULT_FOLDS, EXPERIMENTS, FIGURES, METHODS, experiment_ids
from pushcell_common.machine import machine_description

QUICK_FOLDS = 2
GENERAL_METHODS = ("global", "poe", "poe_local", "lwpr", "knn", "physics")  # meaningful in every experiment


def _commit() -> str:
    try:
        root = trials.repository_root()
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", "src/poe_predictor"], capture_output=True, text=True
        ).stdout
        return rev.strip() + (" (+uncommitted changes in src/poe_predictor)" if dirty.strip() else "")
    except OSError:
        return "unknown"


def _settings(exp_id: int, args: argparse.Namespace) -> dict:
    exp = EXPERIMENTS[exp_id]
    folds = args.folds or (QUICK_FOLDS if args.quick else DEFAULT_FOLDS)
    if args.trials:
        n_train = args.trials
        n_test = args.test_trials or (max(folds, round(args.trials * exp.test_trials / exp.trials)) if exp.test else 0)
    elif args.quick:
        n_train, n_test = exp.quick_trials, (args.test_trials or (exp.quick_trials // 2 if exp.test else 0))
    else:
        n_train, n_test = exp.trials, (args.test_trials or exp.test_trials)
    if exp.test is not None:
        n_test = max(n_test, folds)
    if args.methods:
        unknown = [m for m in args.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"--methods: unknown {unknown} (expected some of {', '.join(METHODS)})")
        # Experiment-specific methods (sim_nominal, the parameter variants, ...) only where the table has them.
        methods = [m for m in args.methods if m in exp.methods or m in GENERAL_METHODS]
    else:
        methods = list(exp.quick_methods if args.quick else exp.methods)
    return {"folds": folds, "train_trials": n_train, "test_trials": n_test, "methods": methods}


def write_figures(
    out: Path,
    summary: dict,
    methods_run: dict[int, list[str]],
    thesis: dict,
    drawn: dict[str, bool] | None = None,
    fresh: set[int] | None = None,
) -> list[str]:
    """The bar and curve plots of FIGURES whose experiments are in methods_run; returns the file names.

    With drawn (figure name -> written, kept between calls) and fresh (the experiments whose
    results are new), only the figures showing a fresh experiment are drawn again.
    """
    drawn = {} if drawn is None else drawn
    written = []
    for name, (title, exps, kind) in FIGURES.items():
        present = tuple(e for e in exps if e in methods_run)
        if not present:
            continue
        path = out / f"{name}.png"
        if fresh is None or name not in drawn or fresh & set(present):
            if kind == "curve":
                drawn[name] = plots.curve_figure(path, title, summary, present[0], methods_run, thesis)
            else:
                drawn[name] = plots.bar_figure(path, title, summary, present, methods_run, thesis)
        if drawn[name]:
            written.append(path.name)
    return written


def run_labels(sources: list[str]) -> list[str]:
    """Each run directory's shortest trailing path that no other source shares (run8/e1, run9/e1)."""
    parts = [Path(source).resolve().parts for source in sources]
    labels = []
    for mine in parts:
        for depth in range(1, len(mine) + 1):
            tail = mine[-depth:]
            if all(other == mine or other[-depth:] != tail for other in parts):
                break
        labels.append("/".join(tail))
    return labels


def merge(sources: list[str], out: Path) -> int:
    """Combine the results.json of several runs (later ones win per experiment and method) into one
    table.csv, table.md, results.json and the bar/curve plots (renders stay in their run directories)."""
    summary: dict[int, dict] = {}
    methods_run: dict[int, list[str]] = {}
    notes: dict[int, list[str]] = {}
    runs = []
    for source, label in zip(sources, run_labels(sources)):
        path = Path(source) / "results.json"
        try:
            payload = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"--from: cannot read {path}: {exc}") from exc
        runs.append({k: payload.get(k) for k in ("command", "commit", "wall_s")} | {"directory": str(source)})
        for exp_key, methods in payload["summary"].items():
            exp_id = int(exp_key)
            for method, sizes in methods.items():
                cells = {int(size): cell for size, cell in sizes.items()}
                if not any(c["E_av"]["n"] for c in cells.values()) and method in summary.get(exp_id, {}):
                    continue  # keep an earlier run's numbers over a later failure
                summary.setdefault(exp_id, {})[method] = cells
                if method not in methods_run.setdefault(exp_id, []):
                    methods_run[exp_id].append(method)
        for exp_key, lines in payload.get("notes", {}).items():
            notes.setdefault(int(exp_key), []).extend(f"{label}: {line}" for line in lines)
    for cells in (c for methods in summary.values() for c in methods.values()):
        for cell in cells.values():
            for key in ("E_av", "E_f"):
                cell[key] = {k: (math.nan if v is None else v) for k, v in cell[key].items()}
    out.mkdir(parents=True, exist_ok=True)
    methods_run = dict(sorted(methods_run.items()))
    thesis = report.thesis_results()
    rows = report.table_rows(summary, methods_run)
    report.write_table(out, rows, notes)
    written = write_figures(out, summary, methods_run, thesis)
    report.write_json(
        out,
        {
            "merged_from": runs,
            "notes": notes,
            "summary": summary,
            "plots": written,
            "table": [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows],
        },
    )
    print((out / "table.md").read_text())
    print(f"merged {len(sources)} runs into {out}/table.csv, table.md, results.json and {len(written)} plots")
    return 0


def run(args: argparse.Namespace) -> int:
    wall_start = time.perf_counter()
    this_machine = machine_description()
    commit = _commit()  # the code the run starts with (workers import it now)
    ids = experiment_ids(args.id)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.cache) if args.cache else trials.default_cache_dir()
    jobs = args.jobs if args.jobs > 0 else (os.cpu_count() or 1)
    model_dir = out / ".models"  # fitted models shared by the run's units, removed at the end
    store = runner.UnitStore(out / "units")  # finished units, kept until the run completes
    if not args.resume:
        shutil.rmtree(store.directory, ignore_errors=True)
        shutil.rmtree(model_dir, ignore_errors=True)
    store.claim(commit)  # a resumed store (and its shared models) must come from the same code
    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    all_results: list[dict] = []
    settings: dict[int, dict] = {}
    notes: dict[int, list[str]] = {}
    methods_run: dict[int, list[str]] = {}
    timings: dict[int, float] = {}
    outputs_final = False  # the outputs on disk say "complete"
    drawn: dict[str, bool] = {}  # plots and renders written so far (each drawn again only when its results change)
    for exp_id in ids:
        exp = EXPERIMENTS[exp_id]
        start = time.perf_counter()
        store.begin(exp_id)  # the clock includes making the pools, as wall_s always did
        s = _settings(exp_id, args)
        # sim_nominal needs the nominal trial of the same index for every test trial.
        train_count = s["train_trials"]
        if "sim_nominal" in s["methods"] and exp.test is not None:
            train_count = max(train_count, s["test_trials"])
        if not s["methods"]:
            log(f"experiment {exp_id}: none of --methods applies, skipped")
            continue
        log(f"experiment {exp_id}: {exp.title}")
        train_dir = trials.ensure_pool(exp.train, train_count, cache, jobs, log)
        if exp.test is None:
            test_dir, test_count = train_dir, train_count
        else:
            test_count = s["test_trials"]
            test_dir = trials.ensure_pool(exp.test, test_count, cache, jobs, log)
        pools = [trials.pool_provenance(d) for d in dict.fromkeys([str(train_dir), str(test_dir)])]
        for pool in pools:
            notes.setdefault(exp_id, []).extend(trials.pool_notes(pool, this_machine))
        for directory, count in {(str(train_dir), train_count), (str(test_dir), test_count)}:
            bad = trials.implausible_trials(directory, count)
            if bad:
                notes.setdefault(exp_id, []).append(
                    f"{Path(directory).name}: {len(bad)} trial(s) with the object thrown off the table (kept): "
                    + ", ".join(bad)
                )
        units, sizes = runner.plan_units(
            exp,
            str(train_dir),
            train_count,
            str(test_dir),
            test_count,
            s["folds"],
            s["methods"],
            seed=args.seed,
            num_points=args.points,
            model_dir=str(model_dir),
            curve_folds=args.curve_folds or None,
        )
        if "sim_nominal" in s["methods"] and exp.test is not None:
            notes.setdefault(exp_id, []).append(
                f"sim_nominal: nominal trial i of {Path(train_dir).name} replays the push "
                f"of reality trial i (same seed and index)"
            )
        results = runner.execute(units, jobs=jobs, scheduler=args.scheduler, label=f"exp {exp_id}", store=store)
        all_results += results
        timings[exp_id] = store.finish()  # summed over resumed invocations
        this_invocation = time.perf_counter() - start
        settings[exp_id] = {
            **s,
            "sizes": sizes,
            "train_pool": str(Path(train_dir).name),
            "test_pool": str(Path(test_dir).name),
            "pools": pools,
            "train": asdict(exp.train),
            "test": asdict(exp.test) if exp.test else None,
            "protocol": "K-fold CV in one pool" if exp.test is None else "K folds of separate training and test pools",
            "wall_s": timings[exp_id],
            "wall_s_this_invocation": this_invocation,
        }
        methods_run[exp_id] = s["methods"]
        if exp.notes:
            notes.setdefault(exp_id, []).append(exp.notes)
        notes.setdefault(exp_id, []).insert(
            0,
            f"{s['folds']} folds; pools {settings[exp_id]['train_pool']}"
            + ("" if exp.test is None else f" (training) and {settings[exp_id]['test_pool']} (test)")
            + f"; training sizes {sizes}; wall {timings[exp_id]:.0f} s",
        )
        pending = ids[ids.index(exp_id) + 1 :]
        elapsed = time.perf_counter() - wall_start
        write_outputs(
            out, args, commit, jobs, elapsed, settings, notes, methods_run, all_results, pending, drawn, {exp_id}
        )
        outputs_final = not pending
        log(f"experiment {exp_id}: done, outputs so far in {out} ({len(pending)} experiment(s) to go)")
    shutil.rmtree(model_dir, ignore_errors=True)
    shutil.rmtree(store.directory, ignore_errors=True)
    if not outputs_final:  # the last experiments were skipped (or none ran): say the run is complete
        elapsed = time.perf_counter() - wall_start
        write_outputs(out, args, commit, jobs, elapsed, settings, notes, methods_run, all_results, None, drawn, set())
    failed = sum(1 for r in all_results if r["error"])
    print((out / "table.md").read_text())
    print(
        f"wrote {out}/table.csv, table.md, results.json and plots in {time.perf_counter() - wall_start:.0f} s "
        f"({len(all_results)} units, {failed} failed)"
    )
    return 0


def write_outputs(
    out: Path,
    args: argparse.Namespace,
    commit: str,
    jobs: int,
    wall: float,
    settings: dict[int, dict],
    notes: dict[int, list[str]],
    methods_run: dict[int, list[str]],
    all_results: list[dict],
    pending: list[int] | None = None,
    drawn: dict[str, bool] | None = None,
    fresh: set[int] | None = None,
) -> list[str]:
    """table.csv, table.md, results.json, the plots and renders of the experiments run so far
    (pending: the experiments still to run, recorded in results.json while the run goes on;
    drawn and fresh: see write_figures, here for the renders too)."""
    drawn = {} if drawn is None else drawn
    summary = report.aggregate(all_results)
    thesis = report.thesis_results()
    rows = report.table_rows(summary, methods_run)
    report.write_table(out, rows, notes)
    written = write_figures(out, summary, methods_run, thesis, drawn, fresh)
    renders = {}
    for exp_id in methods_run:
        path = out / f"exp{exp_id}_prediction.png"
        if fresh is None or path.name not in drawn or exp_id in fresh:
            panels = []
            for res in all_results:
                if res["experiment"] == exp_id and res.get("render"):
                    trial = res["render"]["trial"]
                    e_av = next((t["E_av"] for t in res["per_trial"] if t["name"] == trial), float("nan"))
                    panels.append({**res["render"], "method": res["method"], "E_av": e_av})
            title = f"Experiment {exp_id}: {EXPERIMENTS[exp_id].title}"
            drawn[path.name] = plots.render_prediction(path, title, panels)
        if drawn[path.name]:
            written.append(path.name)
            renders[exp_id] = path.name
    payload = {
        "command": "pushcell experiment " + " ".join(args.argv),
        "commit": commit,
        "machine": machine_description(),
        "jobs": jobs,
        "scheduler": args.scheduler,
        "quick": bool(args.quick),
        "resumed": bool(args.resume),
        "wall_s": wall,  # this invocation; experiments' wall_s are summed over resumed invocations
        "complete": not pending,
        "pending_experiments": list(pending or []),
        "experiments": settings,
        "notes": notes,
        "table": [
            {k: v for k, v in r.items() if not k.startswith("_")}
            | {"test_trials": r["_n"], "training_trials": r["_size"], "failures": r["_errors"]}
            for r in rows
        ],
        "summary": summary,
        "plots": written,
        "renders": renders,
        "units": [
            {k: v for k, v in r.items() if k not in ("render", "per_trial", "traceback", "unit_key")}
            | {"E_av": [t["E_av"] for t in r["per_trial"]], "E_f": [t["E_f"] for t in r["per_trial"]]}
            for r in all_results
        ],
    }
    report.write_json(out, payload)
    return written


def _handler(args: argparse.Namespace) -> int:
    if not hasattr(args, "argv"):
        args.argv = sys.argv[2:]
    try:
        if args.id == "merge":
            if not args.sources:
                raise ValueError("merge: give the run directories with --from DIR [DIR ...]")
            return merge(args.sources, Path(args.out))
        return run(args)
    except (ValueError, FileNotFoundError, trials.TrialGenerationError) as exc:
        print(f"pushcell experiment: error: {exc}", file=sys.stderr)
        return 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("id", help="experiment 1-9, a comma list (1,2,3), all, or merge (see --from)")
    parser.add_argument(
        "--from",
        dest="sources",
        nargs="+",
        default=None,
        help="with id 'merge': run directories whose results.json to combine (later ones win)",
    )
    parser.add_argument(
        "--trials",
        type=int,
        default=0,
        help="trials in the training (or CV) pool (default: the "
        "experiment's, e.g. 1112 = 1000 training trials per fold)",
    )
    parser.add_argument("--test-trials", type=int, default=0, help="trials in a separate test pool")
    parser.add_argument(
        "--folds", type=int, default=0, help=f"K of the K-fold protocol (default {DEFAULT_FOLDS}, quick {QUICK_FOLDS})"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="reuse the finished units an interrupted run with the same --out left in DIR/units "
        "(refused when that run was of another commit)",
    )
    parser.add_argument(
        "--curve-folds",
        type=int,
        default=0,
        help="folds the smaller sizes of a convergence curve run on (default: the experiment's, 3)",
    )
    parser.add_argument("--quick", action="store_true", help="tiny pools, 2 folds, few methods (structure check)")
    parser.add_argument("--out", default="experiment_output", help="output directory")
    parser.add_argument("--jobs", type=int, default=0, help="local worker processes (default: all cores)")
    parser.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:port)")
    parser.add_argument("--methods", nargs="+", default=None, help=f"methods to run (of {', '.join(METHODS)})")
    parser.add_argument("--seed", type=int, default=0, help="fold partition and predictor seed")
    parser.add_argument("--points", type=int, default=500, help="points attached to the object (Eq. 5.25)")
    parser.add_argument("--cache", default=None, help="trial cache (default <repo>/cache/trials)")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "experiment",
        help="reproduce a thesis experiment (Tables 5.1, 6.1)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser)
    parser.set_defaults(func=_handler)


def main(argv: list[str] | None = None) -> int:
    """Run `pushcell experiment` in-process (tests, Dask workers' clients)."""
    parser = argparse.ArgumentParser(prog="pushcell experiment", description=__doc__)
    add_arguments(parser)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv
    return _handler(args)
