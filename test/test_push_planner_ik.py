"""Velocity IK (DLS, Eqs. 4.43-4.53) and the DE inverse kinematics solver (Sec. 4.2.3.4)."""

import numpy as np
import pytest

from push_planner.collision import Box, katana_collision_model
from push_planner.ik import DifferentialEvolutionIK, DLSNewtonIK, damped_least_squares
from push_planner.kinematics import katana_chain, pose_error

CHAIN = katana_chain()
NOMINAL = 0.5 * (CHAIN.lower + CHAIN.upper)


def test_dls_matches_the_pseudo_inverse_away_from_singularities():
    q = np.array([0.3, -1.0, 1.2, 0.5, 0.2])
    jac = CHAIN.manipulator_jacobian(q)
    v = np.array([0.01, -0.02, 0.03, 0.0, 0.1, 0.0])
    expected = np.linalg.pinv(jac) @ v
    assert damped_least_squares(jac, v, damping=1e-8) == pytest.approx(expected, abs=1e-8)
    # Normal equations of Eq. 4.46 for a real damping.
    lam = 0.05
    direct = np.linalg.solve(jac.T @ jac + lam**2 * np.eye(5), jac.T @ v)
    assert damped_least_squares(jac, v, lam) == pytest.approx(direct, abs=1e-12)


def test_dls_stays_bounded_at_a_singular_configuration():
    q = np.zeros(5)  # the stretched reference configuration is singular (no velocity along +Y)
    jac = CHAIN.manipulator_jacobian(q)
    assert np.linalg.svd(jac, compute_uv=False).min() < 1e-12
    v = np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0])  # impossible: straight out along the arm
    for lam in (0.1, 0.01, 0.001):
        qd = damped_least_squares(jac, v, lam)
        assert np.all(np.isfinite(qd))
        assert np.linalg.norm(qd) <= np.linalg.norm(v) / (2 * lam) + 1e-12
    # Near (not at) the singularity the undamped inverse explodes, DLS does not.
    near = CHAIN.manipulator_jacobian(np.array([0.0, 0.0, 1e-6, 0.0, 0.0]))
    assert np.linalg.norm(np.linalg.pinv(near) @ v) > 1e3
    assert np.linalg.norm(damped_least_squares(near, v, 0.01)) <= np.linalg.norm(v) / 0.02


def test_dls_vectorised():
    q = np.random.default_rng(0).uniform(CHAIN.lower, CHAIN.upper, (7, 5))
    jac = CHAIN.manipulator_jacobian(q)
    v = np.random.default_rng(1).normal(size=(7, 6))
    batch = damped_least_squares(jac, v, 0.01)
    assert batch.shape == (7, 5)
    assert batch[3] == pytest.approx(damped_least_squares(jac[3], v[3], 0.01))


def test_de_ik_reaches_random_reachable_targets_from_the_nominal_seed():
    rng = np.random.default_rng(11)
    targets = rng.uniform(CHAIN.lower, CHAIN.upper, (40, 5))
    # A generous time limit: the round limit ends the search, so the result does not depend on CPU load.
    solver = DifferentialEvolutionIK(CHAIN, time_limit_s=10.0)
    for q in targets:
        goal = CHAIN.forward_kinematics(q)
        r = solver.solve(goal, seed_q=NOMINAL)
        assert r.success, r.message
        dp, dr = pose_error(CHAIN.forward_kinematics(r.q), goal)
        assert dp <= 1e-5 and dr <= 1e-4
        assert CHAIN.within_limits(r.q)


def test_de_ik_is_deterministic_for_a_seed():
    goal = CHAIN.forward_kinematics(np.array([1.0, -1.5, 1.0, 1.2, -2.0]))
    a = DifferentialEvolutionIK(CHAIN, seed=5, time_limit_s=10.0).solve(goal, seed_q=NOMINAL)
    b = DifferentialEvolutionIK(CHAIN, seed=5, time_limit_s=10.0).solve(goal, seed_q=NOMINAL)
    assert np.array_equal(a.q, b.q)


