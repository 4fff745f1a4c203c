"""Random straight pushes in the simulated cell, written as trial bags (no ROS needed).

`sample_trial` draws one trial (object shape and pose, finger path) from a scenario
(scenarios.py) with a generator seeded by (seed, trial index) only, so any split of the trials
over processes gives the same data. `simulate_push` runs it in a CellWorld with the free finger
under exact kinematic control (the sim_bridge issue allows this until batch pushes go through the
planner) and samples finger frame A and the object's body frame at the scenario rate. The finger
pushes with at most PhysicsSettings.finger_max_force: a push that pins the object against the
table stalls it, and the stalled finger catches up with its path at most at finger_max_speed (the
recorded finger poses are where it was, not the plan).
"""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from multiprocessing import get_all_start_methods, get_context
from pathlib import Path
from typing import Any

import numpy as np

from pushcell_common.katana import FINGER_ROD_LENGTH, FINGER_ROD_RADIUS, FINGER_SPHERE_RADIUS
from pushcell_common.machine import machine_description
from pushcell_common.rigid_body import (
    Array,
    make_transform,
    matrix_to_pose_vector,
    matrix_to_quat,
    pose_to_matrix,
    transform_inverse,
)
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import ExtraTopic, Trial, pose_stamped, typestore, write_trial
from sim_bridge.camera import CAMERA_INFO_TOPIC, CAMERA_POSE_TOPIC, IMAGE_TOPIC, TableCamera, camera_topics
from sim_bridge.physics import NOMINAL, SIM_VERSION, PhysicsSettings, physics_preset
from sim_bridge.scenarios import Scenario, get_scenario, vary_shape
from sim_bridge.world import CellWorld

START_STAMP_NS = 1_700_000_000_000_000_000
TABLE_CLEARANCE = 0.003  # m between the finger sphere and the table
MAX_ATTEMPTS = 100


class PushSamplingError(RuntimeError):
    """No collision-free push start found for a sampled trial."""


@dataclass
class PushPlan:
    """A straight push of the finger sphere centre from start to end (world, m), frame A rotation
    fixed; still until move_start, linear until move_end, still until duration."""

    start: Array
    end: Array
    finger_rotation: Array
    move_start: float = 1.0
    move_end: float = 9.0
    duration: float = 10.0
    rate_hz: float = 15.0
    info: dict[str, Any] = field(default_factory=dict)

    def position_at(self, t: float) -> Array:
        u = min(max((t - self.move_start) / (self.move_end - self.move_start), 0.0), 1.0)
        return self.start + u * (self.end - self.start)

    def pose_at(self, t: float) -> Array:
        return make_transform(self.finger_rotation, self.position_at(t))


@dataclass
class TrialSpec:
    """Everything one simulated trial needs: object shape, its initial body pose, the push."""

    index: int
    shape: ObjectShape
    object_pose: Array
    plan: PushPlan


