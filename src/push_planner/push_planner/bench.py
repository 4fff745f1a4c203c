"""Benchmarks `pushcell bench ik` and `pushcell bench planner` (last output line: one JSON object).

ik: the TRAC-IK protocol: N random joint vectors within the limits (default 10000, --quick 500),
forward kinematics, then IK from a fixed nominal seed (the middle of the joint ranges); success =
position error <= 1e-5 m and orientation error <= 1e-4 rad. Measured in the same run: the DE IK,
ikpy (PyPI) on the sim_bridge URDF (or a URDF generated from the chain when that is absent) and a
plain damped-least-squares Newton baseline.

planner: 100 random start/goal pairs (finger >= 5 cm above the table, collision free) in a cell with
the table and 3 obstacle boxes; success rate, median planning time, path length relative to the
straight joint-space line (where that line is free), and a dense re-check of every returned
trajectory (the cubic Hermite motion sampled so that no arm point moves more than 1 mm between
checks, skin 0).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from push_planner.collision import ArmCollisionModel, Box, katana_collision_model
from push_planner.ik import DifferentialEvolutionIK, DLSNewtonIK
from push_planner.kinematics import chain_from_urdf, chain_to_urdf, katana_chain, pose_error, sim_bridge_urdf_path
from push_planner.planner import PathPlanner, path_length
from push_planner.trajectory import JointTrajectoryArrays

POSITION_TOLERANCE = 1e-5
ORIENTATION_TOLERANCE = 1e-4


def _summary(success: list[bool], times_s: list[float], cpu_s: list[float]) -> dict[str, float]:
    t = np.asarray(times_s) * 1000.0
    c = np.asarray(cpu_s) * 1000.0
    return {
        "success_rate": round(float(np.mean(success)), 4),
        "median_ms": round(float(np.median(t)), 4),
        "p95_ms": round(float(np.percentile(t, 95)), 4),
        "median_cpu_ms": round(float(np.median(c)), 4),
        "p95_cpu_ms": round(float(np.percentile(c, 95)), 4),
        "samples": len(success),
    }


def ik_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="pushcell bench ik")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("-n", "--samples", type=int, default=None)
    parser.add_argument("--ikpy-samples", type=int, default=None, help="ikpy is slow: run it on the first K targets")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    n = args.samples or (500 if args.quick else 10000)
    n_ikpy = min(n, args.ikpy_samples or n)
    chain = katana_chain()
    urdf = sim_bridge_urdf_path()
    tmp = None
    if urdf is None:
        tmp = tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False)
        tmp.write(chain_to_urdf(chain))
        tmp.close()
        urdf = Path(tmp.name)
        urdf_source = "generated from the Katana chain"
    else:
        urdf_source = str(urdf)
        # The library model and the URDF must agree, or the comparison is meaningless.
        check = np.random.default_rng(1).uniform(chain.lower, chain.upper, (100, chain.dof))
        diff = np.abs(chain_from_urdf(urdf).forward_kinematics(check) - chain.forward_kinematics(check)).max()
        if diff > 1e-9:
            print(f"warning: URDF and Katana model differ by {diff:.3g}")
    rng = np.random.default_rng(args.seed)
    targets_q = rng.uniform(chain.lower, chain.upper, (n, chain.dof))
    goals = chain.forward_kinematics(targets_q)
    nominal = 0.5 * (chain.lower + chain.upper)

    results: dict[str, dict[str, float]] = {}
    de = DifferentialEvolutionIK(chain, seed=args.seed)
    dls = DLSNewtonIK(chain)
    for name, solve in (
        ("de_ik", lambda g: de.solve(g, seed_q=nominal)),
        ("dls_newton", lambda g: dls.solve(g, nominal)),
    ):
        ok, times, cpu = [], [], []
        for g in goals:
            t0, c0 = time.perf_counter(), time.thread_time()
            r = solve(g)
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            ok.append(r.position_error <= POSITION_TOLERANCE and r.orientation_error <= ORIENTATION_TOLERANCE)
        results[name] = _summary(ok, times, cpu)
        print(name, json.dumps(results[name]), flush=True)

    from ikpy.chain import Chain

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        probe = Chain.from_urdf_file(str(urdf), base_elements=["base_link"])
        mask = [link.joint_type == "revolute" for link in probe.links]
        ik_chain = Chain.from_urdf_file(str(urdf), base_elements=["base_link"], active_links_mask=mask)
        active = np.flatnonzero(mask)
        seed_full = np.zeros(len(ik_chain.links))
        seed_full[active] = nominal
        ok, times, cpu = [], [], []
        for g in goals[:n_ikpy]:
            t0, c0 = time.perf_counter(), time.thread_time()
            sol = ik_chain.inverse_kinematics_frame(g, initial_position=seed_full, orientation_mode="all")
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            dp, dr = pose_error(chain.forward_kinematics(np.asarray(sol)[active]), g)
            ok.append(bool(dp <= POSITION_TOLERANCE and dr <= ORIENTATION_TOLERANCE))
    results["ikpy"] = _summary(ok, times, cpu)
    print("ikpy", json.dumps(results["ikpy"]), flush=True)
    if tmp is not None:
        Path(tmp.name).unlink(missing_ok=True)
    out = {
        "benchmark": "ik",
        "protocol": "TRAC-IK: random joints within limits, FK, IK from the nominal (mid-range) seed",
        "samples": n,
        "position_tolerance_m": POSITION_TOLERANCE,
        "orientation_tolerance_rad": ORIENTATION_TOLERANCE,
        "urdf": urdf_source,
        "success_rate": results["de_ik"]["success_rate"],
        "median_ms": results["de_ik"]["median_ms"],
        "p95_ms": results["de_ik"]["p95_ms"],
        "ikpy": results["ikpy"],
        "dls_newton": results["dls_newton"],
        "median_cpu_ms": results["de_ik"]["median_cpu_ms"],
        "speedup_vs_ikpy": round(results["ikpy"]["median_ms"] / results["de_ik"]["median_ms"], 2),
        "speedup_vs_ikpy_cpu": round(results["ikpy"]["median_cpu_ms"] / results["de_ik"]["median_cpu_ms"], 2),
        "speedup_vs_dls_newton": round(results["dls_newton"]["median_ms"] / results["de_ik"]["median_ms"], 2),
    }
    print(json.dumps(out))
    return 0


def benchmark_cell() -> list[Box]:
    """Three obstacle boxes on the table in front of and beside the arm."""
    return [
        Box(np.array([0.0, 0.38, 0.08]), np.array([0.04, 0.04, 0.08]), name="front"),
        Box(np.array([0.3, 0.2, 0.1]), np.array([0.05, 0.05, 0.1]), name="left"),
        Box(np.array([-0.3, 0.2, 0.1]), np.array([0.05, 0.05, 0.1]), name="right"),
    ]


def random_free_configurations(
    model: ArmCollisionModel, count: int, rng: np.random.Generator, min_finger_height: float = 0.05
) -> np.ndarray:
    chain = model.chain
    out: list[np.ndarray] = []
    while len(out) < count:
        q = rng.uniform(chain.lower, chain.upper, (256, chain.dof))
        ok = model.is_free(q) & (chain.forward_kinematics(q)[:, 2, 3] >= min_finger_height)
        out.extend(q[ok])
    return np.array(out[:count])


def trajectory_collision_free(model: ArmCollisionModel, traj: JointTrajectoryArrays, resolution: float = 0.001) -> bool:
    """Re-check the executed (cubic Hermite) motion so no arm point moves more than `resolution` between checks."""
    times = []
    for k in range(len(traj.times) - 1):
        # Hermite segments stay close to the chord; sample twice as densely as the chord needs.
        steps = 2 * int(model.steps_for(traj.positions[k], traj.positions[k + 1], resolution)) + 2
        times.append(np.linspace(traj.times[k], traj.times[k + 1], steps, endpoint=False))
    times.append(traj.times[-1:])
    t = np.concatenate(times)
    q, _ = traj.sample(t)
    free = np.concatenate([model.is_free(q[s : s + 4096], skin=0.0) for s in range(0, len(q), 4096)])
    return bool(free.all())


def planner_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="pushcell bench planner")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("-n", "--pairs", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    n = args.pairs or (20 if args.quick else 100)
    chain = katana_chain()
    model = katana_collision_model(chain, benchmark_cell())
    planner = PathPlanner(chain, model)
    rng = np.random.default_rng(args.seed)
    starts = random_free_configurations(model, n, rng)
    goals = random_free_configurations(model, n, rng)
    success, plan_ms, plan_cpu_ms, ratios_free, ratios_blocked, dense_ok, blocked_ms = [], [], [], [], [], [], []
    for k, (a, b) in enumerate(zip(starts, goals)):
        t0, c0 = time.perf_counter(), time.thread_time()
        r = planner.plan(a, b, seed=args.seed + k)
        plan_ms.append((time.perf_counter() - t0) * 1000.0)
        plan_cpu_ms.append((time.thread_time() - c0) * 1000.0)
        success.append(r.success)
        if not r.success:
            continue
        straight = float(np.linalg.norm(b - a))
        ratio = path_length(r.path) / max(straight, 1e-9)
        free_line = bool(model.edges_free(a[None], b[None])[0])
        (ratios_free if free_line else ratios_blocked).append(ratio)
        if not free_line:
            blocked_ms.append(plan_ms[-1])
        ok_ends = np.allclose(r.trajectory.positions[0], a) and np.allclose(r.trajectory.positions[-1], b)
        dense_ok.append(ok_ends and trajectory_collision_free(model, r.trajectory))
    out = {
        "benchmark": "planner",
        "pairs": n,
        "obstacle_boxes": len(model.obstacles),
        "success_rate": round(float(np.mean(success)), 4),
        "median_plan_ms": round(float(np.median(plan_ms)), 2),
        "p95_plan_ms": round(float(np.percentile(plan_ms, 95)), 2),
        "median_plan_cpu_ms": round(float(np.median(plan_cpu_ms)), 2),
        "path_length_ratio": round(float(np.mean(ratios_free)), 4) if ratios_free else None,
        "straight_line_free_pairs": len(ratios_free),
        "path_length_ratio_blocked_pairs": round(float(np.mean(ratios_blocked)), 4) if ratios_blocked else None,
        "median_plan_ms_blocked_pairs": round(float(np.median(blocked_ms)), 2) if blocked_ms else None,
        "collision_free": bool(all(dense_ok)) and len(dense_ok) == int(np.sum(success)),
        "recheck_resolution_m": 0.001,
    }
    print(json.dumps(out))
    return 0
