"""How far the nominal physics is from "reality": the nominal trial used as the prediction of the
reality trial with the same sampled push (same scenario, seed and index), scored with E_av and E_f
(thesis Eqs. 5.27, 5.28; pushcell_common.metrics, 500 points as in the experiments). This is the
`sim_nominal` row of Experiment 9, computed without trial bags.

    .venv/bin/python scripts/reality_gap.py --count 40
    .venv/bin/python scripts/reality_gap.py --count 40 --set table_friction=0.5 \
        --set "object_com_offset=[0, -0.006, 0.003]"

--set KEY=JSON overrides a field of the reality preset (to try candidate settings).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import fields, replace

import numpy as np

from pushcell_common.metrics import trajectory_errors
from pushcell_common.rigid_body import pose_vector_to_matrix
from pushcell_common.shapes import ObjectShape
from sim_bridge.physics import NOMINAL, REALITY, PhysicsSettings
from sim_bridge.pushes import sample_trial, simulate_push
from sim_bridge.scenarios import get_scenario
from sim_bridge.world import CellWorld


def overridden(settings: PhysicsSettings, assignments: list[str]) -> PhysicsSettings:
    """settings with KEY=JSON assignments applied; ValueError names a bad key or value."""
    names = {f.name for f in fields(PhysicsSettings)}
    changes = {}
    for text in assignments:
        key, sep, value = text.partition("=")
        if not sep or key not in names:
            raise ValueError(f"--set: {text!r} is not KEY=VALUE with KEY one of {sorted(names)}")
        try:
            parsed = json.loads(value)
        except ValueError:
            raise ValueError(f"--set {key}: {value!r} is not JSON") from None
        changes[key] = tuple(parsed) if isinstance(parsed, list) else parsed
    return replace(settings, **changes)


def final_tilt_deg(poses: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(pose_vector_to_matrix(poses[-1])[2, 2], -1.0, 1.0))))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="mixed")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--count", type=int, default=20)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="override a REALITY field")
    args = parser.parse_args(argv)
    try:
        reality = overridden(REALITY, args.set)
    except ValueError as exc:
        parser.error(str(exc))
    scenario = get_scenario(args.scenario)
    base = ObjectShape("box", (0.08, 0.08, 0.08), 0.1) if args.scenario == "box" else ObjectShape.standard_polyflap()
    specs = [sample_trial(scenario, base, args.seed, i) for i in range(args.count)]
    runs = {}
    for name, settings in (("nominal", NOMINAL), ("reality", reality)):
        with CellWorld(settings) as world:
            runs[name] = [simulate_push(world, s.shape, s.object_pose, s.plan).object_poses for s in specs]
    errors = [
        trajectory_errors(real, nominal, spec.shape, num_points=500, seed=0)
        for spec, nominal, real in zip(specs, runs["nominal"], runs["reality"])
    ]
    e_av = np.array([e["E_av"] for e in errors])
    e_f = np.array([e["E_f"] for e in errors])
    sem = e_av.std(ddof=1) / math.sqrt(len(e_av)) if len(e_av) > 1 else float("nan")
    print(f"{args.scenario}, seed {args.seed}, trials 0-{args.count - 1}: nominal as a prediction of reality")
    print(f"  E_av {e_av.mean():.3f} +- {sem:.3f} (median {np.median(e_av):.3f}), E_f {e_f.mean():.3f}")
    for name, poses in runs.items():
        travel = [float(np.linalg.norm(p[-1, :3] - p[0, :3])) for p in poses]
        toppled = sum(final_tilt_deg(p) > 45.0 for p in poses)
        print(f"  {name}: mean travel {np.mean(travel):.3f} m (max {max(travel):.3f}), toppled {toppled}/{len(poses)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
