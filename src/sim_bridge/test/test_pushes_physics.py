"""Pushed objects behave as they should: slide, topple, yaw; same seed, same trial."""

import math
from dataclasses import replace

import numpy as np
import pytest

from pushcell_common.metrics import trajectory_errors
from pushcell_common.rigid_body import (
    pose_vector_to_matrix,
    rotation_angle,
    so3_exp,
    transform_inverse,
    transform_points,
)
from pushcell_common.shapes import ObjectShape
from sim_bridge.physics import NOMINAL, REALITY
from sim_bridge.pushes import (
    plan_contact_push,
    push_yaw_of,
    resting_pose,
    sample_trial,
    simulate_push,
    simulate_trial,
    turn_about_object,
)
from sim_bridge.scenarios import SCENARIOS, get_scenario
from sim_bridge.world import CellWorld


def _push(shape, face, height, lateral=0.0, angle=0.0, settings=NOMINAL):
    scenario = get_scenario("mixed")
    pose = resting_pose(shape, 0.0, 0.35, 0.0)
    plan = plan_contact_push(scenario, shape, pose, face, "orthogonal", height, lateral, angle, 0.25, 0.03)
    with CellWorld(settings) as world:
        result = simulate_push(world, shape, pose, plan)
    first = pose_vector_to_matrix(result.object_poses[0])
    last = pose_vector_to_matrix(result.object_poses[-1])
    tilt = math.degrees(math.acos(np.clip(last[2, 2], -1.0, 1.0)))
    yaw = math.degrees(math.atan2(last[1, 0], last[0, 0]))
    return result, first, last, tilt, yaw


def test_polyflap_pushed_low_and_centrally_slides():
    _, first, last, tilt, yaw = _push(ObjectShape.standard_polyflap(), "front", 0.2)
    moved = last[:3, 3] - first[:3, 3]
    assert moved[1] > 0.12, moved  # slid forward along the push (+y)
    assert abs(moved[0]) < 0.03 and abs(moved[2]) < 0.002
    assert tilt < 5.0 and abs(yaw) < 10.0, (tilt, yaw)
    # It starts at rest on its bottom flange: body origin at z = thickness.
    assert abs(first[2, 3] - 0.004) < 2e-4


def test_polyflap_pushed_high_on_its_upright_flange_topples():
    _, first, last, tilt, _yaw = _push(ObjectShape.standard_polyflap(), "back", 0.85)
    assert tilt > 70.0, tilt  # fell over the hinge onto its upright flange
    assert np.linalg.norm(last[:2, 3] - first[:2, 3]) < 0.05


def test_box_pushed_off_centre_yaws():
    box = ObjectShape("box", (0.08, 0.08, 0.08), 0.1)
    _, _, _, tilt_c, yaw_c = _push(box, "side", 0.3, lateral=0.0)
    assert tilt_c < 5.0
    _, first, last, tilt, yaw = _push(box, "side", 0.3, lateral=0.75)
    assert abs(yaw) > 15.0 and tilt < 5.0, (yaw, tilt)
    assert abs(yaw_c) < 5.0  # the central push does not
    assert np.linalg.norm(last[:2, 3] - first[:2, 3]) > 0.05


def test_same_seed_gives_identical_trials_and_other_seeds_differ():
    shape = ObjectShape.standard_polyflap()
    scenario = get_scenario("mixed")
    a = simulate_trial(sample_trial(scenario, shape, 5, 3))
    b = simulate_trial(sample_trial(scenario, shape, 5, 3))
    assert np.array_equal(a.finger_poses, b.finger_poses) and np.array_equal(a.object_poses, b.object_poses)
    # Trial 3 computed after other trials in a reused world (as a batch worker does) is the same.
    with CellWorld() as world:
        for i in (0, 1):
            spec = sample_trial(scenario, shape, 5, i)
            simulate_push(world, spec.shape, spec.object_pose, spec.plan)
        spec = sample_trial(scenario, shape, 5, 3)
        c = simulate_push(world, spec.shape, spec.object_pose, spec.plan)
    assert np.array_equal(a.object_poses, c.object_poses)
    d = sample_trial(scenario, shape, 6, 3)
    assert not np.allclose(d.object_pose, sample_trial(scenario, shape, 5, 3).object_pose)


