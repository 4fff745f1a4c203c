"""How far does a simulated push's outcome move when its start moves by a little? For pushes of a
scenario, the E_av (Eq. 5.27, pushcell_common.metrics) between the push simulated as sampled and
the same push with the starting object turned about the vertical by 1e-7 rad, tilted by 1e-7 rad,
or moved by 1 mm (world x; the perturbed trajectory is moved back before comparing).

No predictor sees a 1e-7 rad turn, so what it moves is noise in the trials; 1 mm is the scale of
a real difference between pushes. Session 19 found the first large with rigid contacts
(simulation version 5) and small with compliant ones (the object's in version 6, the table's in
version 7). Pushes are trials `--first` onwards of `--seed`, away from the experiments' pools'
indices. `--contact-stiffness` sets the object's contacts (with the table and the finger),
`--table-contact-stiffness` the table's; "none" makes them rigid.

    .venv/bin/python scripts/push_sensitivity.py --count 60
    .venv/bin/python scripts/push_sensitivity.py --count 60 --table-contact-stiffness none
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from pushcell_common.metrics import trajectory_errors
from pushcell_common.rigid_body import so3_exp
from pushcell_common.shapes import ObjectShape
from sim_bridge.cli import load_shape
from sim_bridge.physics import PhysicsSettings, physics_preset
from sim_bridge.pushes import sample_trial, simulate_push
from sim_bridge.scenarios import get_scenario
from sim_bridge.world import CellWorld

SHAPE_FILE = Path(__file__).resolve().parents[1] / "src/sim_bridge/config/standard_polyflap.yaml"


def perturbed_start(pose: np.ndarray, perturbation: str) -> tuple[np.ndarray, np.ndarray]:
    """The start pose (4x4) under a named perturbation, and the world offset (3,) to take back off."""
    moved, offset = pose.copy(), np.zeros(3)
    if perturbation == "turn_1e-7_rad":
        moved[:3, :3] = so3_exp([0.0, 0.0, 1e-7]) @ pose[:3, :3]
    elif perturbation == "tilt_1e-7_rad":
        moved[:3, :3] = pose[:3, :3] @ so3_exp([1e-7, 0.0, 0.0])
    elif perturbation == "shift_1_mm":
        offset[0] = 1e-3
        moved[:3, 3] += offset
    elif perturbation != "none":
        raise ValueError(f"perturbation: unknown {perturbation!r}")
    return moved, offset


PERTURBATIONS = ("turn_1e-7_rad", "tilt_1e-7_rad", "shift_1_mm")


def sensitivity(
    settings: PhysicsSettings,
    scenario: str,
    seed: int,
    indices: list[int],
    perturbations: tuple[str, ...] = PERTURBATIONS,
    shape: ObjectShape | None = None,
) -> dict[str, np.ndarray]:
    """E_av (len(indices),) of each perturbed push against the push as sampled, per perturbation."""
    shape = shape or load_shape(SHAPE_FILE)
    errors = {name: np.empty(len(indices)) for name in perturbations}
    with CellWorld(settings) as world:
        for k, index in enumerate(indices):
            spec = sample_trial(get_scenario(scenario), shape, seed, index)
            truth = simulate_push(world, spec.shape, spec.object_pose, spec.plan).object_poses
            for name in perturbations:
                start, offset = perturbed_start(spec.object_pose, name)
                poses = simulate_push(world, spec.shape, start, spec.plan).object_poses
                poses[:, :3] -= offset
                errors[name][k] = trajectory_errors(truth, poses, spec.shape)["E_av"]
    return errors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="mixed")
    parser.add_argument("--physics", default="nominal", help="physics preset (sim_bridge.physics)")
    parser.add_argument(
        "--contact-stiffness", default=None, help="object contact stiffness N/m, or 'none' for rigid contacts"
    )
    parser.add_argument("--contact-damping", type=float, default=None, help="N s/m (with --contact-stiffness)")
    parser.add_argument(
        "--table-contact-stiffness", default=None, help="table contact stiffness N/m, or 'none' for rigid contacts"
    )
    parser.add_argument(
        "--table-contact-damping", type=float, default=None, help="N s/m (with --table-contact-stiffness)"
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--first", type=int, default=5000, help="first trial index")
    parser.add_argument("--count", type=int, default=60)
    args = parser.parse_args()
    settings = physics_preset(args.physics)
    if args.contact_stiffness is not None:
        stiffness = None if args.contact_stiffness == "none" else float(args.contact_stiffness)
        damping = None if stiffness is None else args.contact_damping or settings.contact_damping
        settings = replace(settings, contact_stiffness=stiffness, contact_damping=damping)
    if args.table_contact_stiffness is not None:
        stiffness = None if args.table_contact_stiffness == "none" else float(args.table_contact_stiffness)
        damping = None if stiffness is None else args.table_contact_damping or settings.table_contact_damping or 35.0
        settings = replace(settings, table_contact_stiffness=stiffness, table_contact_damping=damping)
    indices = list(range(args.first, args.first + args.count))
    errors = sensitivity(settings, args.scenario, args.seed, indices)
    figures = {
        "scenario": args.scenario,
        "physics": args.physics,
        "contact_stiffness": settings.contact_stiffness,
        "contact_damping": settings.contact_damping,
        "table_contact_stiffness": settings.table_contact_stiffness,
        "table_contact_damping": settings.table_contact_damping,
        "pushes": len(indices),
    }
    for name, e in errors.items():
        figures[name] = {
            "E_av_mean": round(float(e.mean()), 4),
            "median": round(float(np.median(e)), 4),
            "p90": round(float(np.percentile(e, 90)), 4),
        }
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
