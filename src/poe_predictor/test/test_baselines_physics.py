"""Simplified physics (thesis Chapter 6): work terms, pushes, the Boltzmann density, physics_poe."""

import itertools
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from pushcell_common import rigid_body as rb
from pushcell_common.shapes import ObjectShape

sys.path.insert(0, str(Path(__file__).parent))  # --import-mode=importlib: make the helper module importable
from test_baselines_data import box_pushes, static_errors  # noqa: E402

from poe_predictor.differential_evolution import differential_evolution
from poe_predictor.kde import WeightedSamples
from poe_predictor.metrics import evaluate_predictor
from poe_predictor.physics import (
    EnergyWeights,
    PhysicsPoEPredictor,
    PhysicsPredictor,
    SimplifiedPhysics,
    boltzmann_log_density,
    step_energies,
    step_objective,
)
from poe_predictor.prediction import PredictionInputError
from poe_predictor.product_of_experts import ExpertTerm, ProductDensity

BOX = ObjectShape("box", (0.1, 0.1, 0.1), 0.2)
BOX_POSE = np.array([0.0, 0.35, 0.05, 0.0, 0.0, 0.0, 1.0])  # resting on the table, -y face at y = 0.30
STEP_NS = 66_666_667


def straight_finger(start_y: float, travel: float, steps: int, z: float = 0.05, x: float = 0.0):
    fingers = np.zeros((steps + 1, 7))
    fingers[:, 0] = x
    fingers[:, 1] = start_y + np.linspace(0.0, travel, steps + 1)
    fingers[:, 2] = z
    fingers[:, 6] = 1.0
    return np.arange(steps + 1) * STEP_NS, fingers


def test_work_terms_on_known_motions():
    physics = SimplifiedPhysics(BOX, num_particles=400, seed=0)
    b = rb.pose_vector_to_matrix(BOX_POSE)
    far_finger = rb.make_transform(np.eye(3), [0.0, 0.0, 0.5])
    terms = physics.step_terms(b, b, far_finger)
    up = rb.make_transform(np.eye(3), [0.0, 0.0, 0.002])[None]
    slide = rb.make_transform(np.eye(3), [0.003, 0.0, 0.0])[None]
    down = rb.make_transform(np.eye(3), [0.0, 0.0, -0.001])[None]
    t_up, t_slide, t_down = terms(up), terms(slide), terms(down)
    assert t_up["gravity"][0] == pytest.approx(0.002)  # Eq. 6.4: the centroid rises 2 mm
    assert t_up["momentum"][0] == pytest.approx(0.002)  # Eq. 6.3 from rest
    assert t_up["penetration"][0] == 0.0
    on_ground = np.mean(physics.particles[:, 2] + 0.05 <= physics.contact_distance)
    assert t_slide["friction"][0] == pytest.approx(0.003 * on_ground)  # Eq. 6.5: V_f slides 3 mm
    assert t_slide["gravity"][0] == pytest.approx(0.0, abs=1e-15)
    assert t_down["penetration"][0] == pytest.approx(4 * 0.001)  # Eq. 6.6: four bottom corners 1 mm deep
    identity = terms(np.eye(4)[None])
    assert identity["energy"][0] == 0.0


