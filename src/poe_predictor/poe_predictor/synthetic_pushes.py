"""A synthetic physical push scenario for tests and benchmarks when no simulated trials exist.

A sphere-tipped finger moves in a straight horizontal line past an object resting on the table.
Where the sphere would penetrate the object, the object is pushed quasi-statically in the plane:
the contact point is moved out along the horizontal contact normal by the penetration, split
between a translation d and a rotation about the vertical axis through the centre of mass,
d = pen / (1 + l^2 / rho^2), dtheta = d l / rho^2 (l = the lever arm of the push, rho = the
radius of gyration about the vertical axis; the minimum-energy split for isotropic friction),
repeated until the penetration is resolved. Objects slide and rotate; they do not tip.
This is NOT the simulator (sim_bridge); it only gives learnable, physically plausible data.
"""

from __future__ import annotations

import numpy as np

from poe_predictor.representation import FINGER_SPHERE_RADIUS
from pushcell_common import rigid_body as rb
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import Trial

STEP_NS = 66_666_667  # 15 Hz


def resting_pose(shape: ObjectShape, x: float, y: float, yaw: float) -> np.ndarray:
    """World pose (4,4) of the object resting on its lowest stable face at (x, y) with yaw."""
    base = shape.stable_resting_poses()[0] if shape.kind != "polyflap" else rb.make_transform(np.eye(3), [0, 0, 0])
    if shape.kind == "polyflap":
        base = rb.make_transform(np.eye(3), [0.0, 0.0, shape.named_dimensions()["thickness"]])
    yaw_t = rb.make_transform(rb.so3_exp([0.0, 0.0, yaw]), [x, y, 0.0])
    return yaw_t @ base


def _resolve(shape: ObjectShape, finger: np.ndarray, pose: np.ndarray, rho2: float, iterations: int = 8) -> np.ndarray:
    com_body = shape.center_of_mass()
    for _ in range(iterations):
        inv = rb.transform_inverse(pose)
        c = inv[:3, :3] @ finger + inv[:3, 3]
        q, s = shape.closest_surface_points(c[None])
        pen = FINGER_SPHERE_RADIUS - float(s[0])
        if pen <= 1e-7:
            break
        n_body = (c - q[0]) * (1.0 if s[0] >= 0 else -1.0)
        n = pose[:3, :3] @ (n_body / max(np.linalg.norm(n_body), 1e-12))
        u = -np.array([n[0], n[1], 0.0])
        if np.linalg.norm(u) < 1e-6:
            break
        u /= np.linalg.norm(u)
        contact = pose[:3, :3] @ q[0] + pose[:3, 3]
        com = pose[:3, :3] @ com_body + pose[:3, 3]
        r = contact - com
        lever = r[0] * u[1] - r[1] * u[0]
        # Horizontal penetration along u so that the sphere just touches afterwards.
        pen_h = pen / max(abs(float(np.dot(-n, u))), 0.2)
        d = pen_h / (1.0 + lever**2 / rho2)
        dtheta = d * lever / rho2
        rot = rb.so3_exp([0.0, 0.0, dtheta])
        new = np.eye(4)
        new[:3, :3] = rot @ pose[:3, :3]
        new[:3, 3] = com + rot @ (pose[:3, 3] - com) + d * u
        new[2, 3] = pose[2, 3]
        pose = new
    return pose


def simulate_push(shape: ObjectShape, object_pose: np.ndarray, finger_positions: np.ndarray) -> np.ndarray:
    """Object world poses (T,4,4) under a finger sphere path (T,3) (quasi-static planar pushing)."""
    rho2 = float(shape.inertia_tensor()[2, 2] / shape.mass)
    poses = [np.asarray(object_pose, float)]
    for p in finger_positions[1:]:
        poses.append(_resolve(shape, p, poses[-1], rho2))
    return np.stack(poses)


def generate_pushes(
    count: int,
    seed: int = 0,
    shape: ObjectShape | None = None,
    steps: int = 150,
    length: float = 0.25,
    centre: tuple[float, float] = (0.0, 0.35),
) -> list[Trial]:
    """count random pushes of about `length` m towards the object (random yaw, direction, offset,
    height), `steps` steps at 15 Hz, the finger resting 1 s at both ends (like the thesis trials)."""
    rng = np.random.default_rng(seed)
    shape = shape or ObjectShape.standard_polyflap()
    com_body = shape.center_of_mass()
    height_max = min(0.07, float(shape.vertices()[:, 2].max() - shape.vertices()[:, 2].min()) * 0.7)
    trials = []
    k = 0
    while len(trials) < count:
        k += 1
        obj = resting_pose(
            shape,
            centre[0] + rng.uniform(-0.02, 0.02),
            centre[1] + rng.uniform(-0.02, 0.02),
            rng.uniform(-np.pi, np.pi),
        )
        com = obj[:3, :3] @ com_body + obj[:3, 3]
        phi = rng.uniform(-np.pi, np.pi)
        direction = np.array([np.cos(phi), np.sin(phi), 0.0])
        lateral = np.array([-direction[1], direction[0], 0.0]) * rng.uniform(-0.04, 0.04)
        height = rng.uniform(FINGER_SPHERE_RADIUS + 0.005, max(height_max, FINGER_SPHERE_RADIUS + 0.01))
        start = com - 0.13 * direction + lateral
        start[2] = height
        hold = max(steps // 10, 1)
        progress = np.clip((np.arange(steps + 1) - hold) / max(steps - 2 * hold, 1), 0.0, 1.0)
        path = start + progress[:, None] * (length * direction)
        inv = rb.transform_inverse(obj)
        if shape.signed_distance(inv[:3, :3] @ start + inv[:3, 3]) < FINGER_SPHERE_RADIUS + 0.005:
            continue
        objects = simulate_push(shape, obj, path)
        finger = np.concatenate([path, np.tile([0.0, 0.0, 0.0, 1.0], (len(path), 1))], axis=1)
        stamps = 1_000_000_000 + np.arange(steps + 1, dtype=np.int64) * STEP_NS
        trials.append(
            Trial(
                shape=shape,
                finger_stamps_ns=stamps,
                finger_poses=finger,
                object_stamps_ns=stamps,
                object_poses=rb.matrix_to_pose_vector(objects),
                name=f"synthetic_{seed}_{len(trials):04d}",
            )
        )
    return trials
