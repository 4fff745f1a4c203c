"""Finding the object without a pose: search its stable resting poses on the table.

1. Segment what is not table: the table's colour is the median colour of the pixels whose
   rays meet the table plane (z = 0); foreground is far from it (at about 160 px width).
2. For every foreground blob, every stable resting pose of the shape
   (ObjectShape.stable_resting_poses) and a yaw grid, place the object on the table under the
   blob (its centre of mass on the blob's viewing ray), align the rendered silhouette's centroid
   with the blob's, and score the silhouette overlap (intersection over union).
3. Refine the best candidates (those one yaw step or 3 mm apart kept apart: they refine to
   different fits) with the edge tracker's coarse-to-fine moving edges and keep the one ranked
   highest by edge confidence, less the mean edge distance, plus the refined silhouette's overlap
   with the foreground (edges alone preferred a wrong pose in 3 of 1000 reality trials' first
   frames, 69-71 mm off, where a flange is seen nearly edge-on).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from object_tracker.edges import EdgeImage
from object_tracker.model import Camera
from pushcell_common.rigid_body import Array, euler_to_matrix, make_transform, transform_points
from pushcell_common.shapes import ObjectShape


class RestingPoseSearch:
    """Resting-pose x (x, y, yaw) search for the object on the table, refined by the tracker."""

    def __init__(
        self,
        shape: ObjectShape,
        camera: Camera,
        world_from_camera: Array,
        tracker=None,
        yaw_step_deg: float = 15.0,
        work_width: int = 160,
        colour_threshold: float = 35.0,
        candidates: int = 16,
        near_radius: float = 0.2,
        residual_weight: float = 0.2,
        silhouette_weight: float = 0.2,
    ) -> None:
        self.shape = shape
        self.camera = camera
        self.world_from_camera = np.asarray(world_from_camera, float)
        self.tracker = tracker
        self.factor = min(1.0, work_width / camera.width)
        self.small = camera.scaled(self.factor)
        self.yaws = np.radians(np.arange(0.0, 360.0, yaw_step_deg))
        # Candidates one yaw step apart are kept apart: they can refine to different fits.
        self.distinct_angle = math.radians(0.5 * yaw_step_deg)
        self.colour_threshold = colour_threshold
        self.candidates = candidates
        self.residual_weight = residual_weight
        self.silhouette_weight = silhouette_weight
        self.near_radius = near_radius
        self.rest_poses = shape.stable_resting_poses()
        com = shape.center_of_mass()
        self.rest_com = [transform_points(p, com[None])[0] for p in self.rest_poses]
        self.plate_corners = [p.corners() for p in shape.plates]
        # Table pixels: rays of the work image that meet z = 0 in front of the camera.
        h, w = self.small.height, self.small.width
        grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), axis=-1).reshape(-1, 2).astype(float)
        rays = self.small.ray(grid) @ self.world_from_camera[:3, :3].T
        origin = self.world_from_camera[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -origin[2] / rays[:, 2]
        self.table_pixels = ((t > 0) & np.isfinite(t)).reshape(h, w)

    def _ground_point(self, pixel: Array, height: float) -> Array | None:
        """Where the viewing ray of a work-image pixel meets the plane z = height."""
        ray = self.world_from_camera[:3, :3] @ self.small.ray(np.asarray(pixel, float)[None])[0]
        origin = self.world_from_camera[:3, 3]
        if abs(ray[2]) < 1e-9:
            return None
        t = (height - origin[2]) / ray[2]
        return origin + t * ray if t > 0 else None

    def foreground(self, rgb: np.ndarray) -> np.ndarray:
        """Boolean mask (work resolution) of pixels unlike the table."""
        small = cv2.resize(rgb, (self.small.width, self.small.height), interpolation=cv2.INTER_AREA).astype(np.float32)
        table = np.median(small[self.table_pixels], axis=0) if self.table_pixels.any() else np.median(small, (0, 1))
        dist = np.linalg.norm(small - table, axis=2)
        mask = ((dist > self.colour_threshold) & self.table_pixels).astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
        return mask.astype(bool)

    def blobs(self, rgb: np.ndarray, min_area: int = 12) -> list[np.ndarray]:
        """Candidate object regions (work resolution): the connected foreground regions, and
        the regions of each dominant foreground hue, which separate the object from a finger
        or arm of another colour overlapping it."""
        small = cv2.resize(rgb, (self.small.width, self.small.height), interpolation=cv2.INTER_AREA)
        fg = self.foreground(rgb)
        masks = [fg]
        hsv = cv2.cvtColor(np.ascontiguousarray(small), cv2.COLOR_RGB2HSV)
        coloured = fg & (hsv[:, :, 1] > 60)
        if coloured.sum() >= min_area:
            hue = hsv[:, :, 0][coloured].astype(int)
            hist = np.bincount(hue, minlength=180).astype(float)
            smooth = sum(np.roll(hist, k) for k in range(-3, 4))
            taken = np.zeros(180, bool)
            for _ in range(3):
                peak = int(np.argmax(np.where(taken, -1.0, smooth)))
                if taken[peak] or smooth[peak] < 0.15 * coloured.sum():
                    break
                near = np.abs((np.arange(180) - peak + 90) % 180 - 90) <= 8
                taken |= np.abs((np.arange(180) - peak + 90) % 180 - 90) <= 16
                lut = near[hsv[:, :, 0].astype(int)]
                masks.append(coloured & lut)
        out = []
        for mask in masks:
            count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
            for i in range(1, count):
                if stats[i, cv2.CC_STAT_AREA] >= min_area:
                    blob = labels == i
                    if not any(np.array_equal(blob, o) for o in out):
                        out.append(blob)
        return out

    def _silhouettes(self, poses: Array, shape_hw: tuple[int, int]) -> list[np.ndarray]:
        camera_from_world = np.linalg.inv(self.world_from_camera)
        out = []
        corners = [
            transform_points(camera_from_world @ poses, c[None].repeat(len(poses), 0)) for c in self.plate_corners
        ]
        for k in range(len(poses)):
            mask = np.zeros(shape_hw, np.uint8)
            for pc in corners:
                pts = pc[k]
                if np.any(pts[:, 2] < 1e-3):
                    continue
                px = self.small.project(pts)
                hull = cv2.convexHull(np.round(px * 8).astype(np.int32))
                cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=3)
            out.append(mask.astype(bool))
        return out

    def candidate_poses(
        self, rgb: np.ndarray, near: Array | None = None, upright_only: bool = False
    ) -> list[tuple[float, Array]]:
        """(IoU, world pose) candidates, best first; upright_only: of the resting poses with the
        body z axis up only."""
        scored: list[tuple[float, Array]] = []
        rests = [(r, c) for r, c in zip(self.rest_poses, self.rest_com) if not upright_only or is_upright(r)]
        for blob_mask in self.blobs(rgb):
            ys, xs = np.nonzero(blob_mask)
            centroid = np.array([xs.mean(), ys.mean()])
            if near is not None:
                g = self._ground_point(centroid, 0.02)
                if g is None or np.linalg.norm(g[:2] - near[:2]) > self.near_radius:
                    continue
            for rest, com in rests:
                g = self._ground_point(centroid, float(com[2]))
                if g is None:
                    continue
                poses = []
                for yaw in self.yaws:
                    rz = make_transform(euler_to_matrix([0.0, 0.0, yaw]), np.zeros(3))
                    pose = rz @ rest
                    c = transform_points(pose, self.shape.center_of_mass()[None])[0]
                    pose[:2, 3] += g[:2] - c[:2]
                    poses.append(pose)
                poses = np.array(poses)
                # Align silhouette centroids with the blob's (one step along the table plane).
                sils = self._silhouettes(poses, blob_mask.shape)
                for k, sil in enumerate(sils):
                    ys, xs = np.nonzero(sil)
                    if len(xs) == 0:
                        continue
                    a = self._ground_point(np.array([xs.mean(), ys.mean()]), float(com[2]))
                    if a is not None:
                        poses[k, :2, 3] += g[:2] - a[:2]
                sils = self._silhouettes(poses, blob_mask.shape)
                for pose, sil in zip(poses, sils):
                    inter = np.count_nonzero(sil & blob_mask)
                    union = np.count_nonzero(sil | blob_mask)
                    if union:
                        scored.append((inter / union, pose))
        scored.sort(key=lambda item: -item[0])
        return scored

    def search(
        self, image: EdgeImage, rgb: np.ndarray, near: Array | None = None, upright_only: bool = False
    ) -> tuple[Array, float] | None:
        """Best (world pose, confidence) or None when nothing like the object is in view.

        image: the tracker's prepared image of rgb; near: look first around this world point;
        upright_only: only in the resting poses with the body z axis up (the pose every push
        starts from), for a caller that knows the object was placed so.
        """
        cands = self.candidate_poses(rgb, near, upright_only)
        if not cands and near is not None:
            cands = self.candidate_poses(rgb, None, upright_only)
        if not cands:
            return None
        chosen: list[Array] = []
        for _iou, pose in cands:
            if any(_close(pose, c, distance=0.003, angle=self.distinct_angle) for c in chosen):
                continue
            chosen.append(pose)
            if len(chosen) >= self.candidates:
                break
        if self.tracker is None:
            return chosen[0], cands[0][0]
        radii = (0.05, 0.035, *self.tracker.settings.radii)
        refined = [self.tracker.refine(image, pose, radii=radii, planar_rounds=len(radii)) for pose in chosen]
        ranks = self.ranks(image, rgb, [p for p, _ in refined], [c for _, c in refined])
        k = int(np.argmax(ranks))
        best = (refined[k][0], refined[k][1], ranks[k])
        return self._disambiguate(image, best[0], best[1], radii)

    def ranks(
        self, image: EdgeImage, rgb: np.ndarray, poses: list[Array], confidences: list[float] | None = None
    ) -> Array:
        """How well each world pose explains the image (higher is better): the tracker's edge
        confidence, less residual_weight x the mean edge distance in px (look-alike views, a V
        seen from its convex or concave side, reach similar confidences), plus silhouette_weight x
        the overlap (intersection over union) of the pose's filled silhouette with everything
        that is not table (edges alone can fit a flange seen edge-on to the wrong side)."""
        ranks = []
        for k, pose in enumerate(poses):
            conf, mean = self.tracker.score(image, self.tracker.camera_from_world @ pose, with_residual=True)
            if confidences is not None:
                conf = confidences[k]  # the refinement's own, as the search always ranked them
            ranks.append(conf - self.residual_weight * min(mean, 1.5))
        ranks = np.array(ranks)
        if self.silhouette_weight > 0 and len(poses):
            fg = self.foreground(rgb)
            for k, sil in enumerate(self._silhouettes(np.array(poses), fg.shape)):
                union = np.count_nonzero(sil | fg)
                ranks[k] += self.silhouette_weight * (np.count_nonzero(sil & fg) / union if union else 0.0)
        return ranks

    def _disambiguate(self, image: EdgeImage, pose: Array, conf: float, radii) -> tuple[Array, float]:
        """Among the object's look-alike poses (body symmetries up to the plate thickness), keep
        the one whose edges fit best: the best confidence, then the smallest mean edge distance."""
        symmetries = getattr(self.tracker, "symmetries", [])
        if len(symmetries) < 2:
            return pose, conf
        options = []
        for s in symmetries:
            p, c = (
                (pose, conf)
                if s is symmetries[0]
                else self.tracker.refine(image, pose @ s, radii=radii[-3:], planar_rounds=3)
            )
            c2, mean = self.tracker.score(image, self.tracker.camera_from_world @ p, with_residual=True)
            options.append((round(c2, 2), -mean, p, c))
        options.sort(key=lambda o: (o[0], o[1]), reverse=True)
        return options[0][2], options[0][3]


def is_upright(world_from_body: Array, tolerance: float = math.radians(10)) -> bool:
    """Whether the body z axis points up, within tolerance."""
    return bool(world_from_body[2, 2] >= math.cos(tolerance))


def _close(a: Array, b: Array, distance: float = 0.01, angle: float = math.radians(20)) -> bool:
    if np.linalg.norm(a[:3, 3] - b[:3, 3]) > distance:
        return False
    c = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c))) < angle