def test_fused_step_energy_equals_the_work_terms():
    # The DE's objective (step_energy, fused) and the reference terms give the same E(q).
    rng = np.random.default_rng(3)
    for shape in (BOX, ObjectShape.standard_polyflap()):
        physics = SimplifiedPhysics(shape, num_particles=200, seed=1)
        b = rb.make_transform(rb.so3_exp([0.05, -0.02, 0.8]), [0.1, 0.3, 0.001])
        b_prev = b @ rb.se3_exp([0.001, 0.0, 0.0, 0.0, 0.0, 0.01])
        finger = rb.make_transform(np.eye(3), b[:3, 3] + [0.0, -0.04, 0.03])
        twists = rng.normal(size=(40, 6)) * [0.01, 0.01, 0.01, 0.1, 0.1, 0.1]
        twists[0] = 0.0
        twists[1, 3:] = 1e-6  # the small-angle branch
        reference = physics.step_terms(b, b_prev, finger)(physics.body_motions(twists))["energy"]
        fused = physics.step_energy(b, b_prev, finger)(twists)
        assert np.abs(reference).max() > 1.0  # penetrating candidates are among them
        np.testing.assert_allclose(fused, reference, rtol=1e-12, atol=1e-12)
        # With the finger sliding on the object (E^s): the finger touches the object's surface.
        physics.weights = EnergyWeights(finger_friction=7.0)
        surface, _ = shape.closest_surface_points(np.array([[0.0, -0.2, 0.02]]))
        touch = b[:3, :3] @ (surface[0] + [0.0, -0.015, 0.0]) + b[:3, 3]
        finger_prev = rb.make_transform(np.eye(3), touch + [-0.004, -0.003, 0.001])
        finger = rb.make_transform(np.eye(3), touch)
        assert physics.finger_contact(b, finger_prev, finger)[3]
        terms = physics.step_terms(b, b_prev, finger, finger_prev)(physics.body_motions(twists))
        fused = physics.step_energy(b, b_prev, finger, finger_prev)(twists)
        assert terms["finger_friction"].min() > 0.0
        np.testing.assert_allclose(fused, terms["energy"], rtol=1e-12, atol=1e-12)


def _flap_step(rng):
    """A physics step of the standard polyflap with a finger beside it: (energy tables, COM-to-body
    adjoint, a one-term product of random kernels)."""
    physics = SimplifiedPhysics(ObjectShape.standard_polyflap(), num_particles=200, seed=1)
    b = rb.make_transform(rb.so3_exp([0.05, -0.02, 0.8]), [0.1, 0.3, 0.001])
    b_prev = b @ rb.se3_exp([0.001, 0.0, 0.0, 0.0, 0.0, 0.01])
    finger = rb.make_transform(np.eye(3), b[:3, 3] + [0.0, -0.04, 0.03])
    weights = rng.random(30)
    conditional = WeightedSamples(rng.normal(size=(30, 6)) * 0.003, weights / weights.sum(), np.full(6, 0.004))
    product = ProductDensity([ExpertTerm(np.eye(6), conditional)])
    return physics.step_energy_tables(b, b_prev, finger), rb.adjoint(physics.com_frame), product


@pytest.mark.parametrize("with_product", [False, True], ids=["physics", "physics_poe"])
def test_compiled_physics_generations_are_the_python_loop(with_product):
    # step_objective's compiled loop (_physics_generations: E/kT, and the product for physics_poe)
    # must give the population and fitness of differential_evolution's own loop, to the bit.
    tables, com_to_body, product = _flap_step(np.random.default_rng(5))
    objective, compiled = step_objective(tables, 0.01, com_to_body, product if with_product else None)
    assert compiled is not None
    energy = step_energies(np.zeros((1, 6)), tables) / 0.01
    expected = energy - product.log_density(np.zeros((1, 6))) if with_product else energy
    assert np.array_equal(objective(np.zeros((1, 6))), expected)
    lo, hi = np.full(6, -0.01), np.full(6, 0.01)
    runs = [
        differential_evolution(
            objective, lo, hi, np.random.default_rng(3), population_size=16, generations=10, run_generations=loop
        )
        for loop in (None, compiled)
    ]
    assert np.array_equal(runs[0].population, runs[1].population)
    assert np.array_equal(runs[0].fitness, runs[1].fitness)
    assert runs[1].fun < objective(np.zeros((1, 6)))[0]


@pytest.mark.parametrize("with_product", [False, True], ids=["physics", "physics_poe"])
def test_the_compiled_step_minimisation_is_the_python_one(with_product):
    # A step's minimisation (two DEs, compass search, the identity check) as one compiled kernel
    # must end where the Python loop ends from the same generator, to the bit.
    tables, com_to_body, product = _flap_step(np.random.default_rng(9))
    product = product if with_product else None
    objective, compiled = step_objective(tables, 0.01, com_to_body, product)
    bound = np.array([0.01] * 3 + [0.25] * 3)
    seeds = np.stack([np.zeros(6), np.full(6, 0.001), [0.004, 0.0, 0.0, 0.0, 0.0, 0.0]])
    for predictor in (
        PhysicsPredictor(temperature=0.01, seed=2),
        PhysicsPredictor(temperature=0.01, refine_generations=0),
    ):
        slow = predictor._minimise(objective, compiled, seeds, bound, np.random.default_rng(4))
        fast = predictor._minimise_compiled(seeds, bound, np.random.default_rng(4), tables, com_to_body, product)
        assert np.array_equal(slow, fast)
        assert objective(fast[None])[0] < objective(np.zeros((1, 6)))[0]


