"""The baselines (LWPR, k-NN, simplified physics, physics_poe) on a few pushes simulated by
`pushcell sim pushes` (sim_bridge, real pybullet): learn from 8 pushes, predict 2 held out."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from poe_predictor.metrics import evaluate_predictions, evaluate_predictor
from poe_predictor.model_io import load_model, save_model
from poe_predictor.physics import PhysicsPoEPredictor, PhysicsPredictor
from poe_predictor.regression import KNNPredictor, LWPRPredictor
from pushcell_common.trial_bag import load_trials

PUSHCELL = Path(sys.executable).with_name("pushcell")


@pytest.fixture(scope="module")
def sim_trials(tmp_path_factory):
    shape = Path(sys.prefix) / "share/sim_bridge/config/standard_polyflap.yaml"  # linked by make setup
    if not shape.is_file():
        pytest.skip(f"sim_bridge is not installed (no {shape})")
    out = tmp_path_factory.mktemp("baselines_sim") / "pushes"
    cmd = [str(PUSHCELL), "sim", "pushes", "--shape", str(shape), "--scenario", "front_orthogonal"]
    cmd += ["--count", "10", "--seed", "5", "--out", str(out), "--jobs", "1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    if done.returncode != 0 and "invalid choice" in done.stderr:
        pytest.skip("pushcell sim pushes is not available")
    assert done.returncode == 0, done.stderr[-2000:]
    trials = load_trials(out)
    assert len(trials) == 10
    return trials[2:], trials[:2]


def static_e_av(trials):
    return evaluate_predictions(trials, [np.repeat(t.object_poses[:1], len(t.object_poses), axis=0) for t in trials])


@pytest.mark.slow
@pytest.mark.parametrize("cls", [LWPRPredictor, KNNPredictor])
def test_regression_beats_no_motion_on_held_out_sim_pushes(cls, sim_trials):
    train, test = sim_trials
    result = evaluate_predictor(cls().fit(train), test)
    floor = static_e_av(test)
    assert result["E_av"] < 0.75 * floor["E_av"], (result["E_av"], floor["E_av"])


@pytest.mark.slow
def test_physics_predicts_sim_pushes_without_learning(sim_trials):
    _, test = sim_trials
    result = evaluate_predictor(PhysicsPredictor(seed=0).fit([]), test[:1])
    assert result["E_av"] < 0.3, result  # measured 0.10-0.13 on front orthogonal pushes
    assert result["E_av"] < 0.5 * static_e_av(test[:1])["E_av"]


@pytest.mark.slow
def test_models_round_trip_through_model_files(sim_trials, tmp_path):
    train, test = sim_trials
    trial = test[0]
    args = (trial.shape, trial.object_poses[0], trial.finger_stamps_ns[:60], trial.finger_poses[:60])
    for predictor in (LWPRPredictor().fit(train), KNNPredictor().fit(train), PhysicsPoEPredictor().fit(train)):
        path = save_model(tmp_path / f"{predictor.method}.npz", predictor)
        loaded = load_model(path, expected_method=predictor.method, expected_shape_kind="polyflap")
        np.testing.assert_array_equal(loaded.predict(*args).object_poses, predictor.predict(*args).object_poses)
