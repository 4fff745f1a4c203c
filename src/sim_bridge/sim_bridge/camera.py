"""The fixed table camera: rgb8 images from pybullet and intrinsics that match them exactly.

Camera frame in the OpenCV convention (x right, y down, z forward, pixel (u, v) = K (x/z, y/z),
pixel centres at integer coordinates). pybullet's view matrix is OpenGL (camera looking along
-z, y up): camera_cv = diag(1, -1, -1) camera_gl.

Intrinsics of ER_TINY_RENDERER (toolchain.md, verified in test_camera.py by projecting known 3-D
points and unprojecting the depth buffer): fx = fy = P[0,0] W / 2 (= P[1,1] H / 2), cx = W / 2,
cy = H / 2 - 1, no distortion.

The static table is drawn once: a frame of a CellWorld is its moving bodies drawn with the table
hidden (alpha 0, which the tiny renderer skips), laid over the cached image of the table alone
wherever their depth is nearer. That is the z-buffer test the full scene would make, so the frame
is the same image but where depths tie or a shade rounds otherwise (about one pixel in 180
frames; test_camera.py compares them pixel by pixel). The table, most of the pixels, then costs
nothing per frame: 4.4 ms instead of 14.9 ms at 320x240 here (`pushcell bench sim`). Not with
shadows (the table would have to show the moving bodies' shadows).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pybullet

from pushcell_common.rigid_body import Array, make_transform, transform_inverse

# Default placement: above and to the side of the push area around (0, 0.35) m, looking at it
# obliquely (so the upright flange and its crease are visible), clear of the arm's workspace.
DEFAULT_EYE = (0.35, 0.70, 0.55)
DEFAULT_TARGET = (0.0, 0.33, 0.02)
DEFAULT_VERTICAL_FOV_DEG = 45.0
GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def look_at(eye: Array, target: Array, up: Array = (0.0, 0.0, 1.0)) -> Array:
    """world_from_camera (4x4, OpenCV axes) of a camera at eye looking at target."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.column_stack([x, y, z]), eye)


