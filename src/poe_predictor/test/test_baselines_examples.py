"""The baselines on the three example trial bags written by an independent tool."""

from pathlib import Path

import numpy as np
import pytest

from poe_predictor.metrics import evaluate_predictions, evaluate_predictor
from poe_predictor.physics import PhysicsPredictor
from poe_predictor.regression import KNNPredictor, LWPRPredictor
from pushcell_common.trial_bag import load_trials

EXAMPLES = Path("/work/shared/examples/trial-bags")


@pytest.fixture(scope="module")
def examples():
    if not EXAMPLES.is_dir():
        pytest.skip(f"no example bags in {EXAMPLES}")
    trials = load_trials(EXAMPLES, use_cache=False)
    assert len(trials) == 3 and all(t.has_object_trajectory for t in trials)
    return trials


def no_motion(trials):
    return evaluate_predictions(trials, [np.repeat(t.object_poses[:1], len(t.object_poses), axis=0) for t in trials])


def test_physics_follows_an_example_push_without_learning(examples):
    trial = examples[1]  # the polyflap slides and turns
    result = evaluate_predictor(PhysicsPredictor(seed=0), [trial])
    assert result["E_av"] < 0.5 * no_motion([trial])["E_av"], result  # measured 0.15 against 0.74


@pytest.mark.parametrize("cls", [KNNPredictor, LWPRPredictor])
def test_regressors_reproduce_the_pushes_they_learned(cls, examples):
    predictor = cls().fit(examples)
    result = evaluate_predictor(predictor, examples)
    assert result["trials"] == 3
    assert result["E_av"] < 0.5 * no_motion(examples)["E_av"], result
