"""Pictures of a push: object outlines over the camera view, and a top-down trajectory plot."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pushcell_common.rigid_body import Array, pose_vector_to_matrix, transform_inverse, transform_points
from pushcell_common.shapes import ObjectShape


def image_to_bgr(msg: Any) -> np.ndarray:
    """sensor_msgs/Image (rgb8 or bgr8) -> BGR uint8 array for OpenCV."""
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.step)[:, : msg.width * 3]
    image = data.reshape(msg.height, msg.width, 3)
    return image[..., ::-1].copy() if msg.encoding == "rgb8" else image.copy()


def project_edges(shape: ObjectShape, object_pose: Array, world_from_camera: Array, intrinsics: Array) -> list:
    """Pixel segments ((u0, v0), (u1, v1)) of every plate edge of the shape at a pose; None behind the camera."""
    camera_from_body = transform_inverse(world_from_camera) @ pose_vector_to_matrix(object_pose)
    segments = []
    for plate in shape.plates:
        corners = transform_points(camera_from_body, plate.corners())
        for i, j in plate.edges():
            a, b = corners[i], corners[j]
            if a[2] <= 1e-3 or b[2] <= 1e-3:
                continue
            pa, pb = intrinsics @ a, intrinsics @ b
            segments.append(((pa[0] / pa[2], pa[1] / pa[2]), (pb[0] / pb[2], pb[1] / pb[2])))
    return segments


def draw_overlay(
    image_bgr: np.ndarray,
    shape: ObjectShape,
    world_from_camera: Array,
    intrinsics: Array,
    outlines: list[tuple[Array, tuple[int, int, int], str]],
    title: str,
) -> np.ndarray:
    """Draw each (pose, BGR colour, label) outline over the image, with a legend."""
    import cv2

    out = image_bgr.copy()
    for k, (pose, colour, label) in enumerate(outlines):
        for (u0, v0), (u1, v1) in project_edges(shape, pose, world_from_camera, intrinsics):
            cv2.line(out, (round(u0), round(v0)), (round(u1), round(v1)), colour, 1, cv2.LINE_AA)
        cv2.putText(out, label, (10, 40 + 20 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    cv2.putText(out, title, (10, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def save_top_down(
    path: Path,
    shape: ObjectShape,
    finger: Array,
    tracked: Array,
    predicted: Array,
    truth: Array | None,
    title: str,
) -> None:
    """Top-down (x, y) plot: finger path, object centre paths and final footprints."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(finger[:, 0], finger[:, 1], "k--", lw=1, label="finger (planned)")
    series = [] if truth is None else [(truth, "tab:blue", "ground truth", ":")]
    series += [(tracked, "tab:green", "tracked", "-"), (predicted, "tab:red", "predicted", "-")]
    com = shape.center_of_mass()
    for poses, colour, label, style in series:
        centres = transform_points(pose_vector_to_matrix(poses), com[None, :])[:, 0]
        ax.plot(centres[:, 0], centres[:, 1], color=colour, ls=style, lw=2, label=f"object centre ({label})")
        for pose, alpha in ((poses[0], 0.3), (poses[-1], 1.0)):
            corners = transform_points(pose_vector_to_matrix(pose), shape.vertices())
            hull = _convex_hull_2d(corners[:, :2])
            ax.fill(hull[:, 0], hull[:, 1], color=colour, alpha=0.15 * alpha)
            ax.plot(np.r_[hull[:, 0], hull[0, 0]], np.r_[hull[:, 1], hull[0, 1]], color=colour, alpha=alpha, lw=1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _convex_hull_2d(points: Array) -> Array:
    from scipy.spatial import ConvexHull

    return points[ConvexHull(points).vertices]
