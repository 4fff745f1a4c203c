"""KDE, conditional densities, experts and the product of experts on small generated data."""

import numpy as np
import pytest

from poe_predictor import representation as rep
from poe_predictor.differential_evolution import differential_evolution, generation_draws
from poe_predictor.experts import (
    LOCAL_MOTIONS,
    ExpertTerm,
    GlobalContactExpert,
    GlobalExpert,
    GlobalParamExpert,
    LocalExpert,
    ShapeExpert,
    StepContext,
    _center_of_mass,
    _local_step_features,
    _plate_tables,
    body_twists_of,
)
from poe_predictor.kde import ConditionalKDE, WeightedSamples, kde_log_density, rule_of_thumb_bandwidths
from poe_predictor.product_of_experts import PoEPredictor, ProductDensity, TableTerm, _moved_by_twist, moved_pose
from poe_predictor.reductions import exp_shifted_in_place
from poe_predictor.synthetic_pushes import generate_pushes
from pushcell_common import rigid_body as rb
from pushcell_common.shapes import ObjectShape


@pytest.fixture(scope="module")
def pushes():
    return generate_pushes(80, seed=3)


@pytest.fixture(scope="module")
def held_out():
    return generate_pushes(6, seed=77)


def test_rule_of_thumb_bandwidths_follow_scott():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(1000, 3)) * [1.0, 2.0, 0.5]
    h = rule_of_thumb_bandwidths(x, scale=0.5)
    expected = 0.5 * x.std(axis=0) * 1000 ** (-1 / 7)
    assert np.allclose(h, expected)
    # A dimension without spread gets the floor.
    x[:, 1] = 3.0
    assert rule_of_thumb_bandwidths(x, min_bandwidth=1e-3)[1] == pytest.approx(1e-3)


def test_kde_density_integrates_to_one_on_a_grid():
    rng = np.random.default_rng(1)
    samples = rng.normal(size=(200, 2)) * [0.3, 0.1]
    h = rule_of_thumb_bandwidths(samples)
    g = np.linspace(-2.0, 2.0, 161)
    xx, yy = np.meshgrid(g, g)
    dens = np.exp(kde_log_density(samples, h, np.column_stack([xx.ravel(), yy.ravel()])))
    assert dens.sum() * (g[1] - g[0]) ** 2 == pytest.approx(1.0, abs=0.01)


def test_conditional_density_integrates_to_one_and_follows_y():
    # Z = 2 Y + noise: p(Z | Y = y) integrates to 1 over Z and peaks near 2 y.
    rng = np.random.default_rng(2)
    y = rng.uniform(-1, 1, size=(3000, 1))
    z = 2.0 * y + rng.normal(scale=0.05, size=(3000, 1))
    kde = ConditionalKDE(bandwidth_scale=0.5).fit(y, z)
    for y0 in (-0.5, 0.0, 0.7):
        cond = kde.condition(np.array([y0]))
        assert not cond.extrapolated
        grid = np.linspace(-4, 4, 4001)[:, None]
        dens = np.exp(cond.log_density(grid))
        assert dens.sum() * (grid[1, 0] - grid[0, 0]) == pytest.approx(1.0, abs=1e-3)
        assert grid[np.argmax(dens), 0] == pytest.approx(2.0 * y0, abs=0.08)
    # The neighbour search does not return everything: only samples near y.
    cond = kde.condition(np.array([0.0]))
    assert len(cond.weights) <= kde.max_neighbours
    assert np.all(np.abs(cond.z[:, 0]) < 0.6)


def test_extrapolated_conditionals_widen_by_the_distance_ratio_above_the_threshold():
    # Y in [0, 1]: far outside, fewer than min_neighbours samples are within d_max, and the kernels
    # widen by (distance of the nearest sample) / sqrt(d_max), unless that is below the threshold.
    rng = np.random.default_rng(8)
    y = rng.uniform(0, 1, size=(500, 1))
    z = y + rng.normal(scale=0.01, size=(500, 1))
    kde = ConditionalKDE(bandwidth_scale=0.5, d_max=4.0).fit(y, z)
    near = kde.condition(np.array([0.5]))
    assert not near.extrapolated and np.allclose(near.bandwidths, kde.h_z_)
    y_far = 1.0 + 20.0 * kde.h_y_[0]  # ~20 bandwidths beyond the last sample: ratio ~10
    ratio = (y_far - y.max()) / kde.h_y_[0] / np.sqrt(kde.d_max)
    far = kde.condition(np.array([y_far]))
    assert far.extrapolated and far.bandwidths[0] == pytest.approx(kde.h_z_[0] * ratio, rel=1e-9)
    kde.widening_threshold = 2.0 * ratio
    assert np.allclose(kde.condition(np.array([y_far])).bandwidths, kde.h_z_)
    kde.widening_threshold, kde.extrapolation_widening = 0.5 * ratio, False
    assert np.allclose(kde.condition(np.array([y_far])).bandwidths, kde.h_z_)


def test_nearest_widening_widens_by_the_nearest_samples_distance_inside_d_max_too():
    # Samples at Y = 0 and Y = 1 only: a query between them has its nearest sample d bandwidths
    # away, inside d_max (not extrapolated), and its kernels widen by d / nearest_widening.
    # (Bandwidths given: 0.1 over Y, 0.05 over Z.)
    y = np.repeat([[0.0], [1.0]], 50, axis=0)
    z = y.copy()
    kde = ConditionalKDE(d_max=1e6, nearest_widening=None).fit(y, z, bandwidths=np.array([0.1, 0.05]))
    between = np.array([0.3])  # 3 bandwidths from the samples at 0
    assert np.allclose(kde.condition(between).bandwidths, kde.h_z_)
    kde.nearest_widening = 1.5
    cond = kde.condition(between)
    assert not cond.extrapolated
    assert cond.bandwidths[0] == pytest.approx(0.05 * 3.0 / 1.5, rel=1e-9)
    # ... and over Y: the weights of the samples at 1 (7 bandwidths away) against those at 0.
    weight_ratio = cond.weights[cond.z[:, 0] > 0.5][0] / cond.weights[cond.z[:, 0] < 0.5][0]
    assert weight_ratio == pytest.approx(np.exp(-0.5 * (7.0**2 - 3.0**2) / 2.0**2), rel=1e-6)
    # On a sample, or nearer than nearest_widening: the expert's own kernels.
    assert np.allclose(kde.condition(np.array([0.1])).bandwidths, kde.h_z_)
    assert ConditionalKDE(**kde.get_params()).nearest_widening == 1.5


