"""Rigid-body kinematics of thesis Appendix A, vectorised over leading dimensions.

Conventions (Murray, Li and Sastry, as in the thesis):
- a rotation is a 3x3 matrix R, a rigid transformation a 4x4 homogeneous matrix T;
- twist coordinates are xi = (v, omega) in R^6 (A.54, A.55);
- quaternions are (x, y, z, w), the order of geometry_msgs and scipy;
- every function accepts arrays with any number of leading dimensions ("...").
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]

_SMALL_ANGLE = 1e-8


def skew(omega: ArrayLike) -> Array:
    """3-vector(s) -> skew-symmetric matrix omega^ with omega^ p = omega x p (A.13)."""
    w = np.asarray(omega, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def unskew(matrix: ArrayLike) -> Array:
    """Skew-symmetric matrix -> 3-vector (inverse of skew)."""
    m = np.asarray(matrix, dtype=float)
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], axis=-1)


def so3_exp(rotation_vector: ArrayLike) -> Array:
    """Exponential coordinates omega*theta -> rotation matrix, Rodrigues' formula (A.29)."""
    r = np.asarray(rotation_vector, dtype=float)
    theta = np.linalg.norm(r, axis=-1)[..., None, None]
    k = skew(r)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def so3_log(rotation: ArrayLike) -> Array:
    """Rotation matrix -> exponential coordinates omega*theta with theta in [0, pi] (A.31-A.32).

    Uses scipy's quaternion route, which is stable near theta = 0 and theta = pi.
    """
    r = np.asarray(rotation, dtype=float)
    flat = r.reshape(-1, 3, 3)
    out = Rotation.from_matrix(flat).as_rotvec()
    return out.reshape(r.shape[:-2] + (3,))


def twist_hat(twist: ArrayLike) -> Array:
    """Twist coordinates (v, omega) -> 4x4 twist matrix xi^ (A.55)."""
    x = np.asarray(twist, dtype=float)
    out = np.zeros(x.shape[:-1] + (4, 4))
    out[..., :3, :3] = skew(x[..., 3:])
    out[..., :3, 3] = x[..., :3]
    return out


def twist_vee(matrix: ArrayLike) -> Array:
    """4x4 twist matrix -> twist coordinates (v, omega) (inverse of twist_hat)."""
    m = np.asarray(matrix, dtype=float)
    return np.concatenate([m[..., :3, 3], unskew(m[..., :3, :3])], axis=-1)


def _left_jacobian_terms(theta: Array) -> tuple[Array, Array]:
    """Coefficients b = (1 - cos t)/t^2 and c = (t - sin t)/t^3 of the SO(3) left Jacobian."""
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    c = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (safe - np.sin(safe)) / safe**3)
    return b, c


