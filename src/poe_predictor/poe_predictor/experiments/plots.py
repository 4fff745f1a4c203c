"""Matplotlib (Agg) figures like the thesis's: error bars (Figs. 5.17, 5.20, 5.21, 5.23, 6.2, 6.4),
convergence curves (Figs. 5.15, 5.24) and ground truth (solid) vs prediction (wire frame) pictures
(Fig. 5.16) drawn from the ObjectShape plates."""

from __future__ import annotations

import itertools
import textwrap
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection  # noqa: E402

from pushcell_common.rigid_body import pose_vector_to_matrix  # noqa: E402
from pushcell_common.shapes import ObjectShape  # noqa: E402

_BOX_FACES = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
_BOX_EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]


def _bar_cells(summary: dict, exp_ids: tuple[int, ...], methods_run: dict[int, list[str]]):
    cells = []
    for exp_id in exp_ids:
        for method in methods_run.get(exp_id, []):
            sizes = summary.get(exp_id, {}).get(method, {})
            if sizes and sizes[max(sizes)]["E_av"]["n"]:
                cells.append((exp_id, method, sizes[max(sizes)]))
    return cells


def bar_figure(
    path: Path, title: str, summary: dict, exp_ids: tuple[int, ...], methods_run: dict, thesis: dict
) -> bool:
    """E_av (top) and E_f (bottom) per experiment and method with standard-error bars; thesis values as markers."""
    cells = _bar_cells(summary, exp_ids, methods_run)
    if not cells:
        return False
    fig, axes = plt.subplots(2, 1, figsize=(max(6, 0.7 * len(cells) + 2), 6.5), sharex=True)
    x = np.arange(len(cells))
    labels = [f"{m}\n(exp {e})" for e, m, _ in cells]
    for ax, key in zip(axes, ("E_av", "E_f")):
        means = [c[2][key]["mean"] for c in cells]
        sems = [c[2][key]["sem"] for c in cells]
        ax.bar(x, means, yerr=sems, color=[f"C{exp_ids.index(e)}" for e, _, _ in cells], alpha=0.8, capsize=3)
        ref = [thesis.get((e, m), {}).get(key, np.nan) for e, m, _ in cells]
        ax.plot(x, ref, "k_", markersize=18, markeredgewidth=2, label="thesis")
        ax.set_ylabel(key)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(textwrap.fill(title, 60), fontsize=10)
    axes[1].set_xticks(x, labels, rotation=45, ha="right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def curve_figure(path: Path, title: str, summary: dict, exp_id: int, methods_run: dict, thesis: dict) -> bool:
    """E_av and E_f over the number of training trials (log axis), one line per method."""
    methods = [m for m in methods_run.get(exp_id, []) if summary.get(exp_id, {}).get(m)]
    if not methods:
        return False
    fig, axes = plt.subplots(2, 1, figsize=(6.5, 6.5), sharex=True)
    for ax, key in zip(axes, ("E_av", "E_f")):
        for i, method in enumerate(methods):
            sizes = sorted(s for s, c in summary[exp_id][method].items() if c[key]["n"])
            if not sizes:
                continue
            means = [summary[exp_id][method][s][key]["mean"] for s in sizes]
            sems = [summary[exp_id][method][s][key]["sem"] for s in sizes]
            ax.errorbar(sizes, means, yerr=sems, marker="o", color=f"C{i}", label=method, capsize=3)
            ref = thesis.get((exp_id, method), {}).get(key)
            if ref is not None:
                ax.axhline(ref, color=f"C{i}", linestyle=":", linewidth=1)
        ax.set_xscale("log")
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
    axes[0].set_title(title + "\n(dotted: thesis value at the largest size)", fontsize=10)
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("training trials")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def shape_boxes_world(shape: ObjectShape, pose: np.ndarray) -> list[np.ndarray]:
    """The 8 world-frame corners (8, 3) of every plate of the shape at a 7-vector pose."""
    t = pose_vector_to_matrix(np.asarray(pose, dtype=float))
    boxes = []
    for plate in shape.plates:
        center, rotation, half = (np.asarray(v, dtype=float) for v in _plate_fields(plate))
        corners = np.array(list(itertools.product(*[(-h, h) for h in half])))  # (8, 3), bit order x,y,z
        body = corners @ rotation.T + center
        boxes.append(body @ t[:3, :3].T + t[:3, 3])
    return boxes


def _plate_fields(plate: Any) -> tuple:
    if isinstance(plate, dict):
        return plate["center"], plate["rotation"], plate["half_extents"]
    if hasattr(plate, "center"):
        return plate.center, plate.rotation, plate.half_extents
    return tuple(plate)


def render_prediction(path: Path, title: str, panels: list[dict[str, Any]]) -> bool:
    """One 3-D panel per method: ground truth solid, prediction wire frame, at the start, middle and end."""
    panels = [p for p in panels if p]
    if not panels:
        return False
    cols = min(len(panels), 3)
    rows = int(np.ceil(len(panels) / cols))
    fig = plt.figure(figsize=(4.5 * cols, 4.2 * rows))
    for k, panel in enumerate(panels):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        shape = ObjectShape.from_dict(panel["shape"])
        truth, pred = np.asarray(panel["truth"]), np.asarray(panel["predicted"])
        finger = np.asarray(panel["finger"])
        steps = sorted({0, len(truth) // 2, len(truth) - 1})
        points = [finger[:, :3]]
        for j, t in enumerate(steps):
            shade = 0.35 + 0.65 * j / max(1, len(steps) - 1)
            for corners in shape_boxes_world(shape, truth[t]):
                faces = [[corners[i] for i in face] for face in _BOX_FACES]
                ax.add_collection3d(
                    Poly3DCollection(
                        faces,
                        facecolor=(0.8, 0.2, 0.2, 0.25 + 0.5 * shade),
                        edgecolor=(0.5, 0.1, 0.1, 0.6),
                        linewidths=0.3,
                    )
                )
                points.append(corners)
            for corners in shape_boxes_world(shape, pred[t]):
                segs = [[corners[a], corners[b]] for a, b in _BOX_EDGES]
                ax.add_collection3d(Line3DCollection(segs, colors=[(0.1, 0.6, 0.1, shade)], linewidths=1.0))
                points.append(corners)
        ax.plot(finger[:, 0], finger[:, 1], finger[:, 2], "b-", linewidth=1, label="finger")
        ax.scatter(*finger[0, :3], color="b", marker="o", s=12)  # where the finger starts
        ax.scatter(*finger[-1, :3], color="b", marker="x", s=16)  # and ends
        pts = np.vstack(points)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        mid, span = (lo + hi) / 2, max(float((hi - lo).max()), 0.05) / 2
        ax.set_xlim(mid[0] - span, mid[0] + span)
        ax.set_ylim(mid[1] - span, mid[1] + span)
        ax.set_zlim(max(0.0, mid[2] - span), max(0.0, mid[2] - span) + 2 * span)
        ax.set_title(f"{panel['method']}: {panel['trial']}\nE_av {panel['E_av']:.3f}", fontsize=9)
        ax.tick_params(labelsize=6)
    fig.suptitle(
        title + "\nground truth solid (red), prediction wire frame (green) at the start, middle and end; finger path "
        "blue from o to x",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True
