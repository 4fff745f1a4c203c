"""Rendered test and benchmark sequences for the tracker: pybullet images with ground truth.

This module is scene generation for tests and the benchmark only; the tracker library and the
node never import it. It renders with pybullet directly (DIRECT mode, ER_TINY_RENDERER): a
table plane, the object's plates (pushcell_common.shapes) and the finger (sphere + rod, the
cell's finger geometry). Intrinsics follow toolchain.md for the tiny renderer:
fx = fy = P[0,0] W/2, cx = W/2, cy = H/2 - 1.

Ground-truth motions are scripted object paths (slide, rotate, tip back, topple) sampled at
the camera rate, with the finger kept in contact behind the object, so the finger occludes
the object in every push like in the cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pushcell_common.katana import FINGER_ROD_LENGTH, FINGER_ROD_RADIUS, FINGER_SPHERE_RADIUS
from pushcell_common.rigid_body import (
    Array,
    euler_to_matrix,
    make_transform,
    matrix_to_quat,
    transform_inverse,
    transform_points,
)
from pushcell_common.shapes import ObjectShape

OBJECT_RGBA = (0.85, 0.45, 0.15, 1.0)
TABLE_RGBA = (0.55, 0.55, 0.52, 1.0)
FINGER_RGBA = (0.25, 0.25, 0.28, 1.0)
DEFAULT_EYE = (0.30, 0.78, 0.42)
DEFAULT_TARGET = (-0.02, 0.37, 0.03)


def look_at_camera_pose(eye: Array, target: Array, up: Array = (0.0, 0.0, 1.0)) -> Array:
    """world_from_camera (4x4) of a camera at eye looking at target, OpenCV axes
    (x right, y down, z forward)."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.column_stack([x, y, z]), eye)


def opencv_to_gl_view(world_from_camera: Array) -> list[float]:
    """pybullet view matrix (column-major 16 floats) of an OpenCV camera pose."""
    camera_from_world = transform_inverse(world_from_camera)
    view = np.diag([1.0, -1.0, -1.0, 1.0]) @ camera_from_world
    return [float(v) for v in view.T.reshape(-1)]


@dataclass
class RenderedSequence:
    """A sequence of ground-truth poses (world frame) at a fixed rate, optionally rendered."""

    name: str
    shape: ObjectShape
    object_poses: Array  # (N, 4, 4)
    finger_poses: Array | None  # (N, 4, 4) finger frame A, z along the rod
    rate_hz: float
    topple_end_index: int | None = None
    images: list[np.ndarray] = field(default_factory=list)