def test_finger_sliding_work_is_the_tangential_slip_under_the_finger():
    physics = SimplifiedPhysics(BOX, num_particles=50, weights=EnergyWeights(finger_friction=5.0), seed=0)
    b = rb.pose_vector_to_matrix(BOX_POSE)
    start = rb.make_transform(np.eye(3), [0.0, 0.30 - 0.015 - 0.002, 0.05])
    end = rb.make_transform(np.eye(3), [0.004, 0.30 - 0.015, 0.05])  # 4 mm along the face, 2 mm towards it
    point, normal, step, active = physics.finger_contact(b, start, end)
    assert active
    np.testing.assert_allclose(point + physics.com, [0.004, -0.05, 0.0], atol=1e-12)
    np.testing.assert_allclose(normal, [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(step, [0.004, 0.002, 0.0], atol=1e-12)
    terms = physics.step_terms(b, b, end, start)
    still = terms(np.eye(4)[None])
    assert still["finger_friction"][0] == pytest.approx(0.004)  # the normal 2 mm do not count
    along = terms(rb.make_transform(np.eye(3), [0.004, 0.0, 0.0])[None])
    assert along["finger_friction"][0] == pytest.approx(0.0, abs=1e-12)
    pushed = terms(rb.make_transform(np.eye(3), [0.0, 0.002, 0.0])[None])
    assert pushed["finger_friction"][0] == pytest.approx(0.004)
    assert physics.step_terms(b, b, end)(np.eye(4)[None])["finger_friction"][0] == 0.0  # no start pose
    far = rb.make_transform(np.eye(3), [0.0, 0.30 - 0.015 - 0.01, 0.05])
    assert not physics.finger_contact(b, start, far)[3]  # 1 cm off the face


def test_finger_sliding_work_drags_the_box_along_an_oblique_push():
    # The finger pushes the box's -y face while moving along +x too: without E^s the box only
    # gives way along the face's normal; with it, it is dragged along x as well.
    stamps, fingers = straight_finger(0.30 - 0.015 - 0.005, 0.08, 30)
    fingers[:, 0] = np.linspace(0.0, 0.04, len(fingers))
    plain = PhysicsPredictor(seed=0).predict(BOX, BOX_POSE, stamps, fingers).object_poses
    dragged = PhysicsPredictor(seed=0, weights={**vars(EnergyWeights()), "finger_friction": 20.0})
    poses = dragged.predict(BOX, BOX_POSE, stamps, fingers).object_poses
    assert plain[-1, 1] - BOX_POSE[1] > 0.05 and poses[-1, 1] - BOX_POSE[1] > 0.05
    assert abs(plain[-1, 0]) < 0.005
    assert poses[-1, 0] > 0.015


def test_finger_penetration_is_measured_from_the_geometry():
    physics = SimplifiedPhysics(BOX, num_particles=50, seed=0)
    b = rb.pose_vector_to_matrix(BOX_POSE)[None]
    touching = rb.make_transform(np.eye(3), [0.0, 0.30 - 0.015, 0.05])
    inside = rb.make_transform(np.eye(3), [0.0, 0.30 - 0.015 + 0.004, 0.05])
    assert physics.finger_depth(touching, b)[0] == pytest.approx(0.0, abs=1e-12)
    assert physics.finger_depth(inside, b)[0] == pytest.approx(0.004)


def test_central_push_moves_the_box_forward_without_penetration():
    stamps, fingers = straight_finger(0.30 - 0.015 - 0.02, 0.12, 40)  # 2 cm gap, then 10 cm of pushing
    predictor = PhysicsPredictor(seed=0)
    poses = predictor.predict(BOX, BOX_POSE, stamps, fingers).object_poses
    moved = poses[-1, :3] - BOX_POSE[:3]
    assert moved[1] == pytest.approx(0.10, abs=0.01)
    assert abs(moved[0]) < 0.005 and abs(moved[2]) < 0.001
    assert rb.quat_angle(poses[-1, 3:], BOX_POSE[3:]) < 0.05
    physics = SimplifiedPhysics(BOX, num_particles=10, seed=0)
    b = rb.pose_vector_to_matrix(poses)
    depth = [physics.finger_depth(rb.pose_vector_to_matrix(f), b[i][None])[0] for i, f in enumerate(fingers)]
    assert max(depth) < 0.001
    assert physics.ground_depth(b).max() < 0.001
    assert predictor.optimised_steps_ > 30


def test_finger_moving_away_leaves_the_object_at_rest():
    stamps, fingers = straight_finger(0.30 - 0.015 - 0.001, -0.08, 30)  # 1 mm from the face, retreating
    predictor = PhysicsPredictor(seed=0)
    poses = predictor.predict(BOX, BOX_POSE, stamps, fingers).object_poses
    np.testing.assert_allclose(poses, np.repeat(BOX_POSE[None], len(poses), axis=0), atol=1e-9)
    assert predictor.optimised_steps_ >= 1  # the first steps are close enough to run the optimiser
    polyflap = ObjectShape.standard_polyflap()
    resting = np.array([0.0, 0.35, 0.004, 0.0, 0.0, 0.0, 1.0])
    stamps, fingers = straight_finger(0.35 - 0.016, -0.05, 10)
    poses = PhysicsPredictor(seed=0).predict(polyflap, resting, stamps, fingers).object_poses
    np.testing.assert_allclose(poses, np.repeat(resting[None], len(poses), axis=0), atol=1e-9)


def test_boltzmann_density_prefers_equilibrium_and_flattens_with_temperature():
    physics = SimplifiedPhysics(BOX, num_particles=300, seed=0)
    b = rb.pose_vector_to_matrix(BOX_POSE)
    finger_next = rb.make_transform(np.eye(3), [0.0, 0.30 - 0.015 + 0.003, 0.05])  # 3 mm into the face
    terms = physics.step_terms(b, b, finger_next)
    equilibrium = rb.make_transform(np.eye(3), [0.0, 0.003, 0.0])[None]  # slide along with the finger
    rng = np.random.default_rng(0)
    twists = np.concatenate([np.zeros((1, 6)), rng.normal(0.0, [0.002] * 3 + [0.02] * 3, (200, 6))])
    candidates = np.concatenate([equilibrium, equilibrium @ rb.se3_exp(twists[1:])])
    energies = terms(candidates)["energy"]
    log_p = boltzmann_log_density(energies, temperature=0.01)
    assert np.argmax(log_p) == 0  # Eq. 6.7: the equilibrium motion is the most probable
    assert terms(np.eye(4)[None])["energy"][0] > energies[0]  # standing still penetrates the finger
    peaks = []
    for temperature in (1e-3, 1e-2, 1e-1, 1.0, 1e3):
        p = np.exp(boltzmann_log_density(energies, temperature, normalise=True))
        assert p.sum() == pytest.approx(1.0)
        peaks.append(p.max())
    assert all(a > b for a, b in itertools.pairwise(peaks))  # flatter as the temperature rises
    assert peaks[-1] == pytest.approx(1.0 / len(energies), rel=1e-2)  # T -> infinity: uniform
    with pytest.raises(ValueError, match="temperature"):
        boltzmann_log_density(energies, 0.0)


def test_log_densities_are_boltzmann_of_the_step_energies():
    stamps, fingers = straight_finger(0.30 - 0.015 - 0.005, 0.03, 10)
    predictor = PhysicsPredictor(temperature=0.05, seed=1)
    prediction = predictor.predict(BOX, BOX_POSE, stamps, fingers)
    assert prediction.log_densities[0] == 0.0
    np.testing.assert_allclose(prediction.log_densities, -predictor.last_energies_ / 0.05)


def test_same_seed_same_prediction_and_state_round_trip():
    stamps, fingers = straight_finger(0.30 - 0.015 - 0.002, 0.04, 12, x=0.02)
    a = PhysicsPredictor(seed=4).predict(BOX, BOX_POSE, stamps, fingers).object_poses
    b = PhysicsPredictor(seed=4).predict(BOX, BOX_POSE, stamps, fingers).object_poses
    np.testing.assert_array_equal(a, b)
    arrays, meta = PhysicsPredictor(seed=4, temperature=0.2).fit([]).get_state()
    restored = PhysicsPredictor.from_state(arrays, json.loads(json.dumps(meta)))
    assert restored.temperature == 0.2
    np.testing.assert_array_equal(restored.predict(BOX, BOX_POSE, stamps, fingers).object_poses, a)


def test_bad_input_fails_with_a_reason():
    stamps, fingers = straight_finger(0.2, 0.01, 3)
    with pytest.raises(PredictionInputError, match="temperature"):
        PhysicsPredictor(temperature=-1.0).predict(BOX, BOX_POSE, stamps, fingers)
    bad = BOX_POSE.copy()
    bad[0] = np.nan
    with pytest.raises(PredictionInputError, match="finite"):
        PhysicsPredictor().predict(BOX, bad, stamps, fingers)
    with pytest.raises(PredictionInputError, match="increasing"):
        PhysicsPredictor().predict(BOX, BOX_POSE, stamps[::-1], fingers)


@pytest.fixture(scope="module")
def box_data():
    trials = box_pushes(14, seed=1)
    return trials[2:], trials[:2]


@pytest.fixture(scope="module")
def physics_poe(box_data):
    train, _ = box_data
    return PhysicsPoEPredictor(seed=0).fit(train)


def test_physics_poe_predicts_held_out_pushes(physics_poe, box_data):
    _, test = box_data
    result = evaluate_predictor(physics_poe, test)
    assert result["E_av"] < 0.3 and result["E_f"] < 0.3, result
    assert result["E_av"] < 0.5 * static_errors(test)["E_av"]
    names = [e.name for e in physics_poe.experts_]
    assert names[0] == "local" and all(n.startswith("shape") for n in names[1:])


def test_physics_poe_temperature_weighs_physics_against_experts(physics_poe, box_data):
    _, test = box_data
    trial = test[0]
    args = (trial.shape, trial.object_poses[0], trial.finger_stamps_ns[:40], trial.finger_poses[:40])
    physics_only = PhysicsPredictor(seed=0).predict(*args).object_poses
    cold = physics_poe.set_params(temperature=1e-7).predict(*args).object_poses
    hot = physics_poe.set_params(temperature=1e3).predict(*args).object_poses
    physics_poe.set_params(temperature=1e-4)
    cold_gap = np.abs(cold[:, :3] - physics_only[:, :3]).max()
    hot_gap = np.abs(hot[:, :3] - physics_only[:, :3]).max()
    assert cold_gap < 0.003  # low T: the physics dominates (Sec. 6.2.2)
    assert hot_gap > cold_gap  # high T: the experts take over


def test_physics_poe_state_round_trip_and_shape_kind(physics_poe, box_data):
    _, test = box_data
    trial = test[1]
    args = (trial.shape, trial.object_poses[0], trial.finger_stamps_ns[:30], trial.finger_poses[:30])
    arrays, meta = physics_poe.get_state()
    assert meta["shape_kind"] == "box" and meta["method"] == "physics_poe"
    restored = PhysicsPoEPredictor.from_state({k: v.copy() for k, v in arrays.items()}, json.loads(json.dumps(meta)))
    np.testing.assert_array_equal(restored.predict(*args).object_poses, physics_poe.predict(*args).object_poses)
    with pytest.raises(PredictionInputError, match="kind"):
        physics_poe.predict(ObjectShape.standard_polyflap(), *args[1:])


def test_physics_poe_pushes_side_by_side_are_those_one_by_one(physics_poe, box_data):
    _, test = box_data
    pushes = [(t.shape, t.object_poses[0], t.finger_stamps_ns[:40], t.finger_poses[:40]) for t in test]
    together = physics_poe.predict_many(pushes)
    energies_after_many = physics_poe.last_energies_.copy()
    for push, prediction in zip(pushes, together):
        alone = physics_poe.predict(*push)
        np.testing.assert_array_equal(prediction.object_poses, alone.object_poses)
        np.testing.assert_array_equal(prediction.log_densities, alone.log_densities)
    # The energies left behind are the last push's, as after predict() of it.
    np.testing.assert_array_equal(energies_after_many, physics_poe.last_energies_)
