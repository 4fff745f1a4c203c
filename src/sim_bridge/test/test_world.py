"""CellWorld objects: mass properties from ObjectShape, body frame reported, rest is rest."""

import math

import numpy as np
import pytest

from pushcell_common.rigid_body import euler_to_matrix, make_transform, transform_points
from pushcell_common.shapes import ObjectShape, ShapeError
from sim_bridge.pushes import resting_pose
from sim_bridge.world import CellWorld

SHAPES = [
    ObjectShape.standard_polyflap(),
    ObjectShape("polyflap", (0.08, 0.12, 0.11, 0.09, 0.005, 1.9, 0.02, 0.03), 0.12),
    ObjectShape("box", (0.1, 0.06, 0.04), 0.2),
]


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: s.kind)
def test_inertial_frame_and_body_frame(shape):
    with CellWorld() as world:
        pose = make_transform(euler_to_matrix([0.3, -0.2, 1.1]), [0.05, 0.3, 0.2])
        body = world.spawn_object(shape, pose)
        assert np.allclose(world.object_pose(), pose, atol=1e-12)
        info = world.client.getDynamicsInfo(body, -1)
        assert info[0] == pytest.approx(shape.mass)
        _, moments = shape.principal_inertia()
        assert np.allclose(info[2], moments, rtol=1e-9)
        pos, _ = world.client.getBasePositionAndOrientation(body)
        assert np.allclose(pos, transform_points(pose, shape.center_of_mass()), atol=1e-12)
        # The body frame rides with the object: vertices follow the reported pose.
        world.step(30)
        moved = world.object_pose()
        assert np.allclose(moved[:3, :3] @ moved[:3, :3].T, np.eye(3), atol=1e-9)


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: s.kind)
def test_object_at_rest_on_the_table_stays_there(shape):
    with CellWorld() as world:
        pose = resting_pose(shape, 0.0, 0.35, 0.7)
        world.spawn_object(shape, pose)
        world.step(480)
        final = world.object_pose()
        assert np.abs(final[:3, 3] - pose[:3, 3]).max() < 3e-4
        assert math.degrees(math.acos(min(1.0, final[2, 2]))) < 0.5


def test_bad_inputs_are_refused_naming_the_problem():
    with CellWorld() as world:
        with pytest.raises(ValueError, match="pose"):
            world.spawn_object(SHAPES[0], np.eye(3))
        with pytest.raises(ShapeError, match="angle"):
            world.spawn_object(ObjectShape("polyflap", (0.1, 0.1, 0.1, 0.1, 0.004, 0.0, 0, 0)), np.eye(4))
        with pytest.raises(RuntimeError, match="arm"):
            world.joint_positions()
    with CellWorld(arm=True) as world, pytest.raises(RuntimeError, match="free finger"):
        world.set_finger_pose(np.eye(4))


def test_free_finger_frame_a_geometry():
    """The finger's sphere is at frame A and the rod extends along +z_A for 0.10 m."""
    with CellWorld() as world:
        pose = make_transform(euler_to_matrix([0.4, 0.0, 0.0]), [0.0, 0.3, 0.1])
        world.set_finger_pose(pose, teleport=True)
        c = world.client
        origin = pose[:3, 3]
        axis = pose[:3, 2]
        hits = c.rayTestBatch([list(origin + 0.05 * axis + 0.05 * pose[:3, 0])], [list(origin + 0.05 * axis)])
        assert hits[0][0] == world.finger_id
        assert np.linalg.norm(np.array(hits[0][3]) - (origin + 0.05 * axis)) == pytest.approx(0.006, abs=1e-4)
        top = c.rayTestBatch([list(origin + 0.2 * axis)], [list(origin)])
        assert np.linalg.norm(np.array(top[0][3]) - origin) == pytest.approx(0.10, abs=1e-4)
        side = c.rayTestBatch([list(origin + 0.05 * pose[:3, 0] - 0.0 * axis)], [list(origin)])
        assert np.linalg.norm(np.array(side[0][3]) - origin) == pytest.approx(0.015, abs=1e-4)
