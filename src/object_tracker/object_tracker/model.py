"""Edge model of an ObjectShape for model-based tracking, and the pinhole camera.

The model is the set of plate edges of pushcell_common.shapes.ObjectShape, sampled at a fixed
spacing in the body frame. Per view it keeps the edges that show in the image:
- silhouette edges (one adjacent face towards the camera, the other away) and crease edges
  (both adjacent faces towards the camera);
- thin plates (one extent below `thin_ratio` of the largest): not the rim edges, i.e. neither
  the short edges across the thickness nor the crease between a rim face and a large face
  (the rim is a few pixels wide; its silhouette edge stays);
- not edges inside another plate or where two plates' faces continue flush (the back of a
  polyflap's hinge), found once from the body-frame geometry;
- not samples hidden behind another plate (a ray-box test per view).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from pushcell_common.rigid_body import Array, rotation_angle
from pushcell_common.shapes import ObjectShape


@dataclass(frozen=True)
class Camera:
    """Pinhole camera (no distortion): 3x3 matrix K and the image size."""

    K: Array
    width: int
    height: int

    @classmethod
    def from_camera_info(cls, info: Any) -> Camera:
        """From a sensor_msgs/CameraInfo (or anything with width, height, k; dicts too).

        Raises ValueError naming the field when the message cannot describe a camera.
        """

        def get(name: str) -> Any:
            return info[name] if isinstance(info, dict) else getattr(info, name)

        width, height = int(get("width")), int(get("height"))
        if width <= 0 or height <= 0:
            raise ValueError(f"camera_info: width/height must be positive, got {width}x{height}")
        k = np.asarray(get("k"), dtype=float).reshape(-1)
        if k.size != 9 or not np.all(np.isfinite(k)):
            raise ValueError("camera_info.k: expected 9 finite numbers")
        K = k.reshape(3, 3)
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"camera_info.k: focal lengths must be positive, got {K[0, 0]}, {K[1, 1]}")
        return cls(K, width, height)

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by factor (pixel centres at integer coordinates)."""
        K = self.K.copy()
        K[:2] *= factor
        K[0, 2] = (self.K[0, 2] + 0.5) * factor - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * factor - 0.5
        return Camera(K, round(self.width * factor), round(self.height * factor))

    def project(self, points_camera: Array) -> Array:
        """Camera-frame points (N, 3) -> pixels (N, 2)."""
        z = np.maximum(points_camera[:, 2], 1e-6)
        return np.column_stack(
            [
                self.K[0, 0] * points_camera[:, 0] / z + self.K[0, 2],
                self.K[1, 1] * points_camera[:, 1] / z + self.K[1, 2],
            ]
        )

    def ray(self, pixels: Array) -> Array:
        """Pixels (N, 2) -> unnormalised camera-frame ray directions (N, 3) with z = 1."""
        return np.column_stack(
            [
                (pixels[:, 0] - self.K[0, 2]) / self.K[0, 0],
                (pixels[:, 1] - self.K[1, 2]) / self.K[1, 1],
                np.ones(len(pixels)),
            ]
        )


@dataclass
class EdgeSamples:
    """Visible model edge samples of one view."""

    points: Array  # (N, 3) body frame
    directions: Array  # (N, 3) body-frame edge direction


