"""The camera's intrinsics match what pybullet renders: known 3-D points project where they appear."""

import numpy as np
import pybullet
import pytest

from sim_bridge.camera import TableCamera
from sim_bridge.world import CellWorld


def _sphere(world: CellWorld, center, radius=0.006, rgba=(0.0, 0.0, 1.0, 1.0)) -> int:
    c = world.client
    vis = c.createVisualShape(pybullet.GEOM_SPHERE, radius=radius, rgbaColor=rgba)
    return c.createMultiBody(0.0, -1, vis, basePosition=list(center))


@pytest.mark.parametrize("size", [(640, 480), (320, 240)])
def test_sphere_centres_project_to_their_blob_centroids(size):
    world = CellWorld()
    cam = TableCamera(*size)
    rng = np.random.default_rng(3)
    centers = np.column_stack([rng.uniform(-0.15, 0.15, 6), rng.uniform(0.25, 0.45, 6), rng.uniform(0.02, 0.12, 6)])
    errors = []
    for center in centers:
        body = _sphere(world, center)
        img = cam.render(world).astype(int)
        mask = (img[:, :, 2] > 150) & (img[:, :, 0] < 80) & (img[:, :, 1] < 80)
        assert mask.sum() > 10
        v, u = np.nonzero(mask)
        errors.append(np.array([u.mean(), v.mean()]) - cam.project(center))
        world.client.removeBody(body)
    errors = np.array(errors)
    # The blob centroid of a small sphere is its centre's projection up to ~0.1 px of perspective
    # bias and pixel quantisation; a principal point off by one pixel would show as ~1 px here.
    assert np.abs(errors).max() < 0.35, errors
    world.close()


def test_depth_unprojects_onto_the_table_plane():
    world = CellWorld()
    cam = TableCamera()
    depth = cam.render_depth(world)
    k = cam.intrinsics()
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones(u.shape)], -1) * depth[..., None]
    pts = rays @ cam.world_from_camera[:3, :3].T + cam.world_from_camera[:3, 3]
    on_table = depth < 2.0
    assert on_table.mean() > 0.5
    # The table top is the plane z = 0 (depth-buffer quantisation: well below a millimetre).
    assert np.median(np.abs(pts[..., 2][on_table])) < 3e-4
    world.close()


def test_camera_info_and_image_format():
    cam = TableCamera(320, 240)
    info = cam.camera_info()
    k = np.array(info["k"]).reshape(3, 3)
    assert np.allclose(k, cam.intrinsics())
    assert k[0, 0] == k[1, 1] and k[0, 2] == 160.0 and k[1, 2] == 119.0
    assert info["width"] == 320 and info["height"] == 240 and info["d"] == [0.0] * 5
    assert np.allclose(np.array(info["p"]).reshape(3, 4)[:, :3], k)
    world = CellWorld()
    img = cam.render(world)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    # World z points up in the image (camera y down): a point above the table is higher in the image.
    low, high = cam.project(np.array([[0.0, 0.35, 0.0], [0.0, 0.35, 0.1]]))
    assert high[1] < low[1]
    world.close()


def test_noise_and_blur_are_seeded():
    world = CellWorld()
    a = TableCamera(160, 120, noise_std=4.0, blur_sigma=1.0, seed=7).render(world)
    b = TableCamera(160, 120, noise_std=4.0, blur_sigma=1.0, seed=7).render(world)
    c = TableCamera(160, 120, noise_std=4.0, blur_sigma=1.0, seed=8).render(world)
    clean = TableCamera(160, 120).render(world)
    assert np.array_equal(a, b) and not np.array_equal(a, c) and not np.array_equal(a, clean)
    world.close()


def test_bad_camera_parameters_are_refused():
    with pytest.raises(ValueError, match="width"):
        TableCamera(0, 480)
    with pytest.raises(ValueError, match="fov"):
        TableCamera(vertical_fov_deg=0.0)


def test_frames_over_the_cached_table_image_match_the_whole_scene():
    from pushcell_common import rigid_body as rb
    from pushcell_common.shapes import ObjectShape

    world = CellWorld()
    cam = TableCamera(320, 240)
    resting = 0.004  # the standard polyflap's body frame above the table when it lies on its flange
    world.spawn_object(ObjectShape.standard_polyflap(), rb.make_transform(np.eye(3), [0.0, 0.35, resting]))
    rng = np.random.default_rng(5)
    table_colour = world.client.getVisualShapeData(world.table_id)[0][7]
    differing = frames_with_object = 0
    for _ in range(12):
        yaw = rng.uniform(-np.pi, np.pi)
        pose = rb.make_transform(rb.so3_exp([0.0, 0.0, yaw]), [rng.uniform(-0.1, 0.1), rng.uniform(0.3, 0.4), resting])
        world.set_object_pose(pose)
        world.set_finger_pose(rb.make_transform(np.eye(3), pose[:3, 3] + [0.0, -0.06, 0.03]), teleport=True)
        whole_rgba, whole_depth = cam.draw_scene(world.client)  # the table drawn with everything else
        rgba, depth = cam.draw(world)
        frames_with_object += int((np.abs(whole_rgba.astype(int) - cam._table_image[1]).sum(-1) > 0).sum() > 200)
        differing += int(np.any(rgba != whole_rgba, axis=-1).sum())
        np.testing.assert_allclose(depth, whole_depth, atol=1e-6)
        assert world.client.getVisualShapeData(world.table_id)[0][7] == table_colour  # the table is shown again
    assert frames_with_object == 12
    # The same z-buffer test: at most a pixel where object and table depths tie (bottom edges).
    assert differing <= 12, differing
    table_image = cam._table_image
    cam.render(world)
    assert cam._table_image is table_image  # drawn once
    world.client.resetBasePositionAndOrientation(world.table_id, [0.0, 0.3, -0.03], [0.0, 0.0, 0.0, 1.0])
    cam.render(world)
    assert cam._table_image is not table_image  # a moved table is drawn anew
    world.close()
