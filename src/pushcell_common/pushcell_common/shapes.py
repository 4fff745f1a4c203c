"""Object shapes of the cell (push_interfaces/ObjectShape) as plain geometry.

One definition of what the dimensions of an ObjectShape mean, used by the simulator, the
tracker and the predictor. A shape is a union of solid boxes ("plates") in the object's body
frame:
- box: one plate centred at the origin;
- polyflap: a bottom flange with its top face at z = 0 spanning y in [-shift, bottom_length -
  shift] and x in offset +- bottom_width/2, and an upright flange whose hinge-side face rises
  from the origin along (0, cos angle, sin angle), its thickness towards (0, sin angle,
  -cos angle) (for the standard polyflap: y in [0, thickness], on top of the bottom flange).
Mass is spread over the plates by volume; where the flanges overlap at the hinge the overlap
(at most thickness^2 * width) is counted twice, a relative error below 1e-3 for real flaps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull

from pushcell_common.rigid_body import Array, make_transform, rotation_angle

POLYFLAP_FIELDS = (
    "upright_width",
    "upright_height",
    "bottom_width",
    "bottom_length",
    "thickness",
    "angle",
    "offset",
    "shift",
)
BOX_FIELDS = ("size_x", "size_y", "size_z")
KINDS = {"polyflap": POLYFLAP_FIELDS, "box": BOX_FIELDS}
STANDARD_POLYFLAP_DIMENSIONS = (0.1, 0.1, 0.1, 0.1, 0.004, math.pi / 2, 0.0, 0.0)
STANDARD_POLYFLAP_MASS = 0.1


class ShapeError(ValueError):
    """An ObjectShape that does not describe a valid object; the message names the field."""


@dataclass(frozen=True)
class Plate:
    """A solid box in the object's body frame."""

    center: Array
    rotation: Array
    half_extents: Array

    @property
    def volume(self) -> float:
        return float(8.0 * np.prod(self.half_extents))

    def corners(self) -> Array:
        """The 8 corners (8, 3) in the body frame, index bits (x, y, z) = (i&1, i&2, i&4)."""
        signs = np.array([[(i & 1) * 2 - 1, ((i >> 1) & 1) * 2 - 1, ((i >> 2) & 1) * 2 - 1] for i in range(8)], float)
        return self.center + (signs * self.half_extents) @ self.rotation.T

    def edges(self) -> list[tuple[int, int]]:
        """Corner index pairs of the 12 edges."""
        return [(i, i | (1 << b)) for i in range(8) for b in range(3) if not i & (1 << b)]