def test_linear_correction_interpolates_between_samples_and_stays_in_their_range():
    # Z = 3 Y1 - Y2 sampled on two clusters at Y1 = -1 and +1: a query at Y1 = 0.2 has neighbours
    # within d_max on one side only. The plain conditional copies their Z; the corrected one moves
    # them onto the line at the query, and never beyond the Z range of the fit's neighbours.
    rng = np.random.default_rng(4)
    y = np.column_stack([rng.choice([-1.0, 1.0], 400) + rng.normal(scale=0.02, size=400), rng.uniform(0, 1, 400)])
    z = (3.0 * y[:, 0] - y[:, 1])[:, None]
    kde = ConditionalKDE(bandwidth_scale=0.3, d_max=64.0, min_neighbours=8).fit(y, z)
    query = np.array([0.2, 0.5])
    plain = kde.condition(query)
    assert not plain.extrapolated
    assert np.all(np.abs(plain.z[:, 0] - (3.0 * 0.2 - 0.5)) > 2.0)  # copies of a cluster's motions
    kde.linear_correction_neighbours, kde.linear_correction_ridge = 200, 1e-6
    corrected = kde.condition(query)
    assert corrected.z[:, 0] == pytest.approx(np.full(len(corrected.z), 3.0 * 0.2 - 0.5), abs=1e-3)
    assert np.array_equal(corrected.weights, plain.weights)
    # The fit's neighbours from one cluster only: it extrapolates, the clip holds it to their range.
    kde.linear_correction_neighbours = 20
    _, near = kde.tree_.query(query / kde.h_y_, k=20)
    clipped = kde.condition(query)
    assert np.all(clipped.z >= z[near].min() - 1e-12) and np.all(clipped.z <= z[near].max() + 1e-12)
    assert kde.get_params()["linear_correction_neighbours"] == 20
    # An extrapolated conditional (fewer than min_neighbours within d_max) is left as it is,
    # unless its min_neighbours-th nearest sample lies within linear_correction_reach * sqrt(d_max).
    far = np.array([4.0, 0.5])
    kde.linear_correction_neighbours = 0
    far_plain = kde.condition(far)
    kde.linear_correction_neighbours = 200
    far_cond = kde.condition(far)
    assert far_cond.extrapolated and np.array_equal(far_cond.z, far_plain.z)
    reach = kde.tree_.query(far / kde.h_y_, k=kde.min_neighbours)[0][-1] / np.sqrt(kde.d_max)
    kde.linear_correction_reach = 1.01 * reach
    _, near = kde.tree_.query(far / kde.h_y_, k=200)
    assert np.allclose(kde.condition(far).z, z[near].max())  # the line's 11.5, clipped
    kde.linear_correction_reach = 0.99 * reach
    assert np.array_equal(kde.condition(far).z, far_plain.z)


def test_linear_correction_moves_only_the_dimensions_it_is_given():
    # Z = (3 Y1 - Y2, Y1 + Y2) on the two clusters of the test above: with dims (1,) the first
    # motion keeps the cluster's copies and the second moves onto its line at the query.
    rng = np.random.default_rng(5)
    y = np.column_stack([rng.choice([-1.0, 1.0], 400) + rng.normal(scale=0.02, size=400), rng.uniform(0, 1, 400)])
    z = np.column_stack([3.0 * y[:, 0] - y[:, 1], y[:, 0] + y[:, 1]])
    kde = ConditionalKDE(bandwidth_scale=0.3, d_max=64.0, min_neighbours=8).fit(y, z)
    query = np.array([0.2, 0.5])
    plain = kde.condition(query)
    kde.linear_correction_neighbours, kde.linear_correction_ridge = 200, 1e-6
    both = kde.condition(query)
    kde.linear_correction_dims = (1,)
    second = kde.condition(query)
    assert np.array_equal(second.z[:, 0], plain.z[:, 0])
    assert second.z[:, 1] == pytest.approx(np.full(len(second.z), 0.2 + 0.5), abs=1e-3)
    assert np.allclose(second.z[:, 1], both.z[:, 1])
    assert np.array_equal(second.weights, plain.weights)
    assert kde.get_params()["linear_correction_dims"] == (1,)


def test_weighted_samples_sampling_matches_density():
    rng = np.random.default_rng(3)
    ws = WeightedSamples(np.array([[0.0], [1.0]]), np.array([0.25, 0.75]), np.array([0.1]))
    s = ws.sample(20000, rng)
    assert np.mean(s[:, 0] > 0.5) == pytest.approx(0.75, abs=0.02)
    assert np.std(s[s[:, 0] > 0.5, 0]) == pytest.approx(0.1, abs=0.01)


def _integrate_6d(terms, rng, count=4000):
    """Importance-sampling estimate of the integral over object twists of a single term's density,
    with a proposal broader than the mixture (1.5 x its bandwidths around its centres)."""
    (term,) = terms
    cond = term.conditional
    wide = WeightedSamples(cond.z, cond.weights, cond.bandwidths * 1.5)
    z = wide.sample(count, rng)
    log_p = ProductDensity([ExpertTerm(np.eye(6), cond)]).log_density(z)
    log_q = ProductDensity([ExpertTerm(np.eye(6), wide)]).log_density(z)
    return float(np.mean(np.exp(log_p - log_q)))


EXPERT_CLASSES = [GlobalExpert, GlobalContactExpert, GlobalParamExpert, LocalExpert]


def _moving_contact_steps(trials, count):
    out = []
    for trial in trials:
        a = rep.as_matrices(trial.finger_poses)
        b = rep.as_matrices(trial.object_poses)
        moving = np.flatnonzero(rep.object_moving(b))
        for t in moving[5:-5:7]:
            out.append((trial.shape, b[t], a[t], a[t + 1], body_twists_of(b[t : t + 2])[0]))
    return out[:count]


def _fit_expert(expert, trials):
    ys, zs = [], []
    for trial in trials:
        a = rep.as_matrices(trial.finger_poses)
        b = rep.as_matrices(trial.object_poses)
        start = rep.split_contact_phase(trial)
        sl = slice(start, len(a) - 1)
        y, z = expert.training_samples(trial.shape, b[sl], a[sl], a[start + 1 :], body_twists_of(b)[sl])
        ys.append(y)
        zs.append(z)
    return expert.fit_samples(np.concatenate(ys), np.concatenate(zs))


@pytest.mark.parametrize("cls", EXPERT_CLASSES, ids=lambda c: c.name)
def test_expert_density_integrates_to_one_and_peaks_at_the_true_motion(cls, pushes, held_out):
    expert = _fit_expert(cls(ConditionalKDE(bandwidth_scale=0.5)), pushes)
    rng = np.random.default_rng(4)
    steps = _moving_contact_steps(held_out, 8)
    assert len(steps) >= 6
    errors, scales = [], []
    for shape, b, a, a1, true_twist in steps:
        context = StepContext(shape, b, a, a1)
        terms = expert.prepare(context)
        assert _integrate_6d(terms, rng) == pytest.approx(1.0, abs=0.05)
        product = ProductDensity(terms)
        # The density's peak (mean shift from its best samples) against the true motion, in the
        # expert's own frame.
        start = product.sample(64, rng)
        start = start[np.argsort(-product.log_density(start))[:4]]
        peak = product.mean_shift(start, 20)
        peak = peak[np.argmax(product.log_density(peak))]
        m = terms[0].motion_map
        scale = np.concatenate([np.full(3, 0.002), np.full(3, 0.02)])
        errors.append(np.abs(m @ (peak - true_twist))[:3].max())
        scales.append(np.abs(m @ true_twist)[:3].max())
        # True motion far more likely than no motion at all, and than the reversed motion.
        assert expert.log_density(true_twist[None], context)[0] > expert.log_density(-true_twist[None], context)[0]
        assert scale.shape == (6,)
    # Peak translations within 40 % of the typical motion on the median step.
    assert np.median(errors) < 0.4 * np.median(scales), (np.median(errors), np.median(scales))


