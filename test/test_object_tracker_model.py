"""object_tracker model pieces without rendering: camera, edge model, symmetries, the robust fit."""

from __future__ import annotations

import numpy as np
import pytest

from object_tracker.edges import fit_pose, project_samples
from object_tracker.model import Camera, EdgeModel, body_symmetries, pose_errors
from pushcell_common.rigid_body import make_transform, se3_exp, transform_inverse
from pushcell_common.shapes import ObjectShape

K = [500.0, 0.0, 320.0, 0.0, 500.0, 239.0, 0.0, 0.0, 1.0]


def test_camera_from_camera_info_and_bad_fields():
    cam = Camera.from_camera_info({"width": 640, "height": 480, "k": K})
    assert cam.K[0, 0] == 500.0 and cam.width == 640
    px = cam.project(np.array([[0.1, -0.05, 1.0]]))
    assert np.allclose(px, [[370.0, 214.0]])
    with pytest.raises(ValueError, match="k"):
        Camera.from_camera_info({"width": 640, "height": 480, "k": [0.0] * 9})
    with pytest.raises(ValueError, match="width"):
        Camera.from_camera_info({"width": 0, "height": 480, "k": K})
    with pytest.raises(ValueError, match=r"camera_info\.k"):
        Camera.from_camera_info({"width": 640, "height": 480, "k": [1.0] * 4})