class EdgeModel:
    """Sampled plate edges of an ObjectShape with their adjacent faces."""

    def __init__(self, shape: ObjectShape, spacing: float = 0.004, thin_ratio: float = 0.2) -> None:
        self.shape = shape
        self.spacing = float(spacing)
        points, dirs, normals, rim_face, plate_index = [], [], [], [], []
        for index, plate in enumerate(shape.plates):
            h = plate.half_extents
            thin_axis = int(np.argmin(h)) if h.min() < thin_ratio * h.max() else -1
            corners = plate.corners()
            for i, j in plate.edges():
                axis = int(np.log2(i ^ j))
                if axis == thin_axis:
                    continue  # short rim edge across the thickness
                others = [a for a in range(3) if a != axis]
                face_normals, face_is_rim = [], []
                for a in others:
                    sign = 1.0 if i & (1 << a) else -1.0
                    face_normals.append(plate.rotation[:, a] * sign)
                    face_is_rim.append(thin_axis >= 0 and a != thin_axis)
                a, b = corners[i], corners[j]
                length = float(np.linalg.norm(b - a))
                count = max(2, int(np.ceil(length / self.spacing)))
                s = (np.arange(count) + 0.5) / count
                pts = a + s[:, None] * (b - a)
                points.append(pts)
                dirs.append(np.repeat(((b - a) / length)[None], count, axis=0))
                normals.append(np.repeat(np.array(face_normals)[None], count, axis=0))
                rim_face.append(np.repeat(np.array(face_is_rim)[None], count, axis=0))
                plate_index.append(np.full(count, index))
        self.points = np.concatenate(points)
        self.directions = np.concatenate(dirs)
        self.face_normals = np.concatenate(normals)  # (N, 2, 3)
        self.rim_face = np.concatenate(rim_face)  # (N, 2)
        self.plate_index = np.concatenate(plate_index)
        keep = self._real_edges()
        for name in ("points", "directions", "face_normals", "rim_face", "plate_index"):
            setattr(self, name, getattr(self, name)[keep])
        # The plates' centres, rotations and half extents, for the ray test.
        self._plate_tables = (
            np.array([p.center for p in shape.plates], float).reshape(-1, 3),
            np.array([p.rotation for p in shape.plates], float).reshape(-1, 3, 3),
            np.array([p.half_extents for p in shape.plates], float).reshape(-1, 3),
        )

    def _inside_other(self, points: Array, margin: float = 1e-6) -> Array:
        """(N,) True where a point is inside a plate other than its own."""
        out = np.zeros(len(points), bool)
        for index, plate in enumerate(self.shape.plates):
            local = (points - plate.center) @ plate.rotation
            inside = np.all(np.abs(local) < plate.half_extents - margin, axis=-1)
            out |= inside & (self.plate_index != index)
        return out

    def _real_edges(self) -> Array:
        """Samples that are edges of the union of plates (not inside, not flush continuations)."""
        p = self.points
        keep = ~self._inside_other(p, 1e-5)
        eps = 0.25 * min(float(pl.half_extents.min()) for pl in self.shape.plates)
        n = self.face_normals
        for face, other in ((0, 1), (1, 0)):
            beyond = p + eps * n[:, other]
            flush = self._inside_other(beyond - eps * n[:, face]) & ~self._inside_other(beyond + eps * n[:, face])
            keep &= ~flush
        return keep

    def visible(self, camera_from_body: Array) -> Array:
        """Indices of the samples that show as image edges from this pose (one compiled pass,
        _visible_samples: numpy's per-call cost on a few hundred samples was a seventh of a
        tracked frame)."""
        r, t = camera_from_body[:3, :3], camera_from_body[:3, 3]
        eye = -r.T @ t  # camera centre in the body frame
        return np.flatnonzero(
            _visible_samples(eye, self.points, self.face_normals, self.rim_face, self.plate_index, *self._plate_tables)
        )