@dataclass(frozen=True)
class ObjectShape:
    """Kind, dimensions and mass of a pushed object (the push_interfaces/ObjectShape message)."""

    kind: str
    dimensions: tuple[float, ...]
    mass: float = STANDARD_POLYFLAP_MASS
    plates: tuple[Plate, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dimensions", tuple(float(d) for d in self.dimensions))
        validate_shape(self.kind, self.dimensions, self.mass)
        object.__setattr__(self, "plates", tuple(_build_plates(self.kind, self.dimensions)))

    # Construction and conversion.

    @classmethod
    def standard_polyflap(cls) -> ObjectShape:
        return cls("polyflap", STANDARD_POLYFLAP_DIMENSIONS, STANDARD_POLYFLAP_MASS)

    @classmethod
    def from_msg(cls, msg: Any) -> ObjectShape:
        return cls(str(msg.kind), tuple(msg.dimensions), float(msg.mass))

    def to_msg(self) -> Any:
        from push_interfaces.msg import ObjectShape as ObjectShapeMsg

        return ObjectShapeMsg(kind=self.kind, dimensions=list(self.dimensions), mass=self.mass)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObjectShape:
        """From {'kind': ..., 'dimensions': [...] or {name: value}, 'mass': ...} (YAML files)."""
        if not isinstance(data, dict) or "kind" not in data:
            raise ShapeError("kind: missing")
        kind = str(data["kind"])
        dims = data.get("dimensions")
        if isinstance(dims, dict):
            if kind not in KINDS:
                raise ShapeError(f"kind: unknown kind {kind!r} (expected one of {sorted(KINDS)})")
            missing = [name for name in KINDS[kind] if name not in dims]
            if missing:
                raise ShapeError(f"dimensions: missing {', '.join(missing)}")
            dims = [dims[name] for name in KINDS[kind]]
        if dims is None:
            raise ShapeError("dimensions: missing")
        return cls(kind, tuple(dims), float(data.get("mass", STANDARD_POLYFLAP_MASS)))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "dimensions": list(self.dimensions), "mass": self.mass}

    def named_dimensions(self) -> dict[str, float]:
        return dict(zip(KINDS[self.kind], self.dimensions))

    # Mass properties.

    @property
    def volume(self) -> float:
        return sum(p.volume for p in self.plates)

    def center_of_mass(self) -> Array:
        """Centre of mass in the body frame (uniform density)."""
        volumes = np.array([p.volume for p in self.plates])
        centers = np.array([p.center for p in self.plates])
        return volumes @ centers / volumes.sum()

    def inertia_tensor(self) -> Array:
        """Inertia tensor (3x3, kg m^2) about the centre of mass, body axes (parallel axis theorem)."""
        com = self.center_of_mass()
        total = np.zeros((3, 3))
        for plate in self.plates:
            m = self.mass * plate.volume / self.volume
            size = 2.0 * plate.half_extents
            local = np.diag(m / 12.0 * (size[[1, 0, 0]] ** 2 + size[[2, 2, 1]] ** 2))
            d = plate.center - com
            total += plate.rotation @ local @ plate.rotation.T + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
        return total

    def principal_inertia(self) -> tuple[Array, Array]:
        """(rotation body <- principal axes with det +1, principal moments)."""
        moments, axes = np.linalg.eigh(self.inertia_tensor())
        if np.linalg.det(axes) < 0:
            axes[:, 0] *= -1.0
        return axes, moments

    # Geometry.

    def vertices(self) -> Array:
        """All plate corners (8 * plates, 3) in the body frame."""
        return np.concatenate([p.corners() for p in self.plates])

    def bounding_radius(self) -> float:
        """Largest distance of a vertex from the body-frame origin."""
        return float(np.linalg.norm(self.vertices(), axis=1).max())

    def signed_distance(self, points: Array) -> Array:
        """Signed distance (m) of body-frame points (..., 3) to the solid: < 0 inside."""
        p = np.asarray(points, dtype=float)
        best = np.full(p.shape[:-1], np.inf)
        for plate in self.plates:
            local = (p - plate.center) @ plate.rotation
            q = np.abs(local) - plate.half_extents
            outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
            inside = np.minimum(q.max(axis=-1), 0.0)
            best = np.minimum(best, outside + inside)
        return best

    def closest_surface_points(self, points: Array) -> tuple[Array, Array]:
        """Closest points on the surface to body-frame points (..., 3) and their signed distances."""
        p = np.asarray(points, dtype=float)
        best_d = np.full(p.shape[:-1], np.inf)
        best_abs = np.full(p.shape[:-1], np.inf)
        best_q = np.zeros_like(p)
        for plate in self.plates:
            local = (p - plate.center) @ plate.rotation
            h = plate.half_extents
            q = np.abs(local) - h
            inside = np.all(q <= 0.0, axis=-1)
            clamped = np.clip(local, -h, h)
            # Inside: push out through the nearest face.
            axis = np.argmax(q, axis=-1)
            pushed = local.copy()
            idx = np.indices(axis.shape)
            sel = tuple(idx) + (axis,)
            pushed[sel] = np.sign(local[sel] + 1e-300) * h[axis]
            surf_local = np.where(inside[..., None], pushed, clamped)
            dist = np.linalg.norm(local - surf_local, axis=-1)
            signed = np.where(inside, -dist, dist)
            surf = surf_local @ plate.rotation.T + plate.center
            # Union: inside any plate wins; otherwise nearest.
            better = np.where(signed < 0, signed < best_d, (best_d >= 0) & (dist < best_abs))
            best_d = np.where(better, signed, best_d)
            best_abs = np.where(better, dist, best_abs)
            best_q = np.where(better[..., None], surf, best_q)
        return best_q, best_d

    def sample_surface(self, count: int, rng: np.random.Generator) -> Array:
        """Points distributed uniformly by area over the plates' surfaces (body frame)."""
        faces = []
        for plate in self.plates:
            h = plate.half_extents
            for axis in range(3):
                u, v = [a for a in range(3) if a != axis]
                area = 4.0 * h[u] * h[v]
                for sign in (-1.0, 1.0):
                    faces.append((plate, axis, u, v, sign, area))
        areas = np.array([f[5] for f in faces])
        choice = rng.choice(len(faces), size=count, p=areas / areas.sum())
        out = np.empty((count, 3))
        for k, (plate, axis, u, v, sign, _area) in enumerate(faces):
            mask = choice == k
            n = int(mask.sum())
            if not n:
                continue
            local = np.zeros((n, 3))
            h = plate.half_extents
            local[:, axis] = sign * h[axis]
            local[:, u] = rng.uniform(-h[u], h[u], n)
            local[:, v] = rng.uniform(-h[v], h[v], n)
            out[mask] = local @ plate.rotation.T + plate.center
        return out

    def stable_resting_poses(self, tolerance: float = 1e-6) -> list[Array]:
        """Body-frame poses (4x4, body in a table frame with z up, x-y at the origin) of
        every face of the convex hull on which the object rests stably: the centre of mass
        projects strictly inside the face. Sorted by the height of the centre of mass."""
        vertices = self.vertices()
        hull = ConvexHull(vertices)
        com = self.center_of_mass()
        poses: list[tuple[float, Array]] = []
        seen: list[Array] = []
        for eq in hull.equations:
            normal, offset = eq[:3], eq[3]
            if any(np.allclose(normal, s, atol=1e-6) for s in seen):
                continue
            seen.append(normal)
            on_face = np.abs(vertices @ normal + offset) < 1e-7
            face_points = vertices[on_face]
            # Rotation taking the outward normal to -z (the face lies on the table).
            rot = _rotation_between(normal, np.array([0.0, 0.0, -1.0]))
            pts = face_points @ rot.T
            c = rot @ com
            if len(pts) < 3 or not _point_in_polygon_strict(c[:2], pts[:, :2], tolerance):
                continue
            z0 = -pts[:, 2].min()
            pose = make_transform(rot, np.array([0.0, 0.0, z0]))
            poses.append((float(c[2] + z0), pose))
        poses.sort(key=lambda item: item[0])
        return [p for _, p in poses]