def trial_rng(seed: int, index: int) -> np.random.Generator:
    """Generator of trial `index` of a run with `seed` (independent of the other trials)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def resting_pose(shape: ObjectShape, x: float, y: float, yaw: float) -> Array:
    """Body pose of the shape at rest on the table: a polyflap on its bottom flange (body origin
    at z = thickness), a box on a face (centre at z = size_z / 2)."""
    d = shape.named_dimensions()
    z = d["thickness"] if shape.kind == "polyflap" else d["size_z"] / 2.0
    c, s = math.cos(yaw), math.sin(yaw)
    return make_transform(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([x, y, z]))


def finger_rotation_for(direction: Array, elevation: float) -> Array:
    """Frame A rotation for a push along direction: z_A (rod towards the wrist) rises behind the
    sphere at `elevation` above the horizontal; x_A horizontal."""
    d = np.asarray(direction, float)
    h = np.array([d[0], d[1], 0.0])
    if np.linalg.norm(h) < 1e-9:
        h = np.array([1.0, 0.0, 0.0])
    h /= np.linalg.norm(h)
    if d[2] < -0.5:  # downward push: the rod along the motion line, behind the sphere
        z_a = -d / np.linalg.norm(d)
    else:
        z_a = -h * math.cos(elevation) + np.array([0.0, 0.0, math.sin(elevation)])
    x_a = np.cross(z_a, h)
    if np.linalg.norm(x_a) < 1e-9:
        x_a = np.cross(z_a, [0.0, 1.0, 0.0])
    x_a /= np.linalg.norm(x_a)
    return np.column_stack([x_a, np.cross(z_a, x_a), z_a])


def _face(shape: ObjectShape, face: str, rng: np.random.Generator) -> tuple[Array, Array, float, Array, float, Array]:
    """(origin, height axis, height, lateral axis, lateral half width, inward normal), body frame."""
    if shape.kind == "polyflap":
        up = shape.plates[1]
        x_axis, thick, up_dir = up.rotation[:, 0], up.rotation[:, 1], up.rotation[:, 2]
        width, height, t = 2.0 * up.half_extents[0], 2.0 * up.half_extents[2], 2.0 * up.half_extents[1]
        if face == "front":
            return np.zeros(3), up_dir, height, x_axis, width / 2.0, thick
        if face == "back":
            return t * thick, up_dir, height, x_axis, width / 2.0, -thick
        if face == "top":
            return height * up_dir + 0.5 * t * thick, up_dir, 0.0, x_axis, width / 2.0, -thick
        raise ValueError(f"face: {face!r} is not a polyflap face (front, back, top)")
    if face != "side":
        raise ValueError(f"face: a box is pushed on a 'side', not {face!r}")
    half = 2.0 * np.asarray(shape.plates[0].half_extents) / 2.0
    k = int(rng.integers(4))
    out = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])[k]
    lateral = np.cross([0.0, 0.0, 1.0], out)
    lat_half = half[1] if k < 2 else half[0]
    origin = out * (half[0] if k < 2 else half[1]) - np.array([0.0, 0.0, half[2]])
    return origin, np.array([0.0, 0.0, 1.0]), 2.0 * half[2], lateral, lat_half, -out


def _rot_z(angle: float) -> Array:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def plan_contact_push(
    scenario: Scenario,
    shape: ObjectShape,
    object_pose: Array,
    face: str,
    direction: str,
    height_fraction: float,
    lateral_fraction: float,
    angle: float,
    length: float,
    approach: float,
    rng: np.random.Generator | None = None,
) -> PushPlan:
    """The straight push touching `face` at (height_fraction, lateral_fraction), its direction
    the inward horizontal face normal rotated about z by `angle` (or, for 'downward', tilted by
    `angle` from -z towards the face normal); `approach` m of free motion before contact."""
    rng = rng or np.random.default_rng(0)
    r = FINGER_SPHERE_RADIUS
    origin, s_axis, s_len, l_axis, l_half, inward = _face(shape, face, rng)
    contact_b = origin + height_fraction * s_len * s_axis + lateral_fraction * l_half * l_axis
    rot = object_pose[:3, :3]
    contact_w = rot @ contact_b + object_pose[:3, 3]
    inward_w = rot @ inward
    n_h = np.array([inward_w[0], inward_w[1], 0.0])
    n_h /= np.linalg.norm(n_h)
    if direction == "downward":
        touch = contact_w + np.array([0.0, 0.0, r])
        d = np.array([0.0, 0.0, -math.cos(angle)]) + n_h * math.sin(angle)
        start = touch - approach * d
        end_z = shape.named_dimensions().get("thickness", 0.0) + r + 0.01
        length = (start[2] - end_z) / math.cos(angle)
    else:
        touch = contact_w - r * inward_w
        d = _rot_z(angle) @ n_h
        start = touch - approach * d
    end = start + length * d
    info = {
        "face": face,
        "direction": direction,
        "height_fraction": float(height_fraction),
        "lateral_fraction": float(lateral_fraction),
        "angle": float(angle),
        "length": float(length),
        "approach": float(approach),
    }
    return PushPlan(
        start=start,
        end=end,
        finger_rotation=finger_rotation_for(d, scenario.finger_elevation),
        move_start=scenario.move_start,
        move_end=scenario.move_end,
        duration=scenario.duration,
        rate_hz=scenario.rate_hz,
        info=info,
    )


def push_yaw_of(plan: PushPlan) -> float:
    """World yaw (rad) of the push's horizontal motion (0 for a purely vertical push)."""
    d = plan.end - plan.start
    return math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 1e-9 else 0.0


