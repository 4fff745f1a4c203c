"""Open-chain kinematics from joint twists (thesis Sec. 4.2.1-4.2.2), vectorised over configurations.

A chain is n revolute joints given by unit axes omega_i and points q_i on the axes at the reference
configuration (twist xi_i = (-omega_i x q_i, omega_i), Eq. 4.2) and the tool frame at q = 0,
g_st(0). Forward kinematics is the product of exponentials (Eq. 4.11); the spatial, body and
manipulator Jacobians follow Eqs. 4.15-4.23. Every function accepts joint arrays (..., n).

For speed the exponential of a revolute twist uses the closed form for a unit axis,
e^(xi theta) = [R, (I - R) q] with R = I + sin(theta) w^ + (1 - cos(theta)) w^2 (A.29, A.57 with
omega . v = 0), with w^ and w^2 precomputed per joint; tests check it against
pushcell_common.rigid_body.se3_exp.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pushcell_common import katana
from pushcell_common.rigid_body import (
    adjoint,
    euler_to_matrix,
    make_transform,
    matrix_to_euler,
    skew,
    transform_inverse,
)

Array = NDArray[np.float64]


def cross(a: Array, b: Array) -> Array:
    """Cross product over the last axis (numpy.cross without its axis-moving overhead)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


class KinematicsError(ValueError):
    """A chain description (URDF, twists, limits) is malformed; the message names the problem."""


@dataclass(frozen=True)
class ChainState:
    """Kinematic state of a batch of configurations.

    cumulative: (..., n, 4, 4) products e^(xi_1 th_1) ... e^(xi_i th_i) (the motion of link i);
    tool: (..., 4, 4) g_st(theta) (Eq. 4.11); axes, points: (..., n, 3) the joint axes and axis
    points in the current configuration (the twists of Eq. 4.17).
    """

    cumulative: Array
    tool: Array
    axes: Array
    points: Array


