"""Camera rendering in a second process, so that physics, the firmware emulator and publishing
go on while pybullet's software renderer draws a frame (it holds the GIL for tens of ms).

The worker owns a visual copy of the cell (CellWorld with the arm, same URDF, same colours).
For each frame it receives the state captured at the frame's simulated time (arm joint angles,
object shape and body pose) and answers the rgb8 image. One frame is in flight at a time; a
frame that falls due while the worker is busy is dropped (like a camera whose driver is late).
"""

from __future__ import annotations

import multiprocessing
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class FrameRequest:
    stamp_ns: int
    joint_positions: list[float]
    shape: dict | None
    object_pose: list[list[float]] | None


def _worker(conn: Any, camera_kwargs: dict) -> None:
    from pushcell_common.shapes import ObjectShape
    from sim_bridge.camera import TableCamera
    from sim_bridge.world import CellWorld

    world = CellWorld(arm=True)
    camera = TableCamera(**camera_kwargs)
    current_shape: dict | None = None
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                break
            req: FrameRequest = msg
            world.reset_joints(np.asarray(req.joint_positions))
            if req.shape != current_shape:
                world.remove_object()
                if req.shape is not None:
                    world.spawn_object(ObjectShape.from_dict(req.shape), np.asarray(req.object_pose))
                current_shape = req.shape
            if req.shape is not None:
                world.set_object_pose(np.asarray(req.object_pose))
            conn.send((req.stamp_ns, camera.render(world)))
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        world.close()


class RenderWorker:
    """A rendering process: submit(world, stamp) when idle, poll() for finished frames."""

    def __init__(self, camera_kwargs: dict) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_worker, args=(child, camera_kwargs), daemon=True, name="sim-render")
        self._proc.start()
        child.close()
        self.busy = False
        self.dropped = 0

    def submit(self, world: Any, stamp_ns: int) -> bool:
        """Send the state of world for a frame at stamp_ns; False (dropped) when still busy."""
        if self.busy:
            self.dropped += 1
            return False
        obj = world.object
        self._conn.send(
            FrameRequest(
                stamp_ns,
                [float(v) for v in world.joint_positions()],
                None if obj is None else obj.shape.to_dict(),
                None if obj is None else world.object_pose().tolist(),
            )
        )
        self.busy = True
        return True

    def poll(self, timeout: float = 0.0) -> tuple[int, np.ndarray] | None:
        """A finished (stamp_ns, image) or None."""
        if self.busy and self._conn.poll(timeout):
            self.busy = False
            return self._conn.recv()
        return None

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(timeout=5)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5)
        self._conn.close()
