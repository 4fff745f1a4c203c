"""The live simulated cell (ROS-free): the arm world, the camera, the firmware emulator and the
schedule of what is due when, advanced in 10 ms quanta of simulated time.

Each quantum: the firmware emulator reads the serial link (poll) and runs its trajectory
executor to the current simulated time (tick, the 10 ms quantum of the Katana firmware), which
sets the joint position targets; then physics steps until the next quantum. sim_node publishes
what `advance` reports as due. Simulated time only grows (also across `reset`).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pushcell_common.rigid_body import Array
from pushcell_common.shapes import ObjectShape
from sim_bridge.camera import TableCamera
from sim_bridge.physics import NOMINAL, PhysicsSettings
from sim_bridge.pushes import resting_pose
from sim_bridge.world import JOINT_NAMES as JOINT_NAMES_DEFAULT
from sim_bridge.world import CellWorld, PybulletJointBackend

QUANTUM_S = 0.01  # Katana firmware trajectory time quantum (facts.md)
TRANSPORTS = ("pty", "tcp", "none")
__all__ = ["JOINT_NAMES_DEFAULT", "QUANTUM_S", "TRANSPORTS", "Due", "LiveCell", "LiveCellConfig"]


@dataclass
class LiveCellConfig:
    physics: PhysicsSettings = NOMINAL
    camera_width: int = 640
    camera_height: int = 480
    camera_rate: float = 15.0
    camera_noise_std: float = 0.0
    camera_blur_sigma: float = 0.0
    camera_seed: int = 0
    pose_rate: float = 30.0
    joint_state_rate: float = 50.0
    firmware_transport: str = "pty"
    firmware_host: str = "127.0.0.1"
    firmware_port: int = 0
    firmware_device_link: str = ""
    firmware_watchdog: bool = True
    render_process: bool = True
    object_shape: ObjectShape | None = field(default_factory=ObjectShape.standard_polyflap)
    object_pose: Array | None = None


@dataclass
class Due:
    """Which outputs are due after a quantum."""

    camera: bool = False
    poses: bool = False
    joint_states: bool = False


class _Rate:
    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz if rate_hz > 0 else float("inf")
        self.next = 0.0

    def due(self, now: float) -> bool:
        if now + 1e-9 >= self.next:
            self.next = max(self.next + self.period, now)
            return True
        return False


class LiveCell:
    """World + camera + firmware emulator, advanced quantum by quantum."""

    def __init__(self, config: LiveCellConfig) -> None:
        if config.firmware_transport not in TRANSPORTS:
            raise ValueError(f"firmware_transport: {config.firmware_transport!r} not one of {TRANSPORTS}")
        self.config = config
        self.world = CellWorld(config.physics, arm=True)
        self.camera = TableCamera(
            config.camera_width,
            config.camera_height,
            rate_hz=config.camera_rate,
            noise_std=config.camera_noise_std,
            blur_sigma=config.camera_blur_sigma,
            seed=config.camera_seed,
        )
        self.steps = 0
        self.renderer = None
        if config.render_process:
            from sim_bridge.render_worker import RenderWorker

            self.renderer = RenderWorker(
                dict(
                    width=config.camera_width,
                    height=config.camera_height,
                    rate_hz=config.camera_rate,
                    noise_std=config.camera_noise_std,
                    blur_sigma=config.camera_blur_sigma,
                    seed=config.camera_seed,
                )
            )
        self._rates = {
            "camera": _Rate(config.camera_rate),
            "poses": _Rate(config.pose_rate),
            "joint_states": _Rate(config.joint_state_rate),
        }
        self.transport: Any = None
        self.emulator: Any = None
        self.device = ""
        if config.firmware_transport != "none":
            self._open_firmware()
        if config.object_shape is not None:
            pose = config.object_pose
            if pose is None:
                pose = resting_pose(config.object_shape, 0.0, 0.35, 0.0)
            self.world.spawn_object(config.object_shape, pose)

    def _open_firmware(self) -> None:
        from sim_bridge import firmware_emulator as fw

        c = self.config
        if c.firmware_transport == "pty":
            self.transport, self.device = fw.open_pty_transport(c.firmware_device_link or None)
        else:
            self.transport, port = fw.open_tcp_transport(c.firmware_host, c.firmware_port)
            self.device = f"socket://{c.firmware_host}:{port}"
        self._make_emulator()

    def _make_emulator(self) -> None:
        from sim_bridge import firmware_emulator as fw

        kwargs: dict[str, Any] = {"initial_positions": self.world.joint_positions()}
        if "watchdog_s" in inspect.signature(fw.FirmwareEmulator).parameters and not self.config.firmware_watchdog:
            kwargs["watchdog_s"] = None
        self.emulator = fw.FirmwareEmulator(self.transport, PybulletJointBackend(self.world), **kwargs)

    @property
    def time_s(self) -> float:
        return self.steps * self.world.settings.time_step

    @property
    def stamp_ns(self) -> int:
        return round(self.time_s * 1e9)

    def advance(self) -> Due:
        """One 10 ms quantum: firmware poll + tick at the current time, physics to the next quantum."""
        if self.emulator is not None:
            self.emulator.poll()
            self.emulator.tick(self.time_s)
        dt = self.world.settings.time_step
        target = (round(self.time_s / QUANTUM_S) + 1) * QUANTUM_S
        while self.time_s + 1e-12 < target - dt / 2.0:
            self.world.step()
            self.steps += 1
        now = self.time_s
        return Due(**{name: rate.due(now) for name, rate in self._rates.items()})

    def reset(self) -> None:
        """Object back to its spawn pose, the arm where it is (the firmware keeps its setpoint)."""
        q = self.world.joint_positions()
        self.world.reset(keep_object=True)
        self.world.reset_joints(q)
        if self.emulator is not None:
            self.world.set_joint_targets(self.emulator.setpoint_positions(), np.zeros(5))

    def spawn(self, shape: ObjectShape, pose: Array) -> None:
        self.world.spawn_object(shape, pose)

    def render(self) -> np.ndarray:
        """An image of the current state, rendered here (blocking)."""
        return self.camera.render(self.world)

    def camera_frames(self, due: Due, wait: bool = False) -> list[tuple[int, np.ndarray]]:
        """Frames ready to publish, (stamp_ns, rgb8): rendered now (no render process) or the
        render process's finished frames. A due frame goes to the render process; if it is still
        busy the frame is dropped, or with wait=True (as fast as possible) its last frame is
        awaited first, so that no frame is lost."""
        if self.renderer is None:
            return [(self.stamp_ns, self.render())] if due.camera else []
        frames = []
        done = self.renderer.poll(None if (wait and due.camera) else 0.0)
        if done is not None:
            frames.append(done)
        if due.camera:
            self.renderer.submit(self.world, self.stamp_ns)
        return frames

    @property
    def dropped_frames(self) -> int:
        return 0 if self.renderer is None else self.renderer.dropped

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
        if self.transport is not None:
            try:
                self.transport.close()
            except Exception:
                pass
        self.world.close()