def turn_about_object(object_pose: Array, plan: PushPlan, angle: float) -> tuple[Array, PushPlan]:
    """Object pose and push turned together by angle (rad) about the vertical axis through the
    object's origin: the same push relative to the object, run in another world direction."""
    rot = _rot_z(angle)
    centre = object_pose[:3, 3]
    offset = centre - rot @ centre
    turned = make_transform(rot @ object_pose[:3, :3], centre.copy())
    return turned, replace(
        plan,
        start=rot @ plan.start + offset,
        end=rot @ plan.end + offset,
        finger_rotation=rot @ plan.finger_rotation,
    )


def push_is_clear(shape: ObjectShape, object_pose: Array, plan: PushPlan) -> bool:
    """The finger starts clear of the object and the table, and its sphere reaches the object
    from outside (the approach segment before the last 2 mm is free)."""
    r = FINGER_SPHERE_RADIUS
    to_body = transform_inverse(object_pose)
    direction = plan.end - plan.start
    if min(plan.start[2], plan.end[2]) < r + TABLE_CLEARANCE:
        return False
    approach = float(plan.info.get("approach", 0.0))
    unit = direction / np.linalg.norm(direction)
    ks = np.linspace(0.0, max(approach - 0.002, 0.0), 12)
    sphere_w = plan.start + ks[:, None] * unit
    sphere_b = sphere_w @ to_body[:3, :3].T + to_body[:3, 3]
    if np.any(shape.signed_distance(sphere_b) < r + 1e-4):
        return False
    rod_w = plan.start + np.linspace(r, FINGER_ROD_LENGTH, 10)[:, None] * plan.finger_rotation[:, 2]
    rod_b = rod_w @ to_body[:3, :3].T + to_body[:3, 3]
    return bool(np.all(shape.signed_distance(rod_b) > FINGER_ROD_RADIUS + 1e-3))


def sample_trial(scenario: Scenario, base_shape: ObjectShape, seed: int, index: int) -> TrialSpec:
    """Draw trial `index` of a run with `seed` from the scenario's distributions."""
    rng = trial_rng(seed, index)
    shape = vary_shape(scenario, base_shape, rng)
    x0, y0 = scenario.object_xy
    sx, sy = scenario.object_xy_spread
    pose = resting_pose(shape, x0 + rng.uniform(-sx, sx), y0 + rng.uniform(-sy, sy), rng.uniform(*scenario.object_yaw))
    weights = np.array([w for _, _, w in scenario.push_types], float)
    for _attempt in range(MAX_ATTEMPTS):
        face, direction, _ = scenario.push_types[int(rng.choice(len(weights), p=weights / weights.sum()))]
        if shape.kind == "box":
            if direction == "downward":
                raise ValueError(f"scenario {scenario.name}: downward pushes need a polyflap, got a box")
            face = "side"
        if direction == "orthogonal":
            angle = rng.normal(0.0, scenario.orthogonal_spread)
        elif direction == "oblique":
            angle = rng.uniform(*scenario.oblique_angle) * rng.choice([-1.0, 1.0])
        elif direction == "downward":
            angle = rng.uniform(*scenario.downward_tilt) * rng.choice([-1.0, 1.0])
        else:
            raise ValueError(f"scenario {scenario.name}: unknown push direction {direction!r}")
        plan = plan_contact_push(
            scenario,
            shape,
            pose,
            face,
            direction,
            height_fraction=rng.uniform(*scenario.height),
            lateral_fraction=rng.uniform(*scenario.lateral),
            angle=angle,
            length=rng.uniform(*scenario.length),
            approach=rng.uniform(*scenario.approach),
            rng=rng,
        )
        if push_is_clear(shape, pose, plan):
            if scenario.push_yaw is not None:
                pose, plan = turn_about_object(pose, plan, scenario.push_yaw - push_yaw_of(plan))
            return TrialSpec(index, shape, pose, plan)
    raise PushSamplingError(f"scenario {scenario.name}: no clear push start for trial {index} in {MAX_ATTEMPTS} tries")


@dataclass
class PushResult:
    """Sampled finger (frame A) and object (body frame) poses, (N, 7) each, and their stamps;
    images: the camera's rgb8 frame at every sample when simulate_push was given a camera."""

    stamps_ns: Array
    finger_poses: Array
    object_poses: Array
    images: list[np.ndarray] | None = None


