"""`pushcell demo`: the main job of the cell.

Runs the end-to-end pieces that exist, in order, printing what each did, and exits non-zero
if any part failed. Each part talks to the cell only through its files, commands, topics and
services.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pushcell_common.rigid_body import quat_angle, se3_exp, se3_log
from pushcell_common.trial_bag import find_trial_bags, read_trial

EXAMPLES = (Path(__file__).resolve().parents[3] / ".." / "shared" / "examples" / "trial-bags").resolve()


def check_rigid_body_math() -> str:
    """Round-trip random twists through exp/log as a smoke test of the shared math."""
    rng = np.random.default_rng(0)
    xi = rng.normal(scale=0.5, size=(1000, 6))
    err = float(np.abs(se3_log(se3_exp(xi)) - xi).max())
    if err > 1e-8:
        raise RuntimeError(f"se3 exp/log round trip error {err:.2e}")
    return f"se3 exp/log round trip over 1000 twists: max error {err:.1e}"


def summarise_example_trials(directory: Path) -> str:
    """Read the independent tool's trial bags and report each object's motion."""
    bags = find_trial_bags(directory)
    if not bags:
        raise RuntimeError(f"no trial bags in {directory}")
    lines = []
    for bag in bags:
        trial = read_trial(bag, require_object_trajectory=True)
        moved = np.linalg.norm(trial.object_poses[-1, :3] - trial.object_poses[0, :3])
        turned = np.degrees(quat_angle(trial.object_poses[0, 3:], trial.object_poses[-1, 3:]))
        lines.append(
            f"  {bag.name}: {trial.shape.kind}, {len(trial.finger_poses)} steps over "
            f"{trial.times_s[-1]:.1f} s, object moved {moved * 100:.1f} cm and turned {turned:.1f} deg"
        )
    return f"read {len(bags)} trial bags from {directory}:\n" + "\n".join(lines)


def run_demo(examples: Path, out_dir: Path) -> int:
    steps: list[tuple[str, Callable[[], str]]] = [
        ("shared rigid-body math", check_rigid_body_math),
        ("example trial bags", lambda: summarise_example_trials(examples)),
    ]
    report = []
    failed = 0
    for i, (title, step) in enumerate(steps, 1):
        print(f"[{i}/{len(steps)}] {title} ...", flush=True)
        start = time.monotonic()
        try:
            text = step()
            ok = True
        except Exception as exc:  # noqa: BLE001 - the demo reports every failing part and goes on
            text, ok = f"FAILED: {exc}", False
            failed += 1
        print(f"      {text}\n      ({time.monotonic() - start:.2f} s)", flush=True)
        report.append({"step": title, "ok": ok, "result": text})
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(json.dumps(report, indent=2))
    print(f"demo: {len(steps) - failed}/{len(steps)} parts passed; report in {out_dir / 'report.json'}")
    return 1 if failed else 0


def _handle(args: argparse.Namespace) -> int:
    return run_demo(Path(args.examples), Path(args.out))


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("demo", help="run the main job of the cell and report")
    parser.add_argument("--examples", default=str(EXAMPLES), help="directory of example trial bags")
    parser.add_argument("--out", default="demo_output", help="directory for the report")
    parser.set_defaults(func=_handle)