def test_symmetries_of_box_cube_and_polyflap():
    assert len(body_symmetries(ObjectShape("box", (0.06, 0.08, 0.05), 0.1))) == 4
    assert len(body_symmetries(ObjectShape("box", (0.05, 0.05, 0.05), 0.1))) == 24
    flap = body_symmetries(ObjectShape.standard_polyflap())
    assert len(flap) == 2 and np.allclose(flap[0], np.eye(4))
    # The look-alike maps the bottom flange's far edge onto the upright's top edge.
    assert np.allclose(flap[1][:3, :3] @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    # Unequal flanges: no look-alike.
    assert len(body_symmetries(ObjectShape("polyflap", (0.1, 0.07, 0.1, 0.1, 0.004, np.pi / 2, 0, 0)))) == 1


def test_edge_model_drops_rim_and_flush_hinge_edges():
    flap = ObjectShape.standard_polyflap()
    model = EdgeModel(flap, spacing=0.004)
    # No sample on a short edge across the 4 mm thickness (rim edges are not modelled).
    edges_along_thickness = np.abs(model.directions[:, 1]) > 0.99
    assert not np.any(edges_along_thickness & (model.plate_index == 1))
    # The upright's back-bottom edge continues flush into the bottom flange's back face: not an edge.
    back_hinge = (np.abs(model.points[:, 1]) < 1e-9) & (np.abs(model.points[:, 2]) < 1e-9) & (model.plate_index == 1)
    assert not back_hinge.any()
    # The upright's front-bottom crease (y = thickness, z = 0) is an edge.
    crease = (np.abs(model.points[:, 1] - 0.004) < 1e-9) & (np.abs(model.points[:, 2]) < 1e-9)
    assert crease.sum() >= 10


def test_occluded_samples_are_hidden():
    flap = ObjectShape.standard_polyflap()
    model = EdgeModel(flap)
    # Camera behind the upright flange, looking along +y at the hinge: the bottom flange's far
    # edge (y = 0.1, z = 0) is hidden behind the upright.
    eye = np.array([0.0, -0.5, 0.05])
    z = np.array([0.0, 1.0, 0.0])
    x = np.array([1.0, 0.0, 0.0])
    world_from_cam = make_transform(np.column_stack([x, np.cross(z, x), z]), eye)
    visible = model.visible(transform_inverse(world_from_cam))
    far_edge = (np.abs(model.points[:, 1] - 0.1) < 1e-9) & (np.abs(model.points[:, 2]) < 1e-9)
    assert far_edge.any() and not np.any(far_edge[visible])


def test_pose_errors_of_a_stack_are_those_of_each_pose():
    flap = ObjectShape.standard_polyflap()
    symmetries = body_symmetries(flap)
    rng = np.random.default_rng(3)
    truth = se3_exp(rng.normal(size=(20, 6)) * 0.3)
    estimate = truth @ se3_exp(rng.normal(size=(20, 6)) * 0.02)
    estimate[5] = truth[5] @ symmetries[1]  # the look-alike pose: no error once symmetries count
    positions, rotations = pose_errors(estimate, truth, symmetries)
    assert positions.shape == rotations.shape == (20,)
    for k in range(20):
        single = pose_errors(estimate[k], truth[k], symmetries)
        assert isinstance(single[0], float) and single == (positions[k], rotations[k])
    assert positions[5] < 1e-9 and rotations[5] < 1e-6
    assert pose_errors(estimate[5], truth[5], [np.eye(4)])[1] == pytest.approx(180.0)


def test_fit_pose_recovers_a_perturbation_with_outliers():
    cam = Camera.from_camera_info({"width": 640, "height": 480, "k": K})
    model = EdgeModel(ObjectShape("box", (0.06, 0.08, 0.05), 0.1))
    truth = make_transform(np.eye(3), [0.01, 0.02, 0.6]) @ make_transform(
        se3_exp([0, 0, 0, 0.4, 0.3, 0.2])[:3, :3], [0, 0, 0]
    )
    start = se3_exp(np.array([0.004, -0.003, 0.01, 0.02, -0.03, 0.015])) @ truth
    proj_true = project_samples(model, cam, truth)
    proj = project_samples(model, cam, start)
    common, a, _ = np.intersect1d(proj_true.index, proj.index, return_indices=True)
    targets = proj_true.pixels[a].copy()
    rng = np.random.default_rng(0)
    outliers = rng.random(len(targets)) < 0.2
    targets[outliers] += rng.normal(0, 15.0, (outliers.sum(), 2))
    fitted = start
    for _ in range(4):  # point-to-line: re-linearise the normals a few times
        p = project_samples(model, cam, fitted)
        _, ia, ib = np.intersect1d(common, p.index, return_indices=True)
        fitted, _, _ = fit_pose(cam, fitted, model.points[common[ia]], targets[ia], p.normals[ib], iterations=8)
    assert np.linalg.norm(fitted[:3, 3] - truth[:3, 3]) < 5e-4


def test_fit_pose_restricted_to_a_basis_moves_only_along_it():
    cam = Camera.from_camera_info({"width": 640, "height": 480, "k": K})
    model = EdgeModel(ObjectShape("box", (0.06, 0.08, 0.05), 0.1))
    truth = make_transform(se3_exp([0, 0, 0, 0.4, 0.3, 0.2])[:3, :3], [0.01, 0.02, 0.6])
    start = se3_exp(np.array([0.004, -0.003, 0.0, 0.0, 0.0, 0.0])) @ truth  # a translation off
    start = start @ make_transform(se3_exp([0, 0, 0, 0.0, 0.0, 0.01])[:3, :3], [0, 0, 0])  # and a turn
    proj_true = project_samples(model, cam, truth)
    proj = project_samples(model, cam, start)
    common, a, b = np.intersect1d(proj_true.index, proj.index, return_indices=True)
    translations = np.eye(6)[:, :3]  # twists (v, 0): the fit may not rotate
    fitted, residuals, weights = fit_pose(
        cam, start, model.points[common], proj_true.pixels[a], proj.normals[b], iterations=8, basis=translations
    )
    np.testing.assert_array_equal(fitted[:3, :3], start[:3, :3])
    assert np.linalg.norm(fitted[:3, 3] - truth[:3, 3]) < 0.5 * np.linalg.norm(start[:3, 3] - truth[:3, 3])
    assert residuals.shape == weights.shape == (len(common),) and weights.max() <= 1.0
    free, _, _ = fit_pose(cam, start, model.points[common], proj_true.pixels[a], proj.normals[b], iterations=8)
    assert not np.allclose(free[:3, :3], start[:3, :3])  # without the basis it turns
