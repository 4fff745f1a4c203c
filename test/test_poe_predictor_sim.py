"""PoE prediction of simulated pushes (sim_bridge, pybullet): a model learned from pushes of one scenario
predicts held-out pushes of it open loop with E_av below a stated bound."""

import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.slow

# Stated bound on the mean E_av (Eq. 5.27) of held-out pushes, for 30 training pushes of the
# standard polyflap, scenario "front_orthogonal" (measured: poe 0.23, global 0.26). No motion gives E_av = 1.
E_AV_BOUND = 0.4


@pytest.fixture(scope="module")
def sim_trials(tmp_path_factory):
    pytest.importorskip("sim_bridge")
    from ament_index_python.packages import get_package_share_directory

    from pushcell_common.trial_bag import load_trials

    shape = f"{get_package_share_directory('sim_bridge')}/config/standard_polyflap.yaml"
    out = tmp_path_factory.mktemp("sim") / "pushes"
    cmd = [sys.executable, "-m", "pushcell_common.cli", "sim", "pushes", "--shape", str(shape)]
    cmd += ["--scenario", "front_orthogonal", "--count", "36", "--seed", "3", "--out", str(out), "--jobs", "2"]
    env = {**os.environ, "AMENT_PREFIX_PATH": os.environ.get("AMENT_PREFIX_PATH") or sys.prefix}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    return load_trials(out, use_cache=False)


def test_poe_predicts_held_out_simulated_pushes(sim_trials):
    from poe_predictor.methods import make_predictor
    from poe_predictor.metrics import trajectory_errors

    train, test = sim_trials[:30], sim_trials[30:]
    moving = [t for t in test if np.linalg.norm(t.object_poses[-1, :3] - t.object_poses[0, :3]) > 0.01]
    assert len(moving) >= 3
    errors = {}
    for method in ("poe", "global"):
        model = make_predictor(method).fit(train)
        e = []
        for trial in moving:
            p = model.predict(trial.shape, trial.object_poses[0], trial.finger_stamps_ns, trial.finger_poses)
            e.append(trajectory_errors(trial.object_poses, p.object_poses, trial.shape, num_points=300)["E_av"])
        errors[method] = float(np.mean(e))
    print("E_av on held-out simulated pushes:", errors)
    assert errors["poe"] < E_AV_BOUND, errors
    assert errors["global"] < E_AV_BOUND, errors
