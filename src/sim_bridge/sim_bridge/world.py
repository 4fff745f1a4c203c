"""The simulated cell in pybullet: table, optional Katana arm, finger, one pushed object.

Frames: `world` has the table top at z = 0; the Katana base frame coincides with it (URDF
`urdf/katana_6m180.urdf`). Objects are built from an ObjectShape; pybullet's base frame of an
object is its inertial frame (centre of mass, principal axes), and everything this module returns
is the ObjectShape BODY frame (toolchain.md pitfall: getBasePositionAndOrientation returns the
centre-of-mass frame).

Two finger modes:
- arm=False (batch data, rendering): a finger-only body (rod 0.10 m r 0.006 + sphere r 0.015,
  base frame = finger frame A) held by a fixed constraint whose target `set_finger_target` moves
  every step: exact kinematic control of the finger (allowed by the sim_bridge issue for batch
  pushes) within the force and speed a Katana finger has (physics.PhysicsSettings).
- arm=True (the live sim_node): the whole arm, joints under position control
  (`set_joint_targets`), the finger is its `finger_tip` link.

Everything is deterministic: same calls, same results, also after `reset()` (resetSimulation
and a rebuild in the same order).
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from pushcell_common.katana import FINGER_ROD_LENGTH, FINGER_ROD_RADIUS, FINGER_SPHERE_RADIUS
from pushcell_common.rigid_body import (
    Array,
    make_transform,
    matrix_to_pose_vector,
    matrix_to_quat,
    pose_to_matrix,
    transform_inverse,
)
from pushcell_common.shapes import ObjectShape
from sim_bridge.physics import NOMINAL, PhysicsSettings

JOINT_NAMES = tuple(f"katana_joint{i}" for i in range(1, 6))
FINGER_LINK = "finger_tip"
FINGER_MASS = 0.05
TABLE_HALF_EXTENTS = (0.6, 0.6, 0.02)
TABLE_CENTER = (0.0, 0.3, -0.02)
TABLE_RGBA = (0.55, 0.62, 0.55, 1.0)
OBJECT_RGBA = (0.95, 0.55, 0.10, 1.0)
FINGER_RGBA = (0.80, 0.15, 0.10, 1.0)
# Arm configuration at start and after reset: finger tucked up and back, clear of the push area.
HOME_JOINT_POSITIONS = (0.0, -1.57, 1.57, 1.0, 0.0)  # the planner's home: collision free with the skin
# Parking pose of the free finger (frame A), above and behind the push area, rod pointing up.
FINGER_PARK_POSE = make_transform(np.eye(3), np.array([0.0, 0.12, 0.25]))


def urdf_path() -> Path:
    """The Katana URDF: from the installed share directory, else from the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory("sim_bridge")) / "urdf" / "katana_6m180.urdf"
        if path.is_file():
            return path
    except Exception:
        pass
    return Path(__file__).resolve().parents[1] / "urdf" / "katana_6m180.urdf"


def add_table(client: BulletClient) -> int:
    """The table (a static box, its top at z = 0) in a client; its body id."""
    col = client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=TABLE_HALF_EXTENTS)
    vis = client.createVisualShape(pybullet.GEOM_BOX, halfExtents=TABLE_HALF_EXTENTS, rgbaColor=TABLE_RGBA)
    return client.createMultiBody(0.0, col, vis, basePosition=TABLE_CENTER)


class BoundBulletClient(BulletClient):
    """A BulletClient that binds each pybullet function to its client once.

    BulletClient.__getattr__ asks inspect and builds a new functools.partial at every call; a
    batch push makes three calls per physics step (2400 steps a trial), and that was about a
    sixth of its time. The bound functions are the same partials, so the simulation is the same
    to the bit. disconnect is not kept: BulletClient marks the client closed when it is looked up.
    """

    def __getattr__(self, name: str):
        attribute = super().__getattr__(name)
        if name != "disconnect" and isinstance(attribute, functools.partial):
            self.__dict__[name] = attribute
        return attribute


@dataclass
class SpawnedObject:
    shape: ObjectShape
    body_id: int
    inertial_from_body: Array  # 4x4: the body frame expressed in the inertial (pybullet base) frame
    spawn_pose: Array


