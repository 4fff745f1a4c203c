"""`pushcell demo`: the main job of the cell.

1. learn a predictor from simulated pushes (`pushcell sim pushes`, `pushcell train`; both
   cached under cache/demo/ after the first run);
2. bring up the cell (ros2_ws/launch/cell.yaml: sim, driver on the firmware's pty, planner,
   tracker, predictor) and wait until it is healthy;
3. for a few pushes on a standard polyflap at random poses: place it, find it with the camera
   (tracker initialisation without a pose), plan the push (planner), predict the object's motion
   (predictor service), execute the push through the driver over the serial link while the
   tracker follows the object, then compare prediction and tracked motion (E_av, E_f);
4. report, and write demo_output/ (report.json, per push the camera view with the tracked and
   predicted outlines and a top-down plot of the trajectories).

Everything happens over the cell's files, commands, topics, services and actions. Exits non-zero
if any part failed, naming it; a node that dies stops the cell and the demo.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from pushcell_common.cli import VersionQueryError, pushcell_command, query_version
from pushcell_common.launcher import Launcher, LaunchError, load_launch_file, package_prefix
from pushcell_common.metrics import trajectory_errors
from pushcell_common.msg_conversions import matrix_to_pose_msg, pose_msg_to_vector, stamp_to_ns, vector_to_pose_msg
from pushcell_common.rigid_body import make_transform, matrix_to_pose_vector, quat_angle, so3_exp
from pushcell_common.ros_env import claim_domain_id, ensure_localhost_discovery
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import find_trial_bags

PUSHCELL = pushcell_command()  # the CLI of this interpreter, PATH or not
ROOT = Path(__file__).resolve().parents[3]
LAUNCH_FILE = ROOT / "ros2_ws" / "launch" / "cell.yaml"
TRAIN_SCENARIO = "front_orthogonal"
STEP_NS = round(1e9 / 15)
HOME_JOINTS = (0.0, -1.57, 1.57, 1.0, 0.0)  # finger above the push area (planner.home)


class DemoError(RuntimeError):
    """A part of the demo failed; the message names it."""


def _share_file(package: str, relative: str) -> Path:
    prefix = package_prefix(package)
    if prefix is None:
        raise DemoError(f"package {package} is not installed (run make setup)")
    return prefix / "share" / package / relative


def _run(cmd: list[str], what: str, log: Path) -> None:
    print(f"      $ {' '.join(cmd)}", flush=True)
    with log.open("w") as f:
        result = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, text=True)
    if result.returncode != 0:
        tail = log.read_text().strip().splitlines()[-5:]
        raise DemoError(f"{what} failed (exit {result.returncode}; log {log}): " + " | ".join(tail))


def simulator_version() -> str:
    """`pushcell sim version`: cached trials and models are named by it, so a new simulator
    makes them again instead of the demo predicting new physics from old pushes."""
    try:
        return query_version("sim", "version")
    except VersionQueryError as exc:
        raise DemoError(str(exc)) from exc


def prepare_model(cache: Path, count: int, seed: int, method: str) -> tuple[Path, Path]:
    """Training trials and a learned model, generated once per simulator version and reused."""
    cache.mkdir(parents=True, exist_ok=True)
    name = f"{TRAIN_SCENARIO}-{count}-{seed}-sim{simulator_version()}"
    trials = cache / f"trials-{name}"
    done_marker = trials / ".complete"
    if not done_marker.is_file():
        if trials.exists():
            import shutil

            shutil.rmtree(trials)
        shape_file = _share_file("sim_bridge", "config/standard_polyflap.yaml")
        _run(
            [
                *PUSHCELL,
                "sim",
                "pushes",
                "--shape",
                str(shape_file),
                "--scenario",
                TRAIN_SCENARIO,
                "--count",
                str(count),
                "--seed",
                str(seed),
                "--out",
                str(trials),
                "--jobs",
                str(os.cpu_count() or 1),
            ],
            "generating training pushes",
            cache / "sim_pushes.log",
        )
        done_marker.write_text(f"{len(find_trial_bags(trials))}\n")
        print(f"      generated {len(find_trial_bags(trials))} trials in {trials}", flush=True)
    else:
        print(f"      reusing {len(find_trial_bags(trials))} cached trials in {trials}", flush=True)
    model = cache / f"model-{method}-{name}.npz"
    if not model.is_file() or model.stat().st_mtime < done_marker.stat().st_mtime:
        _run(
            [*PUSHCELL, "train", "--bags", str(trials), "--method", method, "--out", str(model)],
            "learning the predictor",
            cache / "train.log",
        )
        print(f"      learned {method} model {model}", flush=True)
    else:
        print(f"      reusing learned model {model}", flush=True)
    return trials, model


class CellSupervisor:
    """Runs the cell's launcher in-process and watches for nodes that die."""

    def __init__(self, launch_file: Path, env: dict[str, str], log_path: Path) -> None:
        self.log = log_path.open("w")
        os.environ.update(env)  # before loading: the launch file expands ${PUSHCELL_MODEL} etc.
        specs = load_launch_file(launch_file)
        self.launcher = Launcher(specs, out=self.log, ready_timeout=120.0)
        self.died: list[tuple[str, int]] = []
        self.healthy = threading.Event()
        self._stop = threading.Event()
        self.launcher.start()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while not self._stop.is_set():
            died = self.launcher.check(0.1)
            if "health" in self.launcher._finished:
                self.healthy.set()
            if died:
                self.died = died
                return

    def check(self) -> None:
        if self.died:
            names = ", ".join(f"{name} (exit code {code})" for name, code in self.died)
            raise DemoError(f"cell node died: {names}")

    def wait_healthy(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.healthy.is_set():
            self.check()
            if time.monotonic() > deadline:
                raise DemoError(f"cell not healthy within {timeout_s:.0f} s (see {self.log.name})")
            time.sleep(0.1)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.launcher.shutdown()
        self.log.close()


def with_overrides(launch_file: Path, overrides: list[str], out: Path) -> Path:
    """The launch file with NODE.NAME=VALUE parameter overrides (a copy in out), or itself if none."""
    if not overrides:
        return launch_file
    import yaml

    data = yaml.safe_load(launch_file.read_text())
    nodes = {entry.get("name"): entry for entry in data["nodes"]}
    for item in overrides:
        key, _, value = item.partition("=")
        node, _, name = key.partition(".")
        if node not in nodes or not name or not _:
            raise DemoError(f"--param {item!r}: expected NODE.NAME=VALUE with NODE one of {sorted(nodes)}")
        nodes[node].setdefault("parameters", {})[name] = yaml.safe_load(value)
    for entry in data["nodes"]:  # relative files stay relative to the original launch file
        entry["parameter_files"] = [
            f if str(f).startswith("package://") else str((launch_file.parent / f).resolve())
            for f in entry.get("parameter_files", [])
        ]
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def random_object_pose(shape: ObjectShape, rng: np.random.Generator) -> np.ndarray:
    """A resting pose (7-vector) on the bottom flange in front of the arm, its front face turned
    towards the arm's base within +-10 deg, so that the radial push is reachable (see push_geometry)."""
    # On the bottom flange: the resting pose whose body z axis points up.
    rest = max(shape.stable_resting_poses(), key=lambda pose: pose[2, 2])
    x, y = rng.uniform(-0.02, 0.02), rng.uniform(0.36, 0.375)
    yaw = math.atan2(-x, y) + math.radians(rng.uniform(-10.0, 10.0))
    placed = make_transform(so3_exp([0.0, 0.0, yaw]), [x, y, 0.0]) @ rest
    return matrix_to_pose_vector(placed)


def align(stamps: np.ndarray, poses: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Poses at target stamps: the latest received at or before each target (the first if none)."""
    if len(stamps) == 0:
        raise DemoError("no poses received to compare with")
    idx = np.clip(np.searchsorted(stamps, targets, side="right") - 1, 0, len(stamps) - 1)
    return poses[idx]


RECORD_TOPICS = [
    "/camera/image_raw",
    "/camera/camera_info",
    "/camera/pose",
    "/object/shape",
    "/object/pose",
    "/object/confidence",
    "/finger/pose",
    "/sim/object_pose",
    "/sim/finger_pose",
    "/sim/joint_states",
    "/joint_states",
]


class PushRecorder:
    """`pushcell record` of the cell's topics during one push (for the replay tests' bags)."""

    def __init__(self, out: Path) -> None:
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.exists():
            import shutil

            shutil.rmtree(out)
        self.proc = subprocess.Popen(
            [*PUSHCELL, "record", "--compress", "--out", str(out), *RECORD_TOPICS],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        lines = []
        while not any("recording to" in line for line in lines):
            line = self.proc.stdout.readline()
            if not line:
                raise DemoError(f"pushcell record did not start for {out}: {' | '.join(lines[-3:])}")
            lines.append(line.strip())
        time.sleep(1.0)  # let it discover and match the topics

    def stop(self) -> str:
        import signal

        self.proc.send_signal(signal.SIGINT)
        out, _ = self.proc.communicate(timeout=60)
        return out


def run_push(
    client,
    index: int,
    shape: ObjectShape,
    rng: np.random.Generator,
    out_dir: Path,
    supervisor,
    record_dir: Path | None = None,
) -> dict:
    recorder = PushRecorder(record_dir / f"push_{index}") if record_dir is not None else None
    try:
        return _push(client, index, shape, rng, out_dir, supervisor)
    finally:
        if recorder is not None:
            print("      " + recorder.stop().strip().replace("\n", "\n      "), flush=True)


def _push(client, index: int, shape: ObjectShape, rng: np.random.Generator, out_dir: Path, supervisor) -> dict:
    from geometry_msgs.msg import Vector3

    from pushcell_bringup.cell_client import CellError
    from pushcell_bringup.pictures import draw_overlay, image_to_bgr, save_top_down
    from pushcell_bringup.push_geometry import front_push

    types = client.types
    place = random_object_pose(shape, rng)
    client.call("/sim/spawn_object", types["SpawnObject"].Request(shape=shape.to_msg(), pose=vector_to_pose_msg(place)))
    client.shape_pub.publish(shape.to_msg())
    spawned_ns = client.sim_time_ns
    # Wait for camera frames of the new scene (rendered after the object settled).
    client.wait_for(
        lambda: (client.images() or [(0, None)])[-1][0] > spawned_ns + 500_000_000,
        60.0,
        "a camera frame of the new scene",
    )
    client.sleep_sim(0.3)
    supervisor.check()
    # Find the object with the camera (no pose given).
    deadline = time.monotonic() + 30.0
    while True:  # the tracker may not have a camera frame of the new scene yet
        try:
            init = client.call("/tracker/initialize", types["InitTracker"].Request(use_pose=False), timeout_s=90.0)
            break
        except CellError as exc:
            if time.monotonic() > deadline:
                raise
            print(f"      tracker not ready ({exc}); retrying", flush=True)
            client.sleep_sim(1.0)
    found = pose_msg_to_vector(init.pose)
    init_err_mm = float(np.linalg.norm(found[:3] - place[:3]) * 1000)
    init_err_deg = float(np.degrees(quat_angle(found[3:], place[3:])))
    print(
        f"      tracker found the object {init_err_mm:.1f} mm / {init_err_deg:.1f} deg from where it was placed "
        f"(confidence {init.confidence:.2f})",
        flush=True,
    )
    # Plan the push from what the camera saw; where the arm cannot reach, try another contact.
    plan = None
    for attempt in range(1, 6):
        push = front_push(shape, found, rng)
        direction = Vector3(x=float(push.direction[0]), y=float(push.direction[1]), z=0.0)
        request = types["PlanPush"].Request(
            start_pose=matrix_to_pose_msg(push.start_pose),
            direction=direction,
            length=push.length,
            duration=push.duration,
            execute=False,
        )
        try:
            plan = client.call("/planner/plan_push", request, timeout_s=120.0)
            break
        except CellError as exc:
            start = push.start_pose[:3, 3]
            print(
                f"      attempt {attempt}: push from ({start[0]:.3f}, {start[1]:.3f}, {start[2]:.3f}) refused: {exc}",
                flush=True,
            )
    if plan is None:
        raise DemoError("the planner found no reachable push for this placement")
    points = plan.trajectory.points
    push_start_s = (
        points[plan.push_start_index].time_from_start.sec + points[plan.push_start_index].time_from_start.nanosec * 1e-9
    )
    total_s = points[-1].time_from_start.sec + points[-1].time_from_start.nanosec * 1e-9
    print(
        f"      planned: approach {push_start_s:.1f} s + push {total_s - push_start_s:.1f} s, "
        f"{len(plan.finger_trajectory)} finger poses ({plan.message})",
        flush=True,
    )
    # Predict the object's motion for the planned finger trajectory, sampled at 15 Hz.
    finger_stamps = np.array([stamp_to_ns(p.header.stamp) for p in plan.finger_trajectory])
    finger_poses = np.array([pose_msg_to_vector(p.pose) for p in plan.finger_trajectory])
    steps = np.arange(finger_stamps[0], finger_stamps[-1] + 1, STEP_NS)
    idx = np.clip(np.searchsorted(finger_stamps, steps), 0, len(finger_stamps) - 1)
    from pushcell_common.msg_conversions import pose_stamped_msg

    finger_msgs = [pose_stamped_msg(int(s - steps[0]), finger_poses[i]) for s, i in zip(steps, idx)]
    start = time.monotonic()
    prediction = client.call(
        "/predictor/predict_push",
        types["PredictPush"].Request(
            shape=shape.to_msg(), initial_object_pose=vector_to_pose_msg(found), finger_trajectory=finger_msgs
        ),
        timeout_s=120.0,
    )
    predict_s = time.monotonic() - start
    predicted = np.array([pose_msg_to_vector(p.pose) for p in prediction.object_poses])
    print(f"      predicted {len(predicted)} steps in {predict_s:.2f} s", flush=True)
    # Execute through the driver while the tracker follows the object.
    client.keep_images = True
    client.clear_images()
    sent_ns = client.sim_time_ns
    result = client.execute(plan.trajectory, timeout_s=total_s * 4 + 60.0)
    client.sleep_sim(1.0)
    client.keep_images = False
    supervisor.check()
    # Lift the arm back home, clear of the next object (the planner does not know about objects).
    home = client.call(
        "/planner/plan_path", types["PlanPath"].Request(goal_joints=list(HOME_JOINTS), execute=False), timeout_s=120.0
    )
    client.execute(home.trajectory, timeout_s=120.0)
    push_t0 = sent_ns + int(push_start_s * 1e9)
    targets = push_t0 + (steps - steps[0])
    tracked = align(*client.logs["tracked"].since(sent_ns), targets)
    truth = align(*client.logs["truth"].since(sent_ns), targets)
    tracked[0] = found  # the prediction's step 0 is the found pose
    errors = trajectory_errors(tracked, predicted, shape)
    tracker_errors = trajectory_errors(truth, tracked, shape, normalise=False)
    moved_cm = float(np.linalg.norm(truth[-1, :3] - truth[0, :3]) * 100)
    turned = float(np.degrees(quat_angle(truth[0, 3:], truth[-1, 3:])))
    record = {
        "push": index,
        "placed_pose": place.tolist(),
        "found_pose": found.tolist(),
        "init_error_mm": init_err_mm,
        "init_error_deg": init_err_deg,
        "push_start": push.start_pose[:3, 3].tolist(),
        "push_direction": push.direction.tolist(),
        "object_moved_cm": moved_cm,
        "object_turned_deg": turned,
        "E_av": errors["E_av"],
        "E_f": errors["E_f"],
        "E_av_m": errors["E_av_m"],
        "E_f_m": errors["E_f_m"],
        "tracker_error_mm_mean": tracker_errors["E_av_m"] * 1000,
        "prediction_s": predict_s,
        "driver_max_tracking_error_rad": float(result.max_tracking_error),
        "stamps_s": ((targets - targets[0]) * 1e-9).tolist(),
        "predicted_poses": predicted.tolist(),
        "tracked_poses": tracked.tolist(),
        "true_poses": truth.tolist(),
        "planned_finger_poses": finger_poses[idx].tolist(),
    }
    # Pictures.
    images = client.images()
    if images and client.camera_info is not None and client.camera_pose is not None:
        import cv2

        from pushcell_common.rigid_body import pose_vector_to_matrix

        intrinsics = np.array(client.camera_info.k, dtype=float).reshape(3, 3)
        world_from_camera = pose_vector_to_matrix(client.camera_pose)
        _stamp, msg = min(images, key=lambda item: abs(item[0] - int(targets[-1])))
        overlay = draw_overlay(
            image_to_bgr(msg),
            shape,
            world_from_camera,
            intrinsics,
            [(tracked[-1], (0, 200, 0), "tracked (green)"), (predicted[-1], (0, 0, 255), "predicted (red)")],
            f"push {index}: end, E_av {errors['E_av']:.2f} E_f {errors['E_f']:.2f}",
        )
        cv2.imwrite(str(out_dir / f"push_{index}_camera.png"), overlay)
        record["camera_picture"] = f"push_{index}_camera.png"
    save_top_down(
        out_dir / f"push_{index}_top_down.png",
        shape,
        finger_poses,
        tracked,
        predicted,
        truth,
        f"push {index}: moved {moved_cm:.1f} cm, turned {turned:.0f} deg",
    )
    record["top_down_picture"] = f"push_{index}_top_down.png"
    print(
        f"      object moved {moved_cm:.1f} cm, turned {turned:.0f} deg; prediction vs tracked: "
        f"E_av {errors['E_av']:.3f}, E_f {errors['E_f']:.3f} ({errors['E_av_m'] * 1000:.1f} mm mean); "
        f"tracker vs truth {record['tracker_error_mm_mean']:.1f} mm",
        flush=True,
    )
    return record


def run_demo(args: argparse.Namespace) -> int:
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    cache = Path(args.cache)
    started = time.monotonic()
    report: dict[str, Any] = {"pushes": [], "parts": []}
    failed: list[str] = []

    def part(title: str, func):
        print(f"[{len(report['parts']) + 1}] {title} ...", flush=True)
        t = time.monotonic()
        try:
            value = func()
            report["parts"].append({"part": title, "ok": True, "seconds": round(time.monotonic() - t, 2)})
            return value
        except Exception as exc:  # noqa: BLE001 - report the failing part by name and go on or stop
            print(f"      FAILED: {exc}", flush=True)
            report["parts"].append({"part": title, "ok": False, "error": str(exc)})
            failed.append(title)
            return None

    shape = ObjectShape.standard_polyflap()
    prepared = part(
        "learning a predictor from simulated pushes",
        lambda: prepare_model(cache, args.train_trials, args.seed, args.method),
    )
    supervisor = client = None
    if prepared is not None:
        env = {"PUSHCELL_MODEL": str(prepared[1].resolve())}
        ensure_localhost_discovery()
        os.environ.setdefault("ROS_DOMAIN_ID", str(claim_domain_id()))

        record_dir = Path(args.record_dir) if args.record_dir else None
        launch_file = with_overrides(Path(args.launch), args.param, out_dir / "cell_launch.yaml")

        def bring_up():
            nonlocal supervisor
            supervisor = CellSupervisor(launch_file, env, out_dir / "cell.log")
            supervisor.wait_healthy(180.0)
            return True

        if part(f"bringing up the cell ({args.launch})", bring_up):
            import rclpy

            from pushcell_bringup.cell_client import CellClient

            rclpy.init()
            client = CellClient()
            client.wait_for(
                lambda: client.camera_info is not None and client.camera_pose is not None, 60.0, "the camera"
            )
            rng = np.random.default_rng(args.seed)
            for k in range(1, args.pushes + 1):
                record = part(
                    f"push {k}/{args.pushes}",
                    lambda k=k: run_push(client, k, shape, rng, out_dir, supervisor, record_dir),
                )
                if record is not None:
                    report["pushes"].append(record)
                if supervisor.died:
                    break
    if client is not None:
        client.close()
        import rclpy

        rclpy.try_shutdown()
    if supervisor is not None:
        supervisor.stop()
        if supervisor.died:
            names = ", ".join(f"{n} (exit {c})" for n, c in supervisor.died)
            print(f"demo: the cell stopped because a node died: {names}; see {out_dir / 'cell.log'}", flush=True)
            failed.append(f"node died: {names}")
    report["seconds"] = round(time.monotonic() - started, 1)
    report["failed"] = failed
    if report["pushes"]:
        report["E_av_mean"] = float(np.mean([p["E_av"] for p in report["pushes"]]))
        report["E_f_mean"] = float(np.mean([p["E_f"] for p in report["pushes"]]))
    (out_dir / "report.json").write_text(json.dumps(report, indent=2))
    print("\nPushCell demo report")
    for p in report["pushes"]:
        print(
            f"  push {p['push']}: object moved {p['object_moved_cm']:.1f} cm / {p['object_turned_deg']:.0f} deg, "
            f"E_av {p['E_av']:.3f}, E_f {p['E_f']:.3f}, tracker {p['tracker_error_mm_mean']:.1f} mm"
        )
    if "E_av_mean" in report:
        print(
            f"  mean over {len(report['pushes'])} pushes: E_av {report['E_av_mean']:.3f}, E_f {report['E_f_mean']:.3f}"
        )
    print(f"  {report['seconds']:.0f} s; pictures and report.json in {out_dir}/")
    if failed:
        print(f"demo: FAILED parts: {'; '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def _handle(args: argparse.Namespace) -> int:
    try:
        return run_demo(args)
    except (DemoError, LaunchError) as exc:
        print(f"pushcell demo: error: {exc}", file=sys.stderr)
        return 1


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("demo", help="run the main job of the cell and report")
    parser.add_argument("--out", default="demo_output", help="directory for the report and pictures")
    parser.add_argument("--cache", default=str(ROOT / "cache" / "demo"), help="where trials and models are cached")
    parser.add_argument("--launch", default=str(LAUNCH_FILE), help="the cell's launch file")
    parser.add_argument("--pushes", type=int, default=3)
    parser.add_argument("--train-trials", type=int, default=200)
    parser.add_argument("--method", default="poe")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NODE.NAME=VALUE",
        help="override a node parameter of the launch file, e.g. sim_node.camera_width=320",
    )
    parser.add_argument("--record-dir", default=None, help="record each push's topics to a bag here")
    parser.set_defaults(func=_handle)
