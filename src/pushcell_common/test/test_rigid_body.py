"""Identities of Appendix A and Eqs. 5.1/5.2, as properties over random inputs."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pushcell_common import rigid_body as rb

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
vec6 = arrays(np.float64, 6, elements=finite)
quat = arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False)).filter(lambda q: np.linalg.norm(q) > 0.1)


def random_transform(twist: np.ndarray) -> np.ndarray:
    return rb.se3_exp(twist)


@given(vec3)
def test_so3_exp_is_rotation(w):
    r = rb.so3_exp(w)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-10)
    assert np.isclose(np.linalg.det(r), 1.0)


@given(vec3.filter(lambda w: np.linalg.norm(w) < np.pi - 1e-3))
def test_so3_log_inverts_exp(w):
    assert np.allclose(rb.so3_log(rb.so3_exp(w)), w, atol=1e-8)


@given(vec6.filter(lambda x: np.linalg.norm(x[3:]) < np.pi - 1e-3))
def test_se3_exp_log_round_trip(xi):
    t = rb.se3_exp(xi)
    assert np.allclose(rb.se3_log(t), xi, atol=1e-7)
    assert np.allclose(rb.se3_exp(rb.se3_log(t)), t, atol=1e-9)


@given(vec6)
def test_se3_exp_matches_series(xi):
    # A.50: e^(xi^) as the matrix exponential of the twist matrix.
    from scipy.linalg import expm

    assert np.allclose(rb.se3_exp(xi), expm(rb.twist_hat(xi)), atol=1e-8)


def test_se3_exp_pure_translation_and_unit_twist():
    # A.56 (omega = 0) and A.57 (|omega| = 1).
    v = np.array([0.1, -0.2, 0.3])
    assert np.allclose(rb.se3_exp(np.r_[v, 0, 0, 0])[:3, 3], v)
    w = np.array([0.0, 0.0, 1.0])
    theta = 0.7
    t = rb.se3_exp(np.r_[v, w] * theta)
    r = rb.so3_exp(w * theta)
    p = (np.eye(3) - r) @ np.cross(w, v) + np.outer(w, w) @ v * theta
    assert np.allclose(t[:3, 3], p)


@given(vec6, vec6)
@settings(max_examples=50)
def test_adjoint_of_product(a, b):
    g, h = rb.se3_exp(a), rb.se3_exp(b)
    assert np.allclose(rb.adjoint(g @ h), rb.adjoint(g) @ rb.adjoint(h), atol=1e-8)
    assert np.allclose(rb.adjoint(rb.transform_inverse(g)), np.linalg.inv(rb.adjoint(g)), atol=1e-7)


@given(vec6, vec6)
def test_adjoint_maps_twists(a, xi):
    # g xi^ g^-1 = (Ad_g xi)^.
    g = rb.se3_exp(a)
    lhs = g @ rb.twist_hat(xi) @ rb.transform_inverse(g)
    assert np.allclose(lhs, rb.twist_hat(rb.adjoint(g) @ xi), atol=1e-8)


@given(vec6, vec6)
def test_body_inertial_round_trip(frame, motion):
    f, m = rb.se3_exp(frame), rb.se3_exp(motion)
    body = rb.body_from_inertial(f, m)  # Eq. 5.1
    assert np.allclose(rb.inertial_from_body(f, body), m, atol=1e-8)  # Eq. 5.2
    # T^{I,A_t+1} = T_in T^{I,A_t} = T^{I,A_t} T_body.
    assert np.allclose(m @ f, f @ body, atol=1e-8)
    assert np.allclose(rb.relative_body_motion(f, f @ body), body, atol=1e-8)


@given(quat, quat)
def test_quaternion_product_matches_matrices(q1, q2):
    q1, q2 = rb.quat_normalize(q1), rb.quat_normalize(q2)
    lhs = rb.quat_to_matrix(rb.quat_multiply(q1, q2))
    assert np.allclose(lhs, rb.quat_to_matrix(q1) @ rb.quat_to_matrix(q2), atol=1e-10)
    assert np.allclose(rb.quat_to_matrix(rb.matrix_to_quat(rb.quat_to_matrix(q1))), rb.quat_to_matrix(q1), atol=1e-10)
    assert np.allclose(rb.quat_multiply(q1, rb.quat_conjugate(q1)), [0, 0, 0, 1], atol=1e-10)


@given(vec3)
def test_euler_round_trip(angles):
    r = rb.euler_to_matrix(angles, "xyz")
    assert np.allclose(rb.euler_to_matrix(rb.matrix_to_euler(r, "xyz"), "xyz"), r, atol=1e-9)


def test_vectorised_shapes():
    rng = np.random.default_rng(0)
    xi = rng.normal(size=(5, 7, 6))
    t = rb.se3_exp(xi)
    assert t.shape == (5, 7, 4, 4)
    assert rb.adjoint(t).shape == (5, 7, 6, 6)
    pose = rb.matrix_to_pose_vector(t)
    assert pose.shape == (5, 7, 7)
    assert np.allclose(rb.pose_vector_to_matrix(pose), t, atol=1e-10)
    pts = rng.normal(size=(10, 3))
    moved = rb.transform_points(t[0, 0], pts)
    assert np.allclose(moved, (t[0, 0, :3, :3] @ pts.T).T + t[0, 0, :3, 3])


def test_quat_angle_and_unit_check():
    q = rb.matrix_to_quat(rb.so3_exp([0.0, 0.0, 0.5]))
    assert np.isclose(rb.quat_angle([0, 0, 0, 1], q), 0.5)
    assert np.isclose(rb.quat_angle(q, -q), 0.0)
    assert rb.is_unit_quaternion(q)
    assert not rb.is_unit_quaternion([0, 0, 0, 2.0])
    assert not rb.is_unit_quaternion([np.nan, 0, 0, 1.0])