class TableCamera:
    """Fixed pinhole camera over the table.

    width, height: image size (px); rate_hz: publishing rate (used by sim_node);
    vertical_fov_deg: vertical field of view; world_from_camera: 4x4 pose (OpenCV axes), default
    look_at(DEFAULT_EYE, DEFAULT_TARGET); near, far: clipping planes (m);
    noise_std: std of additive Gaussian pixel noise (intensity units, 0 = off);
    blur_sigma: Gaussian blur sigma in pixels (0 = off); seed: of the noise generator.
    """

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        *,
        rate_hz: float = 15.0,
        vertical_fov_deg: float = DEFAULT_VERTICAL_FOV_DEG,
        world_from_camera: Array | None = None,
        near: float = 0.05,
        far: float = 5.0,
        noise_std: float = 0.0,
        blur_sigma: float = 0.0,
        seed: int = 0,
        shadows: bool = False,
    ) -> None:
        if int(width) <= 0 or int(height) <= 0:
            raise ValueError(f"width/height: must be positive, got {width}x{height}")
        if not 1.0 <= vertical_fov_deg <= 170.0:
            raise ValueError(f"vertical_fov_deg: must be in [1, 170], got {vertical_fov_deg}")
        if noise_std < 0 or blur_sigma < 0:
            raise ValueError("noise_std/blur_sigma: must be >= 0")
        self.width = int(width)
        self.height = int(height)
        self.rate_hz = float(rate_hz)
        self.vertical_fov_deg = float(vertical_fov_deg)
        self.near = float(near)
        self.far = float(far)
        self.noise_std = float(noise_std)
        self.blur_sigma = float(blur_sigma)
        self.shadows = bool(shadows)
        self._table_image: tuple | None = None  # (table pose, rgba, depth, colour) of the table alone
        self.rng = np.random.default_rng(seed)
        self.world_from_camera = (
            look_at(DEFAULT_EYE, DEFAULT_TARGET) if world_from_camera is None else np.asarray(world_from_camera, float)
        )
        aspect = self.width / self.height
        self._projection = pybullet.computeProjectionMatrixFOV(self.vertical_fov_deg, aspect, self.near, self.far)

    # --------------------------------------------------------------- geometry

    @property
    def camera_from_world(self) -> Array:
        return transform_inverse(self.world_from_camera)

    def view_matrix(self) -> list[float]:
        """pybullet view matrix (column-major OpenGL) of world_from_camera."""
        gl_from_world = GL_FROM_CV @ self.camera_from_world
        return [float(v) for v in gl_from_world.T.reshape(-1)]

    def projection_matrix(self) -> list[float]:
        return list(self._projection)

    def intrinsics(self) -> Array:
        """3x3 K of the rendered images (tiny renderer): fx = fy = P[0,0] W/2, cx = W/2, cy = H/2 - 1."""
        p00 = self._projection[0]
        f = p00 * self.width / 2.0
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0 - 1.0], [0.0, 0.0, 1.0]])

    def camera_info(self) -> dict[str, Any]:
        """sensor_msgs/CameraInfo fields: width, height, distortion_model, d, k, r, p (row-major)."""
        k = self.intrinsics()
        p = np.zeros((3, 4))
        p[:, :3] = k
        return {
            "width": self.width,
            "height": self.height,
            "distortion_model": "plumb_bob",
            "d": [0.0] * 5,
            "k": [float(v) for v in k.reshape(-1)],
            "r": [float(v) for v in np.eye(3).reshape(-1)],
            "p": [float(v) for v in p.reshape(-1)],
            "K": k,
            "P": p,
        }

    def project(self, points_world: Array) -> Array:
        """Pixel coordinates (..., 2) of world points (..., 3)."""
        pts = np.asarray(points_world, float)
        cam = pts @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3]
        uvw = cam @ self.intrinsics().T
        return uvw[..., :2] / uvw[..., 2:3]

    @property
    def fov_horizontal_deg(self) -> float:
        k = self.intrinsics()
        return math.degrees(2.0 * math.atan(self.width / 2.0 / k[0, 0]))

    # --------------------------------------------------------------- rendering

    def draw(self, world: Any) -> tuple[Array, Array]:
        """(rgba (H,W,4) uint8, depth buffer (H,W)) of a CellWorld, or of a bullet client's whole scene."""
        client = world.client if hasattr(world, "client") else world
        table = getattr(world, "table_id", None)
        if table is None or self.shadows:
            return self.draw_scene(client)
        pose = client.getBasePositionAndOrientation(table)
        if self._table_image is None or self._table_image[0] != pose:
            self._table_image = (pose, *self._draw_table(pose), client.getVisualShapeData(table)[0][7])
        _, table_rgba, table_depth, colour = self._table_image
        client.changeVisualShape(table, -1, rgbaColor=(0.0, 0.0, 0.0, 0.0))
        try:
            rgba, depth = self.draw_scene(client)
        finally:
            client.changeVisualShape(table, -1, rgbaColor=colour)
        nearer = depth < table_depth
        return np.where(nearer[..., None], rgba, table_rgba), np.where(nearer, depth, table_depth)

    def _draw_table(self, pose: tuple) -> tuple[Array, Array]:
        """The image of the table alone at pose (position, quaternion), in a scene of its own."""
        from pybullet_utils.bullet_client import BulletClient

        from sim_bridge.world import add_table

        scene = BulletClient(connection_mode=pybullet.DIRECT)
        try:
            scene.resetBasePositionAndOrientation(add_table(scene), *pose)
            return self.draw_scene(scene)
        finally:
            scene.disconnect()

    def draw_scene(self, client: Any) -> tuple[Array, Array]:
        """(rgba (H,W,4) uint8, depth buffer (H,W)) of everything in a bullet client, the table
        included (the baseline the cached table image is measured against)."""
        _w, _h, rgba, depth, _seg = client.getCameraImage(
            self.width,
            self.height,
            viewMatrix=self.view_matrix(),
            projectionMatrix=self._projection,
            renderer=pybullet.ER_TINY_RENDERER,
            shadow=1 if self.shadows else 0,
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)
        return rgba, np.asarray(depth).reshape(self.height, self.width)

    def render(self, world: Any) -> np.ndarray:
        """rgb8 image (H, W, 3) uint8 of a CellWorld (or a bullet client), noise/blur applied."""
        rgba, _ = self.draw(world)
        rgb = np.ascontiguousarray(rgba[:, :, :3])
        if self.blur_sigma > 0:
            rgb = cv2.GaussianBlur(rgb, (0, 0), self.blur_sigma)
        if self.noise_std > 0:
            noisy = rgb.astype(np.float32) + self.rng.normal(0.0, self.noise_std, rgb.shape).astype(np.float32)
            rgb = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return rgb

    def render_depth(self, world: Any) -> np.ndarray:
        """Metric depth along the optical axis (H, W) float64 (m)."""
        _, depth = self.draw(world)
        d = depth.astype(float)
        n, f = self.near, self.far
        return f * n / (f - (f - n) * d)


