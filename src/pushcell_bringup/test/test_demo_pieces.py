"""ROS-free pieces of the demo: push geometry, placements, launch overrides, alignment."""

import math

import numpy as np
import pytest
import yaml

from pushcell_bringup.demo import DemoError, align, random_object_pose, with_overrides
from pushcell_bringup.push_geometry import FINGER_RADIUS, front_push
from pushcell_common.rigid_body import pose_vector_to_matrix
from pushcell_common.shapes import ObjectShape


def test_front_push_meets_the_hinge_side_face_and_pushes_radially():
    shape = ObjectShape.standard_polyflap()
    rng = np.random.default_rng(0)
    for _ in range(20):
        pose = random_object_pose(shape, rng)
        body = pose_vector_to_matrix(pose)
        assert np.isclose(body[2, 2], 1.0) and np.isclose(pose[2], 0.004)  # on its bottom flange
        push = front_push(shape, pose, rng)
        start = push.start_pose[:3, 3]
        # The sphere starts in front of the face and the line runs through the flange.
        local = np.linalg.inv(body) @ np.r_[start, 1.0]
        assert local[1] < -FINGER_RADIUS and 0.0 < local[2] < 0.1
        end_local = np.linalg.inv(body) @ np.r_[start + push.direction * push.length, 1.0]
        assert end_local[1] > 0.05
        # Radial within the spread: the arm keeps its finger in the plane through its base.
        radial = start[:2] / np.linalg.norm(start[:2])
        assert math.degrees(math.acos(np.clip(radial @ push.direction[:2], -1, 1))) < 30
        rotation = push.start_pose[:3, :3]
        assert np.allclose(rotation.T @ rotation, np.eye(3)) and rotation[2, 2] > 0.5  # rod raised


def test_with_overrides_writes_a_copy(tmp_path):
    launch = tmp_path / "cell.yaml"
    launch.write_text(
        yaml.safe_dump(
            {
                "nodes": [
                    {"name": "sim_node", "package": "sim_bridge", "executable": "x", "parameter_files": ["params.yaml"]}
                ]
            }
        )
    )
    assert with_overrides(launch, [], tmp_path / "out.yaml") == launch
    out = with_overrides(launch, ["sim_node.camera_width=320"], tmp_path / "out.yaml")
    data = yaml.safe_load(out.read_text())
    assert data["nodes"][0]["parameters"] == {"camera_width": 320}
    assert data["nodes"][0]["parameter_files"] == [str(tmp_path / "params.yaml")]
    with pytest.raises(DemoError, match=r"NODE\.NAME=VALUE"):
        with_overrides(launch, ["nope.x=1"], tmp_path / "out.yaml")


def test_align_takes_the_latest_pose_at_or_before():
    stamps = np.array([10, 20, 30])
    poses = np.arange(21, dtype=float).reshape(3, 7)
    got = align(stamps, poses, np.array([5, 10, 25, 40]))
    assert np.array_equal(got, poses[[0, 0, 1, 2]])
    with pytest.raises(DemoError):
        align(np.array([], dtype=int), np.zeros((0, 7)), np.array([1]))