def test_trial_timing_and_finger_follows_plan_exactly():
    spec = sample_trial(get_scenario("mixed"), ObjectShape.standard_polyflap(), 1, 0)
    trial = simulate_trial(spec)
    assert len(trial.finger_poses) == 151
    assert np.all(np.abs(np.diff(trial.finger_stamps_ns) - 1e9 / 15) <= 1)
    times = trial.times_s
    planned = np.array([spec.plan.position_at(t) for t in times])
    # Kinematic control: the sampled finger is on the planned path (to a few micrometres).
    assert np.abs(trial.finger_poses[:, :3] - planned).max() < 2e-5
    path = np.linalg.norm(trial.finger_poses[-1, :3] - trial.finger_poses[0, :3])
    assert 0.2 < path < 0.33


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_samples_clear_pushes(name):
    base = ObjectShape("box", (0.08, 0.08, 0.08), 0.1) if name == "box" else ObjectShape.standard_polyflap()
    scenario = get_scenario(name)
    shapes = set()
    for i in range(15):
        spec = sample_trial(scenario, base, 11, i)
        assert spec.plan.start[2] > 0.015
        assert 0.07 < np.linalg.norm(spec.plan.end - spec.plan.start) < 0.3
        shapes.add(spec.shape.dimensions)
    assert len(shapes) == (1 if scenario.shape_variation in (None, "box") else 15)
    with pytest.raises(ValueError, match="scenario"):
        get_scenario("nope")
    if name == "mixed":  # polyflap faces map to the box's sides; downward pushes need a polyflap
        box = ObjectShape("box", (0.08, 0.08, 0.08), 0.1)
        assert sample_trial(scenario, box, 1, 0).plan.info["face"] == "side"
        with pytest.raises(ValueError, match="downward"):
            sample_trial(get_scenario("downward"), box, 1, 0)


def test_reality_physics_differs_from_nominal():
    shape = ObjectShape.standard_polyflap()
    nominal = _push(shape, "front", 0.2)[2]
    real = _push(shape, "front", 0.2, settings=REALITY)[2]
    assert not np.allclose(nominal, real, atol=1e-4)
    assert rotation_angle(nominal[:3, :3].T @ real[:3, :3]) < 0.5


def test_reality_flap_slides_where_the_nominal_one_topples_and_topples_pushed_higher():
    """REALITY's lower object-table friction (0.30, nominal 0.5): a back push at 60 % of the
    flange's height topples the nominal flap over its hinge but slides the real one along; at
    80 % the real one topples too."""
    shape = ObjectShape.standard_polyflap()
    _, first, last, tilt, _ = _push(shape, "back", 0.6)
    assert tilt > 70.0 and np.linalg.norm(last[:2, 3] - first[:2, 3]) < 0.03
    _, first, last, tilt, _ = _push(shape, "back", 0.6, settings=REALITY)
    assert tilt < 20.0 and np.linalg.norm(last[:2, 3] - first[:2, 3]) > 0.15, tilt
    assert _push(shape, "back", 0.8, settings=REALITY)[3] > 70.0


@pytest.mark.parametrize("index", [28, 50, 59])
def test_downward_pushes_that_pin_a_flange_keep_it_on_the_table(index):
    """angle_variants seed 1: downward pushes onto angled flanges that pin the object between the
    finger and the table. With ERP 1 on contacts and a 200 N finger they threw it 44-123 m once
    the finger slipped; now the finger stalls (at most finger_max_force) and catches up at most
    at finger_max_speed, and the object stays on the table."""
    spec = sample_trial(get_scenario("angle_variants"), ObjectShape.standard_polyflap(), 1, index)
    assert spec.plan.info["direction"] == "downward"
    trial = simulate_trial(spec)
    poses = trial.object_poses
    assert np.linalg.norm(poses[-1, :3] - poses[0, :3]) < 0.5
    assert poses[:, 2].min() > -0.01
    speeds = np.linalg.norm(np.diff(trial.finger_poses[:, :3], axis=0), axis=1) * 15.0
    assert speeds.max() <= NOMINAL.finger_max_speed + 1e-6


def _in_object_frame(spec):
    to_body = transform_inverse(spec.object_pose)
    return [
        transform_points(to_body, np.stack([spec.plan.start, spec.plan.end])),
        to_body[:3, :3] @ spec.plan.finger_rotation,
    ]


@pytest.mark.parametrize("name", ["mixed", "box", "angle_variants"])
def test_pushes_run_along_the_scenarios_world_direction_and_keep_their_relative_geometry(name):
    base = ObjectShape("box", (0.08, 0.08, 0.08), 0.1) if name == "box" else ObjectShape.standard_polyflap()
    scenario = get_scenario(name)
    free = replace(scenario, push_yaw=None)
    yaws = []
    for i in range(12):
        spec, old = sample_trial(scenario, base, 3, i), sample_trial(free, base, 3, i)
        assert abs(math.remainder(push_yaw_of(spec.plan) - scenario.push_yaw, 2 * math.pi)) < 1e-9
        # The same push relative to the object (turned with it about its vertical axis).
        for a, b in zip(_in_object_frame(spec), _in_object_frame(old)):
            assert np.allclose(a, b, atol=1e-9)
        assert np.allclose(spec.object_pose[:3, 3], old.object_pose[:3, 3])
        assert np.allclose(spec.object_pose[:3, 2], [0.0, 0.0, 1.0])
        yaws.append(math.atan2(old.object_pose[1, 0], old.object_pose[0, 0]))
    assert np.ptp(yaws) > 2.0  # without push_yaw the object's world yaw is random