def simulate_push(
    world: CellWorld, shape: ObjectShape, object_pose: Array, plan: PushPlan, camera: TableCamera | None = None
) -> PushResult:
    """Reset the world, place the object and the finger, drive the finger along the plan; sample
    at plan.rate_hz (the physics step must divide the sample period). With a camera, also render
    it at every sample (rendering does not change the simulation: same poses with or without).
    The batch world has the free finger, not the arm: the finger (rod and sphere) occludes the
    object as in the cell, the arm's other links are not drawn."""
    dt = world.settings.time_step
    steps_per_sample = round(1.0 / (plan.rate_hz * dt))
    if abs(steps_per_sample * dt * plan.rate_hz - 1.0) > 1e-9:
        raise ValueError(f"rate_hz: {plan.rate_hz} Hz is not a whole number of physics steps of {dt} s")
    count = round(plan.duration * plan.rate_hz) + 1
    world.reset(keep_object=False)
    world.spawn_object(shape, object_pose)
    world.set_finger_pose(plan.pose_at(0.0), teleport=True)
    quat = [float(v) for v in matrix_to_quat(plan.finger_rotation)]
    # Python floats: the same IEEE operations as numpy's on 3-vectors, without its per-call cost.
    start, delta = [float(v) for v in plan.start], [float(v) for v in plan.end - plan.start]
    span = plan.move_end - plan.move_start
    obj_pos, obj_quat, finger_pos, finger_quat = [], [], [], []
    images: list[np.ndarray] | None = None if camera is None else []
    client, finger_id = world.client, world.finger_id
    step = 0
    for k in range(count):
        p, q = world.object_base_state()
        obj_pos.append(p)
        obj_quat.append(q)
        p, q = client.getBasePositionAndOrientation(finger_id)
        finger_pos.append(p)
        finger_quat.append(q)
        if images is not None:
            images.append(camera.render(world))
        if k == count - 1:
            break
        for _ in range(steps_per_sample):
            step += 1
            u = min(max((step * dt - plan.move_start) / span, 0.0), 1.0)
            world.set_finger_target([x + u * d for x, d in zip(start, delta)], quat)
            world.step()
    obj = world.body_poses_from_base(np.array(obj_pos), np.array(obj_quat))
    finger = matrix_to_pose_vector(pose_to_matrix(np.array(finger_pos), np.array(finger_quat)))
    stamps = START_STAMP_NS + np.array([round(k * 1e9 / plan.rate_hz) for k in range(count)], dtype=np.int64)
    return PushResult(stamps, finger, obj, images)


def trial_from_result(spec: TrialSpec, result: PushResult, name: str = "") -> Trial:
    return Trial(
        shape=spec.shape,
        finger_stamps_ns=result.stamps_ns,
        finger_poses=result.finger_poses,
        object_stamps_ns=result.stamps_ns,
        object_poses=result.object_poses,
        name=name,
    )


def write_push_trial(path: Path, spec: TrialSpec, result: PushResult, camera: TableCamera | None = None) -> Path:
    """One trial bag: /finger/pose, /object/pose, /object/shape, plus /sim/object_pose; with
    result.images (and the camera that rendered them) also /camera/image_raw, /camera/camera_info
    and /camera/pose (camera.camera_topics), in zstd-compressed MCAP chunks."""
    store = typestore()
    extras = [
        ExtraTopic(
            "/sim/object_pose",
            "geometry_msgs/msg/PoseStamped",
            [(int(s), pose_stamped(store, int(s), p)) for s, p in zip(result.stamps_ns, result.object_poses)],
        )
    ]
    if result.images is not None:
        if camera is None:
            raise ValueError("camera: needed to write the images of a rendered push")
        extras += camera_topics(camera, result.stamps_ns, result.images)
    trial = trial_from_result(spec, result, path.name)
    return write_trial(path, trial, extra_topics=extras, compress=result.images is not None)


def trial_name(index: int) -> str:
    return f"trial_{index:04d}"