class TableSceneRenderer:
    """A pybullet table scene with one object and the finger, rendered from a fixed camera."""

    def __init__(
        self,
        shape: ObjectShape,
        width: int = 640,
        height: int = 480,
        world_from_camera: Array | None = None,
        fov_deg: float = 50.0,
        object_rgba: tuple[float, ...] = OBJECT_RGBA,
        table_rgba: tuple[float, ...] = TABLE_RGBA,
        finger: bool = True,
    ) -> None:
        import pybullet

        self._p = pybullet
        self.shape = shape
        self.width, self.height = int(width), int(height)
        self.world_from_camera = (
            look_at_camera_pose(DEFAULT_EYE, DEFAULT_TARGET)
            if world_from_camera is None
            else np.asarray(world_from_camera, float)
        )
        self.client = pybullet.connect(pybullet.DIRECT)
        p, c = pybullet, self.client
        self._near, self._far = 0.05, 5.0
        self._projection = p.computeProjectionMatrixFOV(fov_deg, self.width / self.height, self._near, self._far)
        table = p.createVisualShape(p.GEOM_BOX, halfExtents=[1.5, 1.5, 0.01], rgbaColor=table_rgba, physicsClientId=c)
        p.createMultiBody(baseVisualShapeIndex=table, basePosition=[0, 0.35, -0.01], physicsClientId=c)
        self._plate_bodies = []
        for plate in shape.plates:
            vis = p.createVisualShape(
                p.GEOM_BOX, halfExtents=list(plate.half_extents), rgbaColor=object_rgba, physicsClientId=c
            )
            self._plate_bodies.append(
                (p.createMultiBody(baseVisualShapeIndex=vis, basePosition=[0, 0, -1], physicsClientId=c), plate)
            )
        self._finger_bodies = []
        if finger:
            sphere = p.createVisualShape(
                p.GEOM_SPHERE, radius=FINGER_SPHERE_RADIUS, rgbaColor=FINGER_RGBA, physicsClientId=c
            )
            rod = p.createVisualShape(
                p.GEOM_CYLINDER,
                radius=FINGER_ROD_RADIUS,
                length=FINGER_ROD_LENGTH,
                rgbaColor=FINGER_RGBA,
                physicsClientId=c,
            )
            self._finger_bodies = [
                (p.createMultiBody(baseVisualShapeIndex=sphere, basePosition=[0, 0, -1], physicsClientId=c), 0.0),
                (
                    p.createMultiBody(baseVisualShapeIndex=rod, basePosition=[0, 0, -1], physicsClientId=c),
                    FINGER_ROD_LENGTH / 2.0,
                ),
            ]

    def close(self) -> None:
        if self.client is not None:
            self._p.disconnect(self.client)
            self.client = None

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    def intrinsics(self) -> Array:
        """3x3 camera matrix of the renders (toolchain.md: fx = fy = P[0,0] W/2, cx = W/2, cy = H/2 - 1)."""
        f = self._projection[0] * self.width / 2.0
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0 - 1.0], [0.0, 0.0, 1.0]])

    def camera_info(self) -> dict:
        """CameraInfo fields (width, height, k, d, distortion_model) as a dict."""
        return {
            "width": self.width,
            "height": self.height,
            "k": self.intrinsics().reshape(-1).tolist(),
            "d": [0.0] * 5,
            "distortion_model": "plumb_bob",
        }

    def _place(self, body: int, transform: Array) -> None:
        self._p.resetBasePositionAndOrientation(
            body, transform[:3, 3].tolist(), matrix_to_quat(transform[:3, :3]).tolist(), physicsClientId=self.client
        )

    def render(self, object_pose: Array, finger_pose: Array | None = None) -> np.ndarray:
        """RGB image (H, W, 3) uint8 of the object at object_pose (world) and the finger frame A."""
        for body, plate in self._plate_bodies:
            self._place(body, object_pose @ make_transform(plate.rotation, plate.center))
        for body, along in self._finger_bodies:
            if finger_pose is None:
                self._place(body, make_transform(np.eye(3), [0.0, 0.0, -2.0]))
            else:
                self._place(body, finger_pose @ make_transform(np.eye(3), [0.0, 0.0, along]))
        _, _, rgba, _, _ = self._p.getCameraImage(
            self.width,
            self.height,
            opencv_to_gl_view(self.world_from_camera),
            self._projection,
            renderer=self._p.ER_TINY_RENDERER,
            lightDirection=[0.4, 0.6, 1.0],
            shadow=0,
            physicsClientId=self.client,
        )
        return np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[:, :, :3])

    def render_sequence(self, sequence: RenderedSequence) -> RenderedSequence:
        fingers = sequence.finger_poses
        sequence.images = [
            self.render(pose, None if fingers is None else fingers[k]) for k, pose in enumerate(sequence.object_poses)
        ]
        return sequence


# Scripted ground-truth motions.


def resting_pose(shape: ObjectShape, x: float, y: float, yaw: float, index: int | None = None) -> Array:
    """World pose of the object resting on the table on stable pose `index` (default: the one
    with the body z axis up, i.e. a polyflap on its bottom flange), at (x, y) with yaw."""
    poses = shape.stable_resting_poses()
    if index is None:
        index = int(np.argmax([p[2, 2] for p in poses]))
    yaw_rot = make_transform(euler_to_matrix([0.0, 0.0, yaw]), [x, y, 0.0])
    return yaw_rot @ poses[index]


def _finger_behind(object_pose: Array, contact_body: Array, push_dir_world: Array) -> Array:
    """Finger frame A with its sphere touching contact_body (body frame) from behind push_dir,
    rod tilted up and backwards."""
    contact = transform_points(object_pose, contact_body[None])[0]
    d = np.asarray(push_dir_world, float)
    d = d / np.linalg.norm(d)
    centre = contact - d * FINGER_SPHERE_RADIUS
    z = -d * 0.5 + np.array([0.0, 0.0, 1.0])
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 0.0, 1.0]), d)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x = x - z * np.dot(x, z)
    x /= np.linalg.norm(x)
    return make_transform(np.column_stack([x, np.cross(z, x), z]), centre)


