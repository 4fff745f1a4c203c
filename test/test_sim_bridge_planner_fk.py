"""The simulated arm (sim_bridge URDF in pybullet) and the planner kinematics agree: finger
frame A and tool flange at 20 random joint vectors to 1e-6 m."""

import numpy as np

from push_planner.kinematics import katana_chain
from sim_bridge.world import CellWorld


def test_pybullet_urdf_matches_planner_kinematics():
    chain = katana_chain()
    world = CellWorld(arm=True)
    c = world.client
    names = {c.getJointInfo(world.arm_id, j)[12].decode(): j for j in range(c.getNumJoints(world.arm_id))}
    rng = np.random.default_rng(2020)
    for q in rng.uniform(chain.lower, chain.upper, size=(20, 5)):
        for j, value in zip(world.joint_indices, q):
            c.resetJointState(world.arm_id, j, float(value))
        for frame in ("finger_tip", "tool_flange"):
            state = c.getLinkState(world.arm_id, names[frame], computeForwardKinematics=True)
            expected = chain.frame(q, frame)
            assert np.linalg.norm(np.array(state[4]) - expected[:3, 3]) < 1e-6, frame
            rot = np.array(c.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            if frame == "finger_tip":
                assert np.abs(rot - expected[:3, :3]).max() < 1e-6
                assert np.allclose(world.finger_pose(), expected, atol=1e-6)
    world.close()