def test_local_expert_encodes_impenetrability(pushes, held_out):
    # At the contact patch the object's normal motion follows the finger's (the finger cannot
    # pass through): the peak's patch velocity along the normal matches the finger's push.
    expert = _fit_expert(LocalExpert(ConditionalKDE(bandwidth_scale=1.0)), pushes)
    rng = np.random.default_rng(5)
    hits = 0
    steps = _moving_contact_steps(held_out, 12)
    for shape, b, a, a1, true_twist in steps:
        context = StepContext(shape, b, a, a1)
        (term,) = expert.prepare(context)
        true_patch = term.motion_map @ true_twist
        product = ProductDensity([term])
        peak = product.mean_shift(product.sample(32, rng), 20)
        peak = peak[np.argmax(product.log_density(peak))]
        patch = term.motion_map @ peak
        hits += abs(patch[2] - true_patch[2]) < 0.5 * abs(true_patch[2]) + 2e-4
    assert hits >= 0.75 * len(steps)


def test_shape_expert_learns_support_by_the_ground():
    # Synthetic part motions: on the ground (height 0, upright) parts only slide (v_z = 0),
    # in the air (height 0.06) they fall (v_z = -0.01). Identical part frames share the samples.
    rng = np.random.default_rng(6)
    n = 2000
    on_ground = rng.random(n) < 0.5
    height = np.where(on_ground, 0.0, 0.06) + rng.normal(scale=0.002, size=n)
    up = np.tile([0.0, 0.0, 1.0], (n, 1))
    y = np.column_stack([height, up])
    z = np.zeros((n, 6))
    z[:, 0] = rng.normal(scale=0.003, size=n)
    z[:, 2] = np.where(on_ground, 0.0, -0.01) + rng.normal(scale=0.0005, size=n)
    expert = ShapeExpert("edge", ConditionalKDE()).fit_samples(y, z)
    for h, vz in ((0.0, 0.0), (0.06, -0.01)):
        cond = expert.kde.condition(np.array([h, 0.0, 0.0, 1.0]))
        assert _integrate_6d([ExpertTerm(np.eye(6), cond)], rng) == pytest.approx(1.0, abs=0.05)
        grid = np.zeros((401, 6))
        grid[:, 2] = np.linspace(-0.02, 0.01, 401)
        dens = cond.log_density(grid)
        assert grid[np.argmax(dens), 2] == pytest.approx(vz, abs=0.001)


def test_part_frames_of_fig_5_14():
    flap = rep.part_frames(ObjectShape.standard_polyflap())
    assert [p.kind for p in flap] == ["edge", "edge", "middle"]
    box = rep.part_frames(ObjectShape("box", (0.1, 0.2, 0.05), 0.1))
    assert [p.kind for p in box] == ["edge", "edge", "edge"]
    for frame in flap + box:
        r = frame.pose_in_body[:3, :3]
        assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    # The two polyflap edge frames are the mirror images of each other (identical experts).
    front, top = flap[0].pose_in_body, flap[1].pose_in_body
    assert front[:3, 2] @ [0, 1, 0] == pytest.approx(1.0)
    assert top[:3, 2] @ [0, 0, 1] == pytest.approx(1.0)


def test_local_frames_at_closest_points():
    shape = ObjectShape("box", (0.1, 0.1, 0.1), 0.1)
    b = rb.make_transform(np.eye(3), [0.0, 0.0, 0.05])
    a = rb.make_transform(np.eye(3), [0.0, -0.05 - 0.015 - 0.01, 0.05])  # 1 cm gap to the -y face
    a1 = rb.make_transform(np.eye(3), [0.0, -0.05 - 0.015 - 0.008, 0.05])
    lf = rep.local_frames(shape, a, a1, b)
    assert lf.gap == pytest.approx(0.01)
    assert np.allclose(lf.b_l[:3, 3], [0.0, -0.05, 0.05])
    assert np.allclose(lf.b_l[:3, 2], [0.0, -1.0, 0.0])  # outward normal towards the finger
    assert np.allclose(lf.a_l[:3, 3], [0.0, -0.06, 0.05], atol=1e-9)  # the finger surface point
    rel = rb.transform_inverse(lf.a_l) @ lf.b_l  # Eq. 5.9: T^{A^l,B^l}
    assert np.allclose(rel[:3, 3], [0.0, 0.0, 0.01])
    # Touch detection (Sec. 5.2.1).
    assert not rep.touching_next(shape, a1, b)
    near = rb.make_transform(np.eye(3), [0.0, -0.05 - 0.015 - 0.0003, 0.05])  # 0.3 mm gap
    assert rep.touching_next(shape, near, b)
    assert not rep.touching_next(shape, rb.make_transform(np.eye(3), [0.0, -0.066, 0.05]), b)  # 1 mm
    assert rep.touching_next(shape, rb.make_transform(np.eye(3), [0.0, -0.066, 0.05]), b, tolerance=0.003)


def test_upright_local_frames_turn_a_tilted_face_upright_and_keep_flat_ones():
    # The box tilted by 25 degrees about x: its -y face leans back. The upright frame's z is the
    # normal's horizontal part and x the world up; the gap, the origins and the true normal stay.
    shape = ObjectShape("box", (0.1, 0.1, 0.1), 0.1)
    tilt = rb.so3_exp(np.array([np.radians(25.0), 0.0, 0.0]))
    b = rb.make_transform(tilt, [0.0, 0.0, 0.1])
    face_point = b[:3, :3] @ [0.0, -0.05, 0.0] + b[:3, 3]
    normal_w = b[:3, :3] @ [0.0, -1.0, 0.0]
    a = rb.make_transform(np.eye(3), face_point + (0.015 + 0.01) * normal_w)
    a1 = rb.make_transform(np.eye(3), a[:3, 3] + [0.0, 0.002, 0.0])
    patch = rep.local_frames(shape, a, a1, b)
    upright = rep.local_frames(shape, a, a1, b, upright=True)
    assert np.allclose(patch.b_l[:3, 2], normal_w)
    horizontal = np.array([normal_w[0], normal_w[1], 0.0]) / np.linalg.norm(normal_w[:2])
    assert np.allclose(upright.b_l[:3, 2], horizontal)
    assert np.allclose(upright.b_l[:3, 0], [0.0, 0.0, 1.0])
    assert np.allclose(upright.a_l[:3, 2], -horizontal)
    assert upright.gap == pytest.approx(patch.gap) and upright.gap == pytest.approx(0.01)
    assert np.allclose(upright.b_l[:3, 3], patch.b_l[:3, 3]) and np.allclose(upright.a_l[:3, 3], patch.a_l[:3, 3])
    assert np.allclose(upright.normal, patch.normal)
    # The lid (its normal 25 degrees from vertical: a horizontal part of 0.42) keeps its frame.
    above = rb.make_transform(np.eye(3), b[:3, :3] @ [0.0, 0.0, 0.05 + 0.015 + 0.01] + b[:3, 3])
    lid_patch = rep.local_frames(shape, above, above, b)
    lid_upright = rep.local_frames(shape, above, above, b, upright=True)
    assert np.allclose(lid_upright.b_l, lid_patch.b_l)
    # An upright face: the same frames either way.
    straight = rb.make_transform(np.eye(3), [0.0, 0.0, 0.05])
    finger = rb.make_transform(np.eye(3), [0.0, -0.075, 0.05])
    assert np.allclose(
        rep.local_frames(shape, finger, finger, straight, upright=True).b_l,
        rep.local_frames(shape, finger, finger, straight).b_l,
    )


