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
from numba import njit

from object_tracker.model import Camera, EdgeModel
from pushcell_common.rigid_body import Array
from pushcell_common.rigid_body_compiled import se3_exp_into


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

    def kernel_tables(self) -> tuple[Array, Array, Array]:
        """(vertices (V,3), world_from_camera (4,4), (px_per_m, weight_fraction, release)) for
        _gauss_newton, which adds the row: d z / d xi = e_z^T R_wc [I, -[X]x] (left perturbation
        in the camera frame) at the lowest vertex, weighted weight_fraction x the summed edge
        weights (at least 1)."""
        return (
            np.ascontiguousarray(self.vertices, dtype=float),
            np.ascontiguousarray(self.world_from_camera, dtype=float),
            np.array([self.px_per_m, self.weight_fraction, self.release], dtype=float),
        )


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
    """Robust Gauss-Newton on se(3) of point-to-line distances (step 3 of the module docstring).

    basis: optional (6, k) matrix; the update is restricted to twists basis @ a (camera frame),
    e.g. motions on the table plane for an object at rest.
    table: optional contact prior, one extra residual (see TablePrior).
    Returns (camera_from_body, residuals (N,) at the result, weights (N,)). The iterations run in
    one compiled kernel (_gauss_newton): numpy's per-operation cost on a few hundred points made
    this half of the tracker's time.
    """
    pose = np.array(camera_from_body, dtype=float)
    if len(body_points) < 6:
        return pose, np.zeros(len(body_points)), np.zeros(len(body_points))
    k = camera.K
    twists = np.eye(6) if basis is None else np.asarray(basis, dtype=float)
    # No vertices: no table row.
    tables = (np.zeros((0, 3)), np.eye(4), np.zeros(3)) if table is None else table.kernel_tables()
    pose, weights = _gauss_newton(
        np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2]], dtype=float),
        pose,
        np.ascontiguousarray(body_points, dtype=float),
        np.ascontiguousarray(targets, dtype=float),
        np.ascontiguousarray(normals, dtype=float),
        int(iterations),
        float(min_scale),
        np.ascontiguousarray(twists),
        np.ascontiguousarray(twists.T),
        *tables,
    )
    xc = body_points @ pose[:3, :3].T + pose[:3, 3]
    u = camera.project(xc)
    residuals = np.sum(normals * (u - targets), axis=1)
    return pose, residuals, weights