class CellWorld:
    """The pybullet cell: call spawn_object, set_finger_pose (or set_joint_targets), step."""

    def __init__(
        self,
        settings: PhysicsSettings = NOMINAL,
        *,
        arm: bool = False,
        initial_joint_positions: Array | None = None,
    ) -> None:
        self.settings = settings
        self.arm = arm
        self.home_joint_positions = np.asarray(
            HOME_JOINT_POSITIONS if initial_joint_positions is None else initial_joint_positions, float
        )
        self.client = BoundBulletClient(connection_mode=pybullet.DIRECT)
        self.object: SpawnedObject | None = None
        self._build()

    # ----------------------------------------------------------------- construction

    def _build(self) -> None:
        c = self.client
        s = self.settings
        c.resetSimulation()
        c.setPhysicsEngineParameter(
            fixedTimeStep=s.time_step,
            numSolverIterations=s.solver_iterations,
            deterministicOverlappingPairs=s.deterministic_overlapping_pairs,
            numSubSteps=0,
            erp=s.erp,
        )
        c.setGravity(0.0, 0.0, -s.gravity)
        self.steps = 0
        self.table_id = add_table(c)
        c.changeDynamics(self.table_id, -1, lateralFriction=s.table_friction, restitution=s.restitution)
        if s.table_contact_stiffness is not None:
            c.changeDynamics(
                self.table_id,
                -1,
                contactStiffness=s.table_contact_stiffness,
                contactDamping=s.table_contact_damping or 1.0,
            )
        self.arm_id: int | None = None
        self.finger_id: int | None = None
        self.finger_constraint: int | None = None
        if self.arm:
            self._build_arm()
        else:
            self._build_free_finger()

    def _build_arm(self) -> None:
        c = self.client
        s = self.settings
        self.arm_id = c.loadURDF(
            os.fspath(urdf_path()),
            basePosition=(0, 0, 0),
            useFixedBase=True,
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
        )
        names = {}
        for j in range(c.getNumJoints(self.arm_id)):
            info = c.getJointInfo(self.arm_id, j)
            names[info[1].decode()] = j
            names["link:" + info[12].decode()] = j
        self.joint_indices = [names[n] for n in JOINT_NAMES]
        self.finger_link = names["link:" + FINGER_LINK]
        self.joint_lower = np.array([c.getJointInfo(self.arm_id, j)[8] for j in self.joint_indices])
        self.joint_upper = np.array([c.getJointInfo(self.arm_id, j)[9] for j in self.joint_indices])
        self.joint_max_force = np.array([c.getJointInfo(self.arm_id, j)[10] for j in self.joint_indices])
        for link in (self.finger_link, self.finger_link - 1):
            c.changeDynamics(self.arm_id, link, lateralFriction=s.finger_friction, restitution=s.restitution)
        c.setCollisionFilterPair(self.arm_id, self.table_id, -1, -1, 0)
        self.reset_joints(self.home_joint_positions)

    def _build_free_finger(self) -> None:
        c = self.client
        s = self.settings
        rod_len, rod_r, sph_r = FINGER_ROD_LENGTH, FINGER_ROD_RADIUS, FINGER_SPHERE_RADIUS
        col = c.createCollisionShapeArray(
            [pybullet.GEOM_SPHERE, pybullet.GEOM_CYLINDER],
            radii=[sph_r, rod_r],
            lengths=[0.0, rod_len],
            collisionFramePositions=[[0, 0, 0], [0, 0, rod_len / 2.0]],
        )
        vis = c.createVisualShapeArray(
            [pybullet.GEOM_SPHERE, pybullet.GEOM_CYLINDER],
            radii=[sph_r, rod_r],
            lengths=[0.0, rod_len],
            visualFramePositions=[[0, 0, 0], [0, 0, rod_len / 2.0]],
            rgbaColors=[FINGER_RGBA, FINGER_RGBA],
        )
        pos, quat = _pose_parts(FINGER_PARK_POSE)
        self.finger_id = c.createMultiBody(FINGER_MASS, col, vis, basePosition=pos, baseOrientation=quat)
        # Small isotropic inertia about the sphere centre (frame A is the base = inertial frame).
        c.changeDynamics(
            self.finger_id,
            -1,
            lateralFriction=s.finger_friction,
            restitution=s.restitution,
            localInertiaDiagonal=[2e-5, 2e-5, 2e-5],
            linearDamping=0.0,
            angularDamping=0.0,
        )
        c.setCollisionFilterPair(self.finger_id, self.table_id, -1, -1, 0)
        self.finger_constraint = c.createConstraint(
            self.finger_id,
            -1,
            -1,
            -1,
            pybullet.JOINT_FIXED,
            [0, 0, 0],
            [0, 0, 0],
            pos,
            childFrameOrientation=quat,
        )
        c.changeConstraint(self.finger_constraint, pos, quat, maxForce=s.finger_max_force)

    # ----------------------------------------------------------------- objects

    def spawn_object(self, shape: ObjectShape, pose: Array) -> int:
        """Replace the object with one of this shape, body frame at pose (4x4, world); body id."""
        c = self.client
        s = self.settings
        pose = np.asarray(pose, float)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError("pose: must be a finite 4x4 transform")
        self.remove_object()
        rot_p, moments = shape.principal_inertia()
        com = shape.center_of_mass() + np.asarray(s.object_com_offset, float)
        body_to_inertial = make_transform(rot_p, com)  # inertial frame in the body frame
        inertial_from_body = transform_inverse(body_to_inertial)
        frames = [inertial_from_body @ make_transform(p.rotation, p.center) for p in shape.plates]
        half = [list(map(float, p.half_extents)) for p in shape.plates]
        positions = [list(map(float, f[:3, 3])) for f in frames]
        quats = [list(map(float, matrix_to_quat(f[:3, :3]))) for f in frames]
        n = len(frames)
        col = c.createCollisionShapeArray(
            [pybullet.GEOM_BOX] * n,
            halfExtents=half,
            collisionFramePositions=positions,
            collisionFrameOrientations=quats,
        )
        vis = c.createVisualShapeArray(
            [pybullet.GEOM_BOX] * n,
            halfExtents=half,
            visualFramePositions=positions,
            visualFrameOrientations=quats,
            rgbaColors=[OBJECT_RGBA] * n,
        )
        base = pose @ body_to_inertial
        pos, quat = _pose_parts(base)
        mass = shape.mass * s.object_mass_scale
        body = c.createMultiBody(mass, col, vis, basePosition=pos, baseOrientation=quat)
        dyn = dict(
            lateralFriction=s.object_friction,
            spinningFriction=s.object_spinning_friction,
            rollingFriction=s.object_rolling_friction,
            restitution=s.restitution,
            localInertiaDiagonal=list(map(float, moments * s.object_mass_scale)),
            linearDamping=0.0,
            angularDamping=0.0,
        )
        if s.contact_stiffness is not None:
            dyn.update(contactStiffness=s.contact_stiffness, contactDamping=s.contact_damping or 1.0)
        c.changeDynamics(body, -1, **dyn)
        self.object = SpawnedObject(shape, body, inertial_from_body, pose.copy())
        return body

    def set_object_pose(self, pose: Array) -> None:
        """Teleport the object's body frame to pose (4x4, world), at rest (for rendering copies)."""
        if self.object is None:
            raise RuntimeError("no object spawned")
        base = np.asarray(pose, float) @ transform_inverse(self.object.inertial_from_body)
        pos, quat = _pose_parts(base)
        self.client.resetBasePositionAndOrientation(self.object.body_id, pos, quat)
        self.client.resetBaseVelocity(self.object.body_id, [0, 0, 0], [0, 0, 0])

    def remove_object(self) -> None:
        if self.object is not None:
            self.client.removeBody(self.object.body_id)
            self.object = None

    def object_pose(self) -> Array:
        """Body frame (ObjectShape convention) of the object in the world, 4x4."""
        if self.object is None:
            raise RuntimeError("no object spawned")
        pos, quat = self.client.getBasePositionAndOrientation(self.object.body_id)
        return pose_to_matrix(np.array(pos), np.array(quat)) @ self.object.inertial_from_body

    def object_base_state(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Raw pybullet (position, quaternion) of the object's inertial frame (fast, for sampling)."""
        return self.client.getBasePositionAndOrientation(self.object.body_id)

    def body_poses_from_base(self, positions: Array, quats: Array) -> Array:
        """Body-frame pose vectors (N, 7) from sampled inertial-frame states (N, 3), (N, 4)."""
        base = pose_to_matrix(np.asarray(positions, float), np.asarray(quats, float))
        return matrix_to_pose_vector(base @ self.object.inertial_from_body)

    def object_velocity(self) -> tuple[Array, Array]:
        """Linear velocity of the centre of mass and angular velocity (world frame)."""
        if self.object is None:
            raise RuntimeError("no object spawned")
        lin, ang = self.client.getBaseVelocity(self.object.body_id)
        return np.array(lin), np.array(ang)

    # ----------------------------------------------------------------- finger

    def set_finger_pose(self, pose: Array, teleport: bool = False) -> None:
        """Move the free finger's frame A towards pose (4x4): the constraint target, approached by
        the fraction settings.erp of the error per step (hold a pose with it; follow a path with
        set_finger_target); teleport=True also puts it there at once (no contact dynamics)."""
        if self.finger_constraint is None:
            raise RuntimeError("set_finger_pose needs the free finger (CellWorld(arm=False)); move the arm's joints")
        pos, quat = _pose_parts(np.asarray(pose, float))
        c = self.client
        if teleport:
            c.resetBasePositionAndOrientation(self.finger_id, pos, quat)
            c.resetBaseVelocity(self.finger_id, [0, 0, 0], [0, 0, 0])
        c.changeConstraint(self.finger_constraint, pos, quat, maxForce=self.settings.finger_max_force)

    def set_finger_target(self, position: list[float], quat: list[float]) -> None:
        """Exact kinematic control of the free finger for the next step (call before every step):
        its sphere centre reaches position (world) after the step unless that needs more than
        finger_max_force or finger_max_speed (a blocked finger catches up at most that fast).

        The fixed constraint closes the fraction erp of its error per step, so its target is put
        ahead of the goal by the lag: target = x + (goal - x) / erp. The orientation (constant
        along a push) is the constraint's own, corrected by erp per step."""
        s = self.settings
        current = self.client.getBasePositionAndOrientation(self.finger_id)[0]
        error = [g - x for g, x in zip(position, current)]
        distance = sum(e * e for e in error) ** 0.5
        reach = s.finger_max_speed * s.time_step
        scale = (reach / distance if distance > reach else 1.0) / s.erp
        target = [x + scale * e for x, e in zip(current, error)]
        self.client.changeConstraint(self.finger_constraint, target, quat, maxForce=s.finger_max_force)

    def finger_pose(self) -> Array:
        """Frame A (sphere centre, z along the rod towards the wrist) in the world, 4x4."""
        c = self.client
        if self.arm_id is not None:
            state = c.getLinkState(self.arm_id, self.finger_link, computeForwardKinematics=True)
            return pose_to_matrix(np.array(state[4]), np.array(state[5]))
        pos, quat = c.getBasePositionAndOrientation(self.finger_id)
        return pose_to_matrix(np.array(pos), np.array(quat))

    # ----------------------------------------------------------------- arm

    def _require_arm(self) -> None:
        if self.arm_id is None:
            raise RuntimeError("this world has no arm (CellWorld(arm=True))")

    def reset_joints(self, positions: Array) -> None:
        """Put the arm at positions (clipped to the limits) at rest, holding there."""
        self._require_arm()
        q = np.clip(np.asarray(positions, float), self.joint_lower, self.joint_upper)
        for j, value in zip(self.joint_indices, q):
            self.client.resetJointState(self.arm_id, j, float(value), 0.0)
        self.set_joint_targets(q, np.zeros(5))

    def joint_positions(self) -> Array:
        self._require_arm()
        return np.array([s[0] for s in self.client.getJointStates(self.arm_id, self.joint_indices)])

    def joint_velocities(self) -> Array:
        self._require_arm()
        return np.array([s[1] for s in self.client.getJointStates(self.arm_id, self.joint_indices)])

    def set_joint_targets(self, positions: Array, velocities: Array) -> None:
        """Per-joint position control towards positions (rad, clipped to the joint limits)."""
        self._require_arm()
        q = np.clip(np.asarray(positions, float), self.joint_lower, self.joint_upper)
        v = np.asarray(velocities, float)
        v = np.where((q <= self.joint_lower) | (q >= self.joint_upper), 0.0, v)
        s = self.settings
        self.client.setJointMotorControlArray(
            self.arm_id,
            self.joint_indices,
            pybullet.POSITION_CONTROL,
            targetPositions=list(map(float, q)),
            targetVelocities=list(map(float, v)),
            forces=list(map(float, self.joint_max_force)),
            positionGains=[s.arm_position_gain] * 5,
            velocityGains=[s.arm_velocity_gain] * 5,
        )

    # ----------------------------------------------------------------- time

    @property
    def time_s(self) -> float:
        return self.steps * self.settings.time_step

    def step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            self.client.stepSimulation()
        self.steps += int(n)

    def reset(self, keep_object: bool = True) -> None:
        """Rebuild the scene as after construction (time 0); re-spawn the object at its spawn pose."""
        spawned = self.object
        self.object = None
        self._build()
        if keep_object and spawned is not None:
            self.spawn_object(spawned.shape, spawned.spawn_pose)

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:
            pass

    def __enter__(self) -> CellWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PybulletJointBackend:
    """The firmware emulator's view of the simulated arm (JointBackend protocol): joint angles
    in and position targets out; the limits are enforced by CellWorld.set_joint_targets."""

    def __init__(self, world: CellWorld) -> None:
        world._require_arm()
        self.world = world

    def joint_positions(self) -> np.ndarray:
        return self.world.joint_positions()

    def set_joint_targets(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        self.world.set_joint_targets(positions, velocities)

    @property
    def lower_limits(self) -> np.ndarray:
        return self.world.joint_lower.copy()

    @property
    def upper_limits(self) -> np.ndarray:
        return self.world.joint_upper.copy()


def _pose_parts(transform: Array) -> tuple[list[float], list[float]]:
    return list(map(float, transform[:3, 3])), list(map(float, matrix_to_quat(transform[:3, :3])))