def _smooth(s: Array) -> Array:
    """Smooth 0->1 ramp (zero velocity at both ends)."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _rotation_about_line(point: Array, axis: Array, angle: float) -> Array:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    from pushcell_common.rigid_body import so3_exp

    r = so3_exp(axis * angle)
    return make_transform(r, point - r @ point)


def slide_sequence(
    shape: ObjectShape, start: Array, duration: float = 4.0, distance: float = 0.10, rate_hz: float = 15.0
) -> RenderedSequence:
    """Straight push along the body +y axis (the polyflap's bottom flange direction) with a small yaw drift."""
    n = round(duration * rate_hz) + 1
    s = _smooth(np.linspace(-0.1, 1.1, n))
    direction = start[:3, 1].copy()
    direction[2] = 0.0
    direction /= np.linalg.norm(direction)
    poses, fingers = [], []
    contact = _push_contact(shape)
    for k in range(n):
        yaw = 0.08 * s[k]
        pose = make_transform(euler_to_matrix([0, 0, yaw]) @ start[:3, :3], start[:3, 3] + direction * distance * s[k])
        poses.append(pose)
        fingers.append(_finger_behind(pose, contact, pose[:3, 1] * np.array([1, 1, 0])))
    return RenderedSequence("slide", shape, np.array(poses), np.array(fingers), rate_hz)


def _push_contact(shape: ObjectShape) -> Array:
    """Body-frame contact point of the finger: the upright flange's back face of a polyflap,
    or the -y face of a box, at two thirds of its height."""
    if shape.kind == "polyflap":
        up = shape.plates[1]
        back = up.center - up.rotation[:, 1] * up.half_extents[1]
        return back + up.rotation[:, 2] * up.half_extents[2] * 0.2
    h = shape.plates[0].half_extents
    return np.array([0.0, -h[1], h[2] * 0.3])


def rotate_sequence(
    shape: ObjectShape, start: Array, duration: float = 4.0, angle: float = 0.8, rate_hz: float = 15.0
) -> RenderedSequence:
    """Off-centre push: rotation about a vertical axis through a corner region plus a small translation."""
    n = round(duration * rate_hz) + 1
    s = _smooth(np.linspace(-0.1, 1.1, n))
    pivot = transform_points(start, np.array([[0.06, 0.08, 0.0]]))[0]
    pivot[2] = 0.0
    contact = _push_contact(shape) + np.array([-0.035, 0.0, 0.0])
    poses, fingers = [], []
    for k in range(n):
        pose = _rotation_about_line(pivot, [0, 0, 1], angle * s[k]) @ start
        pose[:3, 3] += np.array([0.01, 0.015, 0.0]) * s[k]
        poses.append(pose)
        fingers.append(_finger_behind(pose, contact, pose[:3, 1] * np.array([1, 1, 0])))
    return RenderedSequence("rotate", shape, np.array(poses), np.array(fingers), rate_hz)


def tip_back_sequence(
    shape: ObjectShape, start: Array, duration: float = 3.0, max_angle: float = 0.45, rate_hz: float = 15.0
) -> RenderedSequence:
    """The object tips forward about its front bottom edge (push high on the upright) and falls back."""
    n = round(duration * rate_hz) + 1
    t = np.linspace(0.0, 1.0, n)
    profile = np.where(t < 0.6, _smooth(t / 0.6), 1.0 - ((t - 0.6) / 0.15).clip(0, 1) ** 2)
    edge_point, axis = _bottom_edge(shape, start, front=True)
    contact = _push_contact(shape) + np.array([0.0, 0.0, 0.02])
    poses, fingers = [], []
    for k in range(n):
        pose = _rotation_about_line(edge_point, axis, -max_angle * profile[k]) @ start
        poses.append(pose)
        push = start[:3, 1] * np.array([1, 1, 0])
        if t[k] <= 0.6:
            fingers.append(_finger_behind(pose, contact, push))
        else:
            fingers.append(fingers[-1].copy())
    return RenderedSequence("tip_back", shape, np.array(poses), np.array(fingers), rate_hz)


def _bottom_edge(shape: ObjectShape, pose: Array, front: bool) -> tuple[Array, Array]:
    """A world point and the x-axis direction of the bottom face's front (+y) or back (-y) edge."""
    verts = transform_points(pose, shape.vertices())
    low = verts[verts[:, 2] < verts[:, 2].min() + 1e-4]
    along = low @ pose[:3, 1]
    pts = low[along >= along.max() - 1e-6] if front else low[along <= along.min() + 1e-6]
    return pts.mean(axis=0), pose[:3, 0].copy()


def topple_sequence(
    shape: ObjectShape, start: Array, rate_hz: float = 15.0, tip_time: float = 1.2, fall_time: float = 0.27
) -> RenderedSequence:
    """A push low on the bottom flange's front edge tips the object backwards about its back
    bottom edge, slowly up to 45 degrees, then it falls freely onto the next hull face (for the
    polyflap: onto the upright flange, 90 degrees), then lies still for 1.5 s."""
    edge_point, axis = _bottom_edge(shape, start, front=False)
    target = _topple_angle(shape, start, edge_point, axis)
    dt = 1.0 / rate_hz
    times = np.arange(0.0, 0.4 + tip_time + fall_time + 1.5 + 1e-9, dt)
    angles = []
    for t in times:
        u = t - 0.4
        if u <= 0:
            a = 0.0
        elif u <= tip_time:
            a = (math.pi / 4) * _smooth(np.array(u / tip_time))
        elif u <= tip_time + fall_time:
            a = math.pi / 4 + (target - math.pi / 4) * ((u - tip_time) / fall_time) ** 2
        else:
            a = target
        angles.append(float(a))
    contact_body = _front_low_contact(shape)
    push = -start[:3, 1] * np.array([1, 1, 0])
    poses, fingers = [], []
    end_index = None
    for k, a in enumerate(angles):
        pose = _rotation_about_line(edge_point, axis, a) @ start
        poses.append(pose)
        if times[k] <= 0.4 + tip_time:
            fingers.append(_finger_behind(pose, contact_body, push))
        else:
            fingers.append(fingers[-1].copy())
        if end_index is None and abs(a - target) < 1e-12:
            end_index = k
    return RenderedSequence("topple", shape, np.array(poses), np.array(fingers), rate_hz, topple_end_index=end_index)


def _front_low_contact(shape: ObjectShape) -> Array:
    """Body-frame contact point on the front (+y) face near the bottom."""
    verts = shape.vertices()
    y = verts[:, 1].max()
    zmin = verts[:, 2].min()
    return np.array([0.0, y, zmin + 0.6 * min(0.02, verts[:, 2].max() - zmin)])


def _topple_angle(shape: ObjectShape, start: Array, point: Array, axis: Array) -> float:
    """Rotation about the edge line until another vertex reaches the table (search 0..pi)."""
    verts = shape.vertices()
    angles = np.linspace(0.0, math.pi, 3601)
    for a in angles[50:]:
        pose = _rotation_about_line(point, axis, a) @ start
        z = transform_points(pose, verts)[:, 2]
        if np.sum(z < 1e-5) > 4 or z.min() < -1e-5:
            return float(a)
    return math.pi / 2


def standard_sequences(quick: bool = False, rate_hz: float = 15.0) -> list[RenderedSequence]:
    """The benchmark's sequences: standard polyflap slide, rotate, tip back, topple; box slide and rotate."""
    flap = ObjectShape.standard_polyflap()
    box = ObjectShape("box", (0.06, 0.08, 0.05), 0.15)
    dur = 2.0 if quick else 4.0
    start = resting_pose(flap, -0.02, 0.33, 0.15)
    seqs = [
        slide_sequence(flap, start, duration=dur, rate_hz=rate_hz),
        rotate_sequence(flap, start, duration=dur, rate_hz=rate_hz),
        tip_back_sequence(flap, start, duration=dur * 0.75, rate_hz=rate_hz),
        topple_sequence(flap, start, rate_hz=rate_hz),
    ]
    box_start = resting_pose(box, -0.01, 0.34, -0.2)
    seqs.append(slide_sequence(box, box_start, duration=dur, rate_hz=rate_hz))
    seqs.append(rotate_sequence(box, box_start, duration=dur, rate_hz=rate_hz))
    for s in seqs[4:]:
        s.name = "box_" + s.name
    for s in seqs[:4]:
        s.name = "polyflap_" + s.name
    return seqs


class SimBridgeSceneRenderer:
    """The same interface as TableSceneRenderer, rendered by the cell's simulator
    (sim_bridge.camera.TableCamera over a sim_bridge.world.CellWorld), with the object and the
    finger placed kinematically at the ground-truth poses. Imported lazily: the tracker library
    and node never import sim_bridge; only this benchmark/test scene code does."""

    def __init__(self, shape: ObjectShape, width: int = 640, height: int = 480, **camera_options) -> None:
        from sim_bridge.camera import TableCamera
        from sim_bridge.world import CellWorld

        self.shape = shape
        self.camera = TableCamera(width, height, **camera_options)
        self.width, self.height = self.camera.width, self.camera.height
        self.world_from_camera = np.asarray(self.camera.world_from_camera, float)
        self.world = CellWorld()
        self.world.spawn_object(shape, resting_pose(shape, 0.0, 0.35, 0.0))
        self._park = self.world.finger_pose()

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None

    def intrinsics(self) -> Array:
        return np.asarray(self.camera.intrinsics(), float)

    def camera_info(self) -> dict:
        info = self.camera.camera_info()
        return {k: info[k] for k in ("width", "height", "k", "d", "distortion_model")}

    def render(self, object_pose: Array, finger_pose: Array | None = None) -> np.ndarray:
        obj = self.world.object
        base = np.asarray(object_pose, float) @ transform_inverse(obj.inertial_from_body)
        c = self.world.client
        c.resetBasePositionAndOrientation(obj.body_id, base[:3, 3].tolist(), matrix_to_quat(base[:3, :3]).tolist())
        self.world.set_finger_pose(self._park if finger_pose is None else finger_pose, teleport=True)
        return self.camera.render(self.world)

    def render_sequence(self, sequence: RenderedSequence) -> RenderedSequence:
        fingers = sequence.finger_poses
        sequence.images = [
            self.render(pose, None if fingers is None else fingers[k]) for k, pose in enumerate(sequence.object_poses)
        ]
        return sequence


def sim_bridge_available() -> bool:
    try:
        import sim_bridge.camera  # noqa: F401
        import sim_bridge.world  # noqa: F401
    except Exception:
        return False
    return True


def make_renderer(
    shape: ObjectShape, width: int = 640, height: int = 480, source: str = "auto", noise_std: float = 0.0
):
    """A scene renderer: source "sim" (sim_bridge's camera and world), "pybullet" (this module's
    own scene) or "auto" (the sim when it is installed). noise_std: Gaussian pixel noise of the
    sim camera (intensity units; sim only)."""
    if source == "sim" or (source == "auto" and sim_bridge_available()):
        return SimBridgeSceneRenderer(shape, width, height, noise_std=noise_std, seed=0)
    if noise_std > 0:
        raise ValueError("noise_std: only the sim_bridge camera adds noise")
    return TableSceneRenderer(shape, width, height)


def sim_push_sequences(
    count: int, seed: int = 0, scenario: str = "mixed", shape: ObjectShape | None = None
) -> list[RenderedSequence]:
    """Real pushes of the cell's simulator (sim_bridge.pushes: sampled like `pushcell sim pushes`,
    simulated with pybullet physics at 15 Hz), as ground-truth sequences for rendering. The
    still seconds before and after the finger moves are trimmed to half a second each."""
    from pushcell_common.rigid_body import pose_vector_to_matrix
    from sim_bridge.pushes import sample_trial, simulate_push
    from sim_bridge.scenarios import get_scenario
    from sim_bridge.world import CellWorld

    base = shape or ObjectShape.standard_polyflap()
    out = []
    with CellWorld() as world:
        for index in range(count):
            spec = sample_trial(get_scenario(scenario), base, seed, index)
            result = simulate_push(world, spec.shape, spec.object_pose, spec.plan)
            rate = spec.plan.rate_hz
            first = max(0, int((spec.plan.move_start - 0.5) * rate))
            last = min(len(result.object_poses), int((spec.plan.move_end + 0.5) * rate) + 1)
            out.append(
                RenderedSequence(
                    f"sim_push_{scenario}_{index}",
                    spec.shape,
                    pose_vector_to_matrix(result.object_poses[first:last]),
                    pose_vector_to_matrix(result.finger_poses[first:last]),
                    rate,
                )
            )
    return out
