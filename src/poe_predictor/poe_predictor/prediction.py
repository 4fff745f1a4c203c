"""The result of a push prediction and the protocol every predictor implements (see the package contract)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import Trial


@dataclass
class Prediction:
    """Predicted object poses (T, 7) at the finger stamps, the first the initial pose."""

    object_poses: np.ndarray
    log_densities: np.ndarray  # (T,) log density of each predicted step; first = 0.0 (NaN where a method has none)
    modes: list[tuple[float, np.ndarray]] = field(default_factory=list)  # (weight, (T,7)) alternatives


# One push to predict: (shape, initial object pose (7,), finger stamps (T,) ns, finger poses (T, 7)),
# the arguments of predict(); predict_many takes a list of them.
PushInput = tuple[ObjectShape, np.ndarray, np.ndarray, np.ndarray]


class PushPredictor(Protocol):
    method: str

    def fit(self, trials: list[Trial]) -> PushPredictor: ...

    def predict(
        self,
        shape: ObjectShape,
        initial_object_pose: np.ndarray,
        finger_stamps_ns: np.ndarray,
        finger_poses: np.ndarray,
        *,
        num_modes: int = 0,
        allow_other_kind: bool = False,
    ) -> Prediction: ...

    def get_state(self) -> tuple[dict[str, np.ndarray], dict]: ...

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], meta: dict) -> PushPredictor: ...


def predict_trials(predictor: PushPredictor, trials: list[Trial], allow_other_kind: bool = False) -> list[Prediction]:
    """The trials' predictions, open loop from each one's initial pose, shape and finger
    trajectory (nothing else): by the predictor's predict_many where it has one (the rollouts side
    by side, each the same as predict's: lockstep module), else by predict, trial by trial."""
    pushes = [(t.shape, t.object_poses[0], t.finger_stamps_ns, t.finger_poses) for t in trials]
    if hasattr(predictor, "predict_many"):
        return predictor.predict_many(pushes, allow_other_kind=allow_other_kind)
    return [predictor.predict(*push, allow_other_kind=allow_other_kind) for push in pushes]


class PredictionInputError(ValueError):
    """A prediction request that cannot be served; the message names the problem."""


def check_shape_kind(model_kind: str, shape: ObjectShape, allow_other_kind: bool = False) -> None:
    """Refuse a request for another kind of object than the model learned (a box for a polyflap
    model) unless the caller asks for that transfer (allow_other_kind, the shape-extrapolation
    experiment of thesis Sec. 5.4.3.1: train on a polyflap, predict a box). Every expert's inputs
    are frames of the finger, the object and the ground, so the learned densities apply to any
    shape; the shape experts of the new shape use the learned kinds' distributions by part kind."""
    if shape.kind != model_kind and not allow_other_kind:
        raise PredictionInputError(
            f"shape: the model was learned for kind {model_kind!r}, the request is a {shape.kind!r}"
        )


def validate_push_request(
    shape: ObjectShape, initial_object_pose: np.ndarray, finger_stamps_ns: np.ndarray, finger_poses: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check a request (finite values, unit quaternions, non-empty strictly increasing stamps,
    matching lengths); returns (initial pose (7,), stamps (T,), finger poses (T,7)) with the
    quaternions normalised. Raises PredictionInputError naming the problem."""
    from pushcell_common.rigid_body import is_unit_quaternion

    if not isinstance(shape, ObjectShape):
        raise PredictionInputError(f"shape: expected an ObjectShape, got {type(shape).__name__}")
    pose = np.asarray(initial_object_pose, dtype=float).reshape(-1)
    if pose.shape != (7,):
        raise PredictionInputError(f"initial_object_pose: expected 7 values, got {pose.size}")
    if not np.all(np.isfinite(pose)):
        raise PredictionInputError("initial_object_pose: not finite (NaN or inf)")
    if not is_unit_quaternion(pose[3:]):
        raise PredictionInputError(
            f"initial_object_pose: quaternion of norm {np.linalg.norm(pose[3:]):.6g} is not unit"
        )
    fingers = np.asarray(finger_poses, dtype=float)
    stamps = np.asarray(finger_stamps_ns).reshape(-1)
    if fingers.size == 0 or len(stamps) == 0:
        raise PredictionInputError("finger_trajectory: empty")
    if fingers.ndim != 2 or fingers.shape[1] != 7:
        raise PredictionInputError(f"finger_trajectory: expected (T, 7) poses, got shape {fingers.shape}")
    if len(stamps) != len(fingers):
        raise PredictionInputError(f"finger_trajectory: {len(stamps)} stamps for {len(fingers)} poses")
    if not np.all(np.isfinite(fingers)):
        raise PredictionInputError("finger_trajectory: pose values not finite (NaN or inf)")
    bad = np.flatnonzero(np.abs(np.linalg.norm(fingers[:, 3:], axis=1) - 1.0) > 1e-3)
    if len(bad):
        raise PredictionInputError(f"finger_trajectory: quaternion {int(bad[0])} is not unit")
    if len(stamps) > 1 and not np.all(np.diff(stamps.astype(np.int64)) > 0):
        raise PredictionInputError("finger_trajectory: stamps are not strictly increasing")
    pose = pose.copy()
    pose[3:] /= np.linalg.norm(pose[3:])
    fingers = fingers.copy()
    fingers[:, 3:] /= np.linalg.norm(fingers[:, 3:], axis=1, keepdims=True)
    return pose, stamps.astype(np.int64), fingers
