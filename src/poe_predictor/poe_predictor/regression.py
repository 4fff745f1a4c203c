"""Regression baselines of thesis Sec. 5.4.1.5: the function G of Eq. 5.29,

    G: T^{A_t,B_t}, T^{B_t,O}, T^{A_t,A_t+1} -> T^{B_t,B_t+1},

18-D input (three transforms, each a displacement and three Euler angles) and 6-D output (the
object's body-frame motion), learned by LWPR (the thesis's regressor, lwpr.py) or by
scikit-learn's k-nearest-neighbour regressor (an off-the-shelf reference).

Contact phases (Sec. 5.2.1): the quasi-static input cannot tell "approaching a resting object"
from "pushing it", so the approach and contact phases are split at the moment of touch. The
regressors learn from the contact phase only (steps from representation.split_contact_phase
on); in prediction the object stays where it is until the finger, moved to its next pose,
touches the object at its predicted pose (representation.touching_next); from then on every
step's motion is G's output (open loop, B_t+1 = B_t T^{B_t,B_t+1}).

Safeguard (deviation): the regressed 6-vector is clipped to the range of motions seen in
training, so that a regressor queried far outside its data cannot throw the object away in one
step; the thesis reports that regression predictions violate physics anyway (Sec. 5.4.2.2).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from sklearn.neighbors import KNeighborsRegressor

from poe_predictor import representation as rep
from poe_predictor.lwpr import LWPR
from poe_predictor.prediction import Prediction, check_shape_kind, validate_push_request
from pushcell_common import rigid_body as rb
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import Trial

Array = np.ndarray


def regression_inputs(finger_t: Array, finger_t1: Array, object_t: Array) -> Array:
    """The 18-D input of Eq. 5.29 for (..., 4, 4) poses: [T^{A_t,B_t}, T^{B_t,O}, T^{A_t,A_t+1}]."""
    a_inv = rb.transform_inverse(finger_t)
    # The three transforms side by side, converted in one call (scipy's per-call cost dominates a step).
    parts = np.stack([a_inv @ object_t, rb.transform_inverse(object_t), a_inv @ finger_t1], axis=-3)  # O = world
    vectors = rep.transform_to_vector6(parts)  # (..., 3, 6)
    return vectors.reshape(vectors.shape[:-2] + (18,))


def _single_kind(kinds: list[str]) -> str:
    if len(set(kinds)) != 1:
        raise ValueError(f"fit: trials of several shape kinds {sorted(set(kinds))}; learn one model per kind")
    return kinds[0]


def training_pairs(trials: list[Trial]) -> tuple[Array, Array, list[str]]:
    """(X (n, 18), Y (n, 6), shape kinds) from the contact phases of the trials (Eq. 5.29)."""
    xs, ys, kinds = [], [], []
    for trial in trials:
        if not trial.has_object_trajectory:
            raise ValueError(f"trial {trial.name!r}: /object/pose does not cover every finger stamp")
        if len(trial.finger_poses) < 2:
            continue
        a = rep.as_matrices(trial.finger_poses)
        b = rep.as_matrices(trial.object_poses)
        start = rep.split_contact_phase(trial.shape, a, b)
        feats = rep.quasi_static_features(a, b)
        x = np.concatenate([rep.transform_to_vector6(feats[k]) for k in ("a_b", "b_o", "a_a")], axis=-1)[start:]
        y = rep.transform_to_vector6(feats["b_b"])[start:]
        xs.append(x)
        ys.append(y)
        kinds.append(trial.shape.kind)
    if not xs or sum(len(x) for x in xs) == 0:
        raise ValueError("trials: no contact-phase steps to learn from")
    return np.concatenate(xs), np.concatenate(ys), sorted(set(kinds))


class _RegressionPredictor:
    """Open-loop rollout of a learned G (Eq. 5.29) with the approach/contact split."""

    method = ""

    def _regressor_predict(self, x: Array) -> Array:  # (18,) -> (6,)
        raise NotImplementedError

    def _check_fitted(self) -> None:
        if not hasattr(self, "y_min_"):
            raise RuntimeError(f"{type(self).__name__}: predict called before fit")

    def _remember_training(self, y: Array, kinds: list[str]) -> None:
        self.y_min_ = y.min(axis=0)
        self.y_max_ = y.max(axis=0)
        self.shape_kind_ = _single_kind(kinds)

    def predict(
        self,
        shape: ObjectShape,
        initial_object_pose: Array,
        finger_stamps_ns: Array,
        finger_poses: Array,
        *,
        num_modes: int = 0,
        allow_other_kind: bool = False,
    ) -> Prediction:
        """Predicted object poses (T,7) at the finger stamps, open loop from the initial pose."""
        self._check_fitted()
        pose0, _, fingers = validate_push_request(shape, initial_object_pose, finger_stamps_ns, finger_poses)
        check_shape_kind(self.shape_kind_, shape, allow_other_kind)
        a = rep.as_matrices(fingers)
        b = np.empty_like(a)
        b[0] = rb.pose_vector_to_matrix(pose0)
        in_contact = False
        for t in range(len(a) - 1):
            if not in_contact:
                in_contact = bool(rep.touching_next(shape, a[t + 1], b[t]))
            if not in_contact:  # approach phase: the object rests
                b[t + 1] = b[t]
                continue
            y = np.clip(self._regressor_predict(regression_inputs(a[t], a[t + 1], b[t])), self.y_min_, self.y_max_)
            b[t + 1] = b[t] @ rep.vector6_to_transform(y)
        poses = rb.matrix_to_pose_vector(b)
        log_densities = np.full(len(poses), np.nan)
        log_densities[0] = 0.0
        modes = [(1.0, poses.copy())] if num_modes > 0 else []
        return Prediction(object_poses=poses, log_densities=log_densities, modes=modes)

    def _base_meta(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "shape_kind": self.shape_kind_,
            "hyper_parameters": self.get_params(),
            "y_min": self.y_min_.tolist(),
            "y_max": self.y_max_.tolist(),
        }

    def _restore_base(self, meta: dict[str, Any]) -> None:
        if meta.get("method") != self.method:
            raise ValueError(f"model state: method {meta.get('method')!r} is not {self.method!r}")
        self.shape_kind_ = str(meta["shape_kind"])
        self.y_min_ = np.asarray(meta["y_min"], dtype=float)
        self.y_max_ = np.asarray(meta["y_max"], dtype=float)


# Input scales of the 18-D vector (metres for displacements, radians for angles): the expected
# range over which each input changes the outcome. The finger-object relation T^{A_t,B_t} and the
# finger's step T^{A_t,A_t+1} act at the millimetre scale; T^{B_t,O} (where the object stands on
# the homogeneous table) matters little, mostly through the object's tilt.
_A_B_SCALES = [0.01] * 3 + [0.5] * 3
_B_O_SCALES = [1.0] * 3 + [0.5] * 3
_A_A_SCALES = [0.002] * 3 + [0.05] * 3
_OUTPUT_SCALES = [0.002] * 3 + [0.02] * 3


def _input_scales() -> Array:
    """norm_in for LWPR and the k-NN metric: the expected range of each input (the LWPR
    library's advice, rather than the standard deviation)."""
    return np.array(_A_B_SCALES + _B_O_SCALES + _A_A_SCALES)


class LWPRPredictor(_RegressionPredictor):
    """Eq. 5.29 learned by LWPR. As in the thesis the (diagonal) distance metric is fixed by
    default (update_D=False) and initialised small-field for T^{A_t,B_t} (init_D_contact) and
    large-field for the other twelve inputs (init_D_other), in units of _input_scales()."""

    method = "lwpr"

    def __init__(
        self,
        init_D_contact: float = 1.0,
        init_D_other: float = 0.02,
        update_D: bool = False,
        w_gen: float = 0.2,
        n_passes: int = 1,
        init_alpha: float = 10.0,
        penalty: float = 1e-6,
        max_receptive_fields: int = 3000,
        seed: int = 0,
    ) -> None:
        self.init_D_contact = init_D_contact
        self.init_D_other = init_D_other
        self.update_D = update_D
        self.w_gen = w_gen
        self.n_passes = n_passes
        self.init_alpha = init_alpha
        self.penalty = penalty
        self.max_receptive_fields = max_receptive_fields
        self.seed = seed

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        return {
            "init_D_contact": self.init_D_contact,
            "init_D_other": self.init_D_other,
            "update_D": self.update_D,
            "w_gen": self.w_gen,
            "n_passes": self.n_passes,
            "init_alpha": self.init_alpha,
            "penalty": self.penalty,
            "max_receptive_fields": self.max_receptive_fields,
            "seed": self.seed,
        }

    def _make_lwpr(self) -> LWPR:
        init_d = np.array([self.init_D_contact] * 6 + [self.init_D_other] * 12)
        return LWPR(
            init_D=init_d,
            update_D=self.update_D,
            diag_only=True,
            init_alpha=self.init_alpha,
            penalty=self.penalty,
            w_gen=self.w_gen,
            norm_in=_input_scales(),
            norm_out=np.array(_OUTPUT_SCALES),
            n_passes=self.n_passes,
            max_receptive_fields=self.max_receptive_fields,
            seed=self.seed,
        )

    def fit(self, trials: list[Trial]) -> LWPRPredictor:
        x, y, kinds = training_pairs(list(trials))
        self.model_ = self._make_lwpr().fit(x, y)
        self._remember_training(y, kinds)
        return self

    def partial_fit(self, trials: list[Trial]) -> LWPRPredictor:
        """Online learning from more pushes (LWPR is incremental)."""
        x, y, kinds = training_pairs(list(trials))
        if not hasattr(self, "model_"):
            self.model_ = self._make_lwpr().partial_fit(x, y)
            self._remember_training(y, kinds)
        else:
            if _single_kind(kinds) != self.shape_kind_:
                raise ValueError(f"partial_fit: model learned for {self.shape_kind_!r}, trials are {kinds[0]!r}")
            self.model_.partial_fit(x, y)
            self.y_min_ = np.minimum(self.y_min_, y.min(axis=0))
            self.y_max_ = np.maximum(self.y_max_, y.max(axis=0))
        return self

    def _regressor_predict(self, x: Array) -> Array:
        return self.model_.predict(x[None])[0]

    def get_state(self) -> tuple[dict[str, Array], dict[str, Any]]:
        self._check_fitted()
        arrays, lwpr_meta = self.model_.get_state()
        meta = self._base_meta()
        meta["lwpr"] = lwpr_meta
        return {f"lwpr_{k}": v for k, v in arrays.items()}, meta

    @classmethod
    def from_state(cls, arrays: dict[str, Array], meta: dict[str, Any]) -> LWPRPredictor:
        predictor = cls(**meta["hyper_parameters"])
        lwpr_arrays = {k[len("lwpr_") :]: v for k, v in arrays.items() if k.startswith("lwpr_")}
        predictor.model_ = LWPR.from_state(lwpr_arrays, meta["lwpr"])
        predictor._restore_base(meta)
        return predictor


class KNNPredictor(_RegressionPredictor):
    """Eq. 5.29 learned by scikit-learn's KNeighborsRegressor on inputs scaled by _input_scales()
    (the same expected ranges LWPR uses). State = the training arrays; refitted on load."""

    method = "knn"

    def __init__(self, n_neighbors: int = 5, weights: str = "distance", seed: int = 0) -> None:
        self.n_neighbors = n_neighbors
        self.weights = weights
        self.seed = seed  # k-NN is deterministic; kept for the common constructor signature

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        return {"n_neighbors": self.n_neighbors, "weights": self.weights, "seed": self.seed}

    def _fit_arrays(self, x: Array, y: Array) -> None:
        if len(x) < 1:
            raise ValueError("trials: no contact-phase steps to learn from")
        self.x_train_ = np.asarray(x, dtype=float)
        self.y_train_ = np.asarray(y, dtype=float)
        k = int(min(self.n_neighbors, len(x)))
        scaled = self.x_train_ / _input_scales()
        self.model_ = KNeighborsRegressor(n_neighbors=k, weights=self.weights, algorithm="kd_tree").fit(
            scaled, self.y_train_
        )
        self.tree_ = cKDTree(scaled)  # the same neighbours, queried without scikit-learn's per-call checks

    def fit(self, trials: list[Trial]) -> KNNPredictor:
        x, y, kinds = training_pairs(list(trials))
        self._fit_arrays(x, y)
        self._remember_training(y, kinds)
        return self

    def _regressor_predict(self, x: Array) -> Array:
        """KNeighborsRegressor.predict for one query, on the k-d tree directly (its weighting:
        uniform, or 1/distance with exact matches alone if any)."""
        dist, idx = self.tree_.query(x / _input_scales(), k=[*range(1, self.model_.n_neighbors + 1)])
        if self.weights == "uniform":
            return self.y_train_[idx].mean(axis=0)
        if self.weights != "distance":
            return self.model_.predict((x / _input_scales())[None])[0]
        exact = dist == 0.0
        w = exact.astype(float) if exact.any() else 1.0 / dist
        return (self.y_train_[idx] * w[:, None]).sum(axis=0) / w.sum()

    def get_state(self) -> tuple[dict[str, Array], dict[str, Any]]:
        self._check_fitted()
        meta = self._base_meta()
        return {"knn_x": self.x_train_.copy(), "knn_y": self.y_train_.copy()}, meta

    @classmethod
    def from_state(cls, arrays: dict[str, Array], meta: dict[str, Any]) -> KNNPredictor:
        for name in ("knn_x", "knn_y"):
            if name not in arrays:
                raise ValueError(f"KNN state: missing array {name!r}")
        x, y = np.asarray(arrays["knn_x"], float), np.asarray(arrays["knn_y"], float)
        if x.ndim != 2 or x.shape[1] != 18 or y.shape != (len(x), 6):
            raise ValueError(f"KNN state: arrays of shapes {x.shape}, {y.shape}, expected (n, 18), (n, 6)")
        predictor = cls(**meta["hyper_parameters"])
        predictor._fit_arrays(x, y)
        predictor._restore_base(meta)
        return predictor
