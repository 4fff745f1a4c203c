"""`pushcell bench tracker`: accuracy, speed, loss and initialisation of the edge tracker.

Sequences (object_tracker.scenes.standard_sequences) at 640x480 and 15 Hz with the finger in
view: standard polyflap slide, rotate, tip back, topple; box slide and rotate. Rendered by
sim_bridge's TableCamera over a CellWorld when sim_bridge is installed (--source auto), with
the object and finger placed at scripted ground-truth poses; else by this package's pybullet
scene. With sim_bridge, also real pushes of the simulator (sim_bridge.pushes, scenario
"mixed", pybullet physics; --sim-pushes N), rendered the same way. The tracker starts from
the first frame's true pose; initialisation is measured separately on random resting placements with no pose given.

Rotation error convention: the smallest angle between the estimate and truth over the body
symmetries S of the shape (object_tracker.model.body_symmetries: rotations mapping the
model onto itself within 1e-4 m, or within 1.5 plate thicknesses for thin-plate objects): the
standard polyflap's flange swap (180 deg about body (0, 1, 1)/sqrt 2, the two look alike up
to the 4 mm thickness), the box's 180-degree turns about its axes (D2; more for equal sides).
The position error uses the same S. A frame counts as lost when the tracker reports no pose
or its error exceeds 10 mm or 10 degrees; accuracy figures are over the frames with a pose.
Timing: CPU time (time.process_time) of EdgeTracker.update per frame with OpenCV on one
thread, i.e. the cost on one core even when the machine is shared; the wall time is reported too.
topple_recovery_s: per toppling sequence (scripted, or a sim push whose object turned faster than
90 deg/s), the time from the end of the fall until the track is within 5 mm / 5 deg for good;
the worst over the topples.
Baseline in the same run: holding the first pose (no tracking).
Last printed line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import cv2
import numpy as np

from object_tracker.model import Camera, body_symmetries, pose_errors
from object_tracker.scenes import (
    make_renderer,
    resting_pose,
    sim_bridge_available,
    sim_push_sequences,
    standard_sequences,
)
from object_tracker.tracker import EdgeTracker
from pushcell_common.rigid_body import make_transform
from pushcell_common.shapes import ObjectShape

LOST_MM, LOST_DEG = 10.0, 10.0
RECOVERED_MM, RECOVERED_DEG = 5.0, 5.0
INIT_OK_MM, INIT_OK_DEG = 5.0, 5.0


def run_sequence(seq, width: int, height: int, source: str, noise_std: float = 0.0) -> dict:
    renderer = make_renderer(seq.shape, width, height, source, noise_std)
    try:
        renderer.render_sequence(seq)
        camera = Camera.from_camera_info(renderer.camera_info())
        tracker = EdgeTracker(seq.shape, camera, renderer.world_from_camera)
    finally:
        renderer.close()
    symmetries = body_symmetries(seq.shape)
    tracker.initialize(seq.images[0], seq.object_poses[0])
    pos, rot, times, wall, lost, static, rot_identity = [], [], [], [], [], [], []
    for k, image in enumerate(seq.images):
        w0, t0 = time.perf_counter(), time.process_time()
        result = tracker.update(image)
        times.append(1000.0 * (time.process_time() - t0))
        wall.append(1000.0 * (time.perf_counter() - w0))
        truth = seq.object_poses[k]
        static.append(pose_errors(seq.object_poses[0], truth, symmetries)[0])
        if result.pose is None:
            lost.append(True)
            pos.append(np.nan)
            rot.append(np.nan)
            continue
        p, r = pose_errors(result.pose, truth, symmetries)
        pos.append(p)
        rot.append(r)
        rot_identity.append(pose_errors(result.pose, truth, [np.eye(4)])[1])
        lost.append(p > LOST_MM or r > LOST_DEG)
    pos_a, rot_a = np.array(pos), np.array(rot)
    out = {
        "frames": len(seq.images),
        "pos_err_mm_mean": float(np.nanmean(pos_a)) if np.isfinite(pos_a).any() else None,
        "pos_err_mm_max": float(np.nanmax(pos_a)) if np.isfinite(pos_a).any() else None,
        "rot_err_deg_mean": float(np.nanmean(rot_a)) if np.isfinite(rot_a).any() else None,
        "ms_per_frame_median": float(np.median(times)),
        "wall_ms_per_frame_median": float(np.median(wall)),
        "frames_lost": int(np.sum(lost)),
        "static_pos_err_mm_mean": float(np.mean(static)),
        "rot_err_deg_mean_without_symmetry": float(np.mean(rot_identity)) if rot_identity else None,
        "_pos": pos_a,
        "_rot": rot_a,
        "_times": times,
        "_wall": np.array(wall),
        "_rot_identity": np.array(rot_identity, float),
    }
    if seq.topple_end_index is None:
        seq.topple_end_index = topple_end_index(seq.object_poses, seq.rate_hz)
    if seq.topple_end_index is not None:
        ok = np.isfinite(pos_a) & (pos_a <= RECOVERED_MM) & (rot_a <= RECOVERED_DEG)
        recovered = None
        for k in range(seq.topple_end_index, len(ok)):
            if ok[k:].all():
                recovered = max(0.0, (k - seq.topple_end_index) / seq.rate_hz)
                break
        out["topple_recovery_s"] = recovered
    return out


def topple_end_index(poses: np.ndarray, rate_hz: float, fast_deg_s: float = 90.0, still_deg_s: float = 10.0):
    """Frame where a topple (or a fall back) ends: after the last frame tilting faster than
    fast_deg_s (the body's vertical direction changing, not yaw), the first frame tilting
    slower than still_deg_s; None without a fast tilt."""
    up = poses[:, 2, :3]  # world z in body coordinates
    cos = np.clip(np.sum(up[:-1] * up[1:], axis=1), -1.0, 1.0)
    speed = np.degrees(np.arccos(cos)) * rate_hz
    fast = np.flatnonzero(speed > fast_deg_s)
    if len(fast) == 0:
        return None
    for k in range(fast[-1] + 1, len(speed)):
        if speed[k] < still_deg_s:
            return k + 1
    return None


def run_initialisation(
    shape: ObjectShape, trials: int, width: int, height: int, source: str, seed: int, noise_std: float = 0.0
) -> dict:
    renderer = make_renderer(shape, width, height, source, noise_std)
    rng = np.random.default_rng(seed)
    rests = shape.stable_resting_poses()
    symmetries = body_symmetries(shape)
    successes, times, errors = 0, [], []
    try:
        camera = Camera.from_camera_info(renderer.camera_info())
        for _ in range(trials):
            truth = resting_pose(
                shape,
                rng.uniform(-0.10, 0.06),
                rng.uniform(0.27, 0.43),
                rng.uniform(-math.pi, math.pi),
                int(rng.integers(len(rests))),
            )
            angle = rng.uniform(0.0, 2.0 * math.pi)
            reach = rng.uniform(0.10, 0.15)
            finger = make_transform(
                np.eye(3),
                [truth[0, 3] + reach * math.cos(angle), truth[1, 3] + reach * math.sin(angle), rng.uniform(0.03, 0.08)],
            )
            image = renderer.render(truth, finger)
            tracker = EdgeTracker(shape, camera, renderer.world_from_camera)
            t0 = time.perf_counter()
            result = tracker.initialize(image)
            times.append(1000.0 * (time.perf_counter() - t0))
            if result.pose is None:
                errors.append(None)
                continue
            p, r = pose_errors(result.pose, truth, symmetries)
            errors.append((p, r))
            successes += p <= INIT_OK_MM and r <= INIT_OK_DEG
    finally:
        renderer.close()
    return {"success_rate": successes / trials, "trials": trials, "ms_median": float(np.median(times))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pushcell bench tracker", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter sequences, 10 placements")
    parser.add_argument("--source", choices=("auto", "sim", "pybullet"), default="auto")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--placements", type=int, default=None, help="initialisation trials (default 50, quick 10)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise-std", type=float, default=0.0, help="pixel noise of the sim camera (0-255 units)")
    parser.add_argument(
        "--sim-pushes", type=int, default=None, help="physics pushes of sim_bridge to add (default 4, quick 2)"
    )
    args = parser.parse_args(argv or [])
    cv2.setNumThreads(1)
    placements = args.placements or (10 if args.quick else 50)
    per_seq = {}
    sequences = standard_sequences(quick=args.quick)
    pushes = args.sim_pushes if args.sim_pushes is not None else (2 if args.quick else 4)
    if pushes > 0 and args.source != "pybullet" and sim_bridge_available():
        sequences += sim_push_sequences(pushes, seed=args.seed, scenario="mixed")
    for seq in sequences:
        res = run_sequence(seq, args.width, args.height, args.source, args.noise_std)
        per_seq[seq.name] = res
        print(
            f"{seq.name}: {res['frames']} frames, pos {res['pos_err_mm_mean']:.2f} mm mean "
            f"(max {res['pos_err_mm_max']:.2f}), rot {res['rot_err_deg_mean']:.2f} deg, "
            f"{res['ms_per_frame_median']:.1f} ms/frame, lost {res['frames_lost']}",
            flush=True,
        )
    pos = np.concatenate([r["_pos"] for r in per_seq.values()])
    rot = np.concatenate([r["_rot"] for r in per_seq.values()])
    times = np.concatenate([r["_times"] for r in per_seq.values()])
    frames = sum(r["frames"] for r in per_seq.values())
    lost = sum(r["frames_lost"] for r in per_seq.values())
    static = float(np.mean([r["static_pos_err_mm_mean"] for r in per_seq.values()]))
    init = run_initialisation(
        ObjectShape.standard_polyflap(), placements, args.width, args.height, args.source, args.seed, args.noise_std
    )
    print(f"initialisation (standard polyflap): {init}", flush=True)
    box_init = run_initialisation(
        ObjectShape("box", (0.06, 0.08, 0.05), 0.15),
        max(5, placements // 5),
        args.width,
        args.height,
        args.source,
        args.seed + 1,
        args.noise_std,
    )
    print(f"initialisation (box): {box_init}", flush=True)
    topple = [r.get("topple_recovery_s") for r in per_seq.values() if "topple_recovery_s" in r]
    wall = np.concatenate([r["_wall"] for r in per_seq.values()])
    rot_identity = float(np.nanmean(np.concatenate([r["_rot_identity"] for r in per_seq.values()])))
    source = args.source if args.source != "auto" else ("sim" if sim_bridge_available() else "pybullet")
    pos_mean = float(np.nanmean(pos))
    summary = {
        "bench": "tracker",
        "quick": bool(args.quick),
        "renderer": "sim_bridge.camera.TableCamera" if source == "sim" else "object_tracker.scenes.TableSceneRenderer",
        "resolution": [args.width, args.height],
        "noise_std": args.noise_std,
        "rate_hz": 15.0,
        "frames": frames,
        "pos_err_mm_mean": round(pos_mean, 3),
        "pos_err_mm_max": round(float(np.nanmax(pos)), 3),
        "rot_err_deg_mean": round(float(np.nanmean(rot)), 3),
        "ms_per_frame_median": round(float(np.median(times)), 2),
        "frames_lost_pct": round(100.0 * lost / frames, 2),
        "init_success_rate": init["success_rate"],
        "init_success_rate_box": box_init["success_rate"],
        "init_ms_median": round(init["ms_median"], 1),
        "wall_ms_per_frame_median": round(float(np.median(wall)), 2),
        "topple_recovery_s": (None if None in topple else max(topple)) if topple else None,
        "topples": len(topple),
        "rot_err_deg_mean_without_symmetry": round(rot_identity, 3),
        "baseline_static_pos_err_mm_mean": round(static, 3),
        "pos_err_ratio_to_static": round(pos_mean / static, 4) if static > 0 else None,
        "rotation_symmetry": "min over body symmetries S (same S for position): polyflap flange swap "
        "(180 deg about body (0,1,1)/sqrt2, alike within 1.5 plate thicknesses), box D2 (180 deg about each axis)",
        "sequences": {
            name: {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items() if not k.startswith("_")}
            for name, r in per_seq.items()
        },
    }
    print(json.dumps(summary))
    return 0