@njit(cache=True)
def _visible_samples(
    eye: Array,
    points: Array,
    face_normals: Array,
    rim_face: Array,
    plate_index: Array,
    centres: Array,
    rotations: Array,
    half_extents: Array,
) -> Array:
    """EdgeModel.visible's mask: a sample shows when one adjacent face looks at the eye and the
    other not (silhouette), or both do and neither is a rim face (crease), and, with several
    plates, its line of sight to the eye passes through no other plate (slab test, 1 mm margin)."""
    n, plates = len(points), len(centres)
    show = np.zeros(n, np.bool_)
    to_eye = np.empty(3)
    local_eye = np.empty((plates, 3))
    for k in range(plates):
        for j in range(3):
            local_eye[k, j] = (
                (eye[0] - centres[k, 0]) * rotations[k, 0, j]
                + (eye[1] - centres[k, 1]) * rotations[k, 1, j]
                + (eye[2] - centres[k, 2]) * rotations[k, 2, j]
            )
    for i in range(n):
        for j in range(3):
            to_eye[j] = eye[j] - points[i, j]
        f0 = face_normals[i, 0, 0] * to_eye[0] + face_normals[i, 0, 1] * to_eye[1] + face_normals[i, 0, 2] * to_eye[2]
        f1 = face_normals[i, 1, 0] * to_eye[0] + face_normals[i, 1, 1] * to_eye[1] + face_normals[i, 1, 2] * to_eye[2]
        facing0, facing1 = f0 > 0.0, f1 > 0.0
        if not ((facing0 != facing1) or (facing0 and facing1 and not (rim_face[i, 0] or rim_face[i, 1]))):
            continue
        hidden = False
        if plates > 1:
            for k in range(plates):
                if plate_index[i] == k:
                    continue
                t_near, t_far, dist2 = -np.inf, np.inf, 0.0
                for j in range(3):
                    q = (
                        (points[i, 0] - centres[k, 0]) * rotations[k, 0, j]
                        + (points[i, 1] - centres[k, 1]) * rotations[k, 1, j]
                        + (points[i, 2] - centres[k, 2]) * rotations[k, 2, j]
                    )
                    o = local_eye[k, j]
                    d = q - o
                    dist2 += d * d
                    inv = 1.0 / (1e-12 if abs(d) < 1e-12 else d)
                    t1 = (-half_extents[k, j] - o) * inv
                    t2 = (half_extents[k, j] - o) * inv
                    t_near = max(t_near, min(t1, t2))
                    t_far = min(t_far, max(t1, t2))
                if t_near < t_far and t_near > 0.0 and (1.0 - t_near) * np.sqrt(dist2) > 1e-3:
                    hidden = True
                    break
        show[i] = not hidden
    return show


def body_symmetries(shape: ObjectShape, tolerance: float | None = None) -> list[Array]:
    """Body-frame rigid transforms S (4x4) that map the object onto itself: object at T and at
    T S look the same.

    Candidates are the 24 rotations permuting the body axes, about the vertices' centroid; one
    is kept when every rotated vertex lies within `tolerance` of a vertex. The default
    tolerance is 1e-4 m, or 1.5 plate thicknesses for thin-plate objects, whose flanges a
    camera cannot tell apart closer than their thickness (the standard polyflap's flange swap,
    180 degrees about (0, 1, 1)/sqrt(2)). The identity comes first.
    """
    verts = shape.vertices()
    if tolerance is None:
        thin = [
            float(2 * p.half_extents.min()) for p in shape.plates if p.half_extents.min() < 0.2 * p.half_extents.max()
        ]
        tolerance = 1.5 * max(thin) if thin else 1e-4
    centroid = verts.mean(axis=0)
    out = []
    import itertools

    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            r = np.zeros((3, 3))
            for row, (col, s) in enumerate(zip(perm, signs)):
                r[row, col] = s
            if np.linalg.det(r) < 0:
                continue
            moved = (verts - centroid) @ r.T + centroid
            d = np.linalg.norm(moved[:, None, :] - verts[None, :, :], axis=2).min(axis=1)
            if d.max() <= tolerance:
                s_t = np.eye(4)
                s_t[:3, :3] = r
                s_t[:3, 3] = centroid - r @ centroid
                out.append(s_t)
    out.sort(key=lambda s: float(np.abs(s - np.eye(4)).sum()))
    return out


def pose_errors(estimate: Array, truth: Array, symmetries: list[Array]) -> tuple[Any, Any]:
    """(position error mm, rotation error deg) of estimated world poses (..., 4, 4) against the
    true ones, minimised over the body symmetries (by rotation, then position); pass [np.eye(4)]
    for the plain errors. Floats for one pose, arrays (...) for a stack of them."""
    estimate, truth = np.asarray(estimate, float), np.asarray(truth, float)
    best_pos = best_rot = None
    for s in symmetries:
        t = truth @ s
        rot = np.degrees(rotation_angle(np.swapaxes(estimate[..., :3, :3], -1, -2) @ t[..., :3, :3]))
        pos = 1000.0 * np.linalg.norm(estimate[..., :3, 3] - t[..., :3, 3], axis=-1)
        if best_pos is None:
            best_pos, best_rot = pos, rot
        else:
            better = (rot < best_rot) | ((rot == best_rot) & (pos < best_pos))
            best_pos, best_rot = np.where(better, pos, best_pos), np.where(better, rot, best_rot)
    if estimate.ndim == 2:
        return float(best_pos), float(best_rot)
    return best_pos, best_rot
