"""`pushcell bench sim [--quick] [--jobs J]`: speed and determinism of the simulated cell.

Figures (last line, one JSON object): sim_steps_per_s (physics steps with the finger pushing the
object), push_wall_s (median wall time of one 10 s push with control and sampling at 15 Hz),
realtime_factor (10 s / push_wall_s), bag_write_s (one trial bag), deterministic (two runs of
the same trial bitwise equal, and equal to the same trial made by a --jobs worker process),
trials_per_s with --jobs J (default 2) and with 1 job (the baseline of the speed-up, measured in
the same run), minutes_per_1000_trials at --jobs J; camera_frame_ms (a 320x240 frame over the
cached table image, at the poses of a push), camera_whole_scene_ms (the same frames with the table
drawn every time, the baseline measured in the same run), camera_speedup and
camera_pixels_differing (per frame, between the two).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from pushcell_common.rigid_body import pose_vector_to_matrix
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import read_trial
from sim_bridge.camera import TableCamera
from sim_bridge.pushes import (
    generate_pushes,
    plan_contact_push,
    resting_pose,
    sample_trial,
    simulate_push,
    write_push_trial,
)
from sim_bridge.scenarios import get_scenario
from sim_bridge.world import CellWorld


def _steps_per_s(steps: int) -> float:
    shape = ObjectShape.standard_polyflap()
    scenario = get_scenario("mixed")
    pose = resting_pose(shape, 0.0, 0.35, 0.0)
    plan = plan_contact_push(scenario, shape, pose, "front", "orthogonal", 0.3, 0.0, 0.0, 0.25, 0.0)
    with CellWorld() as world:
        world.spawn_object(shape, pose)
        world.set_finger_pose(plan.pose_at(0.0), teleport=True)
        world.set_finger_pose(plan.pose_at(plan.move_end))  # pushing against the object
        start = time.perf_counter()
        world.step(steps)
        return steps / (time.perf_counter() - start)


def _camera_figures(frames: int) -> dict:
    """Frame times over the cached table image and of the whole scene, at a push's poses."""
    shape = ObjectShape.standard_polyflap()
    spec = sample_trial(get_scenario("mixed"), shape, 0, 0)
    camera = TableCamera(320, 240)
    cached = whole = 0.0
    differing = 0
    with CellWorld() as world:
        result = simulate_push(world, spec.shape, spec.object_pose, spec.plan)
        picks = np.linspace(0, len(result.object_poses) - 1, frames).astype(int)
        camera.render(world)  # draws the table image once, outside the timing
        for i in picks:
            world.set_object_pose(pose_vector_to_matrix(result.object_poses[i]))
            world.set_finger_pose(pose_vector_to_matrix(result.finger_poses[i]), teleport=True)
            start = time.perf_counter()
            rgba, _ = camera.draw(world)
            cached += time.perf_counter() - start
            start = time.perf_counter()
            whole_rgba, _ = camera.draw_scene(world.client)
            whole += time.perf_counter() - start
            differing += int(np.any(rgba != whole_rgba, axis=-1).sum())
    return {
        "camera_frame_ms": round(cached / frames * 1000.0, 2),
        "camera_whole_scene_ms": round(whole / frames * 1000.0, 2),
        "camera_speedup": round(whole / cached, 2),
        "camera_pixels_differing": round(differing / frames, 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pushcell bench sim")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--trials", type=int, default=None, help="trials for trials_per_s (default 40, quick 8)")
    args = parser.parse_args(argv)
    trials = args.trials or (8 if args.quick else 40)
    repeats = 3 if args.quick else 7
    shape = ObjectShape.standard_polyflap()
    scenario = get_scenario("mixed")

    steps_per_s = _steps_per_s(2400 if args.quick else 9600)
    walls, write_walls = [], []
    results = []
    with tempfile.TemporaryDirectory() as tmp, CellWorld() as world:
        for i in range(repeats):
            spec = sample_trial(scenario, shape, 0, i)
            start = time.perf_counter()
            result = simulate_push(world, spec.shape, spec.object_pose, spec.plan)
            walls.append(time.perf_counter() - start)
            start = time.perf_counter()
            write_push_trial(Path(tmp) / f"t{i}", spec, result)
            write_walls.append(time.perf_counter() - start)
            if i == 0:
                results.append(result)
        # Same trial again in a fresh world.
        spec = sample_trial(scenario, shape, 0, 0)
        with CellWorld() as fresh:
            again = simulate_push(fresh, spec.shape, spec.object_pose, spec.plan)
        deterministic = bool(
            np.array_equal(results[0].object_poses, again.object_poses)
            and np.array_equal(results[0].finger_poses, again.finger_poses)
        )
        push_wall = statistics.median(walls)
        # Throughput with J jobs and with 1 job; trial 0 from a worker must equal ours.
        start = time.perf_counter()
        generate_pushes(shape, "mixed", trials, 0, Path(tmp) / "jobs", jobs=args.jobs)
        wall_j = time.perf_counter() - start
        worker = read_trial(Path(tmp) / "jobs" / "trial_0000")
        deterministic = deterministic and bool(np.array_equal(worker.object_poses, again.object_poses))
        base_count = max(2, trials // 2)
        start = time.perf_counter()
        generate_pushes(shape, "mixed", base_count, 0, Path(tmp) / "one", jobs=1)
        wall_1 = time.perf_counter() - start
    figures = {
        "sim_steps_per_s": round(steps_per_s, 1),
        "push_wall_s": round(push_wall, 4),
        "realtime_factor": round(10.0 / push_wall, 2),
        "bag_write_s": round(statistics.median(write_walls), 4),
        "deterministic": deterministic,
        "jobs": args.jobs,
        "trials": trials,
        "trials_per_s": round(trials / wall_j, 3),
        "trials_per_s_1job": round(base_count / wall_1, 3),
        "speedup_vs_1job": round((trials / wall_j) / (base_count / wall_1), 3),
        "minutes_per_1000_trials": round(1000.0 / (trials / wall_j) / 60.0, 2),
        **_camera_figures(30 if args.quick else 150),
        "targets": {"realtime_factor": ">= 20", "deterministic": True, "minutes_per_1000_trials": "< 10"},
    }
    print(json.dumps(figures))
    return 0
