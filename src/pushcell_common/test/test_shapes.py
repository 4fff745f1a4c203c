import math

import numpy as np
import pytest

from pushcell_common import rigid_body as rb
from pushcell_common.shapes import ObjectShape, ShapeError, nearest_resting_orientation


def test_standard_polyflap_geometry_and_mass():
    s = ObjectShape.standard_polyflap()
    assert len(s.plates) == 2
    assert math.isclose(s.volume, 2 * 0.1 * 0.1 * 0.004)
    # Both flanges equal: centre of mass halfway between the two plate centres.
    assert np.allclose(s.center_of_mass(), [0.0, 0.026, 0.024], atol=1e-9)
    inertia = s.inertia_tensor()
    assert np.allclose(inertia, inertia.T)
    assert np.all(np.linalg.eigvalsh(inertia) > 0)
    # Bottom flange's top face at z = 0, upright flange rising from the hinge.
    v = s.vertices()
    assert math.isclose(v[:8, 2].max(), 0.0, abs_tol=1e-12)
    assert math.isclose(v[8:, 2].max(), 0.1, abs_tol=1e-12)


def test_box_inertia_closed_form():
    b = ObjectShape("box", (0.1, 0.2, 0.05), 0.3)
    expected = 0.3 / 12 * np.array([0.2**2 + 0.05**2, 0.1**2 + 0.05**2, 0.1**2 + 0.2**2])
    assert np.allclose(np.diag(b.inertia_tensor()), expected)
    assert len(b.stable_resting_poses()) == 6


def test_polyflap_angle_and_shift():
    s = ObjectShape("polyflap", (0.1, 0.1, 0.1, 0.1, 0.004, math.pi / 3, 0.0, 0.03), 0.1)
    bottom = s.plates[0].corners()
    assert math.isclose(bottom[:, 1].min(), -0.03) and math.isclose(bottom[:, 1].max(), 0.07)
    # Upright flange's hinge-side face rises along (0, cos a, sin a).
    top = s.plates[1].corners()
    assert np.isclose(top[:, 2].max(), 0.1 * math.sin(math.pi / 3))
    hinge_face = top[np.isclose(top @ [0, math.sin(math.pi / 3), -math.cos(math.pi / 3)], 0.0)]
    assert len(hinge_face) == 4 and np.isclose(hinge_face[:, 2].min(), 0.0)


def test_resting_poses_include_upright():
    poses = ObjectShape.standard_polyflap().stable_resting_poses()
    upright = [p for p in poses if np.allclose(p[:3, :3], np.eye(3))]
    assert upright and np.isclose(upright[0][2, 3], 0.004)


def test_signed_distance_and_closest_points():
    s = ObjectShape.standard_polyflap()
    pts = np.array([[0.0, 0.05, 0.05], [0.0, -0.1, 0.05], [0.0, 0.05, -0.001]])
    q, d = s.closest_surface_points(pts)
    assert np.allclose(d, [0.046, 0.1, -0.001])
    assert np.allclose(s.signed_distance(pts), d)
    assert np.allclose(np.linalg.norm(q - pts, axis=1), np.abs(d))
    surf = s.sample_surface(500, np.random.default_rng(1))
    assert np.all(np.abs(s.signed_distance(surf)) < 1e-9)


@pytest.mark.parametrize(
    ("kind", "dims", "mass", "field"),
    [
        ("cylinder", (0.1,), 0.1, "kind"),
        ("box", (0.1, 0.1), 0.1, "dimensions"),
        ("box", (0.1, -0.1, 0.1), 0.1, "dimensions.size_y"),
        ("box", (0.1, 0.0, 0.1), 0.1, "dimensions.size_y"),
        ("polyflap", (0.1, 0.1, 0.1, 0.1, 0.004, 0.0, 0, 0), 0.1, "dimensions.angle"),
        ("polyflap", (0.1, 0.1, 0.1, 0.1, 0.004, math.pi, 0, 0), 0.1, "dimensions.angle"),
        ("polyflap", (0.1, 0.1, 0.1, 0.1, 0.004, 1.0, 0, 0.2), 0.1, "dimensions.shift"),
        ("polyflap", (0.1, 0.1, 0.1, 0.1, float("nan"), 1.0, 0, 0), 0.1, "dimensions.thickness"),
        ("box", (0.1, 0.1, 0.1), 0.0, "mass"),
    ],
)
def test_invalid_shapes_name_the_field(kind, dims, mass, field):
    with pytest.raises(ShapeError) as info:
        ObjectShape(kind, dims, mass)
    assert str(info.value).startswith(field)


def test_from_dict_by_name():
    s = ObjectShape.from_dict({"kind": "box", "dimensions": {"size_x": 0.1, "size_y": 0.2, "size_z": 0.3}, "mass": 1.0})
    assert s.dimensions == (0.1, 0.2, 0.3)
    assert ObjectShape.from_dict(s.to_dict()) == s


def test_nearest_resting_orientation_matches_the_yaw_and_measures_the_tilt():
    flap = ObjectShape.standard_polyflap()
    rests = flap.stable_resting_poses()
    yawed = rb.so3_exp([0.0, 0.0, 0.7])
    angle, rotation, height = nearest_resting_orientation(yawed, rests)
    assert angle == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(rotation, yawed, atol=1e-9)
    assert height == pytest.approx(flap.named_dimensions()["thickness"])
    tipped = rb.so3_exp([0.3, 0.0, 0.0]) @ yawed  # tipped 0.3 rad about a horizontal axis
    angle, rotation, _ = nearest_resting_orientation(tipped, rests)
    assert angle == pytest.approx(0.3, abs=1e-9)
    np.testing.assert_allclose(rotation, yawed, atol=1e-9)
    with pytest.raises(ValueError, match="no resting poses"):
        nearest_resting_orientation(yawed, [])