@njit(cache=True)
def _gauss_newton(
    intrinsics: Array,
    pose: Array,
    points: Array,
    targets: Array,
    normals: Array,
    iterations: int,
    min_scale: float,
    basis: Array,
    basis_t: Array,
    vertices: Array,
    world_from_camera: Array,
    table_params: Array,
) -> tuple[Array, Array]:
    """fit_pose's iterations: (pose, Tukey weights of the last iteration). The rows of the normal
    equations are summed point by point; basis is (6, k) (the identity for a free twist), basis_t
    its transpose; vertices, world_from_camera and table_params are TablePrior.kernel_tables()
    (no vertices: no prior). Residuals are Tukey-weighted (biweight, c = 4.685 x scale, scale
    from the median absolute residual)."""
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    n = len(points)
    residuals = np.zeros(n)
    weights = np.ones(n)
    jac = np.zeros((n, 6))
    rot = np.empty((3, 3))
    trans = np.empty(3)
    dim = basis.shape[1]
    for _ in range(iterations):
        for i in range(n):
            p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
            x = pose[0, 0] * p0 + pose[0, 1] * p1 + pose[0, 2] * p2 + pose[0, 3]
            y = pose[1, 0] * p0 + pose[1, 1] * p1 + pose[1, 2] * p2 + pose[1, 3]
            z_raw = pose[2, 0] * p0 + pose[2, 1] * p1 + pose[2, 2] * p2 + pose[2, 3]
            z = max(z_raw, 1e-6)
            u0 = fx * x / z + cx
            u1 = fy * y / z + cy
            residuals[i] = normals[i, 0] * (u0 - targets[i, 0]) + normals[i, 1] * (u1 - targets[i, 1])
            # d r / d X = n^T d pi / d X; d X / d xi = [I, -[X]x] (left perturbation): rows [jx, X x jx].
            a = normals[i, 0] * fx / z
            b = normals[i, 1] * fy / z
            c = -(a * x + b * y) / z
            jac[i, 0], jac[i, 1], jac[i, 2] = a, b, c
            jac[i, 3] = y * c - z_raw * b
            jac[i, 4] = z_raw * a - x * c
            jac[i, 5] = x * b - y * a
        scale = max(1.4826 * np.median(np.abs(residuals)), min_scale)
        bound = 4.685 * scale  # Tukey biweight, c = 4.685 scale
        total = 0.0
        for i in range(n):
            r = residuals[i] / bound
            weights[i] = (1.0 - r * r) ** 2 if abs(r) < 1.0 else 0.0
            total += weights[i]
        if total < 6:
            break
        h = np.zeros((6, 6))
        g = np.zeros(6)
        for i in range(n):
            w = weights[i]
            if w == 0.0:
                continue
            for r_ in range(6):
                wj = w * jac[i, r_]
                g[r_] += wj * residuals[i]
                for c_ in range(6):
                    h[r_, c_] += wj * jac[i, c_]
        if len(vertices):  # TablePrior: the lowest vertex on the table plane z = 0
            low, low_z, low_x = -1, np.inf, np.zeros(3)
            for v in range(len(vertices)):
                q = np.zeros(3)
                for r_ in range(3):
                    q[r_] = (
                        pose[r_, 0] * vertices[v, 0]
                        + pose[r_, 1] * vertices[v, 1]
                        + pose[r_, 2] * vertices[v, 2]
                        + pose[r_, 3]
                    )
                zw = (
                    world_from_camera[2, 0] * q[0]
                    + world_from_camera[2, 1] * q[1]
                    + world_from_camera[2, 2] * q[2]
                    + world_from_camera[2, 3]
                )
                if zw < low_z:
                    low, low_z, low_x = v, zw, q
            if low >= 0 and abs(low_z) <= table_params[2]:
                e = world_from_camera[2, :3]
                j_t = np.empty(6)
                j_t[0], j_t[1], j_t[2] = e[0], e[1], e[2]
                j_t[3] = low_x[1] * e[2] - low_x[2] * e[1]
                j_t[4] = low_x[2] * e[0] - low_x[0] * e[2]
                j_t[5] = low_x[0] * e[1] - low_x[1] * e[0]
                j_t *= table_params[0]
                w_t = table_params[1] * max(total, 1.0)
                r_t = low_z * table_params[0]
                for r_ in range(6):
                    g[r_] += w_t * j_t[r_] * r_t
                    for c_ in range(6):
                        h[r_, c_] += w_t * j_t[r_] * j_t[c_]
        hb = basis_t @ h @ basis
        gb = basis_t @ g
        damping = 1e-9 + 1e-6 * np.trace(hb) / dim
        for d in range(dim):
            hb[d, d] += damping
        delta = basis @ -np.linalg.solve(hb, gb)
        se3_exp_into(delta, rot, trans)
        moved = np.empty((3, 4))
        for r_ in range(3):
            for c_ in range(4):
                moved[r_, c_] = rot[r_, 0] * pose[0, c_] + rot[r_, 1] * pose[1, c_] + rot[r_, 2] * pose[2, c_]
            moved[r_, 3] += trans[r_]
        pose[:3, :] = moved
        step_v = np.sqrt(delta[0] ** 2 + delta[1] ** 2 + delta[2] ** 2)
        step_w = np.sqrt(delta[3] ** 2 + delta[4] ** 2 + delta[5] ** 2)
        if step_v < 1e-6 and step_w < 1e-5:
            break
    return pose, weights
