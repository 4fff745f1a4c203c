"""Where and how the demo pushes a polyflap: the front-face push of the training scenario.

Mirrors the sim's `front_orthogonal` scenario (sim_bridge/scenarios.py, which the demo learns
from) from the outside: the finger meets the upright flange's hinge-side face, at a random height
and lateral offset, and moves about 25 cm along the face's inward normal, its rod raised behind
the sphere. The 5-axis Katana holds its finger in the vertical plane through its base axis, so
the demo places objects with the front face towards the arm and pushes radially outwards. With
the planner's fixed finger tilt along a push, about 12-14 cm is what the arm reaches from
0.31 m out (longer pushes would need the tilt to change along the line). Only the object's (tracked) pose and shape
are used, as on a real robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pushcell_common.rigid_body import Array, make_transform, pose_vector_to_matrix
from pushcell_common.shapes import ObjectShape

FINGER_RADIUS = 0.015


@dataclass(frozen=True)
class PushRequest:
    """A push for the planner: finger frame A start pose (4x4, world), direction, length (m), duration (s)."""

    start_pose: Array
    direction: Array
    length: float
    duration: float


def front_push(
    shape: ObjectShape,
    object_pose: Array,
    rng: np.random.Generator,
    *,
    length: float = 0.12,
    duration: float = 6.0,
    approach: float = 0.03,
    elevation_deg: float = 55.0,
    height_fraction: tuple[float, float] = (0.2, 0.45),
    lateral_fraction: tuple[float, float] = (-0.4, 0.4),
    spread_deg: float = 8.0,
) -> PushRequest:
    """A front-face push of a polyflap resting on its bottom flange at object_pose (7-vector)."""
    dims = shape.named_dimensions()
    body = pose_vector_to_matrix(object_pose)
    rotation = body[:3, :3]
    height = dims["upright_height"] * math.sin(dims["angle"]) * rng.uniform(*height_fraction)
    lateral = dims["upright_width"] / 2.0 * rng.uniform(*lateral_fraction)
    # Contact point on the hinge-side face (body y = 0 for an upright flange), in the body frame.
    contact_body = np.array([lateral, height / math.tan(dims["angle"]), height])
    inward = rotation @ np.array([0.0, 1.0, 0.0])
    inward[2] = 0.0
    inward /= np.linalg.norm(inward)
    yaw = math.radians(rng.normal(0.0, spread_deg))
    c, s = math.cos(yaw), math.sin(yaw)
    direction = np.array([c * inward[0] - s * inward[1], s * inward[0] + c * inward[1], 0.0])
    contact = body[:3, :3] @ contact_body + body[:3, 3]
    start = contact - direction * (FINGER_RADIUS + approach)
    # Frame A: z along the rod towards the wrist (up and back from the sphere), x horizontal.
    elevation = math.radians(elevation_deg)
    z_axis = -direction * math.cos(elevation) + np.array([0.0, 0.0, math.sin(elevation)])
    x_axis = np.cross(np.array([0.0, 0.0, 1.0]), direction)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    start_pose = make_transform(np.column_stack([x_axis, y_axis, z_axis]), start)
    return PushRequest(start_pose=start_pose, direction=direction, length=length, duration=duration)
