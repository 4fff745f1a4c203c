"""Small synthetic push data for the baselines' tests (helpers, no tests of their own).

A kinematic box push: a sphere-tipped finger moves in a straight line into the -y face of a
0.1 m box; whenever the sphere would penetrate that face the box is shoved along its own +y by
the penetration depth and yaws in proportion to the lateral offset of the contact. Smooth,
deterministic and learnable from a few pushes; not a physics simulation.
"""

import numpy as np

from pushcell_common import rigid_body as rb
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import Trial

BOX = ObjectShape("box", (0.1, 0.1, 0.1), 0.2)
STEP_NS = 66_666_667
SPHERE = 0.015


def box_push(rng: np.random.Generator, steps: int = 90, yaw_gain: float = 8.0, name: str = "synthetic") -> Trial:
    yaw0 = rng.uniform(-0.4, 0.4)
    b = rb.make_transform(rb.so3_exp(np.array([0.0, 0.0, yaw0])), np.array([rng.uniform(-0.03, 0.03), 0.35, 0.05]))
    heading = rng.uniform(-0.1, 0.1)
    offset = rng.uniform(-0.02, 0.02)
    start_gap = rng.uniform(0.01, 0.03)
    direction_b = np.array([np.sin(heading), np.cos(heading), 0.0])
    start_b = np.array([offset, -0.05 - SPHERE - start_gap, 0.0])
    start = b[:3, :3] @ start_b + b[:3, 3]
    direction = b[:3, :3] @ direction_b
    length = rng.uniform(0.15, 0.22)
    fingers = np.zeros((steps + 1, 7))
    fingers[:, :3] = start + np.linspace(0.0, length, steps + 1)[:, None] * direction
    fingers[:, 6] = 1.0
    objects = np.zeros((steps + 1, 4, 4))
    objects[0] = b
    for t in range(steps):
        p_b = rb.transform_points(rb.transform_inverse(b), fingers[t + 1, :3][None])[0]
        depth = p_b[1] - (-0.05 - SPHERE)
        if depth > 0.0 and abs(p_b[0]) < 0.05:
            yaw = yaw_gain * p_b[0] * depth
            b = b @ rb.make_transform(rb.so3_exp(np.array([0.0, 0.0, yaw])), np.array([0.0, depth, 0.0]))
        objects[t + 1] = b
    stamps = np.arange(steps + 1) * STEP_NS
    return Trial(BOX, stamps, fingers, stamps, rb.matrix_to_pose_vector(objects), name)


def box_pushes(count: int, seed: int) -> list[Trial]:
    rng = np.random.default_rng(seed)
    return [box_push(rng, name=f"synthetic_{i:03d}") for i in range(count)]


def static_errors(trials: list[Trial]) -> dict:
    """Errors of the trivial prediction "the object never moves" (a floor every learner must beat)."""
    from poe_predictor.metrics import evaluate_predictions

    return evaluate_predictions(trials, [np.repeat(t.object_poses[:1], len(t.object_poses), axis=0) for t in trials])
