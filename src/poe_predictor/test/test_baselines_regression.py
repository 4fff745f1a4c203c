"""LWPR and k-NN regression predictors (Eq. 5.29) on small synthetic pushes."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from pushcell_common.shapes import ObjectShape

sys.path.insert(0, str(Path(__file__).parent))  # --import-mode=importlib: make the helper module importable
from test_baselines_data import BOX, box_pushes, static_errors  # noqa: E402

from poe_predictor import representation as rep
from poe_predictor.metrics import evaluate_predictor
from poe_predictor.prediction import PredictionInputError
from poe_predictor.regression import KNNPredictor, LWPRPredictor, _input_scales, regression_inputs, training_pairs

E_AV_BOUND = 0.15  # held-out normalised average error (measured about 0.04 for both)


@pytest.fixture(scope="module")
def pushes():
    trials = box_pushes(24, seed=0)
    return trials[4:], trials[:4]


@pytest.fixture(scope="module")
def fitted(pushes):
    train, _ = pushes
    return {"knn": KNNPredictor().fit(train), "lwpr": LWPRPredictor().fit(train)}


def test_training_pairs_are_the_eq_5_29_vectors_of_the_contact_phase(pushes):
    train, _ = pushes
    x, y, kinds = training_pairs(train[:1])
    trial = train[0]
    a, b = rep.as_matrices(trial.finger_poses), rep.as_matrices(trial.object_poses)
    start = rep.split_contact_phase(trial)
    assert x.shape == (len(a) - 1 - start, 18) and y.shape == (len(x), 6) and kinds == ["box"]
    np.testing.assert_allclose(x[0], regression_inputs(a[start], a[start + 1], b[start]), atol=1e-12)
    motion = np.linalg.inv(b[start]) @ b[start + 1]
    np.testing.assert_allclose(rep.vector6_to_transform(y[0]), motion, atol=1e-12)


@pytest.mark.parametrize("method", ["knn", "lwpr"])
def test_rolls_out_a_trial_open_loop(method, fitted, pushes):
    _, test = pushes
    trial = test[0]
    pred = fitted[method].predict(trial.shape, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses)
    poses = pred.object_poses
    assert poses.shape == trial.object_poses.shape
    np.testing.assert_allclose(poses[0], trial.object_poses[0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(poses[:, 3:], axis=1), 1.0, atol=1e-9)
    assert pred.log_densities[0] == 0.0 and np.all(np.isnan(pred.log_densities[1:]))
    # Approach phase: the object rests until the finger touches it.
    touch = rep.split_contact_phase(trial)
    np.testing.assert_allclose(poses[: touch + 1], np.repeat(poses[:1], touch + 1, axis=0), atol=1e-12)
    assert np.linalg.norm(poses[-1, :3] - poses[0, :3]) > 0.05  # and is pushed afterwards


@pytest.mark.parametrize("method", ["knn", "lwpr"])
def test_held_out_pushes_are_predicted_within_bound(method, fitted, pushes):
    _, test = pushes
    result = evaluate_predictor(fitted[method], test)
    floor = static_errors(test)
    assert result["trials"] == 4
    assert result["E_av"] < E_AV_BOUND, result
    assert result["E_av"] < 0.25 * floor["E_av"] and result["E_f"] < 0.25 * floor["E_f"]


def test_lwpr_improves_with_more_pushes(pushes):
    # Against the mean over the ten disjoint pairs of training pushes: one pair alone may happen
    # to match the four test pushes (LWPR's few receptive fields vary a lot between pairs).
    train, test = pushes
    few = [evaluate_predictor(LWPRPredictor().fit(train[i : i + 2]), test) for i in range(0, len(train), 2)]
    many = evaluate_predictor(LWPRPredictor().fit(train), test)
    assert many["E_av"] < np.mean([f["E_av"] for f in few])
    assert many["E_f"] < np.mean([f["E_f"] for f in few])


@pytest.mark.parametrize("method", ["knn", "lwpr"])
def test_state_round_trip_gives_identical_predictions(method, fitted, pushes):
    _, test = pushes
    predictor = fitted[method]
    arrays, meta = predictor.get_state()
    assert meta["method"] == method and meta["shape_kind"] == "box"
    assert all(isinstance(v, np.ndarray) and v.dtype != object for v in arrays.values())
    restored = type(predictor).from_state({k: v.copy() for k, v in arrays.items()}, json.loads(json.dumps(meta)))
    trial = test[1]
    args = (trial.shape, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses)
    np.testing.assert_array_equal(restored.predict(*args).object_poses, predictor.predict(*args).object_poses)


def test_same_seed_same_prediction(pushes):
    train, test = pushes
    trial = test[2]
    args = (trial.shape, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses)
    a = LWPRPredictor(seed=3).fit(train[:8]).predict(*args).object_poses
    b = LWPRPredictor(seed=3).fit(train[:8]).predict(*args).object_poses
    np.testing.assert_array_equal(a, b)


def test_lwpr_partial_fit_learns_online(pushes):
    train, test = pushes
    online = LWPRPredictor(seed=0)
    for trial in train:
        online.partial_fit([trial])
    assert evaluate_predictor(online, test)["E_av"] < E_AV_BOUND


def test_bad_requests_fail_with_a_reason(fitted, pushes):
    _, test = pushes
    trial = test[0]
    predictor = fitted["knn"]
    bad = trial.finger_poses.copy()
    bad[5, 0] = np.nan
    with pytest.raises(PredictionInputError, match="finite"):
        predictor.predict(trial.shape, trial.object_poses[0], trial.finger_stamps_ns, bad)
    stamps = trial.finger_stamps_ns.copy()
    stamps[4] = stamps[3]
    with pytest.raises(PredictionInputError, match="increasing"):
        predictor.predict(trial.shape, trial.object_poses[0], stamps, trial.finger_poses)
    with pytest.raises(PredictionInputError, match="empty"):
        predictor.predict(trial.shape, trial.object_poses[0], np.zeros(0), np.zeros((0, 7)))
    with pytest.raises(PredictionInputError, match="unit"):
        predictor.predict(
            trial.shape, np.array([0, 0.35, 0.05, 0, 0, 0, 2.0]), trial.finger_stamps_ns, trial.finger_poses
        )
    with pytest.raises(PredictionInputError, match="kind"):
        predictor.predict(
            ObjectShape.standard_polyflap(), trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses
        )
    with pytest.raises(RuntimeError, match="before fit"):
        LWPRPredictor().predict(BOX, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses)
    with pytest.raises(ValueError, match="shape kinds"):
        KNNPredictor().fit([trial, _as_polyflap(trial)])


def _as_polyflap(trial):
    from pushcell_common.trial_bag import Trial

    return Trial(
        ObjectShape.standard_polyflap(),
        trial.finger_stamps_ns,
        trial.finger_poses,
        trial.object_stamps_ns,
        trial.object_poses,
        "polyflap",
    )


@pytest.mark.parametrize("weights", ["distance", "uniform"])
def test_knn_step_prediction_equals_scikit_learn(pushes, weights):
    train, _ = pushes
    predictor = KNNPredictor(weights=weights).fit(train)
    x, _, _ = training_pairs(train)
    rng = np.random.default_rng(0)
    queries = np.vstack([x[:3], x[3:40] + rng.normal(0.0, 0.002, (37, 18))])  # exact matches and others
    reference = predictor.model_.predict(queries / _input_scales())
    fast = np.array([predictor._regressor_predict(q) for q in queries])
    np.testing.assert_allclose(fast, reference, rtol=1e-12, atol=1e-15)
