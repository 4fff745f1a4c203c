"""Rendered scenes for the object_tracker tests: pybullet images with ground-truth poses.

Uses the cell's own renderer (sim_bridge.camera.TableCamera over a CellWorld) when sim_bridge
is installed, else object_tracker.scenes' pybullet scene (same camera model). The object and the
finger are placed at scripted ground-truth poses (object_tracker.scenes motions).
"""

from __future__ import annotations

import math

import numpy as np

from object_tracker.model import Camera
from object_tracker.scenes import make_renderer, resting_pose, slide_sequence
from pushcell_common.rigid_body import make_transform, rotation_angle, transform_points
from pushcell_common.shapes import ObjectShape

FLAP = ObjectShape.standard_polyflap()


def renderer(shape: ObjectShape = FLAP, width: int = 320, height: int = 240):
    return make_renderer(shape, width, height, "auto")


def camera_of(scene) -> Camera:
    return Camera.from_camera_info(scene.camera_info())


def rendered_slide(scene, start=None, duration: float = 2.0):
    """A 15 Hz slide of the standard polyflap with the finger pushing it, rendered."""
    start = resting_pose(FLAP, -0.02, 0.35, 0.3) if start is None else start
    seq = slide_sequence(FLAP, start, duration=duration)
    return scene.render_sequence(seq)


def occluding_finger(scene, object_pose: np.ndarray, fraction: float = 0.35) -> np.ndarray:
    """Finger frame A on the line of sight to the object's centre, `fraction` of the way from
    the object to the camera: it hides a part of the object in the image."""
    centre = transform_points(object_pose, FLAP.center_of_mass()[None])[0]
    eye = scene.world_from_camera[:3, 3]
    return make_transform(np.eye(3), centre + fraction * (eye - centre))


def random_placement(rng: np.random.Generator, shape: ObjectShape = FLAP) -> np.ndarray:
    rests = shape.stable_resting_poses()
    return resting_pose(
        shape,
        rng.uniform(-0.08, 0.05),
        rng.uniform(0.29, 0.42),
        rng.uniform(-math.pi, math.pi),
        int(rng.integers(len(rests))),
    )


def errors(estimate: np.ndarray, truth: np.ndarray, symmetries=None) -> tuple[float, float]:
    """(mm, deg) between two world poses, the smallest over the body symmetries given."""
    best = None
    for s in symmetries if symmetries is not None else [np.eye(4)]:
        t = truth @ s
        e = (
            1000.0 * float(np.linalg.norm(estimate[:3, 3] - t[:3, 3])),
            math.degrees(float(rotation_angle(estimate[:3, :3].T @ t[:3, :3]))),
        )
        if best is None or e[1] < best[1]:
            best = e
    return best