def _run_indices(
    indices: list[int],
    shape_dict: dict,
    scenario_name: str,
    seed: int,
    physics_name: str,
    out: str,
    camera_size: tuple[int, int] | None = None,
) -> list[dict]:
    shape = ObjectShape.from_dict(shape_dict)
    scenario = get_scenario(scenario_name)
    world = CellWorld(physics_preset(physics_name))
    camera = None if camera_size is None else TableCamera(*camera_size, rate_hz=scenario.rate_hz)
    infos = []
    try:
        for i in indices:
            spec = sample_trial(scenario, shape, seed, i)
            result = simulate_push(world, spec.shape, spec.object_pose, spec.plan, camera)
            write_push_trial(Path(out) / trial_name(i), spec, result, camera)
            infos.append(
                {
                    "index": i,
                    "name": trial_name(i),
                    "shape": spec.shape.to_dict(),
                    "object_pose": matrix_to_pose_vector(spec.object_pose).tolist(),
                    "finger_start": spec.plan.start.tolist(),
                    "finger_end": spec.plan.end.tolist(),
                    **spec.plan.info,
                }
            )
    finally:
        world.close()
    return infos


def generate_pushes(
    shape: ObjectShape,
    scenario: str,
    count: int,
    seed: int,
    out: str | os.PathLike,
    jobs: int = 1,
    physics: str = "nominal",
    camera_size: tuple[int, int] | None = None,
) -> list[Path]:
    """Write trials 0..count-1 of the scenario as bags trial_NNNN in out (plus pushes.json with
    the sampled parameters); identical for any number of jobs. jobs > 1 forks worker processes
    (Linux): call it from a process without ROS threads (the CLI, a test), not from inside a node.
    camera_size (width, height): also render the cell's table camera (camera.TableCamera at its
    default placement, the one sim_node uses) at every sample into the bags; None = no images."""
    get_scenario(scenario)
    physics_preset(physics)
    if camera_size is not None:
        camera_size = (int(camera_size[0]), int(camera_size[1]))
        if min(camera_size) <= 0:
            raise ValueError(f"camera_size: must be positive, got {camera_size[0]}x{camera_size[1]}")
    if count < 1:
        raise ValueError(f"count: must be >= 1, got {count}")
    if jobs < 1:
        raise ValueError(f"jobs: must be >= 1, got {jobs}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    existing = [trial_name(i) for i in range(count) if (out / trial_name(i)).exists()]
    if existing:
        raise FileExistsError(f"{out}: trial bags already exist ({existing[0]} ...)")
    indices = list(range(count))
    args = (shape.to_dict(), scenario, int(seed), physics, os.fspath(out), camera_size)
    if jobs == 1:
        infos = _run_indices(indices, *args)
    else:
        chunks = [indices[j::jobs] for j in range(jobs)]
        # fork (Linux): workers start in milliseconds instead of re-importing pybullet, scipy and
        # rosbags; each opens its own pybullet connection, so nothing simulated is shared.
        method = "fork" if "fork" in get_all_start_methods() else "spawn"
        with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context(method)) as pool:
            parts = list(pool.map(_run_indices, chunks, *[[a] * jobs for a in args]))
        infos = sorted((i for part in parts for i in part), key=lambda e: e["index"])
    meta = {
        "sim_version": SIM_VERSION,
        "scenario": scenario,
        "seed": int(seed),
        "count": count,
        "physics": physics,
        "physics_settings": physics_preset(physics).to_dict(),
        "base_shape": shape.to_dict(),
        "camera": None if camera_size is None else _camera_meta(TableCamera(*camera_size)),
        "machine": machine_description(),  # the renders' and contacts' last bits may depend on it
        "trials": infos,
    }
    (out / "pushes.json").write_text(json.dumps(meta, indent=1))
    return [out / e["name"] for e in infos]


def _camera_meta(camera: TableCamera) -> dict:
    return {
        "width": camera.width,
        "height": camera.height,
        "world_from_camera": matrix_to_pose_vector(camera.world_from_camera).tolist(),
        "k": camera.camera_info()["k"],
        "topics": [IMAGE_TOPIC, CAMERA_INFO_TOPIC, CAMERA_POSE_TOPIC],
    }


def simulate_trial(spec: TrialSpec, settings: PhysicsSettings = NOMINAL) -> Trial:
    """One trial in a fresh world (convenience for tests and notebooks)."""
    with CellWorld(settings) as world:
        return trial_from_result(spec, simulate_push(world, spec.shape, spec.object_pose, spec.plan))