CAMERA_FRAME = "camera_optical"
IMAGE_TOPIC = "/camera/image_raw"
CAMERA_INFO_TOPIC = "/camera/camera_info"
CAMERA_POSE_TOPIC = "/camera/pose"


def camera_topics(camera: TableCamera, stamps_ns: Any, images: list[np.ndarray]) -> list[Any]:
    """The camera's messages for a trial bag, as sim_node publishes them: per frame a
    sensor_msgs/Image (rgb8, frame camera_optical) and its CameraInfo on /camera/image_raw and
    /camera/camera_info, and once the camera's pose in the world (OpenCV axes) on /camera/pose."""
    from pushcell_common.rigid_body import matrix_to_pose_vector
    from pushcell_common.trial_bag import ExtraTopic, pose_stamped, typestore

    if len(stamps_ns) != len(images):
        raise ValueError(f"images: {len(images)} images for {len(stamps_ns)} stamps")
    store = typestore()
    t = store.types
    info = camera.camera_info()
    image_msgs, info_msgs = [], []
    for stamp, rgb in zip(stamps_ns, images):
        sec, nanosec = divmod(int(stamp), 1_000_000_000)
        header = t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=CAMERA_FRAME
        )
        height, width = rgb.shape[:2]
        image_msgs.append(
            (
                int(stamp),
                t["sensor_msgs/msg/Image"](
                    header=header,
                    height=height,
                    width=width,
                    encoding="rgb8",
                    is_bigendian=0,
                    step=width * 3,
                    data=np.ascontiguousarray(rgb, dtype=np.uint8).reshape(-1),
                ),
            )
        )
        info_msgs.append(
            (
                int(stamp),
                t["sensor_msgs/msg/CameraInfo"](
                    header=header,
                    height=info["height"],
                    width=info["width"],
                    distortion_model=info["distortion_model"],
                    d=np.asarray(info["d"], float),
                    k=np.asarray(info["k"], float),
                    r=np.asarray(info["r"], float),
                    p=np.asarray(info["p"], float),
                    binning_x=0,
                    binning_y=0,
                    roi=t["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    ),
                ),
            )
        )
    first = int(stamps_ns[0]) if len(stamps_ns) else 0
    pose = matrix_to_pose_vector(camera.world_from_camera)
    return [
        ExtraTopic(CAMERA_POSE_TOPIC, "geometry_msgs/msg/PoseStamped", [(first, pose_stamped(store, first, pose))]),
        ExtraTopic(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", info_msgs),
        ExtraTopic(IMAGE_TOPIC, "sensor_msgs/msg/Image", image_msgs),
    ]