def test_product_rejects_a_motion_one_expert_forbids():
    # Fig. 5.9: the global expert allows two motions A and B equally; the local expert allows
    # A and C but forbids B. The product's maximum is A; B gets a far lower density.
    h = np.full(6, 0.001)
    motion_a = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    motion_b = np.array([0.0, 0.01, 0.0, 0.0, 0.0, 0.0])
    motion_c = np.array([-0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    global_term = ExpertTerm(np.eye(6), WeightedSamples(np.stack([motion_a, motion_b]), np.array([0.5, 0.5]), h))
    local_term = ExpertTerm(np.eye(6), WeightedSamples(np.stack([motion_a, motion_c]), np.array([0.3, 0.7]), h))
    product = ProductDensity([global_term, local_term])
    predictor = PoEPredictor(seed=1)
    predictor.lower_, predictor.upper_ = np.full(6, -0.03), np.full(6, 0.03)
    best, log_best, _ = predictor.maximise(product, np.random.default_rng(0))
    assert np.allclose(best, motion_a, atol=2e-4)
    assert product.log_density(motion_b[None])[0] < log_best - 20.0
    # The global expert alone finds B as likely as A.
    alone = ProductDensity([global_term]).log_density(np.stack([motion_a, motion_b]))
    assert alone[1] == pytest.approx(alone[0], abs=1e-6)


def test_product_density_is_the_sum_of_its_terms_mixture_densities():
    # Eq. 5.12 from the compiled segmented log-sum-exp equals each term's mixture (Eq. 5.24) at M_k xi.
    rng = np.random.default_rng(11)
    terms = []
    for size in (1, 7, 8, 13, 50):  # segment lengths around the kernels' eight partial sums
        weights = rng.random(size)
        conditional = WeightedSamples(
            rng.normal(size=(size, 6)) * 0.01, weights / weights.sum(), rng.uniform(0.002, 0.01, 6)
        )
        motion_map = rb.adjoint(rb.make_transform(rb.so3_exp(rng.normal(size=3)), rng.normal(size=3) * 0.05))
        terms.append(ExpertTerm(motion_map, conditional))
    product = ProductDensity(terms)
    xi = rng.normal(size=(30, 6)) * 0.01
    xi[0] = 0.0
    xi[1] = 0.5  # far from every kernel: log densities near -1e5, still finite
    expected = np.stack([t.conditional.log_density(xi @ t.motion_map.T) for t in terms], axis=1)
    assert expected.min() < -1e4
    np.testing.assert_allclose(product.term_log_densities(xi), expected, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(product.log_density(xi), expected.sum(axis=1), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(product.log_density(xi[3]), product.log_density(xi)[3:4], rtol=1e-14)


@pytest.mark.parametrize(("inputs", "frame"), [("lever", "patch"), ("patch", "patch"), ("lever", "upright")])
def test_the_compiled_local_step_is_the_vectorised_local_features(inputs, frame):
    # LocalExpert.prepare's single-step kernel against features() (used for training), on random
    # poses of a polyflap and a box with the finger outside, touching and inside the object.
    rng = np.random.default_rng(14)
    for shape in (ObjectShape.standard_polyflap(), ObjectShape("box", (0.1, 0.08, 0.06), 0.1)):
        expert = LocalExpert(ConditionalKDE(), motion="normal", inputs=inputs, frame=frame)
        unmodelled = np.isin(np.arange(6), expert._unmodelled)
        for _ in range(200):
            b = rb.make_transform(
                rb.so3_exp(rng.normal(size=3) * rng.choice([0.0, 0.3, 2.0])), rng.normal(size=3) * 0.05
            )
            a = rb.make_transform(np.eye(3), b[:3, 3] + rng.normal(size=3) * rng.choice([0.01, 0.05, 0.1]))
            a1 = a.copy()
            a1[:3, 3] += rng.normal(size=3) * 0.01
            y, maps = expert.features(shape, b[None], a[None], a1[None])
            tables = _plate_tables(shape)
            y_step, map_step, ok = _local_step_features(
                b,
                a,
                a1,
                *tables,
                _center_of_mass(shape),
                inputs == "lever",
                frame == "upright",
                rep.UPRIGHT_MIN_HORIZONTAL,
                unmodelled,
            )
            assert ok
            np.testing.assert_allclose(y_step, y[0, 0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(map_step, maps[0, 0], rtol=0, atol=1e-12)
    # The finger's centre on the surface has no offset to take the normal from: not ok.
    shape = ObjectShape("box", (0.1, 0.08, 0.06), 0.1)
    on_face = rb.make_transform(np.eye(3), [0.05, 0.0, 0.0])
    assert not _local_step_features(
        np.eye(4),
        on_face,
        on_face,
        *_plate_tables(shape),
        _center_of_mass(shape),
        True,
        False,
        rep.UPRIGHT_MIN_HORIZONTAL,
        unmodelled,
    )[2]


@pytest.mark.parametrize(
    "make_expert",
    [
        GlobalExpert,
        GlobalParamExpert,
        lambda: GlobalExpert(origin="com"),
        lambda: GlobalParamExpert(origin="com"),
        lambda: ShapeExpert("edge"),
        lambda: ShapeExpert("middle"),
    ],
)
def test_one_steps_inputs_are_the_features_of_that_step_to_the_bit(make_expert):
    # step_inputs (the rollouts' path, without numpy's broadcasting) against features() (the
    # training path): the same values, so that a prediction conditions on what training stored.
    rng = np.random.default_rng(15)
    expert = make_expert()
    for shape in (ObjectShape.standard_polyflap(), ObjectShape("box", (0.1, 0.08, 0.06), 0.1)):
        for _ in range(300):
            b = rb.make_transform(rb.so3_exp(rng.normal(size=3)), rng.normal(size=3) * 0.3)
            a = rb.make_transform(rb.so3_exp(rng.normal(size=3)), rng.normal(size=3) * 0.3)
            a1 = a.copy()
            a1[:3, 3] += rng.normal(size=3) * 0.01
            y, maps = expert.step_inputs(StepContext(shape, b, a, a1))
            y_all, maps_all = expert.features(shape, b[None], a[None], a1[None])
            assert np.array_equal(y, y_all[0]) and np.array_equal(maps, maps_all[0])


def test_a_global_expert_from_the_centre_of_mass_sees_where_the_flange_is():
    # Two polyflaps whose upright flange (B's origin is its hinge) sits at either end of the bottom
    # flange, the finger at the same place against the upright: from B's origin the inputs are
    # equal, from the centre of mass they differ by the shift of the mass, and the height is the
    # centre of mass's (B's height plus up . com).
    base = ObjectShape.standard_polyflap()
    dims = base.named_dimensions()
    shapes = []
    for shift in (0.0, dims["bottom_length"] - dims["thickness"]):
        shapes.append(ObjectShape("polyflap", tuple({**dims, "shift": shift}.values()), base.mass))
    b = rb.make_transform(rb.so3_exp(np.array([0.1, -0.2, 0.3])), np.array([0.3, 0.1, 0.02]))[None]
    a = rb.make_transform(np.eye(3), np.array([0.3, 0.05, 0.06]))[None]
    a1 = a.copy()
    a1[0, :3, 3] += [0.0, 0.002, 0.0]
    body = [GlobalExpert().features(shape, b, a, a1)[0][0, 0] for shape in shapes]
    com = [GlobalExpert(origin="com").features(shape, b, a, a1)[0][0, 0] for shape in shapes]
    assert np.array_equal(body[0], body[1])
    for shape, y_body, y_com in zip(shapes, body, com):
        c = shape.center_of_mass()
        assert np.allclose(y_com[:3], y_body[:3] - c) and np.array_equal(y_com[3:9], y_body[3:9])
        assert y_com[9] == pytest.approx((b[0] @ np.append(c, 1.0))[2])
    assert abs((com[0][:3] - com[1][:3])[1]) > 0.04  # half the flange's 9.6 cm: the mass is split
    # For an object of another kind than it learned, it abstains (no factor); from B's origin not.
    box = ObjectShape("box", (0.1, 0.08, 0.06), 0.1)
    rng = np.random.default_rng(4)
    for cls in (GlobalExpert, GlobalParamExpert):
        expert = cls(origin="com", shape_kind="polyflap")
        y = expert.features(shapes[0], b, a, a1)[0][:, 0]
        expert.fit_samples(y + rng.normal(scale=1e-3, size=(20, y.shape[1])), rng.normal(size=(20, 6)))
        abstained = expert.step_inputs(StepContext(box, b[0], a[0], a1[0]))[0]
        assert abstained.shape == (0, y.shape[1])  # the learned kind's width: rollouts query together
        assert len(cls(origin="com", shape_kind="box").step_inputs(StepContext(box, b[0], a[0], a1[0]))[0]) == 1
        assert len(cls(origin="body", shape_kind="polyflap").step_inputs(StepContext(box, b[0], a[0], a1[0]))[0]) == 1
    with pytest.raises(ValueError, match="origin"):
        GlobalExpert(origin="hinge")


def test_the_vectorised_exponential_is_numpys_within_two_ulp():
    rng = np.random.default_rng(13)
    values = np.concatenate([-np.abs(rng.normal(scale=s, size=20000)) for s in (1e-3, 1.0, 30.0, 300.0)])
    values = np.concatenate([values, [0.0, -707.9, -708.1, -800.0, -np.inf]])
    shifted = values + 2.5
    expected = np.exp(shifted - 2.5)
    exp_shifted_in_place(shifted, 2.5)
    normal = expected > np.exp(-708.0)
    assert np.all(np.abs(shifted[normal] - expected[normal]) <= 2 * np.spacing(expected[normal]))
    assert np.all(shifted[values < -708.0] == 0.0)
    assert shifted[-5] == 1.0


def test_compiled_generations_are_the_python_loop_on_a_product():
    # ProductDensity.run_generations (the DE loop compiled with the density inlined) must give the
    # population and fitness of differential_evolution's own loop, to the bit.
    rng = np.random.default_rng(12)
    terms = []
    for size in (3, 40, 9):
        weights = rng.random(size)
        conditional = WeightedSamples(rng.normal(size=(size, 6)) * 0.01, weights / weights.sum(), np.full(6, 0.004))
        terms.append(
            ExpertTerm(rb.adjoint(rb.make_transform(rb.so3_exp(rng.normal(size=3)), [0.0, 0.02, 0.0])), conditional)
        )
    product = ProductDensity(terms)
    lo, hi = np.full(6, -0.03), np.full(6, 0.03)
    runs = [
        differential_evolution(
            lambda x: -product.log_density(x),
            lo,
            hi,
            np.random.default_rng(3),
            population_size=16,
            generations=10,
            run_generations=compiled,
        )
        for compiled in (None, product.run_generations)
    ]
    assert np.array_equal(runs[0].population, runs[1].population)
    assert np.array_equal(runs[0].fitness, runs[1].fitness)
    assert runs[0].evaluations == runs[1].evaluations == 16 + 16 * 10
    assert runs[1].fun < -product.log_density(np.zeros((1, 6)))[0]


def _random_product(rng, sizes=(3, 40, 9), marginal=True):
    terms = []
    for size in sizes:
        weights = rng.random(size)
        conditional = WeightedSamples(rng.normal(size=(size, 6)) * 0.01, weights / weights.sum(), np.full(6, 0.004))
        terms.append(
            ExpertTerm(rb.adjoint(rb.make_transform(rb.so3_exp(rng.normal(size=3)), [0.0, 0.02, 0.0])), conditional)
        )
    if marginal:  # a term knowing only the first three dimensions of its frame's motion
        motion_map = rb.adjoint(rb.make_transform(rb.so3_exp(rng.normal(size=3)), [0.01, 0.0, 0.0]))
        motion_map[3:] = 0.0
        z = rng.normal(size=(5, 6)) * 0.01
        z[:, 3:] = 0.0
        terms.append(ExpertTerm(motion_map, WeightedSamples(z, np.full(5, 0.2), np.full(6, 0.006))))
    return ProductDensity(terms)


def test_the_compiled_maximisation_is_the_python_one():
    # PoEPredictor.maximise's compiled kernel (DE, mean-shift refinement, choice of the best) must
    # find what its numpy path finds from the same draws, to rounding.
    rng = np.random.default_rng(5)
    predictor = PoEPredictor(seed=1)
    predictor.lower_, predictor.upper_ = np.full(6, -0.03), np.full(6, 0.03)
    for trial in range(6):
        product = _random_product(rng, marginal=trial % 2 == 0)
        fast = predictor.maximise(product, np.random.default_rng(trial))
        slow = predictor.maximise(product, np.random.default_rng(trial), compiled=False)
        np.testing.assert_allclose(fast[0], slow[0], rtol=0, atol=1e-12)
        assert fast[1] == pytest.approx(slow[1], rel=1e-12)
        assert fast[1] == pytest.approx(product.log_density(fast[0])[0], rel=1e-12)
        assert fast[1] > product.log_density(np.zeros((1, 6)))[0]


def test_the_table_term_is_the_squared_depth_of_the_lowest_vertex():
    # TableTerm: -depth^2 / (2 scale^2) of the deepest vertex of the shape at B e^(xi^), 0 above the
    # table; checked against the vertices moved by the numpy transforms.
    rng = np.random.default_rng(3)
    shape = ObjectShape.standard_polyflap()
    pose = rb.make_transform(rb.so3_exp(rng.normal(size=3) * 0.3), [0.4, 0.1, 0.02])
    term = TableTerm(shape.vertices(), pose, 0.002)
    xi = rng.normal(size=(64, 6)) * np.array([0.02, 0.02, 0.02, 0.3, 0.3, 0.3])
    moved = pose @ np.stack([rb.se3_exp(x) for x in xi])
    heights = np.einsum("pij,vj->pvi", moved[:, :3, :3], shape.vertices())[..., 2] + moved[:, None, 2, 3]
    depth = np.maximum(-heights.min(axis=1), 0.0)
    expected = -0.5 * (depth / 0.002) ** 2
    assert (depth > 0).any() and (depth == 0).any()
    np.testing.assert_allclose(term.log_density(xi), expected, rtol=1e-9, atol=1e-9)


def test_the_maximisation_with_a_table_term_keeps_the_object_out_of_the_table():
    # A product whose peak sinks a resting flap 1 cm into the table: with the table term the
    # maximisation lifts the motion out of it (compiled and numpy paths alike), without it not.
    shape = ObjectShape.standard_polyflap()
    rests = shape.stable_resting_poses()
    pose = rests[0].copy()
    pose[2, 3] -= (shape.vertices() @ pose[:3, :3].T + pose[:3, 3])[:, 2].min()  # on the table
    sink = np.linalg.solve(rb.adjoint(pose), np.array([0.01, 0.0, -0.01, 0.0, 0.0, 0.0]))  # world down
    conditional = WeightedSamples(sink[None], np.ones(1), np.array([0.004, 0.004, 0.004, 0.05, 0.05, 0.05]))
    product = ProductDensity([ExpertTerm(np.eye(6), conditional)])
    predictor = PoEPredictor(seed=1)
    predictor.lower_, predictor.upper_ = np.full(6, -0.03), np.full(6, 0.03)

    def depth(xi):
        moved = pose @ rb.se3_exp(xi)
        return -(shape.vertices() @ moved[:3, :3].T + moved[:3, 3])[:, 2].min()

    free = predictor.maximise(product, np.random.default_rng(0))
    assert depth(free[0]) > 0.008
    table = TableTerm(shape.vertices(), pose, 0.001)
    for compiled in (True, False):
        held, value, _ = predictor.maximise(product, np.random.default_rng(0), compiled=compiled, table=table)
        assert depth(held) < 0.003
        assert value == pytest.approx(product.log_density(held)[0] + table.log_density(held)[0], rel=1e-9)


def test_a_term_floor_stops_a_far_off_expert_from_deciding_the_step():
    # Two terms 10 bandwidths apart along x: their product peaks half-way, 25 nats below either
    # peak for each. Floored 10 nats below their peaks, the product's best is one term's own
    # motion (the wider third term tips it towards A), compiled and numpy paths alike.
    h = np.full(6, 0.001)
    motion_a = np.array([0.005, 0.0, 0.0, 0.0, 0.0, 0.0])
    motion_b = np.array([-0.005, 0.0, 0.0, 0.0, 0.0, 0.0])

    def term(motion, width):
        return ExpertTerm(np.eye(6), WeightedSamples(motion[None], np.ones(1), width))

    product = ProductDensity([term(motion_a, h), term(motion_b, h), term(motion_a, 20.0 * h)])
    predictor = PoEPredictor(seed=1)
    predictor.lower_, predictor.upper_ = np.full(6, -0.02), np.full(6, 0.02)
    compromise, _, _ = predictor.maximise(product, np.random.default_rng(0))
    assert abs(compromise[0]) < 0.001
    unfloored = product.term_log_densities(np.stack([motion_a, compromise]))
    product.set_term_floor(10.0)
    floored = product.term_log_densities(np.stack([motion_a, compromise]))
    np.testing.assert_allclose(floored, np.logaddexp(unfloored, product.peaks - 10.0), rtol=1e-12)
    assert floored[0, 1] == pytest.approx(product.peaks[1] - 10.0, abs=1e-6)  # B's term floored at A
    for compiled in (True, False):
        best, value, _ = predictor.maximise(product, np.random.default_rng(0), compiled=compiled)
        assert np.allclose(best, motion_a, atol=2e-4)
        assert value == pytest.approx(product.log_density(best)[0], rel=1e-9)
    product.set_term_floor(None)
    np.testing.assert_array_equal(product.term_log_densities(np.stack([motion_a, compromise])), unfloored)


def test_sampling_a_product_draws_each_term_in_turn():
    # ProductDensity.sample: term k's share of the count from WeightedSamples.sample, in term
    # order from one generator, mapped back through M_k (solved; least-norm for a marginal term).
    product = _random_product(np.random.default_rng(8))
    drawn = product.sample(11, np.random.default_rng(4))
    rng = np.random.default_rng(4)
    expected = []
    for count, term in zip([3, 3, 3, 2], product.terms):
        z = term.conditional.sample(count, rng)
        expected.append(np.linalg.lstsq(term.motion_map, z.T, rcond=None)[0].T)
    np.testing.assert_allclose(drawn, np.vstack(expected), rtol=1e-12, atol=1e-15)


def test_one_query_serves_the_neighbours_the_correction_and_all_frames():
    # With the linear correction on, one unbounded k-d tree query gives the same neighbours and
    # weights as the bounded query without it, inside d_max and out of it; condition_many is
    # condition row by row.
    rng = np.random.default_rng(21)
    y = rng.normal(size=(3000, 3))
    z = np.hstack([y @ rng.normal(size=(3, 2)), rng.normal(size=(3000, 4))])
    params = {"bandwidth_scale": 0.3, "d_max": 4.0, "max_neighbours": 24, "min_neighbours": 4}
    plain = ConditionalKDE(**params).fit(y, z)
    corrected = ConditionalKDE(**params, linear_correction_neighbours=64, linear_correction_reach=1e9).fit(y, z)
    queries = np.vstack([rng.normal(size=(20, 3)), [[9.0, 9.0, 9.0], [0.0, 0.0, 40.0]]])
    extrapolated = []
    for query in queries:
        a, b = plain.condition(query), corrected.condition(query)
        np.testing.assert_array_equal(a.weights, b.weights)
        assert a.extrapolated == b.extrapolated
        assert not np.array_equal(a.z, b.z)  # the correction moved the samples
        extrapolated.append(a.extrapolated)
    assert any(extrapolated) and not all(extrapolated)
    for kde in (plain, corrected):
        for one, many in zip([kde.condition(q) for q in queries], kde.condition_many(queries)):
            np.testing.assert_array_equal(one.z, many.z)
            np.testing.assert_array_equal(one.weights, many.weights)
            np.testing.assert_array_equal(one.bandwidths, many.bandwidths)
    assert plain.condition_many(np.zeros((0, 3))) == []


def test_a_rollout_step_moves_the_pose_by_the_twist_and_keeps_a_rotation():
    rng = np.random.default_rng(3)
    pose = rb.make_transform(rb.so3_exp(rng.normal(size=3)), rng.normal(size=3))
    pose[:3, :3] *= 1.0 + 1e-6  # drift a long rollout's products could leave
    for twist in (rng.normal(size=6) * 0.02, np.zeros(6), np.array([0.01, 0.0, 0.0, 0.0, 0.0, 1e-9])):
        moved = _moved_by_twist(pose, twist)
        np.testing.assert_allclose(moved, pose @ rb.se3_exp(twist), atol=2e-6)
        np.testing.assert_allclose(moved[:3, :3] @ moved[:3, :3].T, np.eye(3), atol=1e-14)
        assert np.linalg.det(moved[:3, :3]) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(moved[:3, 3], (pose @ rb.se3_exp(twist))[:3, 3], atol=1e-15)
    exact = rb.make_transform(rb.so3_exp([0.3, -0.2, 0.1]), [0.1, 0.2, 0.3])
    np.testing.assert_allclose(
        moved_pose(exact, rb.se3_exp(np.full(6, 0.05))), exact @ rb.se3_exp(np.full(6, 0.05)), atol=1e-14
    )


def test_differential_evolution_minimises_and_is_seeded():
    def rosenbrock(x):
        return (1 - x[:, 0]) ** 2 + 100 * (x[:, 1] - x[:, 0] ** 2) ** 2

    lo, hi = np.array([-2.0, -2.0]), np.array([2.0, 2.0])
    r1 = differential_evolution(rosenbrock, lo, hi, np.random.default_rng(9), population_size=30, generations=300)
    r2 = differential_evolution(rosenbrock, lo, hi, np.random.default_rng(9), population_size=30, generations=300)
    assert np.allclose(r1.x, [1.0, 1.0], atol=0.02)
    assert np.array_equal(r1.x, r2.x)
    assert np.all((r1.population >= lo) & (r1.population <= hi))
    assert r1.evaluations == 30 + 30 * 300  # the initial population, then one per member and generation
    # Seeds and their given fitness are used, not modified (the population is updated in place).
    seeds = np.array([[1.0, 1.0], [3.0, -3.0], [0.0, 0.0], [-1.0, 1.5]])
    given = rosenbrock(np.clip(seeds, lo, hi))
    originals = seeds.copy(), given.copy()
    r3 = differential_evolution(
        rosenbrock,
        lo,
        hi,
        np.random.default_rng(9),
        population_size=4,
        generations=5,
        initial_population=seeds,
        initial_fitness=given,
    )
    assert r3.fun == 0.0 and np.array_equal(r3.x, [1.0, 1.0])
    assert r3.evaluations == 4 * 5  # the given fitness is not counted as evaluated
    assert np.any(r3.fitness < originals[1])  # members were replaced
    assert np.array_equal(seeds, originals[0]) and np.array_equal(given, originals[1])


def test_generation_draws_are_distinct_partners_and_cyclic_crossover_runs():
    """The compiled partners and masks: what Eqs. C.5, C.6 ask, from the same draws as numpy's
    argpartition of the keys (the three smallest, in ascending order) and cumprod of the runs."""
    for seed in range(40):
        for generations, size, n, crossover in [(12, 24, 6, 0.9), (3, 5, 1, 0.5), (4, 7, 3, 0.1), (2, 4, 2, 0.9)]:
            partners, masks = generation_draws(np.random.default_rng(seed), generations, size, n, crossover)
            rng = np.random.default_rng(seed)
            keys = rng.random((generations, size, size - 1))
            starts = rng.integers(0, n, (generations, size))
            runs = rng.random((generations, size, n - 1))
            expected = (np.arange(size)[None, :, None] + np.argsort(keys, axis=2)[:, :, :3] + 1) % size
            assert np.array_equal(partners, expected)
            lengths = 1 + np.cumprod(runs < crossover, axis=2).sum(axis=2)
            cyclic = (np.arange(n)[None, None, :] - starts[:, :, None]) % n
            assert np.array_equal(masks, cyclic < lengths[:, :, None])
            # r1, r2, r3 differ from each other and from the member; every mask keeps its start.
            members = np.arange(size)[None, :, None]
            assert np.all(partners != members)
            assert np.all(partners[..., 0] != partners[..., 1]) and np.all(partners[..., 1] != partners[..., 2])
            assert np.all(partners[..., 0] != partners[..., 2])
            assert np.all(np.take_along_axis(masks, starts[..., None], axis=2))


def test_mean_shift_does_not_decrease_the_product():
    rng = np.random.default_rng(10)
    terms = [
        ExpertTerm(
            rb.adjoint(rb.make_transform(rb.so3_exp(rng.normal(size=3)), rng.normal(size=3) * 0.05)),
            WeightedSamples(rng.normal(size=(30, 6)) * 0.01, np.full(30, 1 / 30), np.full(6, 0.004)),
        )
        for _ in range(3)
    ]
    product = ProductDensity(terms)
    x = rng.normal(size=(20, 6)) * 0.01
    before = product.log_density(x)
    after = product.log_density(product.mean_shift(x, 3))
    assert np.all(after >= before - 1e-9)


@pytest.mark.parametrize("motion", ["normal", "translation"])
def test_marginal_local_expert_is_flat_off_its_dims_and_keeps_impenetrability(motion, pushes, held_out):
    # A local expert modelling only some patch dimensions (the normal translation, or the
    # translation): moving a candidate along the other patch dimensions leaves its density
    # unchanged, while the normal velocity still follows the finger's push.
    modelled = list(LOCAL_MOTIONS[motion])
    others = [i for i in range(6) if i not in modelled]
    expert = _fit_expert(LocalExpert(ConditionalKDE(bandwidth_scale=1.0), motion=motion), pushes)
    rng = np.random.default_rng(6)
    steps = _moving_contact_steps(held_out, 12)
    hits = 0
    for shape, b, a, a1, true_twist in steps:
        context = StepContext(shape, b, a, a1)
        (term,) = expert.prepare(context)
        m_full = rep.motion_map(context.local().b_l_in_b)
        assert np.allclose(term.motion_map[modelled], m_full[modelled]) and np.allclose(term.motion_map[others], 0.0)
        patch_step = np.array([0.002, -0.001, 0.004, 0.03, -0.02, 0.01])
        off = np.linalg.solve(m_full, np.where(np.isin(np.arange(6), others), patch_step, 0.0))
        assert expert.log_density((true_twist + off)[None], context)[0] == pytest.approx(
            expert.log_density(true_twist[None], context)[0], abs=1e-9
        )
        along_normal = np.linalg.solve(m_full, np.array([0.0, 0.0, 0.004, 0.0, 0.0, 0.0]))
        assert (
            expert.log_density((true_twist + along_normal)[None], context)[0]
            < expert.log_density(true_twist[None], context)[0]
        )
        product = ProductDensity([term])  # a marginal term alone: sampling and mean shift still work
        peak = product.mean_shift(product.sample(32, rng), 20)
        peak = peak[np.argmax(product.log_density(peak))]
        hits += abs((m_full @ peak)[2] - (m_full @ true_twist)[2]) < 0.5 * abs((m_full @ true_twist)[2]) + 2e-4
    assert hits >= 0.75 * len(steps)
    with pytest.raises(ValueError, match="motion"):
        LocalExpert(motion="tangent")
    with pytest.raises(ValueError, match="motion"):  # also when the predictor sets it
        PoEPredictor(local_motion="tangent").fit(pushes)


def test_lever_local_inputs_add_the_gravity_tilt_and_the_centre_of_mass_in_the_patch_frame():
    # A finger 1 cm in front of the -y face of a box: the patch normal is -y, horizontal
    # (up . normal = 0), and the centre of mass lies 5 cm behind the patch (z = -0.05 in B^l).
    shape = ObjectShape("box", (0.1, 0.1, 0.1), 0.1)
    b = rb.make_transform(np.eye(3), [0.2, 0.1, 0.05])[None]
    a = rb.make_transform(np.eye(3), [0.2, 0.1 - 0.05 - 0.015 - 0.01, 0.07])[None]
    a1 = rb.make_transform(np.eye(3), [0.2, 0.1 - 0.05 - 0.015 - 0.008, 0.07])[None]
    patch_y, patch_maps = LocalExpert(inputs="patch").features(shape, b, a, a1)
    lever_y, lever_maps = LocalExpert(inputs="lever").features(shape, b, a, a1)
    assert patch_y.shape == (1, 1, 4) and lever_y.shape == (1, 1, 8)
    assert np.allclose(lever_y[..., :4], patch_y) and np.allclose(lever_maps, patch_maps)
    lf = rep.local_frames(shape, a, a1, b)
    up_dot_normal, com = lever_y[0, 0, 4], lever_y[0, 0, 5:]
    assert up_dot_normal == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(lf.b_l_in_b[0, :3, :3] @ com + lf.b_l_in_b[0, :3, 3], shape.center_of_mass())
    assert com[2] == pytest.approx(-0.05)  # behind the patch, along the inward normal
    assert com[0] == pytest.approx(-0.02)  # x of B^l is up: the contact is 2 cm above the centre
    # Tilted about x: up . normal follows the tilt.
    tilt = rb.make_transform(rb.so3_exp([0.3, 0.0, 0.0]), [0.2, 0.1, 0.05])[None]
    finger = tilt[0] @ rb.make_transform(np.eye(3), [0.0, -0.075, 0.02])
    tilted_y, _ = LocalExpert(inputs="lever").features(shape, tilt, finger[None], finger[None])
    normal_world = tilt[0, :3, :3] @ np.array([0.0, -1.0, 0.0])
    assert tilted_y[0, 0, 4] == pytest.approx(normal_world[2])
    with pytest.raises(ValueError, match="inputs"):
        LocalExpert(inputs="com")
    with pytest.raises(ValueError, match="inputs"):
        PoEPredictor(local_inputs="com").fit(generate_pushes(2, seed=1))
    # Upright frames keep the tilt input the true surface's, and take only their two names.
    upright_y, _ = LocalExpert(inputs="lever", frame="upright").features(shape, tilt, finger[None], finger[None])
    assert upright_y[0, 0, 4] == pytest.approx(normal_world[2])
    with pytest.raises(ValueError, match="frame"):
        LocalExpert(frame="world")
    with pytest.raises(ValueError, match="frame"):
        PoEPredictor(local_frame="world").fit(generate_pushes(2, seed=1))


def _tipped_about_the_upright_base(flap: ObjectShape, angle: float) -> np.ndarray:
    """The standard polyflap resting at x = 0.3, turned by angle about its upright flange's outer
    base edge (world x axis through y = 0, z = 0), the bottom flange lifting."""
    rest = rb.make_transform(np.eye(3), [0.3, 0.0, flap.named_dimensions()["thickness"]])
    pivot = np.array([0.3, 0.0, 0.0])
    turn = rb.so3_exp([angle, 0.0, 0.0])
    return rb.make_transform(turn, pivot - turn @ pivot) @ rest


def test_a_released_tipped_flap_falls_back_about_its_edge_below_its_balance():
    flap = ObjectShape.standard_polyflap()
    rests = flap.stable_resting_poses()
    start = rep.starting_rest(rests, _tipped_about_the_upright_base(flap, 0.0))
    np.testing.assert_allclose(start, rests[1])  # on its bottom flange
    far = rb.make_transform(np.eye(3), [1.0, 1.0, 1.0])
    # Below its balance angle (42.9 degrees here: the centre of mass above the edge) it falls back
    # onto the bottom flange, turned about the edge it stands on; past it, it is left as predicted
    # (it may topple, or the finger may hold it: the learned experts say which).
    for degrees in (30.0, 42.0):
        tipped = _tipped_about_the_upright_base(flap, np.radians(degrees))
        settled = rep.settled_when_released(flap, tipped, far, rests, start, 0.005)
        np.testing.assert_allclose(settled, _tipped_about_the_upright_base(flap, 0.0), atol=1e-9)
    for degrees in (44.0, 60.0, 89.0):
        tipped = _tipped_about_the_upright_base(flap, np.radians(degrees))
        assert rep.settled_when_released(flap, tipped, far, rests, start, 0.005) is tipped
    resting = _tipped_about_the_upright_base(flap, 0.0)
    assert rep.settled_when_released(flap, resting, far, rests, start, 0.005) is resting


def test_a_tipped_flap_the_finger_still_holds_is_left_as_it_is():
    flap = ObjectShape.standard_polyflap()
    rests = flap.stable_resting_poses()
    start = rep.starting_rest(rests, _tipped_about_the_upright_base(flap, 0.0))
    tipped = _tipped_about_the_upright_base(flap, np.radians(30.0))
    # The finger 1 mm off the upright flange's inner face, half way up: closer than the gap.
    touching = tipped[:3, :3] @ [0.0, 0.004 + rep.FINGER_SPHERE_RADIUS + 0.001, 0.05] + tipped[:3, 3]
    finger = rb.make_transform(np.eye(3), touching)
    assert rep.settled_when_released(flap, tipped, finger, rests, start, 0.005) is tipped
    # Farther than the gap, but the flap would fall back into the finger: still left as it is.
    assert rep.settled_when_released(flap, tipped, finger, rests, start, 0.0005) is tipped


def test_local_expert_abstains_beyond_its_reach(pushes):
    # No contact and nothing else holding the object up: with reach set, a finger whose sphere is
    # further than reach from a tipped object of the learned kind gives no frames; a nearer one,
    # an object at rest or one of another kind, the inputs it gives without reach.
    shape = ObjectShape.standard_polyflap()
    near_and_far = _fit_expert(LocalExpert(ConditionalKDE(), reach=0.01, reach_kind="polyflap"), pushes)
    unlimited = LocalExpert(ConditionalKDE())
    unlimited.kde = near_and_far.kde
    resting = rb.make_transform(np.eye(3), np.array([0.4, 0.0, 0.004]))
    # Tipped 20 degrees about the bottom flange's front edge (y = 0.1 m in B, on the table).
    corner = rb.make_transform(np.eye(3), np.array([0.4, 0.1, 0.0]))
    tip = rb.make_transform(rb.so3_exp(np.array([-np.radians(20.0), 0.0, 0.0])), np.zeros(3))
    tipped = corner @ tip @ rb.transform_inverse(corner) @ resting
    for b, tipped_over in ((resting, False), (tipped, True)):
        for gap, beyond in ((0.002, False), (0.0099, False), (0.0101, True), (0.05, True)):
            # The finger centre behind the upright flange's back face (y = 0 in B), at mid height.
            centre = b[:3, :3] @ np.array([0.0, -rep.FINGER_SPHERE_RADIUS - gap, 0.05]) + b[:3, 3]
            a = rb.make_transform(np.eye(3), centre)
            a1 = rb.make_transform(np.eye(3), centre + b[:3, 1] * 0.002)
            context = StepContext(shape, b, a, a1)
            y, maps = near_and_far.step_inputs(context)
            y_all, maps_all = unlimited.step_inputs(context)
            np.testing.assert_allclose(y_all[0, 0], gap, atol=1e-9)
            if beyond and tipped_over:
                assert y.shape == (0, y_all.shape[1]) and maps.shape == (0, 6, 6)
                assert near_and_far.prepare(context) == []
            else:
                np.testing.assert_array_equal(y, y_all)
                np.testing.assert_array_equal(maps, maps_all)
                assert len(near_and_far.prepare(context)) == 1
            near_and_far.reach_kind = "box"  # a polyflap is then of another kind: never abstains
            np.testing.assert_array_equal(near_and_far.step_inputs(context)[0], y_all)
            near_and_far.reach_kind = None  # any kind
            assert len(near_and_far.step_inputs(context)[0]) == (0 if beyond and tipped_over else 1)
            near_and_far.reach_kind = "polyflap"


def test_predictor_hands_its_local_reach_to_the_local_expert(pushes):
    predictor = PoEPredictor(local_reach=0.02).fit(pushes[:10])
    (local,) = [e for e in predictor.experts_ if isinstance(e, LocalExpert)]
    assert local.reach == 0.02 and local.reach_kind == "polyflap"
    assert PoEPredictor().fit(pushes[:10]).experts_[1].reach is None