@dataclass(frozen=True)
class RevoluteChain:
    """An open chain of revolute joints described by twists at the reference configuration."""

    axes: Array
    points: Array
    tool_home: Array
    lower: Array
    upper: Array
    joint_names: tuple[str, ...]
    # Extra frames fixed to links at q = 0: name -> (link index 0..n, 4x4 frame at q = 0); index 0 = base.
    link_frames: dict[str, tuple[int, Array]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        axes = np.asarray(self.axes, dtype=float)
        points = np.asarray(self.points, dtype=float)
        if axes.ndim != 2 or axes.shape[1] != 3 or points.shape != axes.shape:
            raise KinematicsError(f"axes and points must both be (n, 3); got {axes.shape} and {points.shape}")
        norms = np.linalg.norm(axes, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise KinematicsError(f"joint axes must be unit vectors; norms {norms}")
        tool = np.asarray(self.tool_home, dtype=float)
        if tool.shape != (4, 4):
            raise KinematicsError(f"tool_home must be 4x4, got {tool.shape}")
        lower = np.asarray(self.lower, dtype=float)
        upper = np.asarray(self.upper, dtype=float)
        if lower.shape != (len(axes),) or upper.shape != (len(axes),) or np.any(lower >= upper):
            raise KinematicsError(f"joint limits must be n = {len(axes)} intervals with lower < upper")
        if len(self.joint_names) != len(axes):
            raise KinematicsError(f"{len(self.joint_names)} joint names for {len(axes)} joints")
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "tool_home", tool)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        k = skew(axes)
        object.__setattr__(self, "_k", k)
        object.__setattr__(self, "_k2", k @ k)

    @property
    def dof(self) -> int:
        return len(self.axes)

    @property
    def twists(self) -> Array:
        """Twist coordinates xi_i = (-omega_i x q_i, omega_i) at q = 0 (Eq. 4.2), shape (n, 6)."""
        return np.concatenate([-np.cross(self.axes, self.points), self.axes], axis=1)

    def within_limits(self, q: ArrayLike, tolerance: float = 1e-9) -> NDArray[np.bool_]:
        q = np.asarray(q, dtype=float)
        return np.all((q >= self.lower - tolerance) & (q <= self.upper + tolerance), axis=-1)

    def joint_exponentials(self, q: ArrayLike) -> Array:
        """e^(xi_i theta_i) for every joint, shape (..., n, 4, 4) (A.57 for unit omega)."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1] != self.dof:
            raise KinematicsError(f"expected {self.dof} joint values, got shape {q.shape}")
        s = np.sin(q)[..., None, None]
        c = np.cos(q)[..., None, None]
        rot = np.eye(3) + s * self._k + (1.0 - c) * self._k2
        out = np.zeros(q.shape + (4, 4))
        out[..., :3, :3] = rot
        out[..., :3, 3] = self.points - (rot @ self.points[..., None])[..., 0]
        out[..., 3, 3] = 1.0
        return out

    def state(self, q: ArrayLike) -> ChainState:
        """Product of exponentials (Eq. 4.11) keeping the partial products for Jacobians (Eq. 4.17)."""
        exps = self.joint_exponentials(q)
        cumulative = np.empty_like(exps)
        cumulative[..., 0, :, :] = exps[..., 0, :, :]
        for i in range(1, self.dof):
            cumulative[..., i, :, :] = cumulative[..., i - 1, :, :] @ exps[..., i, :, :]
        tool = cumulative[..., -1, :, :] @ self.tool_home
        # Joint i moves with the product of the joints before it (Eq. 4.17).
        axes = np.empty(exps.shape[:-2] + (3,))
        points = np.empty_like(axes)
        axes[..., 0, :] = self.axes[0]
        points[..., 0, :] = self.points[0]
        prev_r = cumulative[..., :-1, :3, :3]
        prev_t = cumulative[..., :-1, :3, 3]
        axes[..., 1:, :] = (prev_r @ self.axes[1:, :, None])[..., 0]
        points[..., 1:, :] = (prev_r @ self.points[1:, :, None])[..., 0] + prev_t
        return ChainState(cumulative, tool, axes, points)

    def forward_kinematics(self, q: ArrayLike) -> Array:
        """g_st(theta) = e^(xi_1 th_1) ... e^(xi_n th_n) g_st(0) (Eq. 4.11), shape (..., 4, 4)."""
        return self.state(q).tool

    def frame(self, q: ArrayLike, name: str) -> Array:
        """Pose of a named link frame (see link_frames) for configurations q."""
        if name not in self.link_frames:
            raise KinematicsError(f"unknown frame {name!r}; known: {sorted(self.link_frames)}")
        index, home = self.link_frames[name]
        q = np.asarray(q, dtype=float)
        if index == 0:
            return np.broadcast_to(home, q.shape[:-1] + (4, 4)).copy()
        return self.state(q).cumulative[..., index - 1, :, :] @ home

    def spatial_jacobian(self, q: ArrayLike, state: ChainState | None = None) -> Array:
        """J^s_st (Eqs. 4.15-4.17): columns xi'_i = Ad(prefix) xi_i, shape (..., 6, n)."""
        st = self.state(q) if state is None else state
        v = -cross(st.axes, st.points)
        return np.swapaxes(np.concatenate([v, st.axes], axis=-1), -1, -2)

    def body_jacobian(self, q: ArrayLike, state: ChainState | None = None) -> Array:
        """J^b_st = Ad(g_st^-1) J^s_st (Eqs. 4.19-4.20), shape (..., 6, n)."""
        st = self.state(q) if state is None else state
        return adjoint(transform_inverse(st.tool)) @ self.spatial_jacobian(q, st)

    def manipulator_jacobian(self, q: ArrayLike, state: ChainState | None = None) -> Array:
        """J_st = [[I, -p^], [0, I]] J^s_st (Eq. 4.22): (p_dot, omega) = J theta_dot, shape (..., 6, n)."""
        st = self.state(q) if state is None else state
        p = st.tool[..., None, :3, 3]
        linear = cross(st.axes, p - st.points)  # omega x (p - q) = v - p x omega
        return np.swapaxes(np.concatenate([linear, st.axes], axis=-1), -1, -2)

    def point_jacobian(self, q: ArrayLike, point_link: int, point_home: ArrayLike) -> tuple[Array, Array]:
        """Position and linear Jacobian (..., 3, n) of a point fixed to link `point_link` (1..n)."""
        st = self.state(q)
        g = st.cumulative[..., point_link - 1, :, :]
        p = (g[..., :3, :3] @ np.asarray(point_home, dtype=float)[:, None])[..., 0] + g[..., :3, 3]
        linear = cross(st.axes, p[..., None, :] - st.points)
        linear[..., point_link:, :] = 0.0
        return p, np.swapaxes(linear, -1, -2)


def katana_chain() -> RevoluteChain:
    """The Katana 6M180 with the finger: tool frame = frame A (finger sphere centre), q = 0 along +Y.

    Link frames: 'tool_flange' (on link 5, same orientation as A), 'wrist' (axis-4 point on link 3),
    'elbow' (axis-3 point on link 2), 'shoulder' (axis-2 point on link 1).
    """
    rot_a = katana.FINGER_TIP_ROTATION
    frames = {
        "shoulder": (1, make_transform(np.eye(3), katana.JOINT_POINTS[1])),
        "elbow": (2, make_transform(np.eye(3), katana.JOINT_POINTS[2])),
        "wrist": (3, make_transform(np.eye(3), katana.JOINT_POINTS[3])),
        "tool_flange": (5, make_transform(rot_a, katana.FLANGE_POSITION)),
        "finger_tip": (5, make_transform(rot_a, katana.FINGER_TIP_POSITION)),
    }
    return RevoluteChain(
        axes=katana.JOINT_AXES.copy(),
        points=katana.JOINT_POINTS.copy(),
        tool_home=make_transform(rot_a, katana.FINGER_TIP_POSITION),
        lower=katana.JOINT_LOWER.copy(),
        upper=katana.JOINT_UPPER.copy(),
        joint_names=katana.JOINT_NAMES,
        link_frames=frames,
    )


def _parse_vector(text: str | None, default: tuple[float, float, float], what: str) -> Array:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = np.array([float(v) for v in text.split()], dtype=float)
    except ValueError as exc:
        raise KinematicsError(f"{what}: not numbers: {text!r}") from exc
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise KinematicsError(f"{what}: expected 3 finite numbers, got {text!r}")
    return values


def _origin_transform(joint: ET.Element, name: str) -> Array:
    origin = joint.find("origin")
    xyz = _parse_vector(None if origin is None else origin.get("xyz"), (0, 0, 0), f"joint {name} origin xyz")
    rpy = _parse_vector(None if origin is None else origin.get("rpy"), (0, 0, 0), f"joint {name} origin rpy")
    # URDF rpy: fixed-axis roll about x, then pitch about y, then yaw about z: R = Rz Ry Rx.
    return make_transform(euler_to_matrix(rpy, "xyz"), xyz)


def chain_from_urdf(source: str | Path, base_link: str = "base_link", tip_link: str = "finger_tip") -> RevoluteChain:
    """Read the revolute chain base_link -> tip_link from a URDF (file path or XML text).

    Each revolute joint's axis and origin at q = 0 become a twist (Eq. 4.2); fixed joints are
    composed into the following frames; the tip link's frame at q = 0 is g_st(0).
    """
    text = str(source)
    try:
        if text.lstrip().startswith("<"):
            root = ET.fromstring(text)
        else:
            path = Path(text)
            if not path.is_file():
                raise KinematicsError(f"URDF file {path} does not exist")
            root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise KinematicsError(f"URDF {text[:80]!r} is not valid XML: {exc}") from exc
    joints_by_child: dict[str, ET.Element] = {}
    for joint in root.findall("joint"):
        child = joint.find("child")
        if child is None or child.get("link") is None:
            raise KinematicsError(f"joint {joint.get('name')!r} has no child link")
        joints_by_child[child.get("link")] = joint
    # Walk from the tip back to the base.
    sequence: list[ET.Element] = []
    link = tip_link
    while link != base_link:
        if link not in joints_by_child:
            raise KinematicsError(f"no joint chain from {base_link!r} to {tip_link!r} (stuck at link {link!r})")
        joint = joints_by_child[link]
        sequence.append(joint)
        parent = joint.find("parent")
        if parent is None or parent.get("link") is None:
            raise KinematicsError(f"joint {joint.get('name')!r} has no parent link")
        link = parent.get("link")
    sequence.reverse()
    frame = np.eye(4)
    axes, points, names, lower, upper = [], [], [], [], []
    link_frames: dict[str, tuple[int, Array]] = {base_link: (0, np.eye(4))}
    for joint in sequence:
        name = joint.get("name", "?")
        kind = joint.get("type")
        frame = frame @ _origin_transform(joint, name)
        if kind in ("revolute", "continuous"):
            axis_el = joint.find("axis")
            axis = _parse_vector(None if axis_el is None else axis_el.get("xyz"), (1, 0, 0), f"joint {name} axis")
            norm = np.linalg.norm(axis)
            if norm < 1e-12:
                raise KinematicsError(f"joint {name} has a zero axis")
            axes.append(frame[:3, :3] @ (axis / norm))
            points.append(frame[:3, 3].copy())
            names.append(name)
            limit = joint.find("limit")
            if kind == "continuous" or limit is None:
                lower.append(-np.pi)
                upper.append(np.pi)
            else:
                lower.append(float(limit.get("lower", "-3.141592653589793")))
                upper.append(float(limit.get("upper", "3.141592653589793")))
        elif kind != "fixed":
            raise KinematicsError(f"joint {name} has unsupported type {kind!r} (revolute/continuous/fixed only)")
        child_link = joint.find("child").get("link")
        link_frames[child_link] = (len(axes), frame.copy())
    if not axes:
        raise KinematicsError(f"no revolute joints between {base_link!r} and {tip_link!r}")
    return RevoluteChain(
        axes=np.array(axes),
        points=np.array(points),
        tool_home=frame,
        lower=np.array(lower),
        upper=np.array(upper),
        joint_names=tuple(names),
        link_frames=link_frames,
    )


def chain_to_urdf(chain: RevoluteChain, robot_name: str = "katana_chain") -> str:
    """A minimal URDF of the chain (frames world-aligned at q = 0; tip = g_st(0)), e.g. for ikpy."""
    lines = [f'<robot name="{robot_name}">', '  <link name="base_link"/>']
    prev_point = np.zeros(3)
    parent = "base_link"
    for i in range(chain.dof):
        child = f"link{i + 1}"
        xyz = chain.points[i] - prev_point
        ax = chain.axes[i]
        lines += [
            f'  <link name="{child}"/>',
            f'  <joint name="{chain.joint_names[i]}" type="revolute">',
            f'    <parent link="{parent}"/><child link="{child}"/>',
            f'    <origin xyz="{xyz[0]:.12g} {xyz[1]:.12g} {xyz[2]:.12g}" rpy="0 0 0"/>',
            f'    <axis xyz="{ax[0]:.12g} {ax[1]:.12g} {ax[2]:.12g}"/>',
            f'    <limit lower="{chain.lower[i]:.12g}" upper="{chain.upper[i]:.12g}" effort="10" velocity="2"/>',
            "  </joint>",
        ]
        prev_point = chain.points[i]
        parent = child
    tip = chain.tool_home
    xyz = tip[:3, 3] - prev_point

    rpy = matrix_to_euler(tip[:3, :3], "xyz")
    lines += [
        '  <link name="finger_tip"/>',
        '  <joint name="finger_tip_joint" type="fixed">',
        f'    <parent link="{parent}"/><child link="finger_tip"/>',
        f'    <origin xyz="{xyz[0]:.12g} {xyz[1]:.12g} {xyz[2]:.12g}"'
        f' rpy="{rpy[0]:.12g} {rpy[1]:.12g} {rpy[2]:.12g}"/>',
        "  </joint>",
        "</robot>",
    ]
    return "\n".join(lines) + "\n"


def sim_bridge_urdf_path() -> Path | None:
    """The sim_bridge URDF through the ament index (never importing sim_bridge), or None."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        return None
    import os
    import sys

    # Like a sourced ROS install: the venv prefix is the ament prefix when none is set.
    if not os.environ.get("AMENT_PREFIX_PATH"):
        os.environ["AMENT_PREFIX_PATH"] = sys.prefix
    try:
        path = Path(get_package_share_directory("sim_bridge")) / "urdf" / "katana_6m180.urdf"
    except (PackageNotFoundError, ValueError, LookupError, OSError):
        return None
    return path if path.is_file() else None


def pose_error(reached: ArrayLike, goal: ArrayLike) -> tuple[Array, Array]:
    """Position error (m) and rotation angle error (rad) between 4x4 poses (vectorised)."""
    a = np.asarray(reached, dtype=float)
    b = np.asarray(goal, dtype=float)
    dp = np.linalg.norm(a[..., :3, 3] - b[..., :3, 3], axis=-1)
    rel = np.swapaxes(b[..., :3, :3], -1, -2) @ a[..., :3, :3]
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    # Accurate for small angles: use the skew part as well.
    sin = 0.5 * np.linalg.norm(
        np.stack(
            [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]], -1
        ),
        axis=-1,
    )
    return dp, np.arctan2(sin, cos)
