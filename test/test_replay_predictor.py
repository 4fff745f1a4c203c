"""Replay (b): a push recorded from the cell (trial format) replayed into a real predictor_node that
learns online from it, then predicts the held-out recorded push."""

import numpy as np
import pytest
from node_support import DATA, Listener, replay, start_node, stop_node

from push_interfaces.srv import PredictPush
from pushcell_common.launcher import find_executable
from pushcell_common.metrics import trajectory_errors
from pushcell_common.msg_conversions import pose_msg_to_vector, pose_stamped_msg, vector_to_pose_msg
from pushcell_common.trial_bag import read_trial

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def request_for(trial) -> PredictPush.Request:
    return PredictPush.Request(
        shape=trial.shape.to_msg(),
        initial_object_pose=vector_to_pose_msg(trial.object_poses[0]),
        finger_trajectory=[pose_stamped_msg(int(s), p) for s, p in zip(trial.finger_stamps_ns, trial.finger_poses)],
    )


def test_predictor_learns_from_a_replayed_push_and_predicts_the_other(ros_env):
    train, held_out = read_trial(DATA / "trial_1"), read_trial(DATA / "trial_2")
    log: list[str] = []
    node = start_node(
        [
            *find_executable("poe_predictor", "predictor_node"),
            "--ros-args",
            "-p",
            "online_learning:=true",
            "-p",
            "online_method:=poe",
            "-p",
            "online_still_steps:=5",
        ],
        ros_env,
        log,
    )
    listener = Listener(ros_env, "replay_predictor_test")
    try:
        client = listener.node.create_client(PredictPush, "/predictor/predict_push")
        assert client.wait_for_service(timeout_sec=60.0), "".join(log)
        replay(DATA / "trial_1", ros_env, ["/object/shape", "/finger/pose", "/object/pose"])
        listener.wait_for(lambda: any("learned online" in line for line in log), 60, "online learning")
        future = client.call_async(request_for(held_out))
        listener.wait_for(future.done, 120, "the prediction")
        response = future.result()
    finally:
        listener.close()
        stop_node(node)
    assert response.success, response.message + "".join(log[-10:])
    assert "online pushes learned: 1" in response.message
    predicted = np.array([pose_msg_to_vector(p.pose) for p in response.object_poses])
    assert predicted.shape == held_out.object_poses.shape
    errors = trajectory_errors(held_out.object_poses, predicted, held_out.shape)
    at_rest = trajectory_errors(
        held_out.object_poses, np.repeat(held_out.object_poses[:1], len(predicted), 0), held_out.shape
    )
    # One learned push: far better than predicting no motion, within a loose bound.
    assert at_rest["E_av"] > 0.3 and train.has_object_trajectory  # the held-out object moved
    assert errors["E_av"] < 0.5 * at_rest["E_av"], (errors["E_av"], at_rest["E_av"])