def resting_orientation_angles(rotation: Array, rest_poses: list[Array]) -> tuple[Array, Array]:
    """The angles (n,) (rad) between a world rotation (3,3) and each stable resting orientation
    of rest_poses (ObjectShape.stable_resting_poses()), each turned about the vertical to the yaw
    of `rotation` first, and those turned orientations (n,3,3), side by side."""
    rests = np.asarray([rest[:3, :3] for rest in rest_poses], dtype=float).reshape(-1, 3, 3)
    m = np.asarray(rotation, dtype=float) @ rests.transpose(0, 2, 1)
    yaw = np.arctan2(m[:, 1, 0] - m[:, 0, 1], m[:, 0, 0] + m[:, 1, 1])
    c, s = np.cos(yaw), np.sin(yaw)
    turn = np.zeros_like(rests)
    turn[:, 0, 0], turn[:, 0, 1], turn[:, 1, 0], turn[:, 1, 1], turn[:, 2, 2] = c, -s, s, c, 1.0
    candidates = turn @ rests
    return rotation_angle(candidates.transpose(0, 2, 1) @ rotation), candidates


def nearest_resting_orientation(rotation: Array, rest_poses: list[Array]) -> tuple[float, Array, float]:
    """The stable resting orientation nearest to a world rotation (3,3): (angle (rad) between
    them, that orientation in the world, the body origin's height above the table there).

    rest_poses are ObjectShape.stable_resting_poses(); each is turned about the vertical to the
    yaw of `rotation` before the angles are compared (resting_orientation_angles)."""
    if not rest_poses:
        raise ValueError("nearest_resting_orientation: no resting poses")
    angles, candidates = resting_orientation_angles(rotation, rest_poses)
    best = int(np.argmin(angles))
    return float(angles[best]), candidates[best], float(rest_poses[best][2, 3])


