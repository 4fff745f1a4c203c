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
    ) -> Prediction: ...

    def get_state(self) -> tuple[dict[str, np.ndarray], dict]: ...

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], meta: dict) -> PushPredictor: ...