def se3_exp(twist: ArrayLike) -> Array:
    """Twist coordinates xi*theta = (v, omega) -> homogeneous transform e^(xi^) (A.56-A.59).

    Written with the unnormalised twist: p = (I + b w^ + c w^2) v, which equals A.57 for
    |omega| = 1 and reduces to A.56 for omega = 0.
    """
    x = np.asarray(twist, dtype=float)
    v, w = x[..., :3], x[..., 3:]
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    k = skew(w)
    b, c = _left_jacobian_terms(theta)
    left_jacobian = np.eye(3) + b * k + c * (k @ k)
    out = np.zeros(x.shape[:-1] + (4, 4))
    out[..., :3, :3] = so3_exp(w)
    out[..., :3, 3] = (left_jacobian @ v[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def se3_log(transform: ArrayLike) -> Array:
    """Homogeneous transform -> twist coordinates (v, omega)*theta (inverse of se3_exp)."""
    t = np.asarray(transform, dtype=float)
    w = so3_log(t[..., :3, :3])
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    k = skew(w)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    # Inverse of the left Jacobian: I - k/2 + (1/t^2)(1 - (t/2) cot(t/2)) k^2.
    coeff = np.where(
        small,
        1.0 / 12.0 + theta**2 / 720.0,
        (1.0 - (safe / 2.0) / np.tan(safe / 2.0)) / safe**2,
    )
    inverse_jacobian = np.eye(3) - 0.5 * k + coeff * (k @ k)
    v = (inverse_jacobian @ t[..., :3, 3][..., None])[..., 0]
    return np.concatenate([v, w], axis=-1)


def make_transform(rotation: ArrayLike, translation: ArrayLike) -> Array:
    """Rotation matrix and translation -> 4x4 homogeneous transform (A.38)."""
    r = np.asarray(rotation, dtype=float)
    p = np.asarray(translation, dtype=float)
    shape = np.broadcast_shapes(r.shape[:-2], p.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def transform_inverse(transform: ArrayLike) -> Array:
    """Inverse of a rigid transform: (R, p) -> (R^T, -R^T p) (A.41)."""
    t = np.asarray(transform, dtype=float)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    return make_transform(rt, -(rt @ t[..., :3, 3][..., None])[..., 0])


def transform_points(transform: ArrayLike, points: ArrayLike) -> Array:
    """Apply transform(s) (...,4,4) to points (...,N,3)."""
    t = np.asarray(transform, dtype=float)
    p = np.asarray(points, dtype=float)
    return p @ np.swapaxes(t[..., :3, :3], -1, -2) + t[..., None, :3, 3]


def adjoint(transform: ArrayLike) -> Array:
    """Adjoint Ad_g = [[R, p^ R], [0, R]] mapping twists (v, omega) between frames (A.88)."""
    t = np.asarray(transform, dtype=float)
    r, p = t[..., :3, :3], t[..., :3, 3]
    out = np.zeros(t.shape[:-2] + (6, 6))
    out[..., :3, :3] = r
    out[..., :3, 3:] = skew(p) @ r
    out[..., 3:, 3:] = r
    return out


def body_from_inertial(frame: ArrayLike, inertial_motion: ArrayLike) -> Array:
    """Eq. 5.1: T_body = (T^{I,A})^-1 T_in T^{I,A}."""
    f = np.asarray(frame, dtype=float)
    return transform_inverse(f) @ np.asarray(inertial_motion, dtype=float) @ f


def inertial_from_body(frame: ArrayLike, body_motion: ArrayLike) -> Array:
    """Eq. 5.2: T_in = T^{I,A} T_body (T^{I,A})^-1."""
    f = np.asarray(frame, dtype=float)
    return f @ np.asarray(body_motion, dtype=float) @ transform_inverse(f)


def relative_body_motion(pose_t: ArrayLike, pose_t1: ArrayLike) -> Array:
    """Body-frame motion between two poses: T^{I,A_t} T_body = T^{I,A_t+1} (Sec. 5.1.2)."""
    return transform_inverse(pose_t) @ np.asarray(pose_t1, dtype=float)


# Quaternions (x, y, z, w).


def quat_normalize(quat: ArrayLike) -> Array:
    """Unit quaternion with a non-negative w (one representative of q and -q)."""
    q = np.asarray(quat, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_multiply(q1: ArrayLike, q2: ArrayLike) -> Array:
    """Hamilton product q1 q2 (rotation q2 first, then q1)."""
    a = np.asarray(q1, dtype=float)
    b = np.asarray(q2, dtype=float)
    x1, y1, z1, w1 = np.moveaxis(a, -1, 0)
    x2, y2, z2, w2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=-1,
    )


def quat_conjugate(quat: ArrayLike) -> Array:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.array(quat, dtype=float)
    q[..., :3] *= -1.0
    return q


def quat_to_matrix(quat: ArrayLike) -> Array:
    """Unit quaternion (x, y, z, w) -> rotation matrix."""
    q = np.asarray(quat, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat(rotation: ArrayLike) -> Array:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0."""
    r = np.asarray(rotation, dtype=float)
    flat = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat()
    return quat_normalize(flat.reshape(r.shape[:-2] + (4,)))


def quat_angle(q1: ArrayLike, q2: ArrayLike) -> Array:
    """Rotation angle (rad, in [0, pi]) between two orientations given as quaternions."""
    a = np.asarray(q1, dtype=float)
    b = np.asarray(q2, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    d = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    return 2.0 * np.arccos(d)


def rotation_angle(rotation: ArrayLike) -> Array:
    """Angle (rad) of a rotation matrix, stable over [0, pi]."""
    return np.linalg.norm(so3_log(rotation), axis=-1)


def is_unit_quaternion(quat: ArrayLike, tolerance: float = 1e-3) -> bool:
    """True when every quaternion is finite and of unit norm within tolerance."""
    q = np.asarray(quat, dtype=float)
    return bool(np.all(np.isfinite(q)) and np.all(np.abs(np.linalg.norm(q, axis=-1) - 1.0) <= tolerance))


# Euler angles (A.33-A.37): scipy's well-tested conversions with an explicit sequence.


def euler_to_matrix(angles: ArrayLike, sequence: str = "xyz") -> Array:
    """Euler angles -> rotation matrix; lower-case sequence = extrinsic (fixed) axes."""
    a = np.asarray(angles, dtype=float)
    flat = Rotation.from_euler(sequence, a.reshape(-1, 3)).as_matrix()
    return flat.reshape(a.shape[:-1] + (3, 3))


def matrix_to_euler(rotation: ArrayLike, sequence: str = "xyz") -> Array:
    """Rotation matrix -> Euler angles in the given sequence."""
    r = np.asarray(rotation, dtype=float)
    flat = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_euler(sequence)
    return flat.reshape(r.shape[:-2] + (3,))


# Poses as (position, quaternion) pairs.


def pose_to_matrix(position: ArrayLike, quat: ArrayLike) -> Array:
    """Position (...,3) and quaternion (...,4) -> 4x4 transform."""
    return make_transform(quat_to_matrix(quat), position)


def matrix_to_pose(transform: ArrayLike) -> tuple[Array, Array]:
    """4x4 transform -> (position (...,3), quaternion (...,4))."""
    t = np.asarray(transform, dtype=float)
    return t[..., :3, 3].copy(), matrix_to_quat(t[..., :3, :3])


def pose_vector_to_matrix(pose: ArrayLike) -> Array:
    """7-vector (x, y, z, qx, qy, qz, qw) -> 4x4 transform."""
    p = np.asarray(pose, dtype=float)
    return pose_to_matrix(p[..., :3], p[..., 3:7])


def matrix_to_pose_vector(transform: ArrayLike) -> Array:
    """4x4 transform -> 7-vector (x, y, z, qx, qy, qz, qw)."""
    position, quat = matrix_to_pose(transform)
    return np.concatenate([position, quat], axis=-1)


def random_rotations(count: int, rng: np.random.Generator) -> Array:
    """Uniformly distributed rotation matrices (Shoemake's method, via scipy)."""
    return Rotation.random(count, random_state=rng).as_matrix()