def test_de_ik_returns_the_best_reachable_pose_for_an_unreachable_orientation():
    # Position reachable, orientation not (the 5-DOF arm cannot roll the finger out of its plane).
    goal = CHAIN.forward_kinematics(np.array([0.2, -1.2, 1.4, 0.9, 0.0]))
    c, s = np.cos(0.5), np.sin(0.5)
    about_y = np.array([[c, 0.0, s, 0.0], [0.0, 1.0, 0.0, 0.0], [-s, 0.0, c, 0.0], [0.0, 0.0, 0.0, 1.0]])
    goal = goal @ about_y  # tilts the rod out of the vertical plane through the base: not reachable
    r = DifferentialEvolutionIK(CHAIN, max_rounds=6, time_limit_s=10.0).solve(goal, seed_q=NOMINAL)
    assert not r.success
    assert "best reachable pose" in r.message
    assert r.position_error > 0 or r.orientation_error > 1e-4
    dp, dr = pose_error(r.pose, goal)
    assert dp == pytest.approx(r.position_error) and dr == pytest.approx(r.orientation_error)
    assert np.isfinite(r.cost)


def test_de_ik_treats_collisions_as_hard_constraints():
    q_goal = np.array([0.0, -1.2, 1.6, 0.9, 0.0])
    goal = CHAIN.forward_kinematics(q_goal)
    # An obstacle around the forearm of the elbow-up solution.
    wrist = CHAIN.frame(q_goal, "wrist")[:3, 3]
    elbow = CHAIN.frame(q_goal, "elbow")[:3, 3]
    model = katana_collision_model(CHAIN, [Box(0.5 * (wrist + elbow), np.array([0.03, 0.03, 0.03]))])
    assert not model.is_free(q_goal)
    unconstrained = DifferentialEvolutionIK(CHAIN, time_limit_s=10.0).solve(goal, seed_q=q_goal)
    assert unconstrained.success and not model.is_free(unconstrained.q)
    constrained = DifferentialEvolutionIK(CHAIN, collision_free=model.is_free, max_rounds=6, time_limit_s=10.0).solve(
        goal, seed_q=q_goal
    )
    # Every returned configuration respects the hard constraint; the exact solution is blocked.
    assert model.is_free(constrained.q)
    assert not constrained.success
    assert "best reachable pose" in constrained.message


@pytest.mark.parametrize(
    ("goal", "message"),
    [
        (np.full((4, 4), np.nan), "NaN or infinite"),
        (np.eye(3), "4x4"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "proper rotation"),
    ],
)
def test_de_ik_refuses_malformed_goals(goal, message):
    with pytest.raises(ValueError, match=message):
        DifferentialEvolutionIK(CHAIN).solve(goal, seed_q=NOMINAL)


def test_dls_newton_baseline_converges_from_a_near_seed():
    q = np.array([0.4, -1.0, 1.0, 0.5, 0.3])
    r = DLSNewtonIK(CHAIN).solve(CHAIN.forward_kinematics(q), q + 0.05)
    assert r.success and r.position_error <= 1e-5


def test_rotation_error_is_the_log_map_including_half_turns():
    from push_planner.ik import _rotation_error
    from pushcell_common.rigid_body import so3_exp, so3_log

    rng = np.random.default_rng(3)
    axes = rng.normal(size=(20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0.0, 3.0, 19), [np.pi]])
    current = so3_exp(axes * angles[:, None])
    err = _rotation_error(current, np.eye(3))
    # goal R* R^T = R^T for goal I: its rotation vector is minus the current one (up to the pi ambiguity).
    assert np.allclose(err[:19], so3_log(np.swapaxes(current[:19], -1, -2)), atol=1e-9)
    assert np.allclose(so3_exp(err[19]), current[19].T, atol=1e-9)
