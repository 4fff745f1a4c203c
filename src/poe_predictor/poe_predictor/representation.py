"""Representation of a push as a three-body system (thesis Sec. 5.1-5.3.2).

Frames: A = the finger (frame at the centre of its sphere tip), B = the object (its body frame
of push_interfaces/ObjectShape), O = the ground (the world frame, table top at z = 0). Poses
are 4x4 homogeneous transforms T^{I,X} of frame X in the inertial (world) frame I; motions are
body-frame transformations (Eq. 5.1) unless named "inertial".

Contents:
- quasi-static features T^{A_t,B_t}, T^{B_t,O}, T^{A_t,A_t+1}, T^{B_t,B_t+1} (Eq. 5.4);
- the 6-number representation (displacement + Euler angles, Eq. 5.29) and twist coordinates;
- the touch detection splitting approach and contact phases (Sec. 5.2.1);
- local frames A^l, B^l at the points of closest proximity of the finger and the object surface
  patches (Fig. 5.8, Eqs. 5.8-5.9), from the finger geometry and the ObjectShape model;
- shape-contact frames B^{s_k} attached to object parts and their ground patches E^{s_k}
  (Sec. 5.3.2, Fig. 5.14).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pushcell_common import rigid_body as rb

# The finger: a sphere tip (frame A at its centre) and a rod along A's z axis.
from pushcell_common.katana import FINGER_ROD_LENGTH, FINGER_ROD_RADIUS, FINGER_SPHERE_RADIUS
from pushcell_common.shapes import ObjectShape, resting_orientation_angles
from pushcell_common.trial_bag import Trial

Array = np.ndarray

# m, finger surface closer than this to the object counts as touching (Sec. 5.2.1: the object
# rests until the finger touches it). The contact phase of training and of a rollout start here,
# for every learned method. 0.5 mm (was 3 mm) chosen in session 28 on the tuning pools
# (scripts/tuning_study.py; poe, paired per push against 3 mm): Exps. 1-7 -0.003 / -0.032 /
# -0.010 / +0.002 / -0.003 / -0.017 / -0.007; 1.5 and 1 mm gained less; 0.25 mm and 0 gained more
# in Exps. 2 and 6 but were worse in Exp. 1 (within its noise) and, at 0.25 mm, in Exp. 5
# (results/README.md, session 28).
TOUCH_TOLERANCE = 0.0005
REST_TRANSLATION = 1e-4  # m per step, below this (and REST_ROTATION) the object counts as at rest
REST_ROTATION = 1e-3  # rad per step
SETTLE_ANGLE = np.radians(2.0)  # a released object tipped more than this falls back (settled_when_released)
SETTLE_TABLE_DEPTH = 2e-3  # m, ... unless its prediction is deeper than this in the table
WORLD_UP = np.array([0.0, 0.0, 1.0])


def as_matrices(poses: Array) -> Array:
    """(T,7) pose vectors or (T,4,4) transforms -> (T,4,4) transforms."""
    p = np.asarray(poses, dtype=float)
    if p.shape[-2:] == (4, 4):
        return p
    if p.shape[-1] == 7:
        return rb.pose_vector_to_matrix(p)
    raise ValueError(f"poses: expected (...,7) vectors or (...,4,4) transforms, got shape {p.shape}")


# Quasi-static features (Eqs. 5.1, 5.4).


def quasi_static_features(finger_poses: Array, object_poses: Array) -> dict[str, Array]:
    """Per step t = 0..T-2 the body-frame transforms of Eq. 5.4 (each (T-1, 4, 4)):
    "a_b" = T^{A_t,B_t}, "b_o" = T^{B_t,O}, "a_a" = T^{A_t,A_t+1}, "b_b" = T^{B_t,B_t+1}.

    T^{X,Y} is the pose of Y in the frame X, i.e. (T^{I,X})^-1 T^{I,Y}, and T^{X_t,X_t+1} is
    the body-frame motion (T^{I,X_t})^-1 T^{I,X_t+1}, which equals Eq. 5.1 applied to the
    inertial motion T_in = T^{I,X_t+1} (T^{I,X_t})^-1.
    """
    a = as_matrices(finger_poses)
    b = as_matrices(object_poses)
    if a.shape != b.shape or a.ndim != 3:
        raise ValueError(f"finger and object poses must be (T,4,4) of the same T, got {a.shape} and {b.shape}")
    a_inv = rb.transform_inverse(a[:-1])
    b_inv = rb.transform_inverse(b[:-1])
    return {
        "a_b": a_inv @ b[:-1],
        "b_o": b_inv,  # O is the world frame: T^{B,O} = (T^{I,B})^-1
        "a_a": a_inv @ a[1:],
        "b_b": b_inv @ b[1:],
    }


def transform_to_vector6(transform: Array) -> Array:
    """(...,4,4) -> (...,6): displacement and extrinsic x-y-z Euler angles (the Eq. 5.29 representation)."""
    t = np.asarray(transform, dtype=float)
    return np.concatenate([t[..., :3, 3], rb.matrix_to_euler(t[..., :3, :3], "xyz")], axis=-1)


def vector6_to_transform(vector: Array) -> Array:
    """(...,6) displacement + extrinsic x-y-z Euler angles -> (...,4,4) (inverse of transform_to_vector6)."""
    v = np.asarray(vector, dtype=float)
    return rb.make_transform(rb.euler_to_matrix(v[..., 3:6], "xyz"), v[..., :3])


def transform_to_twist(transform: Array) -> Array:
    """(...,4,4) -> (...,6) exponential coordinates (v, omega) (Appendix A.3.2).

    The experts represent motions by twists rather than Euler angles because a change of
    frame is then linear: log((T^{B,X})^-1 e^xi T^{B,X}) = Ad_{(T^{B,X})^-1} xi, so Eqs. 5.8b
    and 5.12 become one matrix product per expert.
    """
    return rb.se3_log(transform)


def twist_to_transform(twist: Array) -> Array:
    return rb.se3_exp(twist)


def motion_map(frame_in_body: Array) -> Array:
    """6x6 matrix taking a body twist of B to the twist of a frame X rigidly attached to B.

    Eq. 5.8b: T^{X_t,X_t+1} = (T^{I,X_t})^-1 T_in^{B_t,B_t+1} T^{I,X_t} = (T^{B,X})^-1 T^{B_t,B_t+1} T^{B,X},
    in twist coordinates Ad_{(T^{B,X})^-1}.
    """
    return rb.adjoint(rb.transform_inverse(frame_in_body))


# Touch detection (Sec. 5.2.1).


def finger_surface_distance(shape: ObjectShape, finger_positions: Array, object_poses: Array) -> Array:
    """Distance (m) between the finger sphere's surface and the object (< 0: penetrating).

    finger_positions (...,3) in the world, object_poses (...,4,4) world poses of B.
    """
    b_inv = rb.transform_inverse(as_matrices(object_poses))
    local = (b_inv[..., :3, :3] @ np.asarray(finger_positions, float)[..., None])[..., 0] + b_inv[..., :3, 3]
    return shape.signed_distance(local) - FINGER_SPHERE_RADIUS


def touching_next(shape: ObjectShape, finger_t1: Array, object_t: Array, tolerance: float = TOUCH_TOLERANCE) -> Array:
    """True where the finger at t+1 touches the object left at its pose at t, i.e. step t -> t+1
    is one in which the finger can push the object."""
    return finger_surface_distance(shape, as_matrices(finger_t1)[..., :3, 3], object_t) <= tolerance


def whole_finger_gap(shape: ObjectShape, finger_pose: Array, object_pose: Array, rod_samples: int = 10) -> float:
    """Distance (m, < 0: penetrating) between the object at object_pose (4,4) and the whole finger
    at finger_pose (4,4): its sphere and its rod, which runs along A's z axis from the sphere's
    surface to FINGER_ROD_LENGTH (sampled at rod_samples points)."""
    a = as_matrices(finger_pose)
    rod = a[:3, 3] + np.linspace(FINGER_SPHERE_RADIUS, FINGER_ROD_LENGTH, rod_samples)[:, None] * a[:3, 2]
    points = np.vstack([a[:3, 3], rod])  # the sphere's centre, then the rod: one distance query
    distances = shape.signed_distance((points - object_pose[:3, 3]) @ object_pose[:3, :3])
    return min(float(distances[0]) - FINGER_SPHERE_RADIUS, float(distances[1:].min()) - FINGER_ROD_RADIUS)


@functools.lru_cache(maxsize=4096)
def stable_rests(shape: ObjectShape) -> tuple[Array, ...]:
    """shape.stable_resting_poses(), cached per shape (read-only: one convex hull per shape, not
    one per rollout or step)."""
    rests = tuple(shape.stable_resting_poses())
    for rest in rests:
        rest.setflags(write=False)
    return rests


def off_every_rest(shape: ObjectShape, object_pose: Array) -> bool:
    """Whether the object at object_pose (4,4) is turned more than SETTLE_ANGLE from every stable
    resting pose (nothing but a support holds it so)."""
    angles, _ = resting_orientation_angles(object_pose[:3, :3], list(stable_rests(shape)))
    return bool(angles.min() > SETTLE_ANGLE)


def starting_rest(rests: Sequence[Array], object_pose: Array) -> Array:
    """The stable resting pose of rests (ObjectShape.stable_resting_poses()) nearest to
    object_pose (4,4)."""
    return rests[int(np.argmin(resting_orientation_angles(object_pose[:3, :3], rests)[0]))]


def settled_when_released(
    shape: ObjectShape,
    object_t1: Array,
    finger_t1: Array,
    rests: Sequence[Array],
    start_rest: Array,
    release_gap: float,
) -> Array:
    """object_t1 (4,4), or, when the finger at finger_t1 (sphere and rod, whole_finger_gap) is
    more than release_gap (m) from it, it is more than SETTLE_ANGLE from every resting pose
    (rests, the shape's stable_resting_poses()) and gravity turns it back towards the one the
    push started on (start_rest, starting_rest's), the object fallen back onto that: turned about
    its lowest point and set on the table (z = 0). Kept as it is if the fall would bring it into
    the finger, if gravity turns it the other way, or if the prediction has it deeper than
    SETTLE_TABLE_DEPTH in the table (where it stands is then not known).

    Not in the thesis: an object can only stay tipped while something holds it, but an open-loop
    rollout of learned densities left flaps hanging tipped after the finger had slipped past them
    (the steps of a fall are few in the training data); see PoEPredictor's release_gap. Only the
    fall back: letting it fall onto any resting pose the way gravity turns it toppled flaps in
    Exp. 6 that the finger held past their balance and let back down (poe E_av 0.1716 -> 0.2491
    there, session 29)."""
    if whole_finger_gap(shape, finger_t1, object_t1) <= release_gap:
        return object_t1
    rotation, position = object_t1[:3, :3], object_t1[:3, 3]
    # One query for every resting pose and, last, the start's (turned to the object's yaw).
    angles, turned = resting_orientation_angles(rotation, [*rests, start_rest])
    if angles[:-1].min() <= SETTLE_ANGLE:
        return object_t1  # it rests (on another face, e.g. a flap of another angle on its upright)
    rest_rotation = turned[-1]
    body_vertices = shape.vertices()
    vertices = body_vertices @ rotation.T + position
    if vertices[:, 2].min() < -SETTLE_TABLE_DEPTH:
        return object_t1  # it is in the table: where it stands is not known
    low = vertices[:, 2] <= vertices[:, 2].min() + 5e-4  # the edge or corner it stands on
    pivot = vertices[low].mean(axis=0)
    com = rotation @ shape.center_of_mass() + position
    turn = rest_rotation @ rotation.T
    if np.cross(rb.so3_log(turn), com - pivot)[2] >= 0.0:
        return object_t1  # the turn back would lift the centre of mass: it is past its balance
    settled = rb.make_transform(rest_rotation, pivot + turn @ (position - pivot))
    settled[2, 3] -= (body_vertices @ rest_rotation.T + settled[:3, 3])[:, 2].min()
    if whole_finger_gap(shape, finger_t1, settled) < 0.0:
        return object_t1
    return settled


def object_moving(object_poses: Array) -> Array:
    """(T-1,) True where the object moves between t and t+1 (above REST_TRANSLATION/REST_ROTATION)."""
    b = as_matrices(object_poses)
    motion = rb.transform_inverse(b[:-1]) @ b[1:]
    trans = np.linalg.norm(motion[:, :3, 3], axis=-1)
    rot = rb.rotation_angle(motion[:, :3, :3])
    return (trans > REST_TRANSLATION) | (rot > REST_ROTATION)


def split_contact_phase(
    shape_or_trial: ObjectShape | Trial,
    finger_poses: Array | None = None,
    object_poses: Array | None = None,
    *,
    tolerance: float = TOUCH_TOLERANCE,
) -> int:
    """Index t of the first step t -> t+1 in contact (Sec. 5.2.1): steps before it are the approach.

    Contact begins at the first step whose finger pose at t+1 touches (within tolerance) the
    object at its pose at t, or, in observed data, at the first step in which the object moves
    if that is earlier (a touch the geometry missed). Returns T-1 (the number of steps) when the
    finger never touches the object. Called split_contact_phase(trial) or
    split_contact_phase(shape, finger_poses, object_poses) with (T,7) or (T,4,4) poses.
    """
    if isinstance(shape_or_trial, Trial):
        trial = shape_or_trial
        shape, finger_poses, object_poses = trial.shape, trial.finger_poses, trial.object_poses
    else:
        shape = shape_or_trial
    if finger_poses is None or object_poses is None:
        raise ValueError("split_contact_phase: finger_poses and object_poses are required with a shape")
    a = as_matrices(finger_poses)
    b = as_matrices(object_poses)
    steps = len(a) - 1
    if steps <= 0:
        return 0
    touch = touching_next(shape, a[1:], b[:-1], tolerance)
    candidates = list(np.flatnonzero(touch)[:1])
    if len(b) == len(a):
        candidates += list(np.flatnonzero(object_moving(b))[:1])
    return int(min(candidates)) if candidates else steps


# Local frames at the points of closest proximity (Fig. 5.8, Eqs. 5.8-5.9).


@dataclass
class LocalFrames:
    """Local frames of one or many steps (leading dims ...).

    a_l, b_l: world poses T^{I,A^l_t}, T^{I,B^l_t} (...,4,4); b_l_in_b: T^{B,B^l} (...,4,4);
    gap: distance between the surface patches (m, < 0 penetrating), so that T^{A^l,B^l} is a
    translation by gap along z of A^l combined with a half turn about x (Eq. 5.9; with upright
    frames the translation is along the true normal instead); normal: the outward surface
    normal at the patch in B (...,3), z of B^l unless the frames are upright.
    """

    a_l: Array
    b_l: Array
    b_l_in_b: Array
    a_l_in_b: Array
    gap: Array
    normal: Array


# local_frames(upright=True): a patch whose normal has at least this horizontal part (a face
# within 60 degrees of vertical) gets a frame with a horizontal z; flatter patches keep theirs.
UPRIGHT_MIN_HORIZONTAL = 0.5


def _normalise(v: Array) -> tuple[Array, Array]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12), n[..., 0]


def _sdf_gradient(shape: ObjectShape, points: Array, eps: float = 1e-5) -> Array:
    grads = []
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        grads.append(shape.signed_distance(points + d) - shape.signed_distance(points - d))
    return _normalise(np.stack(grads, axis=-1))[0]


def local_frames(
    shape: ObjectShape, finger_t: Array, finger_t1: Array, object_t: Array, upright: bool = False
) -> LocalFrames:
    """Local frames A^l_t (finger patch) and B^l_t (object patch) at the closest points (Fig. 5.8).

    B^l: origin at the object surface point closest to the finger sphere centre, z along the
    outward surface normal there (towards the finger). A^l: origin at the finger sphere's
    surface point closest to the object, z along the finger's outward normal (= -z of B^l).
    Both share the tangent axis x = the world up direction projected on the patch's tangent
    plane (falling back to the projected finger motion t -> t+1, then body x, when that
    projection vanishes, i.e. on horizontal faces), so the patch frames are defined by the
    geometry, gravity and the action only, not by the object's identity. Vectorised over
    leading dims; finger_t, finger_t1, object_t are (...,4,4).

    upright (a deviation from the thesis, LocalExpert's frame="upright"): on a patch whose normal
    has a horizontal part of at least UPRIGHT_MIN_HORIZONTAL, z of both frames is that horizontal
    part (normalised) instead of the normal, so x is the world up and a tilted face's frame is
    the one a vertical face at the same place would have: what the patch does is then learned
    in gravity's frame, the same on a flap leaning by 30 degrees as on an upright one. The gap
    and the origins stay the true surface's.
    """
    a_t = as_matrices(finger_t)
    a_t1 = as_matrices(finger_t1)
    b_t = as_matrices(object_t)
    b_inv = rb.transform_inverse(b_t)
    rot_bt = np.swapaxes(b_t[..., :3, :3], -1, -2)
    centre = (rot_bt @ a_t[..., :3, 3][..., None])[..., 0] + b_inv[..., :3, 3]
    motion = (rot_bt @ (a_t1[..., :3, 3] - a_t[..., :3, 3])[..., None])[..., 0]
    up = rot_bt[..., :, 2]  # world z in B coordinates
    closest, signed = shape.closest_surface_points(centre)
    offset = centre - closest
    normal, length = _normalise(offset)
    normal = normal * np.where(signed < 0, -1.0, 1.0)[..., None]
    degenerate = length < 1e-9
    if np.any(degenerate):
        normal = np.where(degenerate[..., None], _sdf_gradient(shape, centre), normal)
    z_axis = normal
    if upright:
        horizontal, size = _normalise(normal - np.sum(normal * up, axis=-1, keepdims=True) * up)
        z_axis = np.where((size >= UPRIGHT_MIN_HORIZONTAL)[..., None], horizontal, normal)
    x_axis = np.zeros_like(normal)
    x_set = np.zeros(normal.shape[:-1], dtype=bool)
    ex, ey = np.broadcast_to([1.0, 0.0, 0.0], motion.shape), np.broadcast_to([0.0, 1.0, 0.0], motion.shape)
    fallbacks = (up, motion, ex, ey)
    for candidate in fallbacks:
        tangent = candidate - np.sum(candidate * z_axis, axis=-1, keepdims=True) * z_axis
        unit, size = _normalise(tangent)
        ok = (size > 1e-9) & ~x_set
        x_axis = np.where(ok[..., None], unit, x_axis)
        x_set |= ok
    y_axis = np.cross(z_axis, x_axis)
    rot_bl = np.stack([x_axis, y_axis, z_axis], axis=-1)
    b_l_in_b = rb.make_transform(rot_bl, closest)
    rot_al = np.stack([x_axis, -y_axis, -z_axis], axis=-1)
    a_l_in_b = rb.make_transform(rot_al, centre - FINGER_SPHERE_RADIUS * normal)
    gap = signed - FINGER_SPHERE_RADIUS
    return LocalFrames(
        a_l=b_t @ a_l_in_b, b_l=b_t @ b_l_in_b, b_l_in_b=b_l_in_b, a_l_in_b=a_l_in_b, gap=gap, normal=normal
    )


# Shape-contact frames (Sec. 5.3.2, Fig. 5.14).


@dataclass(frozen=True)
class PartFrame:
    """A frame B^{s_k} rigidly attached to an object part; experts of the same kind share one distribution."""

    kind: str  # expert type, e.g. "edge" or "middle"
    pose_in_body: Array  # T^{B,B^{s_k}} (4,4)


def _frame(origin: Array, x_axis: Array, z_axis: Array) -> Array:
    x = np.asarray(x_axis, float) / np.linalg.norm(x_axis)
    z = np.asarray(z_axis, float)
    z = z - np.dot(z, x) * x
    z /= np.linalg.norm(z)
    return rb.make_transform(np.column_stack([x, np.cross(z, x), z]), np.asarray(origin, float))


def part_frames(shape: ObjectShape) -> list[PartFrame]:
    """Shape-contact frames of Fig. 5.14.

    Polyflap: two identical "edge" experts on the free edges of the bottom flange (front) and of
    the upright flange (top), z pointing outwards in the flange's plane, x along the edge (body
    x); one "middle" expert on the hinge edge, z along the outward bisector of the two flanges.
    Box: three identical "edge" experts on three edges parallel to body x (two bottom edges
    and one top edge), z along the outward bisector of the adjacent faces.
    """
    if shape.kind == "polyflap":
        d = shape.named_dimensions()
        t, angle = d["thickness"], d["angle"]
        up_dir = np.array([0.0, np.cos(angle), np.sin(angle)])
        thick_dir = np.array([0.0, np.sin(angle), -np.cos(angle)])
        ex = np.array([1.0, 0.0, 0.0])
        front = np.array([d["offset"], d["bottom_length"] - d["shift"], -t / 2.0])
        top = up_dir * d["upright_height"] + thick_dir * t / 2.0
        bisector = -(np.array([0.0, 1.0, 0.0]) + up_dir)
        if np.linalg.norm(bisector) < 1e-6:
            bisector = np.array([0.0, 0.0, -1.0])
        hinge = np.array([0.0, 0.0, -t / 2.0])
        return [
            PartFrame("edge", _frame(front, ex, [0.0, 1.0, 0.0])),
            PartFrame("edge", _frame(top, ex, up_dir)),
            PartFrame("middle", _frame(hinge, ex, bisector)),
        ]
    if shape.kind == "box":
        _, sy, sz = shape.dimensions
        ex = np.array([1.0, 0.0, 0.0])
        return [
            PartFrame("edge", _frame([0.0, -sy / 2, -sz / 2], ex, [0.0, -1.0, -1.0])),
            PartFrame("edge", _frame([0.0, sy / 2, -sz / 2], ex, [0.0, 1.0, -1.0])),
            PartFrame("edge", _frame([0.0, sy / 2, sz / 2], ex, [0.0, 1.0, 1.0])),
        ]
    raise ValueError(f"shape.kind: no shape-contact frames for kind {shape.kind!r}")


def ground_patch_frames(part_poses: Array) -> Array:
    """Ground patches E^{s_k} (...,4,4) below world part poses T^{I,B^{s_k}} (...,4,4).

    E lies on the ground plane z = 0 under the part frame's origin, z up, x along the part
    frame's x projected on the ground (any yaw is equivalent on a homogeneous ground, so the
    yaw of T^{E,B^s} is zero by construction).
    """
    p = as_matrices(part_poses)
    x = p[..., :3, 0].copy()
    x[..., 2] = 0.0
    x, size = _normalise(x)
    alt = p[..., :3, 1].copy()
    alt[..., 2] = 0.0
    alt = _normalise(alt)[0]
    x = np.where((size < 1e-6)[..., None], alt, x)
    z = np.broadcast_to(WORLD_UP, x.shape)
    rot = np.stack([x, np.cross(z, x), z], axis=-1)
    origin = p[..., :3, 3].copy()
    origin[..., 2] = 0.0
    return rb.make_transform(rot, origin)


def ground_relation_features(part_poses: Array) -> Array:
    """Conditioning features of T^{E^{s_k},B^{s_k}} (...,4): the part's height above the ground and
    the world up direction in the part frame (the rest of T^{E,B^s} is zero by construction)."""
    p = as_matrices(part_poses)
    up_in_part = p[..., 2, :3]  # rows of R^T ... = R[2, :] is world z expressed in the part frame
    return np.concatenate([p[..., 2:3, 3], up_in_part], axis=-1)
