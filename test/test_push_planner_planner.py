"""Path planner (Sec. 4.4.4): a path around an obstacle, dense re-check, profiling, bad input."""

import numpy as np
import pytest

from push_planner.bench import benchmark_cell, random_free_configurations, trajectory_collision_free
from push_planner.collision import Box, katana_collision_model
from push_planner.kinematics import katana_chain
from push_planner.planner import PathPlanner, PlannerConfig, path_length
from push_planner.trajectory import cubic_velocities, hermite_sample, min_jerk_position, profile_path

CHAIN = katana_chain()
# Finger to the left and to the right of the arm, a box between them in front of the base.
LEFT = np.array([0.9, -1.2, 1.4, 1.0, 0.0])
RIGHT = np.array([-0.9, -1.2, 1.4, 1.0, 0.0])
WALL = Box(np.array([0.0, 0.30, 0.10]), np.array([0.05, 0.05, 0.10]), name="wall")


def planner_with(obstacles, **config):
    model = katana_collision_model(CHAIN, obstacles)
    return PathPlanner(CHAIN, model, PlannerConfig(time_limit_s=30.0, **config)), model


def test_planned_path_around_an_obstacle_is_collision_free_and_starts_and_ends_where_asked():
    planner, model = planner_with([WALL])
    assert model.is_free(LEFT) and model.is_free(RIGHT)
    assert not model.edges_free(LEFT[None], RIGHT[None])[0], "the straight joint line must be blocked"
    result = planner.plan(LEFT, RIGHT, seed=1)
    assert result.success, result.message
    traj = result.trajectory
    assert traj.positions[0] == pytest.approx(LEFT, abs=1e-12)
    assert traj.positions[-1] == pytest.approx(RIGHT, abs=1e-12)
    assert traj.velocities[0] == pytest.approx(np.zeros(5)) and traj.velocities[-1] == pytest.approx(np.zeros(5))
    assert np.all(np.diff(traj.times) > 0)
    # Re-check the executed cubic Hermite motion at 1 mm without skin.
    assert trajectory_collision_free(model, traj, 0.001)
    assert path_length(result.path) > np.linalg.norm(RIGHT - LEFT)
    assert result.stats["direct"] == 0.0


def test_free_straight_line_is_taken_directly():
    planner, _ = planner_with([])
    a = np.array([0.2, -1.2, 1.4, 1.0, 0.0])
    b = np.array([0.5, -1.0, 1.2, 0.8, 0.5])
    result = planner.plan(a, b, duration=2.0)
    assert result.success and result.stats["direct"] == 1.0
    assert result.trajectory.duration == pytest.approx(2.0)
    assert path_length(result.path) == pytest.approx(np.linalg.norm(b - a))


def test_planning_is_deterministic_for_a_seed():
    planner, _ = planner_with([WALL])
    a = planner.plan(LEFT, RIGHT, seed=3)
    b = planner.plan(LEFT, RIGHT, seed=3)
    assert np.array_equal(a.path, b.path)


def test_random_queries_in_the_benchmark_cell():
    model = katana_collision_model(CHAIN, benchmark_cell())
    planner = PathPlanner(CHAIN, model, PlannerConfig(time_limit_s=30.0))
    rng = np.random.default_rng(5)
    starts = random_free_configurations(model, 6, rng)
    goals = random_free_configurations(model, 6, rng)
    for k, (a, b) in enumerate(zip(starts, goals)):
        r = planner.plan(a, b, seed=k)
        assert r.success, r.message
        assert trajectory_collision_free(model, r.trajectory, 0.002)


@pytest.mark.parametrize(
    ("start", "goal", "reason"),
    [
        ([np.nan, -1.2, 1.4, 1.0, 0.0], RIGHT, "NaN or infinite"),
        (LEFT, [np.inf, -1.2, 1.4, 1.0, 0.0], "NaN or infinite"),
        ([0.0, 1.0, 1.4, 1.0, 0.0], RIGHT, "outside the joint limits: katana_joint2"),
        ([0.0, 0.3, 0.5, 0.5, 0.0], RIGHT, "in collision"),
        (LEFT, [0.0, 0.1], "5 joint values"),
        (LEFT, [0.0, -1.2, 1.4, 1.0, 0.0], "in collision"),  # the goal inside the wall
    ],
)
def test_bad_requests_are_answered_with_a_reason(start, goal, reason):
    planner, _ = planner_with([WALL])
    result = planner.plan(np.asarray(start, dtype=float), np.asarray(goal, dtype=float))
    assert not result.success
    assert reason in result.message
    assert result.trajectory is None


def test_profiled_trajectory_follows_the_path_and_the_velocity_profile():
    path = np.array([[0.0, -1.0, 1.0, 0.5, 0.0], [0.5, -1.0, 1.0, 0.5, 0.0], [0.5, -0.5, 1.0, 0.5, 0.0]])
    traj = profile_path(path, 3.0)
    assert traj.times[0] == 0.0 and traj.times[-1] == pytest.approx(3.0)
    # Interior waypoint reached at the time of the minimum-jerk profile for s = 0.5.
    assert min_jerk_position(traj.times[1] / 3.0) == pytest.approx(0.5, abs=1e-3)
    pos, vel = hermite_sample(traj.times, traj.positions, traj.velocities, traj.times)
    assert pos == pytest.approx(traj.positions) and vel == pytest.approx(traj.velocities)


def test_cubic_velocities_differentiate_a_cubic_exactly():
    t = np.array([0.0, 0.3, 0.7, 1.2, 1.5, 2.1])
    x = (0.5 * t**3 - t**2 + 2 * t)[:, None]
    v = cubic_velocities(t, x)
    assert v[1:-1, 0] == pytest.approx((1.5 * t**2 - 2 * t + 2)[1:-1])


def test_profiled_motion_never_overshoots_its_waypoints():
    rng = np.random.default_rng(4)
    path = np.cumsum(rng.normal(0.0, 0.2, (12, 5)), axis=0)
    traj = profile_path(path, 4.0)
    for k in range(len(traj.times) - 1):
        t = np.linspace(traj.times[k], traj.times[k + 1], 50)
        q, _ = traj.sample(t)
        lo = np.minimum(traj.positions[k], traj.positions[k + 1]) - 1e-12
        hi = np.maximum(traj.positions[k], traj.positions[k + 1]) + 1e-12
        assert np.all((q >= lo) & (q <= hi))