def validate_shape(kind: str, dimensions: tuple[float, ...] | list[float], mass: float) -> None:
    """Raise ShapeError naming the offending field when the shape is not valid."""
    if kind not in KINDS:
        raise ShapeError(f"kind: unknown kind {kind!r} (expected one of {sorted(KINDS)})")
    names = KINDS[kind]
    if len(dimensions) != len(names):
        raise ShapeError(f"dimensions: a {kind} needs {len(names)} values ({', '.join(names)}), got {len(dimensions)}")
    for name, value in zip(names, dimensions):
        if not math.isfinite(value):
            raise ShapeError(f"dimensions.{name}: not finite ({value})")
    sizes = names if kind == "box" else names[:5]
    for name, value in zip(names, dimensions):
        if name in sizes and value <= 0.0:
            raise ShapeError(f"dimensions.{name}: must be positive, got {value}")
    if kind == "polyflap":
        d = dict(zip(names, dimensions))
        if not 0.0 < d["angle"] < math.pi:
            raise ShapeError(f"dimensions.angle: must be in (0, pi), got {d['angle']}")
        if not 0.0 <= d["shift"] <= d["bottom_length"] - d["thickness"]:
            raise ShapeError(f"dimensions.shift: must be in [0, bottom_length - thickness], got {d['shift']}")
        if abs(d["offset"]) > (d["bottom_width"] + d["upright_width"]) / 2.0:
            raise ShapeError(f"dimensions.offset: flanges would not touch, got {d['offset']}")
    if not math.isfinite(mass) or mass <= 0.0:
        raise ShapeError(f"mass: must be positive, got {mass}")


def _build_plates(kind: str, dims: tuple[float, ...]) -> list[Plate]:
    if kind == "box":
        return [Plate(np.zeros(3), np.eye(3), np.asarray(dims, float) / 2.0)]
    uw, uh, bw, bl, t, angle, offset, shift = dims
    bottom = Plate(
        np.array([offset, bl / 2.0 - shift, -t / 2.0]),
        np.eye(3),
        np.array([bw / 2.0, bl / 2.0, t / 2.0]),
    )
    up_dir = np.array([0.0, math.cos(angle), math.sin(angle)])
    thick_dir = np.array([0.0, math.sin(angle), -math.cos(angle)])
    rot = np.column_stack([np.array([1.0, 0.0, 0.0]), thick_dir, up_dir])
    upright = Plate(up_dir * uh / 2.0 + thick_dir * t / 2.0, rot, np.array([uw / 2.0, t / 2.0, uh / 2.0]))
    return [bottom, upright]


def _rotation_between(a: Array, b: Array) -> Array:
    """Smallest rotation taking unit vector a onto unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-12:
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def _point_in_polygon_strict(point: Array, polygon_points: Array, tolerance: float) -> bool:
    """True when point lies inside the convex hull of 2-D points, farther than tolerance from its edges."""
    hull = ConvexHull(polygon_points)
    return bool(np.all(hull.equations[:, :2] @ point + hull.equations[:, 2] < -tolerance))
