"""Collision model: primitives, batch checks, incremental and binary local-path checks (Sec. 4.4.2.5)."""

import numpy as np
import pytest

from push_planner.collision import ArmCollisionModel, Box, katana_capsules, katana_collision_model, segment_distance
from push_planner.kinematics import katana_chain

CHAIN = katana_chain()
UP = np.array([0.0, -1.57, 1.57, 1.0, 0.0])  # finger about 0.15 m above the table


def test_box_signed_distance():
    box = Box(np.array([1.0, 0.0, 0.0]), np.array([0.1, 0.2, 0.3]))
    pts = np.array([[1.0, 0.0, 0.0], [1.3, 0.0, 0.0], [1.0, 0.0, 0.5], [1.2, 0.3, 0.0], [1.05, 0.0, 0.0]])
    assert box.signed_distance(pts) == pytest.approx([-0.1, 0.2, 0.2, np.hypot(0.1, 0.1), -0.05])
    rotated = Box(np.zeros(3), np.array([0.1, 0.2, 0.3]), rotation=np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]))
    assert rotated.signed_distance(np.array([[0.0, 0.15, 0.0]])) == pytest.approx([0.05])


def test_bad_boxes_are_refused():
    with pytest.raises(ValueError, match="half extents must be > 0"):
        Box(np.zeros(3), np.array([0.1, 0.0, 0.1]))
    with pytest.raises(ValueError, match="6 numbers per box"):
        Box.from_flat([0.0, 0.1, 0.2])
    assert len(Box.from_flat([0, 0.3, 0.1, 0.05, 0.05, 0.1] * 2)) == 2


def test_segment_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    p0, p1, q0, q1 = rng.normal(size=(4, 100, 3))
    p1[:10] = p0[:10]  # degenerate segments (points)
    d = segment_distance(p0, p1, q0, q1)
    s = np.linspace(0.0, 1.0, 201)
    pa = p0[:, None] + (p1 - p0)[:, None] * s[:, None]
    qa = q0[:, None] + (q1 - q0)[:, None] * s[:, None]
    brute = np.linalg.norm(pa[:, :, None] - qa[:, None, :], axis=-1).min(axis=(1, 2))
    assert np.all(d <= brute + 1e-12)
    assert np.abs(d - brute).max() < 5e-3


def test_table_and_box_clearance():
    capsules, _ = katana_capsules()
    table_only = ArmCollisionModel(CHAIN, capsules, [], 0.0, [])
    model = katana_collision_model(CHAIN, [])
    tip_z = CHAIN.forward_kinematics(UP)[2, 3]
    # The lowest point of the arm at UP is the finger sphere; the wrist is 64 mm from the upper arm.
    assert table_only.clearance(UP) == pytest.approx(tip_z - 0.015, abs=1e-9)
    assert model.clearance(UP) == pytest.approx(0.0641, abs=1e-3)
    assert model.is_free(UP)
    down = np.array([0.0, 0.3, 0.5, 0.5, 0.0])  # arm pushed into the table
    assert model.clearance(down) < 0 and not model.is_free(down)
    tip = CHAIN.forward_kinematics(UP)[:3, 3]
    boxed = ArmCollisionModel(CHAIN, capsules, [Box(tip + np.array([0.0, 0.0, -0.05]), np.array([0.03, 0.03, 0.02]))])
    # Sphere bottom at tip - 0.015, box top at tip - 0.03: 15 mm gap.
    assert boxed.clearance(UP) == pytest.approx(0.015, abs=1e-6)
    assert boxed.is_free(UP, skin=0.01) and not boxed.is_free(UP, skin=0.02)


def test_self_collision_of_the_finger_with_the_base():
    model = katana_collision_model(CHAIN, [], table_height=None)
    folded = np.array([0.0, -2.1, 2.2218, 2.0281, 0.0])
    assert model.clearance(folded) < model.clearance(UP)


def test_batch_checks_equal_single_checks():
    model = katana_collision_model(CHAIN, [Box(np.array([0.0, 0.35, 0.1]), np.array([0.05, 0.05, 0.1]))])
    q = np.random.default_rng(1).uniform(CHAIN.lower, CHAIN.upper, (60, 5))
    batch = model.clearance(q)
    single = np.array([model.clearance(x) for x in q])
    assert batch == pytest.approx(single)
    assert model.is_free(q).tolist() == [bool(model.is_free(x)) for x in q]
    assert model.clearance(q.reshape(3, 20, 5)).shape == (3, 20)


def test_non_finite_or_out_of_limit_configurations_are_not_free():
    model = katana_collision_model(CHAIN, [])
    assert not model.is_free(np.array([np.nan, 0, 0, 0, 0]))
    assert not model.is_free(np.array([0.0, 1.0, 0.5, 0.0, 0.0]))


def test_incremental_and_binary_local_paths_agree():
    box = Box(np.array([0.0, 0.3, 0.25]), np.array([0.04, 0.04, 0.04]))
    model = katana_collision_model(CHAIN, [box])
    rng = np.random.default_rng(2)
    a = rng.uniform(CHAIN.lower, CHAIN.upper, (80, 5))
    b = rng.uniform(CHAIN.lower, CHAIN.upper, (80, 5))
    ok = model.is_free(a) & model.is_free(b)
    a, b = a[ok], b[ok]
    batch = model.edges_free(a, b)
    for x, y, expected in zip(a, b, batch):
        assert model.segment_free(x, y, "incremental") == expected
        assert model.segment_free(x, y, "binary") == expected
    assert batch.any() and not batch.all()
    with pytest.raises(ValueError, match="unknown local-path method"):
        model.segment_free(a[0], b[0], "sideways")


def test_local_path_step_bounds_the_workspace_motion():
    model = katana_collision_model(CHAIN, [])
    rng = np.random.default_rng(3)
    a = rng.uniform(CHAIN.lower, CHAIN.upper, (30, 5))
    b = rng.uniform(CHAIN.lower, CHAIN.upper, (30, 5))
    steps = model.steps_for(a, b, 0.02)
    for x, y, n in zip(a, b, steps):
        t = np.linspace(0.0, 1.0, 8 * n + 1)
        seg = model.segments(x + (y - x) * t[:, None])
        move = np.linalg.norm(np.diff(seg, axis=0), axis=-1).max(axis=(1, 2))
        # Motion over one step (8 sub-samples) never exceeds the bound.
        per_step = np.add.reduceat(move, np.arange(0, 8 * n, 8))
        assert per_step.max() <= 0.02 + 1e-9
