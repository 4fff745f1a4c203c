"""Model-based 6-DoF tracker of the pushed object (ROS-free).

`EdgeTracker` keeps the object's pose (body in world) from frame to frame:
- prediction: a constant-velocity motion prior (the twist between the last two poses,
  applied again), or a pose supplied by a predictor through `update(..., prior_pose=...)` or a
  `prior` callable;
- correction: moving edges (object_tracker.edges) in coarse-to-fine rounds of shrinking search
  radius from the predicted pose, with a soft table-contact prior (edges.TablePrior: the
  lowest vertex on z = 0), which removes the single view's depth ambiguity;
- hypotheses: when the prediction's confidence is not good, the previous pose, the supplied
  prior and faster extrapolations (an accelerating topple) are tried too and the best
  confidence wins (a small deterministic particle set in place of BLORT's 150 random
  particles, for speed); below `resting_check_confidence` the pose snapped onto the nearest
  stable resting pose is tried as well (undoes slow drift into a spurious tilt);
- confidence: the fraction of visible model edge samples with an image edge within 1.5 px of
  the fitted projection. It is not BLORT's likelihood, so the thresholds differ: 0.75 good,
  0.5 lost (BLORT: 0.5 good, 0.3 fair, 0.12 lost);
- loss: below `lost_confidence` for `lost_frames` frames the track is lost; every lost frame
  tries a re-detection with the resting-pose search (object_tracker.initialization) around the
  last known position, then anywhere on the table;
- re-check (`recheck_frames` > 0, off by default): after that many frames in a row below
  `good_confidence` (a track that slid onto a wrong pose after a topple keeps a fair confidence
  and is never "lost"), a re-detection is tried as well and taken when its confidence is higher
  by `recheck_margin`;
- re-check at rest (`settle_recheck_deg`, off by default): after a turn faster than that (deg
  per frame: a topple, or a jump of the track), once the object is at rest for `settle_frames`
  frames, a re-detection is tried and taken when the resting-pose search ranks it higher
  (initialization.RestingPoseSearch.ranks: edges and silhouette) than the tracked pose; after a
  topple the track can settle on a look-alike pose with full edge confidence that neither
  `lost_confidence` nor `recheck_frames` catches;
- below the table (`max_below_table` m, off by default): a fitted pose whose lowest vertex is
  further below z = 0 scores confidence 0 (the soft table prior lets go beyond 1.5 cm, and a
  single view can fit a toppled polyflap's edges with a pose sunk 15 cm into the table).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from object_tracker.edges import EdgeImage, TablePrior, fit_pose, prepare_image, project_samples, search_edges
from object_tracker.model import Camera, EdgeModel, body_symmetries
from pushcell_common.rigid_body import (
    Array,
    adjoint,
    make_transform,
    rotation_angle,
    se3_exp,
    se3_log,
    transform_inverse,
)
from pushcell_common.shapes import ObjectShape, nearest_resting_orientation

PriorFunction = Callable[[Array, float], Array]


@dataclass
class TrackResult:
    """Outcome of one frame."""

    pose: Array | None  # body in world (4x4), None while lost
    confidence: float
    lost: bool
    redetected: bool = False


@dataclass
class TrackerSettings:
    """Hyper-parameters of the edge tracker (search radii relative to the image width)."""

    radii: tuple[float, ...] = (0.035, 0.015, 0.007)
    iterations: int = 6
    gradient_threshold: float = 6.0
    inlier_px: float = 1.5
    good_confidence: float = 0.75
    lost_confidence: float = 0.5
    lost_frames: int = 1
    velocity_boosts: tuple[float, ...] = (1.7, 2.5)
    sample_spacing: float = 0.004
    velocity_damping: float = 0.9
    table_weight: float = 0.1  # soft table contact (edges.TablePrior), 0 = off
    resting_check_confidence: float = 0.95
    resting_snap_deg: float = 12.0
    recheck_frames: int = 0  # 0 = off
    recheck_margin: float = 0.05
    max_below_table: float | None = None  # m; None = off
    settle_recheck_deg: float | None = None  # a turn this fast (deg per frame) arms a re-check at rest; None = off
    settle_rest_deg: float = 3.0  # at rest: turned less than this per frame
    settle_rest_m: float = 0.002  # and moved less than this
    settle_frames: int = 3  # for this many frames in a row
    settle_margin: float = 0.02  # the re-detection's rank must be higher by this


class EdgeTracker:
    """Moving-edges tracker of one ObjectShape seen by a calibrated camera fixed in the world."""

    def __init__(
        self,
        shape: ObjectShape,
        camera: Camera,
        world_from_camera: Array,
        settings: TrackerSettings | None = None,
        prior: PriorFunction | None = None,
    ) -> None:
        self.shape = shape
        self.camera = camera
        self.world_from_camera = np.asarray(world_from_camera, dtype=float)
        self.camera_from_world = transform_inverse(self.world_from_camera)
        self.settings = settings or TrackerSettings()
        self.model = EdgeModel(shape, spacing=self.settings.sample_spacing)
        self.symmetries = body_symmetries(shape)
        self._rest_poses = shape.stable_resting_poses()
        # Table-plane twists (world v_x, v_y, omega_z about the world origin) in camera coordinates.
        world_basis = np.zeros((6, 3))
        world_basis[0, 0] = world_basis[1, 1] = world_basis[5, 2] = 1.0
        self._planar_basis = adjoint(self.camera_from_world) @ world_basis
        self._table = (
            TablePrior(self.world_from_camera, shape.vertices(), weight_fraction=self.settings.table_weight)
            if self.settings.table_weight > 0
            else None
        )
        self.prior = prior
        self.pose: Array | None = None  # body in world
        self._previous: Array | None = None
        self._low_frames = 0
        self._fair_frames = 0
        self._settle_armed = False  # a fast turn was seen: re-check once the object is at rest
        self._calm_frames = 0
        self.lost = True
        self.confidence = 0.0
        self._initializer = None

    # State.

    def set_pose(self, world_from_body: Array) -> None:
        """Start tracking from a known pose (no velocity)."""
        self.pose = np.asarray(world_from_body, dtype=float).copy()
        self._previous = None
        self._low_frames = 0
        self._fair_frames = 0
        self._settle_armed = False
        self._calm_frames = 0
        self.lost = False

    def reset(self) -> None:
        self.pose = None
        self._previous = None
        self.lost = True
        self.confidence = 0.0

    def initializer(self):
        if self._initializer is None:
            from object_tracker.initialization import RestingPoseSearch

            self._initializer = RestingPoseSearch(self.shape, self.camera, self.world_from_camera, tracker=self)
        return self._initializer

    def initialize(self, rgb: np.ndarray, pose: Array | None = None) -> TrackResult:
        """Initialise on a frame: refine a given pose, or search the resting poses on the table."""
        image = prepare_image(rgb)
        if pose is not None:
            refined, conf = self.refine(image, np.asarray(pose, float), radii=(0.05, *self.settings.radii))
        else:
            found = self.initializer().search(image, rgb)
            if found is None:
                self.reset()
                return TrackResult(None, 0.0, True)
            refined, conf = found
        self.set_pose(refined)
        self.confidence = conf
        self.lost = conf < self.settings.lost_confidence
        return TrackResult(None if self.lost else refined.copy(), conf, self.lost)

    # Per frame.

    def predict(self, dt: float = 1.0) -> Array | None:
        """Constant-velocity prediction of the next pose (world), or the supplied prior."""
        if self.pose is None:
            return None
        if self.prior is not None:
            return self.prior(self.pose, dt)
        if self._previous is None:
            return self.pose.copy()
        twist = se3_log(self.pose @ transform_inverse(self._previous))
        return se3_exp(self.settings.velocity_damping * twist) @ self.pose

    def update(self, rgb: np.ndarray, prior_pose: Array | None = None) -> TrackResult:
        """Track one frame. prior_pose: a predicted pose (world) to try, e.g. from the predictor."""
        if self.pose is None or self.lost:
            return self._redetect(prepare_image(rgb), rgb)
        hypotheses = []
        if prior_pose is not None:
            hypotheses.append(np.asarray(prior_pose, float))
        hypotheses.append(self.predict())
        hypotheses.append(self.pose)
        if self._previous is not None and self.prior is None:
            # Faster motion than last frame (a topple accelerates): extrapolate further.
            twist = se3_log(self.pose @ transform_inverse(self._previous))
            hypotheses += [se3_exp(b * twist) @ self.pose for b in self.settings.velocity_boosts]
        image = prepare_image(rgb, self._region(hypotheses))
        best_pose, best_conf = None, -1.0
        for k, hyp in enumerate(hypotheses):
            pose, conf = self._refine_on_table(image, hyp)
            if conf > best_conf:
                best_pose, best_conf = pose, conf
            if best_conf >= self.settings.good_confidence and k >= (1 if prior_pose is not None else 0):
                break
        if best_conf < self.settings.resting_check_confidence:
            # An object near one of its resting poses is usually lying on that face: try the
            # pose snapped onto it, which undoes a slow drift into a spurious tilt.
            snapped = self.snap_to_resting(best_pose)
            if snapped is not None:
                pose, conf = self._refine_on_table(image, snapped, planar_rounds=len(self.settings.radii) - 1)
                if conf > best_conf + 0.01:
                    best_pose, best_conf = pose, conf
        self.confidence = best_conf
        if best_conf < self.settings.lost_confidence:
            self._low_frames += 1
            if self._low_frames >= self.settings.lost_frames:
                self.lost = True
                self._previous = None
                result = self._redetect(prepare_image(rgb), rgb)
                return result
            # Keep the prediction, do not accept a poor fit as the new pose.
            return TrackResult(self.pose.copy(), best_conf, False)
        self._low_frames = 0
        self._fair_frames = self._fair_frames + 1 if best_conf < self.settings.good_confidence else 0
        if self.settings.recheck_frames and self._fair_frames >= self.settings.recheck_frames:
            self._fair_frames = 0
            found = self._recheck(rgb, best_pose, best_conf)
            if found is not None:
                return found
        settled = self._settled_recheck(rgb, best_pose)
        if settled is not None:
            return settled
        self._previous, self.pose = self.pose, best_pose
        return TrackResult(best_pose.copy(), best_conf, False)

    def _settled_recheck(self, rgb: np.ndarray, pose: Array) -> TrackResult | None:
        """The re-check at rest (settings.settle_recheck_deg, module docstring): a re-detection
        around pose when the object has turned enough and stopped; its result when ranked higher."""
        s = self.settings
        if s.settle_recheck_deg is None:
            return None
        step = _rotation_distance(self.pose, pose)
        if step > np.radians(s.settle_recheck_deg):
            self._settle_armed, self._calm_frames = True, 0
            return None
        if not self._settle_armed:
            return None
        calm = step < np.radians(s.settle_rest_deg) and np.linalg.norm(pose[:3, 3] - self.pose[:3, 3]) < s.settle_rest_m
        self._calm_frames = self._calm_frames + 1 if calm else 0
        if self._calm_frames < s.settle_frames:
            return None
        self._settle_armed, self._calm_frames = False, 0
        image = prepare_image(rgb)
        search = self.initializer()
        found = search.search(image, rgb, near=pose[:3, 3])
        if found is None:
            return None
        candidate = self._nearest_look_alike(found[0], pose)
        found_rank, tracked_rank = search.ranks(image, rgb, [candidate, pose])
        if found_rank < tracked_rank + s.settle_margin:
            return None
        self.set_pose(candidate)
        self.confidence = found[1]
        return TrackResult(candidate.copy(), found[1], False, redetected=True)

    def _nearest_look_alike(self, found: Array, pose: Array) -> Array:
        """Of a re-detected pose's look-alike views (body symmetries), the one nearest the tracked
        pose, to continue from."""
        return min((found @ sym for sym in self.symmetries), key=lambda p: _rotation_distance(p, pose))

    def _recheck(self, rgb: np.ndarray, pose: Array, conf: float) -> TrackResult | None:
        """A re-detection around pose; its result when more confident by recheck_margin, else None."""
        image = prepare_image(rgb)
        found = self.initializer().search(image, rgb, near=pose[:3, 3])
        if found is None or found[1] < conf + self.settings.recheck_margin:
            return None
        candidate = self._nearest_look_alike(found[0], pose)
        candidate, new_conf = self._refine_on_table(image, candidate)
        if new_conf < conf + self.settings.recheck_margin:
            return None
        self.set_pose(candidate)
        self.confidence = new_conf
        return TrackResult(candidate.copy(), new_conf, False, redetected=True)

    def snap_to_resting(self, world_from_body: Array) -> Array | None:
        """The nearest stable resting pose on the table (same yaw and centre-of-mass x, y) when
        the pose is within resting_snap_deg of it, else None."""
        rot = world_from_body[:3, :3]
        best = nearest_resting_orientation(rot, self._rest_poses) if self._rest_poses else None
        if best is None or np.degrees(best[0]) > self.settings.resting_snap_deg:
            return None
        _, candidate, height = best
        com = self.shape.center_of_mass()
        com_world = rot @ com + world_from_body[:3, 3]
        position = np.array([0.0, 0.0, height])
        position[:2] = com_world[:2] - (candidate @ com)[:2]
        return make_transform(candidate, position)

    def _region(self, poses: list[Array]) -> tuple[int, int, int, int] | None:
        """Image box around the object at the given world poses, with the search margin."""
        verts = self.shape.vertices()
        pts = []
        for pose in poses:
            xc = verts @ (self.camera_from_world @ pose)[:3, :3].T + (self.camera_from_world @ pose)[:3, 3]
            if np.any(xc[:, 2] < 0.02):
                return None
            pts.append(self.camera.project(xc))
        pts = np.concatenate(pts)
        margin = max(self.settings.radii) * self.camera.width + 12
        lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
        return int(lo[0]), int(lo[1]), int(np.ceil(hi[0])), int(np.ceil(hi[1]))

    def _redetect(self, image: EdgeImage, rgb: np.ndarray) -> TrackResult:
        near = None if self.pose is None else self.pose[:3, 3]
        found = self.initializer().search(image, rgb, near=near)
        if found is None:
            self.confidence = 0.0
            return TrackResult(None, 0.0, True)
        pose, conf = found
        self.confidence = conf
        if conf < self.settings.good_confidence:
            return TrackResult(None, conf, True)
        if self.pose is not None:
            pose = self._nearest_look_alike(pose, self.pose)
            pose, conf = self.refine(image, pose)
            if conf < self.settings.good_confidence:
                return TrackResult(None, conf, True)
        self.set_pose(pose)
        return TrackResult(pose.copy(), conf, False, redetected=True)

    # Edge fitting.

    def _refine_on_table(self, image: EdgeImage, world_from_body: Array, **kwargs) -> tuple[Array, float]:
        """refine(), with confidence 0 for a result below the table (settings.max_below_table)."""
        pose, conf = self.refine(image, world_from_body, **kwargs)
        limit = self.settings.max_below_table
        if limit is not None and float((self.shape.vertices() @ pose[:3, :3].T)[:, 2].min() + pose[2, 3]) < -limit:
            return pose, 0.0
        return pose, conf

    def refine(
        self,
        image: EdgeImage,
        world_from_body: Array,
        radii: tuple[float, ...] | None = None,
        planar_rounds: int = 0,
    ):
        """Coarse-to-fine moving-edges refinement of a world pose; returns (pose, confidence).

        planar_rounds: the first rounds move the object only on the table (x, y, yaw), for an
        object at rest (initialisation), which removes the depth ambiguity of a single view.
        """
        s = self.settings
        pose_c = self.camera_from_world @ world_from_body
        for round_index, r in enumerate(radii or s.radii):
            radius = max(2, round(r * self.camera.width))
            proj = project_samples(self.model, self.camera, pose_c)
            if len(proj.index) < 8:
                return world_from_body, 0.0
            offsets, valid, _ = search_edges(image, proj.pixels, proj.normals, radius, s.gradient_threshold)
            if valid.sum() < 8:
                return world_from_body, 0.0
            targets = proj.pixels[valid] + offsets[valid, None] * proj.normals[valid]
            pose_c, _, _ = fit_pose(
                self.camera,
                pose_c,
                self.model.points[proj.index[valid]],
                targets,
                proj.normals[valid],
                iterations=s.iterations,
                basis=self._planar_basis if round_index < planar_rounds else None,
                table=self._table,
            )
        conf = self.score(image, pose_c)
        return self.world_from_camera @ pose_c, conf

    def score(self, image: EdgeImage, camera_from_body: Array, with_residual: bool = False):
        """Fraction of visible edge samples with an image edge within inlier_px of the projection
        (and, with_residual, the mean distance in px of those edges)."""
        proj = project_samples(self.model, self.camera, camera_from_body)
        total = len(self.model.visible(camera_from_body))
        if total == 0:
            return (0.0, np.inf) if with_residual else 0.0
        radius = max(2, int(np.ceil(self.settings.inlier_px)) + 1)
        offsets, valid, _ = search_edges(image, proj.pixels, proj.normals, radius, self.settings.gradient_threshold)
        inliers = valid & (np.abs(offsets) <= self.settings.inlier_px)
        conf = float(inliers.sum()) / float(total)
        if not with_residual:
            return conf
        mean = float(np.abs(offsets[inliers]).mean()) if inliers.any() else np.inf
        return conf, mean


def _rotation_distance(a: Array, b: Array) -> float:
    """Angle (rad) of the rotation between two poses' orientations."""
    return float(rotation_angle(a[:3, :3].T @ b[:3, :3]))
