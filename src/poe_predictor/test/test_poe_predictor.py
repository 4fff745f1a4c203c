"""PoE predictors end to end on a generated push scenario: accuracy, model files, seeds, bad input, CLI.

The scenario is poe_predictor.synthetic_pushes (a sphere pushing a standard polyflap quasi-statically
in the plane: it slides and rotates); sim-data accuracy is in test/test_poe_predictor_sim.py.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from poe_predictor.methods import make_predictor, method_names, predictor_class
from poe_predictor.metrics import trajectory_errors
from poe_predictor.model_io import ModelFormatError, load_model, save_model
from poe_predictor.prediction import PredictionInputError
from poe_predictor.synthetic_pushes import generate_pushes
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import ExtraTopic, find_trial_bags, read_trial, typestore, write_trial

EXAMPLES = Path("/work/shared/examples/trial-bags")
PUSHCELL = [sys.executable, "-m", "pushcell_common.cli"]
POE_METHODS = ["poe", "poe_local", "global", "global_contact", "global_param", "poe_param"]
# Stated bound: E_av (Eq. 5.27) of a held-out push of the scenario. Predicting no motion at all
# gives E_av = 1 by construction; the learned models reach about 0.1-0.3 with 120 training pushes.
E_AV_BOUND = 0.45


@pytest.fixture(scope="module")
def train_trials():
    return generate_pushes(120, seed=11)


@pytest.fixture(scope="module")
def test_trials():
    trials = generate_pushes(8, seed=12)
    # Held-out pushes in which the object actually moves a few cm.
    moved = [t for t in trials if np.linalg.norm(t.object_poses[-1, :2] - t.object_poses[0, :2]) > 0.02]
    return moved[:4]


@pytest.fixture(scope="module")
def poe_model(train_trials):
    return make_predictor("poe").fit(train_trials)


def _predict(model, trial, **kw):
    return model.predict(trial.shape, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses, **kw)


def test_registry_names_every_method():
    assert method_names() == [
        "poe", "poe_local", "global", "global_contact", "global_param", "poe_param",
        "lwpr", "knn", "physics", "physics_poe",
    ]  # fmt: skip
    for name in POE_METHODS:
        assert predictor_class(name).method == name
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        predictor_class("nope")


def test_an_unknown_correction_motion_is_rejected_by_name(train_trials):
    with pytest.raises(ValueError, match="linear_correction_motion: expected one of"):
        make_predictor("poe", linear_correction_motion="tilt").fit(train_trials[:5])


def test_poe_predicts_held_out_pushes_below_the_bound(poe_model, test_trials):
    assert len(test_trials) >= 3
    errors, travels = [], []
    for trial in test_trials:
        prediction = _predict(poe_model, trial)
        assert prediction.object_poses.shape == trial.object_poses.shape
        assert np.allclose(prediction.object_poses[0], trial.object_poses[0])
        assert prediction.log_densities.shape == (len(trial.object_poses),)
        assert prediction.log_densities[0] == 0.0
        errors.append(trajectory_errors(trial.object_poses, prediction.object_poses, trial.shape)["E_av"])
        travels.append(np.linalg.norm(prediction.object_poses[-1, :2] - prediction.object_poses[0, :2]))
    # The predictions move the object (at-rest samples did not dominate the shape experts); one
    # held-out push (synthetic_12_0001, true travel 11.5 cm) is predicted as stuck by every local
    # expert variant (travel 1.1 cm with the thesis' inputs, 0.5 cm with the lever arm).
    assert sum(travel > 0.01 for travel in travels) >= len(travels) - 1, travels
    assert np.mean(errors) < E_AV_BOUND, errors


@pytest.mark.parametrize("method", ["poe_local", "global", "global_contact", "global_param", "poe_param"])
def test_every_poe_method_learns_the_scenario(method, train_trials, test_trials):
    model = make_predictor(method, generations=8).fit(train_trials[:60])
    trial = test_trials[0]
    e = trajectory_errors(trial.object_poses, _predict(model, trial).object_poses, trial.shape)["E_av"]
    assert e < 0.8, (method, e)


def test_pushes_predicted_side_by_side_are_those_predicted_one_by_one(poe_model, train_trials, test_trials):
    # predict_many runs the rollouts in lock step with one neighbour search per expert and step
    # for all of them; every row's conditional is the one of its own query, so nothing changes.
    pushes = [(t.shape, t.object_poses[0], t.finger_stamps_ns, t.finger_poses) for t in test_trials]
    short = test_trials[0]
    pushes.append((short.shape, short.object_poses[0], short.finger_stamps_ns[:25], short.finger_poses[:25]))
    for model in (poe_model, make_predictor("global_contact", generations=8).fit(train_trials[:60])):
        together = model.predict_many(pushes)
        assert len(together) == len(pushes)
        for push, prediction in zip(pushes, together):
            alone = model.predict(*push)
            assert np.array_equal(prediction.object_poses, alone.object_poses)
            assert np.array_equal(prediction.log_densities, alone.log_densities, equal_nan=True)
            assert prediction.modes == []
    assert poe_model.predict_many([]) == []
    bad = (short.shape, short.object_poses[0], short.finger_stamps_ns[::-1], short.finger_poses)
    with pytest.raises(PredictionInputError, match="strictly increasing"):
        poe_model.predict_many([pushes[0], bad])


def test_save_load_gives_identical_predictions(poe_model, test_trials, tmp_path):
    path = save_model(tmp_path / "model.npz", poe_model)
    loaded = load_model(path, expected_method="poe", expected_shape_kind="polyflap")
    trial = test_trials[0]
    a, b = _predict(poe_model, trial), _predict(loaded, trial)
    assert np.array_equal(a.object_poses, b.object_poses)
    assert np.array_equal(a.log_densities, b.log_densities)
    assert loaded.get_params() == poe_model.get_params()


@pytest.mark.parametrize(
    ("name", "value_before"),
    [
        ("local_inputs", "patch"),
        ("linear_correction_neighbours", 0),
        ("linear_correction_motion", "full"),
        ("global_origin", "body"),
    ],
)
def test_a_model_file_from_before_a_hyper_parameter_loads_with_the_behaviour_of_then(
    name, value_before, train_trials, test_trials, tmp_path
):
    # Model files written before local_inputs existed hold local experts of the thesis' 4-D
    # inputs, those from before linear_correction_neighbours an uncorrected global expert, those
    # from before linear_correction_motion a correction of the full motion, those from before
    # global_origin a global expert measuring from B's origin: they load with that behaviour, not
    # with today's default.
    from poe_predictor.model_io import META_KEY

    model = make_predictor("poe", generations=6, **{name: value_before}).fit(train_trials[:30])
    path = save_model(tmp_path / "model.npz", model)
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    document = json.loads(str(arrays.pop(META_KEY)))
    for params in (document["hyper_parameters"], document["meta"]["hyper_parameters"]):
        del params[name]
    with open(path, "wb") as f:
        np.savez(f, **arrays, **{META_KEY: np.array(json.dumps(document))})
    loaded = load_model(path, expected_method="poe")
    assert getattr(loaded, name) == value_before
    trial = test_trials[0]
    assert np.array_equal(_predict(loaded, trial).object_poses, _predict(model, trial).object_poses)


def test_same_seed_same_prediction_other_seed_may_differ(train_trials, test_trials):
    trial = test_trials[1]
    m1 = make_predictor("poe", seed=5).fit(train_trials[:60])
    m2 = make_predictor("poe", seed=5).fit(train_trials[:60])
    assert np.array_equal(_predict(m1, trial).object_poses, _predict(m2, trial).object_poses)


def test_modes_come_with_weights(poe_model, test_trials):
    trial = test_trials[0]
    prediction = _predict(poe_model, trial, num_modes=2)
    assert 1 <= len(prediction.modes) <= 2
    for weight, poses in prediction.modes:
        assert 0.0 <= weight <= 1.0
        assert poses.shape == trial.object_poses.shape
        assert np.allclose(poses[0], trial.object_poses[0])


def test_bad_requests_are_refused_with_the_reason(poe_model, test_trials):
    trial = test_trials[0]
    shape, pose, stamps, fingers = trial.shape, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses
    bad = fingers.copy()
    bad[3, 0] = np.nan
    with pytest.raises(PredictionInputError, match="not finite"):
        poe_model.predict(shape, pose, stamps, bad)
    bad = fingers.copy()
    bad[2, 3:] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(PredictionInputError, match="quaternion 2 is not unit"):
        poe_model.predict(shape, pose, stamps, bad)
    with pytest.raises(PredictionInputError, match="quaternion"):
        poe_model.predict(shape, np.r_[pose[:3], 0.0, 0.0, 0.5, 0.5], stamps, fingers)
    with pytest.raises(PredictionInputError, match="empty"):
        poe_model.predict(shape, pose, stamps[:0], fingers[:0])
    with pytest.raises(PredictionInputError, match="strictly increasing"):
        poe_model.predict(shape, pose, stamps[::-1], fingers)
    with pytest.raises(PredictionInputError, match="learned for kind 'polyflap'"):
        poe_model.predict(ObjectShape("box", (0.1, 0.1, 0.1), 0.1), pose, stamps, fingers)


def test_a_polyflap_model_predicts_a_box_only_when_asked(poe_model, train_trials):
    """Experiment 5 (Sec. 5.4.3.1): a polyflap model predicting a box, by explicit request only."""
    box = ObjectShape("box", (0.08, 0.08, 0.08), 0.1)
    trial = next(t for t in generate_pushes(6, seed=13, shape=box) if np.ptp(t.object_poses[:, 0]) > 0.02)
    with pytest.raises(PredictionInputError, match="learned for kind 'polyflap'"):
        _predict(poe_model, trial)
    knn = make_predictor("knn").fit(train_trials)
    assert np.all(np.isfinite(_predict(knn, trial, allow_other_kind=True).object_poses))
    poses = _predict(poe_model, trial, allow_other_kind=True).object_poses
    assert poses.shape == trial.object_poses.shape and np.all(np.isfinite(poses))
    finger_travel = trial.finger_poses[-1, :2] - trial.finger_poses[0, :2]
    moved = poses[-1, :2] - poses[0, :2]
    # The product of experts predicts the pushed box moving forward, the way the finger goes
    # (Fig. 5.18); the regression baselines need not (they often violate physics there).
    assert np.linalg.norm(moved) > 0.01
    assert moved @ finger_travel > 0.0


def test_corrupt_truncated_and_mismatched_model_files_are_refused(poe_model, tmp_path):
    path = save_model(tmp_path / "model.npz", poe_model)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFormatError, match=r"truncated\.npz: truncated or corrupt"):
        load_model(truncated)
    # A changed sample value: the checksum catches it.
    arrays = dict(np.load(path, allow_pickle=False))
    arrays["e0_z"] = arrays["e0_z"] + 1e-9
    tampered = tmp_path / "tampered.npz"
    np.savez(tampered, **arrays)
    with pytest.raises(ModelFormatError, match="checksum mismatch"):
        load_model(tampered)
    with pytest.raises(ModelFormatError, match="method 'poe', expected 'global'"):
        load_model(path, expected_method="global")
    with pytest.raises(ModelFormatError, match="shape kind 'polyflap', expected 'box'"):
        load_model(path, expected_shape_kind="box")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a model at all")
    with pytest.raises(ModelFormatError, match=r"garbage\.npz"):
        load_model(garbage)
    # Pickled objects are never loaded.
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, __meta__=np.array(json.dumps({"format": "x"})), obj=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ModelFormatError, match=r"pickled\.npz"):
        load_model(pickled)
    with pytest.raises(ModelFormatError, match="no such model file"):
        load_model(tmp_path / "missing.npz")


def _run(args, capsys=None):
    """The pushcell CLI: in-process when capsys is given (fast), else as a subprocess."""
    if capsys is None:
        return subprocess.run(PUSHCELL + args, capture_output=True, text=True, timeout=300)
    from pushcell_common.cli import main

    code = main(args)
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out.out, out.err)


@pytest.mark.slow
def test_cli_train_predict_evaluate_with_the_example_bags(train_trials, tmp_path, capsys):
    bags = tmp_path / "bags"
    for trial in train_trials[:30]:
        write_trial(bags / trial.name, trial)
    model = tmp_path / "model.npz"
    r = _run(["train", "--bags", str(bags), "--method", "poe", "--out", str(model)])
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["trials"] == 30

    # The example bags (an independent writer): read and predicted, one directory of them.
    out = tmp_path / "predicted"
    r = _run(["predict", "--model", str(model), "--bag", str(EXAMPLES), "--out", str(out)], capsys)
    assert r.returncode == 0, r.stderr
    for source in find_trial_bags(EXAMPLES):
        original = read_trial(source)
        predicted = read_trial(out / source.name)
        assert np.array_equal(predicted.object_stamps_ns, original.finger_stamps_ns)
        assert np.allclose(predicted.object_poses[0], original.object_poses[0])
        assert np.allclose(predicted.finger_poses, original.finger_poses)
        assert predicted.shape == original.shape

    r = _run(["evaluate", "--model", str(model), "--bags", str(EXAMPLES), "--points", "200", "--no-cache"], capsys)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["trials"] == 3 and np.isfinite(summary["E_av"]) and np.isfinite(summary["E_f"])

    # A single request bag holding only the initial object pose, with an extra topic copied through.
    store = typestore()
    request = train_trials[50]
    request_only = type(request)(
        shape=request.shape,
        finger_stamps_ns=request.finger_stamps_ns,
        finger_poses=request.finger_poses,
        object_stamps_ns=request.finger_stamps_ns[:1],
        object_poses=request.object_poses[:1],
        name="request",
    )
    note = store.types["std_msgs/msg/String"](data="copied through")
    extra = ExtraTopic("/notes", "std_msgs/msg/String", [(int(request.finger_stamps_ns[0]), note)])
    write_trial(tmp_path / "request", request_only, extra_topics=[extra])
    r = _run(
        ["predict", "--model", str(model), "--bag", str(tmp_path / "request"), "--out", str(tmp_path / "pred1")], capsys
    )
    assert r.returncode == 0, r.stderr
    predicted = read_trial(tmp_path / "pred1")
    assert predicted.has_object_trajectory
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "pred1"], default_typestore=store) as reader:
        notes = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages() if c.topic == "/notes"]
    assert notes == ["copied through"]

    # Bad input names the problem.
    r = _run(["train", "--bags", str(bags), "--method", "nope", "--out", str(tmp_path / "x.npz")], capsys)
    assert r.returncode == 2 and "unknown method 'nope'" in r.stderr
    (tmp_path / "broken.npz").write_bytes(b"\x00" * 10)
    r = _run(
        ["predict", "--model", str(tmp_path / "broken.npz"), "--bag", str(EXAMPLES), "--out", str(tmp_path / "o")],
        capsys,
    )
    assert r.returncode == 2 and "broken.npz" in r.stderr
