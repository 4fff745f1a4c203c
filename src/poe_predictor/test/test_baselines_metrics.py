"""Metrics (Eqs. 5.25-5.28) and k-fold splits on known cases."""

import numpy as np
import pytest

from poe_predictor.cross_validation import k_fold_splits
from poe_predictor.metrics import (
    evaluate_predictions,
    sample_object_points,
    sample_volume,
    trajectory_errors,
)
from pushcell_common.rigid_body import matrix_to_quat, so3_exp
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import Trial

BOX = ObjectShape("box", (0.1, 0.06, 0.04), 0.2)


def straight_push(steps: int = 20, distance: float = 0.2) -> np.ndarray:
    poses = np.zeros((steps + 1, 7))
    poses[:, 0] = np.linspace(0.0, distance, steps + 1)
    poses[:, 2] = 0.02
    poses[:, 6] = 1.0
    return poses


def test_identity_prediction_has_zero_error():
    truth = straight_push()
    errs = trajectory_errors(truth, truth.copy(), BOX)
    assert errs["E_av"] == 0.0 and errs["E_f"] == 0.0
    assert np.all(errs["E_t"] == 0.0)


def test_pure_translation_offset_gives_that_error_and_normalises_by_range():
    truth = straight_push(steps=20, distance=0.2)
    pred = truth.copy()
    pred[:, 1] += 0.003  # predicted 3 mm to the side at every step
    errs = trajectory_errors(truth, pred, BOX, num_points=200, min_range=1e-6)
    np.testing.assert_allclose(errs["E_t"], 0.003, atol=1e-12)  # Eq. 5.25: every point 3 mm off
    np.testing.assert_allclose(errs["R_t"], np.linspace(0, 0.2, 21), atol=1e-12)  # Eq. 5.26
    expected_av = np.mean(0.003 / np.linspace(0, 0.2, 21)[1:])  # Eq. 5.27, K = 1
    assert errs["E_av"] == pytest.approx(expected_av)
    assert errs["E_f"] == pytest.approx(0.003 / 0.2)  # Eq. 5.28
    raw = trajectory_errors(truth, pred, BOX, normalise=False)
    assert raw["E_av"] == pytest.approx(0.003) and raw["E_f"] == pytest.approx(0.003)


def test_min_range_floor_applies_only_while_object_has_not_moved():
    truth = straight_push(steps=10, distance=0.1)
    truth[:5, 0] = 0.0  # at rest for the first steps
    pred = truth.copy()
    pred[:, 0] += 0.001
    errs = trajectory_errors(truth, pred, BOX, min_range=0.01)
    r = errs["R_t"]
    np.testing.assert_allclose(errs["ratio_t"], 0.001 / np.maximum(r, 0.01))
    assert errs["steps_below_min_range"] == 4


def test_rotation_error_matches_mean_point_displacement():
    truth = straight_push(steps=1, distance=0.0)
    pred = truth.copy()
    angle = 0.2
    pred[1, 3:7] = matrix_to_quat(so3_exp(np.array([0.0, 0.0, angle])))
    errs = trajectory_errors(truth, pred, BOX, num_points=500, seed=3, normalise=False)
    pts = sample_object_points(BOX, 500, seed=3)
    expected = np.mean(2 * np.sin(angle / 2) * np.linalg.norm(pts[:, :2], axis=1))
    assert errs["E_f"] == pytest.approx(expected)


def test_points_lie_on_or_in_shape_and_are_seeded():
    shape = ObjectShape.standard_polyflap()
    surface = sample_object_points(shape, 300, seed=1)
    np.testing.assert_allclose(shape.signed_distance(surface), 0.0, atol=1e-9)
    volume = sample_volume(shape, 300, np.random.default_rng(1))
    assert np.all(shape.signed_distance(volume) <= 1e-12)
    np.testing.assert_array_equal(surface, sample_object_points(shape, 300, seed=1))
    assert not np.array_equal(surface, sample_object_points(shape, 300, seed=2))


def test_evaluate_predictions_averages_over_pushes():
    truth = straight_push()
    trial = Trial(BOX, np.arange(len(truth)) * 66_666_667, truth, np.arange(len(truth)) * 66_666_667, truth, "a")
    off = truth.copy()
    off[:, 1] += 0.01
    result = evaluate_predictions([trial, trial], [truth, off], min_range=1e-6)
    single = trajectory_errors(truth, off, BOX, min_range=1e-6)
    assert result["trials"] == 2
    assert result["E_av"] == pytest.approx(single["E_av"] / 2)
    assert result["E_f"] == pytest.approx(single["E_f"] / 2)


def test_bad_poses_are_rejected_with_reason():
    truth = straight_push()
    bad = truth.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        trajectory_errors(truth, bad, BOX)
    with pytest.raises(ValueError, match="shape"):
        trajectory_errors(truth, truth[:-1], BOX)
    bad = truth.copy()
    bad[2, 3:7] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(ValueError, match="unit"):
        trajectory_errors(truth, bad, BOX)


@pytest.mark.parametrize(("n", "k"), [(10, 10), (23, 5), (7, 2)])
def test_k_fold_splits_are_disjoint_and_cover(n, k):
    splits = k_fold_splits(n, k, seed=4)
    assert len(splits) == k
    tests = np.concatenate([test for _, test in splits])
    np.testing.assert_array_equal(np.sort(tests), np.arange(n))  # every trial tested exactly once
    for train, test in splits:
        assert not set(train) & set(test)
        np.testing.assert_array_equal(np.sort(np.concatenate([train, test])), np.arange(n))
        assert abs(len(test) - n / k) < 1
    again = k_fold_splits(n, k, seed=4)
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(splits, again))
    other = k_fold_splits(n, k, seed=5)
    assert not all(np.array_equal(a[1], b[1]) for a, b in zip(splits, other))


def test_k_fold_rejects_bad_k():
    with pytest.raises(ValueError, match="k"):
        k_fold_splits(5, 6, seed=0)
    with pytest.raises(ValueError, match="n_trials"):
        k_fold_splits(1, 2, seed=0)