def _motion_in_object_frame(poses):
    m = pose_vector_to_matrix(poses)
    return transform_inverse(m[0]) @ m


def test_the_same_relative_push_moves_the_object_alike_wherever_it_stands_on_the_table():
    """With one push direction (push_yaw) an outcome depends on the push relative to the object,
    not on where the object stands; turning the scene, which Bullet's world-fixed friction
    directions do not allow for, changes the motion."""
    spec = sample_trial(get_scenario("mixed_central"), ObjectShape.standard_polyflap(), 1, 1)
    shifted_pose = spec.object_pose.copy()
    shifted_pose[:2, 3] += [0.03, -0.02]
    shift = shifted_pose[:3, 3] - spec.object_pose[:3, 3]
    shifted_plan = replace(spec.plan, start=spec.plan.start + shift, end=spec.plan.end + shift)
    turned_pose, turned_plan = turn_about_object(spec.object_pose, spec.plan, math.radians(30.0))
    with CellWorld() as world:
        base = _motion_in_object_frame(simulate_push(world, spec.shape, spec.object_pose, spec.plan).object_poses)
        shifted = _motion_in_object_frame(simulate_push(world, spec.shape, shifted_pose, shifted_plan).object_poses)
        turned = _motion_in_object_frame(simulate_push(world, spec.shape, turned_pose, turned_plan).object_poses)
    assert np.linalg.norm(base[-1, :3, 3]) > 0.1  # it was pushed
    assert np.abs(shifted[:, :3, 3] - base[:, :3, 3]).max() < 1e-5
    assert np.degrees(rotation_angle(shifted[-1, :3, :3].T @ base[-1, :3, :3])) < 0.01
    assert np.degrees(rotation_angle(turned[-1, :3, :3].T @ base[-1, :3, :3])) > 5.0


def test_a_push_does_not_hang_on_a_turn_no_predictor_could_see():
    """Rigid contacts left the flat flap's corner forces indeterminate: turning the start by
    1e-7 rad moved these pushes' trajectories by E_av 0.19-0.74. The nominal table's compliant
    contacts (simulation version 7; the object's in version 6) follow the geometry instead."""
    shape = ObjectShape.standard_polyflap()
    turn = np.eye(4)
    turn[:3, :3] = so3_exp([0.0, 0.0, 1e-7])
    rigid = replace(NOMINAL, table_contact_stiffness=None, table_contact_damping=None)
    assert rigid.contact_stiffness is None
    moved = {}
    for name, settings in (("compliant", NOMINAL), ("rigid", rigid)):
        with CellWorld(settings) as world:
            errors = []
            for index in (5024, 5031, 5035, 5005):  # mixed seed 1: the most sensitive of 60 when rigid
                spec = sample_trial(get_scenario("mixed"), shape, 1, index)
                start = spec.object_pose.copy()
                start[:3, :3] = turn[:3, :3] @ start[:3, :3]
                truth = simulate_push(world, shape, spec.object_pose, spec.plan).object_poses
                turned = simulate_push(world, shape, start, spec.plan).object_poses
                errors.append(trajectory_errors(truth, turned, shape)["E_av"])
        moved[name] = float(np.mean(errors))
    assert moved["compliant"] < 0.06, moved
    assert moved["rigid"] > 5 * moved["compliant"], moved


def _deepest_finger_penetration(settings, scenario: str, index: int) -> float:
    """How deep (m) the finger gets into the object during trial index of the scenario (seed 1)."""
    spec = sample_trial(get_scenario(scenario), ObjectShape.standard_polyflap(), 1, index)
    depth = 0.0
    with CellWorld(settings) as world:
        step = world.step

        def step_and_measure(n: int = 1) -> None:
            nonlocal depth
            step(n)
            contacts = world.client.getContactPoints(bodyA=world.finger_id, bodyB=world.object.body_id)
            depth = max([depth] + [-c[8] for c in contacts])  # c[8]: contact distance, < 0 inside

        world.step = step_and_measure
        simulate_push(world, spec.shape, spec.object_pose, spec.plan)
    return depth


def test_the_finger_does_not_sink_into_the_flap_it_presses_down():
    """Only the table's contacts give (version 7). Version 6's compliant object let the finger
    sink 3.1 mm into the flap on this downward push (angle_variants seed 1, trial 0: top face)."""
    object_compliant = replace(
        NOMINAL, contact_stiffness=1.0e4, contact_damping=35.0, table_contact_stiffness=None, table_contact_damping=None
    )
    nominal = _deepest_finger_penetration(NOMINAL, "angle_variants", 0)
    soft = _deepest_finger_penetration(object_compliant, "angle_variants", 0)
    assert nominal < 0.5e-3, nominal
    assert soft > 2.0e-3, soft
