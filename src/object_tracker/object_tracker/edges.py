"""Moving edges: 1-D edge search along projected model normals and the robust 6-DoF pose fit.

One step of the tracker, following the moving-edges scheme of toolchain.md's feasibility
test (and the edge likelihood idea of Mörwald et al. 2009 used by the thesis' tracker):
1. project the visible model edge samples with the current pose, with their image normals;
2. search each normal line (+- radius pixels) for the strongest colour gradient, weighted by
   a Gaussian prior on the distance from the prediction, sub-pixel by a parabola fit;
3. minimise the point-to-line distances n_i . (pi(exp(xi^) T p_i) - f_i) by Gauss-Newton on
   se(3) (left perturbation in the camera frame, twist xi = (v, omega)), with iteratively
   re-weighted least squares (Tukey biweight, scale from the median absolute residual).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from object_tracker.model import Camera, EdgeModel
from pushcell_common.rigid_body import Array, se3_exp


@dataclass
class EdgeImage:
    """A smoothed float32 image (or a region of one) for the edge search; pixel (x, y) of the
    full image is data[y - y0, x - x0]."""

    data: np.ndarray
    x0: int = 0
    y0: int = 0


def prepare_image(rgb: np.ndarray, roi: tuple[int, int, int, int] | None = None) -> EdgeImage:
    """uint8 (H, W, 3) RGB or (H, W) gray -> smoothed float32 image for the edge search.

    roi: (x0, y0, x1, y1) to prepare only that region (faster when the object is small).
    """
    img = np.asarray(rgb)
    if img.ndim == 2:
        img = img[:, :, None]
    x0 = y0 = 0
    if roi is not None:
        h, w = img.shape[:2]
        x0, y0 = max(0, int(roi[0])), max(0, int(roi[1]))
        x1, y1 = min(w, int(roi[2])), min(h, int(roi[3]))
        if x1 - x0 < 8 or y1 - y0 < 8:
            x0 = y0 = 0
        else:
            img = img[y0:y1, x0:x1]
    out = cv2.GaussianBlur(img.astype(np.float32), (5, 5), 1.0)
    return EdgeImage(out if out.ndim == 3 else out[:, :, None], x0, y0)


@dataclass
class Projection:
    """Visible samples of the model under one pose, projected."""

    index: Array  # indices into the model's samples
    camera_points: Array  # (N, 3)
    pixels: Array  # (N, 2)
    normals: Array  # (N, 2) unit image normals of the edges


def project_samples(model: EdgeModel, camera: Camera, camera_from_body: Array, margin: float = 2.0) -> Projection:
    """Visible samples in front of the camera and inside the image, with their edge normals."""
    index = model.visible(camera_from_body)
    r, t = camera_from_body[:3, :3], camera_from_body[:3, 3]
    xc = model.points[index] @ r.T + t
    front = xc[:, 2] > 1e-3
    index, xc = index[front], xc[front]
    px = camera.project(xc)
    dc = model.directions[index] @ r.T
    z = xc[:, 2]
    du = np.column_stack(
        [
            camera.K[0, 0] * (dc[:, 0] / z - xc[:, 0] * dc[:, 2] / z**2),
            camera.K[1, 1] * (dc[:, 1] / z - xc[:, 1] * dc[:, 2] / z**2),
        ]
    )
    length = np.linalg.norm(du, axis=1)
    ok = (
        (length * model.spacing > 0.3)
        & (px[:, 0] >= margin)
        & (px[:, 0] <= camera.width - 1 - margin)
        & (px[:, 1] >= margin)
        & (px[:, 1] <= camera.height - 1 - margin)
    )
    du = du[ok] / length[ok, None]
    normals = np.column_stack([-du[:, 1], du[:, 0]])
    return Projection(index[ok], xc[ok], px[ok], normals)


def search_edges(
    image: EdgeImage | np.ndarray, pixels: Array, normals: Array, radius: int, threshold: float = 6.0
) -> tuple[Array, Array, Array]:
    """Strongest gradient along each normal line within +-radius px.

    Returns (offsets (N,) in px along the normal, valid (N,) bool, magnitude (N,)).
    """
    n = len(pixels)
    if n == 0:
        return np.zeros(0), np.zeros(0, bool), np.zeros(0)
    if not isinstance(image, EdgeImage):
        image = EdgeImage(np.asarray(image, np.float32))
    k = np.arange(-radius - 1, radius + 2, dtype=np.float32)
    map_x = (pixels[:, 0:1] - image.x0 + normals[:, 0:1] * k).astype(np.float32)
    map_y = (pixels[:, 1:2] - image.y0 + normals[:, 1:2] * k).astype(np.float32)
    profile = cv2.remap(image.data, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if profile.ndim == 2:
        profile = profile[:, :, None]
    diff = profile[:, 2:] - profile[:, :-2]  # central difference at k = -radius..radius
    mag = np.sqrt(np.sum(diff * diff, axis=2))  # (N, 2 radius + 1)
    inner = mag[:, 1:-1]
    peaks = (inner >= mag[:, :-2]) & (inner >= mag[:, 2:]) & (inner > threshold)
    kk = k[2:-2]
    sigma = max(radius * 0.6, 1.5)
    score = np.where(peaks, inner * np.exp(-0.5 * (kk / sigma) ** 2), -1.0)
    best = np.argmax(score, axis=1)
    rows = np.arange(n)
    valid = score[rows, best] > 0.0
    left, centre, right = mag[rows, best], mag[rows, best + 1], mag[rows, best + 2]
    denom = left - 2.0 * centre + right
    sub = np.where(np.abs(denom) > 1e-6, 0.5 * (left - right) / np.where(np.abs(denom) > 1e-6, denom, 1.0), 0.0)
    offsets = kk[best] + np.clip(sub, -0.5, 0.5)
    return offsets.astype(float), valid, centre.astype(float)


@dataclass
class TablePrior:
    """Soft contact with the table (z = 0 in the world): the object's lowest vertex lies on it.

    A pushed object slides, tips and topples about points on the table, so its lowest point
    stays at z = 0; one pseudo-measurement (z of the lowest vertex, scaled to px) removes the
    depth ambiguity of a single view, e.g. of a flange facing the camera. Off when the object is
    clearly off the table (|z| > release). Not part of the thesis' tracker: an addition for the
    single fixed camera.
    """

    world_from_camera: Array
    vertices: Array  # body frame (V, 3)
    px_per_m: float = 2000.0
    weight_fraction: float = 0.1  # of the summed edge weights
    release: float = 0.015

    def row(self, camera_from_body: Array, edge_weight: float) -> tuple[Array, float, float] | None:
        xc = self.vertices @ camera_from_body[:3, :3].T + camera_from_body[:3, 3]
        rwc = self.world_from_camera[:3, :3]
        z = xc @ rwc[2] + self.world_from_camera[2, 3]
        low = int(np.argmin(z))
        if abs(z[low]) > self.release:
            return None
        # d z / d xi = e_z^T R_wc [I, -[X]x]  (left perturbation in the camera frame)
        a = rwc[2]
        j = np.concatenate([a, np.cross(xc[low], a)]) * self.px_per_m
        return j, float(z[low]) * self.px_per_m, self.weight_fraction * max(edge_weight, 1.0)


def tukey_weights(residuals: Array, scale: float) -> Array:
    """Tukey biweight with c = 4.685 scale."""
    c = 4.685 * scale
    u = residuals / c
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


def fit_pose(
    camera: Camera,
    camera_from_body: Array,
    body_points: Array,
    targets: Array,
    normals: Array,
    iterations: int = 5,
    min_scale: float = 0.6,
    basis: Array | None = None,
    table: TablePrior | None = None,
) -> tuple[Array, Array, Array]:
    """Robust Gauss-Newton on se(3) of point-to-line distances.

    basis: optional (6, k) matrix; the update is restricted to twists basis @ a (camera frame),
    e.g. motions on the table plane for an object at rest.
    table: optional contact prior, one extra residual (see TablePrior).
    Returns (camera_from_body, residuals (N,) at the result, weights (N,)).
    """
    pose = camera_from_body.copy()
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    weights = np.ones(len(body_points))
    residuals = np.zeros(len(body_points))
    if len(body_points) < 6:
        return pose, residuals, np.zeros(len(body_points))
    for _ in range(iterations):
        xc = body_points @ pose[:3, :3].T + pose[:3, 3]
        x, y, z = xc[:, 0], xc[:, 1], np.maximum(xc[:, 2], 1e-6)
        u = np.column_stack([fx * x / z + camera.K[0, 2], fy * y / z + camera.K[1, 2]])
        residuals = np.sum(normals * (u - targets), axis=1)
        scale = max(1.4826 * float(np.median(np.abs(residuals))), min_scale)
        weights = tukey_weights(residuals, scale)
        if weights.sum() < 6:
            break
        # d r / d X = n^T d pi / d X; d X / d xi = [I, -[X]x] (left perturbation).
        a = normals[:, 0] * fx / z
        b = normals[:, 1] * fy / z
        c = -(a * x + b * y) / z
        jx = np.column_stack([a, b, c])  # (N, 3)
        jw = np.cross(xc, jx)  # n^T J_pi (-[X]x) = (X x jx)^T
        jac = np.column_stack([jx, jw])
        jw_jac = jac * weights[:, None]
        h = jac.T @ jw_jac
        g = jw_jac.T @ residuals
        if table is not None:
            row = table.row(pose, weights.sum())
            if row is not None:
                j_t, r_t, w_t = row
                h += w_t * np.outer(j_t, j_t)
                g += w_t * j_t * r_t
        if basis is not None:
            h = basis.T @ h @ basis
            g = basis.T @ g
        dim = h.shape[0]
        h += np.eye(dim) * (1e-9 + 1e-6 * np.trace(h) / dim)
        delta = -np.linalg.solve(h, g)
        if basis is not None:
            delta = basis @ delta
        pose = se3_exp(delta) @ pose
        if np.linalg.norm(delta[:3]) < 1e-6 and np.linalg.norm(delta[3:]) < 1e-5:
            break
    xc = body_points @ pose[:3, :3].T + pose[:3, 3]
    u = camera.project(xc)
    residuals = np.sum(normals * (u - targets), axis=1)
    return pose, residuals, weights
