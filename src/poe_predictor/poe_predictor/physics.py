"""Simplified physics prediction (thesis Chapter 6) and its product with learned experts (Eq. 6.9).

The object is a set of N "volumetric" particles v^i rigidly attached to it (Fig. 6.1, drawn once
from a seed). At every step the object's motion q is the minimiser of the work (Eqs. 6.1, 6.2)

    E(q) = E^a(q) + E^g(q) + E^f(q) + E^r(q)

- E^a = C_a |sum_i (q v_t^i - 2 v_t^i + v_t-1^i)|     acceleration / momentum   (Eq. 6.3)
- E^g = -C_g sum_i G . (q v_t^i - v_t^i)             gravity, G = (0, 0, -1)  (Eq. 6.4)
- E^f = C_f sum_{i in V_f} |q v_t^i - v_t^i|          sliding friction on the ground (Eq. 6.5)
- E^r = C_r sum_{i in V_r} d_i(q v_t^i)              penetration of finger and ground (Eq. 6.6)
- E^s = C_s |(I - n n^T)(q p - p - (a_t+1 - a_t))|    sliding of the finger on the object (not in
  the thesis; off by default, C_s = 0)

found by differential evolution (Appendix C.1; the PoE helper's vectorised DE, all candidates
of a generation scored in one batch). Defaults of the original code (facts.md): weights
penetration 1000, gravity 10, friction 50, momentum 1. Energies become a density by the
Boltzmann distribution p(q) = exp(-E(q)/kT) / Z(T) (Eqs. 6.7, 6.8; k = 1, T in energy units).

Deviations (documented; speed and robustness):
- Sums over particles are means (divided by N), so the weights C_* do not depend on N (this only
  rescales the temperature). The original code used 5000 object points; the default here is
  300 particles drawn uniformly in the volume (metrics.sample_volume).
- V_f = the particles within contact_distance (5 mm) of the ground at the start of the step.
  Eq. 6.5 is kept literally (a sum over V_f, divided by N like every particle sum), so the
  effective friction coefficient is C_f / C_g times the fraction of particles near the ground:
  about 2.5 for the standard polyflap (its 4 mm bottom flange holds half the volume) and 0.25
  for a 0.1 m cube. (Averaging over V_f instead would give 5 for every object, which makes a
  box pushed through its middle tip over rather than slide.)
- E^r (Eq. 6.6) measures penetration exactly from the geometry instead of by counting
  particles: for the ground the depths of the object's plate corners below z = 0 (for solid
  boxes the deepest point is a corner), for the finger the depth of its sphere tip (r = 0.015 m)
  and of a few points on its rod (r = 0.006 m) inside the object (ObjectShape.signed_distance).
  Depths are in metres and summed, not averaged: a finger 1 mm inside costs C_r * 0.001.
- The original accepted a candidate only if the penetration did not grow and the energy fell;
  here the DE's greedy selection on E (with C_r >> the other weights) plays that role, and the
  motion is kept at the identity unless the best candidate lowers E below E(identity).
- Where the finger is farther than a margin from the object and the object rested in the
  previous step (an approach step), the DE is skipped: q = identity, E = 0 (the minimum up to
  DE noise). Candidates are parametrised by the twist about the centre of mass in body axes;
  the DE (population 24, 20 generations) is followed by 10 generations in a box shrunk to a
  tenth around the best (local refinement) and a compass search (12 probes per batch, step
  halved on failure, polish_iterations batches), and seeded with the identity, the previous
  step's motion and the finger's translation.
- The first step uses v_t-1 = v_t (the object starts at rest).
- E^s is an addition (finger_friction, default 0, which leaves every energy as the thesis's): the
  thesis's terms let the finger only push along the contact normal, so an object dragged by a
  high-friction fingertip is out of their reach. Eq. 6.5 applied to the finger as a second moving
  ground: p is the object's surface point nearest the finger's sphere at the end of the step
  (taken where the object stands at its start), n the surface normal there, and the work is the
  tangential slip of the object's material point at p against the finger's step. Active only
  when the sphere comes within contact_distance of the surface. Its work does not depend on a
  normal force (the energies have none), so a flap the finger topples or passes over in reality
  can be dragged along instead (seen in about 5 % of reality pushes; experiments.definitions).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numba import njit

from poe_predictor import representation as rep
from poe_predictor.differential_evolution import (
    crossover_vectors,
    differential_evolution,
    generation_draws,
    keep_better,
    start_population,
)
from poe_predictor.experts import StepContext
from poe_predictor.lockstep import Rollout, run_alone, run_in_lockstep
from poe_predictor.metrics import sample_volume
from poe_predictor.prediction import (
    Prediction,
    PredictionInputError,
    PushInput,
    check_shape_kind,
    validate_push_request,
)
from poe_predictor.product_of_experts import conditioned_product, moved_pose, negative_log_product_density
from poe_predictor.reductions import sum8
from pushcell_common import katana
from pushcell_common import rigid_body as rb
from pushcell_common.rigid_body_compiled import se3_exp_into
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import Trial

Array = np.ndarray

ROD_SAMPLES = 4  # points on the finger rod (besides the sphere) checked for penetration
REST_MARGIN = 0.005  # m, least finger-object distance of a skipped approach step (_at_rest_step)
GROUND_TOLERANCE = 1e-4  # m, summed corner depth below which a resting object counts as standing on the table


@dataclass
class EnergyWeights:
    """The work-type constants C_* of Eqs. 6.3-6.6 (defaults of the original code, facts.md)."""

    penetration: float = 1000.0
    gravity: float = 10.0
    friction: float = 50.0
    momentum: float = 1.0
    finger_friction: float = 0.0  # E^s, finger sliding on the object (not in the thesis; module docstring)


def boltzmann_log_density(energies: Array, temperature: float, normalise: bool = False) -> Array:
    """log p_Boltzmann = -E / kT - log Z(T) (Eqs. 6.7, 6.8; k = 1).

    normalise=False drops log Z (a constant per step, Sec. 6.2.2); normalise=True computes Z as
    the sum of exp(-E/kT) over the given energies (Eq. 6.8 over a candidate set).
    """
    if not temperature > 0.0:
        raise ValueError(f"temperature: must be positive, got {temperature}")
    log_p = -np.asarray(energies, dtype=float) / float(temperature)
    if normalise:
        m = log_p.max()
        log_p = log_p - (m + np.log(np.exp(log_p - m).sum()))
    return log_p


class SimplifiedPhysics:
    """The work terms of Eqs. 6.2-6.6 for one object, vectorised over candidate motions."""

    def __init__(
        self,
        shape: ObjectShape,
        num_particles: int = 300,
        weights: EnergyWeights | None = None,
        contact_distance: float = 0.005,
        seed: int = 0,
    ) -> None:
        if num_particles < 1:
            raise ValueError(f"num_particles: must be at least 1, got {num_particles}")
        self.shape = shape
        self.weights = weights or EnergyWeights()
        self.contact_distance = float(contact_distance)
        self.particles = sample_volume(shape, int(num_particles), np.random.default_rng(seed))  # body frame
        self.vertices = shape.vertices()
        self.com = shape.center_of_mass()
        self.com_frame = rb.make_transform(np.eye(3), self.com)
        self.com_frame_inv = rb.transform_inverse(self.com_frame)
        rod = np.zeros((ROD_SAMPLES + 1, 3))
        rod[1:, 2] = np.linspace(katana.FINGER_SPHERE_RADIUS, katana.FINGER_ROD_LENGTH, ROD_SAMPLES)
        self.finger_points = rod  # in A: sphere centre, then points on the rod axis
        self.finger_radii = np.array([katana.FINGER_SPHERE_RADIUS] + [katana.FINGER_ROD_RADIUS] * ROD_SAMPLES)

    def body_motions(self, com_twists: Array) -> Array:
        """Body motions T^{B_t,B_t+1} (P,4,4) from twists about the centre of mass in body axes (P,6):
        T_c e^(xi^) T_c^-1 with T_c the translation to the centre of mass."""
        x = np.atleast_2d(np.asarray(com_twists, dtype=float))
        v, w = x[:, :3], x[:, 3:]
        # Closed form of e^(xi^) (Appendix A.3.2, Rodrigues and the SO(3) left Jacobian), fused for speed.
        th2 = np.einsum("pi,pi->p", w, w)
        th = np.sqrt(th2)
        small = th < 1e-4
        safe = np.where(small, 1.0, th)
        a = np.where(small, 1.0 - th2 / 6.0, np.sin(safe) / safe)
        b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
        c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (safe - np.sin(safe)) / safe**3)
        k = np.zeros((len(x), 3, 3))
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
        k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
        outer = w[:, :, None] * w[:, None, :]  # K^2 = w w^T - |w|^2 I
        rot = a[:, None, None] * k + b[:, None, None] * outer
        rot[:, [0, 1, 2], [0, 1, 2]] += (1.0 - b * th2)[:, None]
        wv = np.einsum("pi,pi->p", w, v)
        trans = v + b[:, None] * np.cross(w, v) + c[:, None] * (w * wv[:, None] - th2[:, None] * v)
        out = np.zeros((len(x), 4, 4))
        out[:, :3, :3] = rot
        out[:, :3, 3] = trans + self.com - rot @ self.com
        out[:, 3, 3] = 1.0
        return out

    def finger_contact(
        self, object_pose: Array, finger_pose: Array | None, next_finger_pose: Array
    ) -> tuple[Array, Array, Array, bool]:
        """The contact of E^s, in B_t (module docstring): (p - c, n, finger step, active). p is the
        object's surface point nearest the finger's sphere centre at the end of the step, with the
        object where it stands; n the outward normal there; the step a_t+1 - a_t of the sphere in
        B_t axes; active when the sphere comes within contact_distance of the surface (never
        without finger_pose, the finger's pose at the start of the step)."""
        if finger_pose is None:
            return np.zeros(3), np.zeros(3), np.zeros(3), False
        b = np.asarray(object_pose, float)
        b_rot, b_pos = b[:3, :3], b[:3, 3]
        end = b_rot.T @ (np.asarray(next_finger_pose, float)[:3, 3] - b_pos)
        points, signed = self.shape.closest_surface_points(end[None])
        point, signed = points[0], float(signed[0])
        offset = end - point
        length = float(np.linalg.norm(offset))
        if length < 1e-9:
            return point - self.com, np.zeros(3), np.zeros(3), False
        normal = offset / length * np.sign(signed)
        step = b_rot.T @ (np.asarray(next_finger_pose, float)[:3, 3] - np.asarray(finger_pose, float)[:3, 3])
        active = signed - rep.FINGER_SPHERE_RADIUS <= self.contact_distance
        return point - self.com, normal, step, bool(active)

    def step_energy(
        self, object_pose: Array, previous_pose: Array, next_finger_pose: Array, finger_pose: Array | None = None
    ):
        """A function com_twists (P,6) -> E(q) (P,) of Eq. 6.2 (plus E^s when finger_pose, the
        finger's pose at the start of the step, is given), equal (up to rounding) to
        step_terms(...)(body_motions(com_twists))["energy"], evaluated by one compiled kernel
        (_fused_step_energies; the DE calls it with small batches, so numpy's per-operation cost
        dominated)."""
        tables = self.step_energy_tables(object_pose, previous_pose, next_finger_pose, finger_pose)
        return lambda com_twists: step_energies(com_twists, tables)

    def step_energy_tables(
        self, object_pose: Array, previous_pose: Array, next_finger_pose: Array, finger_pose: Array | None = None
    ) -> tuple:
        """The arguments of _fused_step_energies after the candidates: the tables of step_energy's
        step, fixed within it (compiled callers such as _physics_generations take them directly).
        Everything is in B_t about the centre of mass: a body point v moves by
        d(v) = (R - I)(v - c) + t for the motion (t, R) about c, and the friction and momentum
        norms do not depend on B_t's rotation."""
        w_ = self.weights
        b = np.asarray(object_pose, float)
        b_rot, b_pos = b[:3, :3], b[:3, 3]
        up = np.ascontiguousarray(b_rot[2])  # world up in B_t
        com = self.com
        centroid = self.particles.mean(axis=0)
        c_now = b_rot @ centroid + b_pos
        c_prev = previous_pose[:3, :3] @ centroid + previous_pose[:3, 3]
        back = b_rot.T @ (c_now - c_prev)  # previous centroid step, in B_t
        centroid_c = centroid - com
        v = self.particles @ b_rot.T + b_pos
        ground_c = np.ascontiguousarray((self.particles[v[:, 2] <= self.contact_distance] - com).T)  # V_f about c (3,G)
        finger_world = rb.transform_points(next_finger_pose, self.finger_points)
        finger_c = np.ascontiguousarray((finger_world - b_pos) @ b_rot - com)  # (F,3) in B_t about c
        plate_axes, plate_offsets, plate_half = self._plate_tables()
        plate_offsets = plate_offsets - com @ plate_axes
        corners_c = self.vertices - com  # (V,3)
        corner_base = float(up @ com + b_pos[2])
        sliding = finger_pose if w_.finger_friction else None  # C_s = 0: no contact to find
        contact_c, normal, finger_step, active = self.finger_contact(b, sliding, next_finger_pose)
        # C_a, C_g, C_f / N, C_r: the per-particle sums of Eqs. 6.3-6.5 are means (module docstring); C_s.
        weights = np.array([w_.momentum, w_.gravity, w_.friction / len(self.particles), w_.penetration, 0.0])
        if active:
            weights[4] = w_.finger_friction
        tables = (centroid_c, back, up, ground_c, finger_c, self.finger_radii, plate_axes, plate_offsets)
        return tables + (plate_half, corners_c, corner_base, contact_c, normal, finger_step, weights)

    def _plate_tables(self) -> tuple[Array, Array, Array]:
        """(axes (3, 3L), offsets (3L,), half extents (L,3)): the plate coordinates of body points p
        are p @ axes - offsets (ObjectShape.signed_distance for all L plates in one product)."""
        if not hasattr(self, "_plates"):
            plates = self.shape.plates
            axes = np.hstack([pl.rotation for pl in plates])
            offsets = np.concatenate([pl.center @ pl.rotation for pl in plates])
            self._plates = (axes, offsets, np.stack([pl.half_extents for pl in plates]))
        return self._plates

    def com_twists(self, body_motions: Array) -> Array:
        return rb.se3_log(self.com_frame_inv @ np.asarray(body_motions, float) @ self.com_frame)

    def finger_depth(self, finger_pose: Array, object_poses: Array) -> Array:
        """Summed penetration depth (m) of the finger's sphere and rod into the object (P,)."""
        world = rb.transform_points(finger_pose, self.finger_points)  # (F,3)
        local = rb.transform_points(rb.transform_inverse(object_poses), world)  # (P,F,3)
        return np.maximum(self.finger_radii - self.shape.signed_distance(local), 0.0).sum(axis=-1)

    def ground_depth(self, object_poses: Array) -> Array:
        """Summed depth (m) of the object's corners below the table (P,)."""
        z = rb.transform_points(object_poses, self.vertices)[..., 2]
        return np.maximum(-z, 0.0).sum(axis=-1)

    def terms(
        self, object_pose: Array, previous_pose: Array, next_finger_pose: Array, body_motions: Array
    ) -> dict[str, Array]:
        """Work terms (each (P,)) of moving the object from object_pose (B_t, whose previous pose
        was previous_pose B_t-1) by body motions (P,4,4) while the finger moves to next_finger_pose."""
        return self.step_terms(object_pose, previous_pose, next_finger_pose)(body_motions)

    def energy(self, object_pose: Array, previous_pose: Array, next_finger_pose: Array, body_motions: Array) -> Array:
        """E(q) of Eq. 6.2 for candidate body motions (P,4,4) -> (P,)."""
        return self.terms(object_pose, previous_pose, next_finger_pose, body_motions)["energy"]

    def step_terms(
        self, object_pose: Array, previous_pose: Array, next_finger_pose: Array, finger_pose: Array | None = None
    ):
        """A function body_motions (P,4,4) -> work terms, with everything fixed within the step
        precomputed. The sums of Eqs. 6.3 and 6.4 are linear in the particles, so they are
        evaluated exactly on the particles' centroid; Eq. 6.5 only on the particles of V_f; E^s
        (finger_friction) only when finger_pose is given."""
        w = self.weights
        b = np.asarray(object_pose, float)
        n = len(self.particles)
        centroid = self.particles.mean(axis=0)
        c_now = b[:3, :3] @ centroid + b[:3, 3]
        c_prev = previous_pose[:3, :3] @ centroid + previous_pose[:3, 3]
        v = rb.transform_points(b, self.particles)
        on_ground = v[:, 2] <= self.contact_distance  # V_f
        ground_body = self.particles[on_ground]
        ground_world = v[on_ground]
        finger_world = rb.transform_points(next_finger_pose, self.finger_points)  # (F,3)
        finger_in_b = rb.transform_points(rb.transform_inverse(b), finger_world)  # (F,3) in B_t
        radii = self.finger_radii
        shape = self.shape
        contact_c, normal, finger_step, active = self.finger_contact(b, finger_pose, next_finger_pose)
        contact = contact_c + self.com

        def terms(body_motions: Array) -> dict[str, Array]:
            m = np.asarray(body_motions, float)
            rot = b[:3, :3] @ m[:, :3, :3]  # (P,3,3) rotation of B_t+1
            pos = m[:, :3, 3] @ b[:3, :3].T + b[:3, 3]  # (P,3) origin of B_t+1
            c_new = rot @ centroid + pos  # (P,3) particle centroid after the move
            acc = c_new - 2.0 * c_now + c_prev
            accel = np.sqrt(np.einsum("pi,pi->p", acc, acc))  # Eq. 6.3 / N
            gravity = c_new[:, 2] - c_now[2]  # Eq. 6.4 / N, G = (0, 0, -1)
            if len(ground_body):
                moved = ground_body @ np.swapaxes(rot, 1, 2) + pos[:, None, :]
                slide = moved - ground_world
                friction = np.sqrt(np.einsum("pni,pni->pn", slide, slide)).sum(axis=1) / n  # Eq. 6.5 / N
            else:
                friction = np.zeros(len(m))
            # Eq. 6.6: finger points in B_t+1 = M^-1 (points in B_t); corners below the table.
            rel = finger_in_b[None, :, :] - m[:, None, :3, 3]
            local = np.einsum("pji,pfj->pfi", m[:, :3, :3], rel)
            finger = np.maximum(radii - shape.signed_distance(local), 0.0).sum(axis=-1)
            corner_z = np.einsum("pj,vj->pv", rot[:, 2, :], self.vertices) + pos[:, 2:3]
            ground = np.maximum(-corner_z, 0.0).sum(axis=-1)
            penetration = finger + ground
            if active:  # E^s: tangential slip of the object's point under the finger against the finger
                slip = m[:, :3, :3] @ contact + m[:, :3, 3] - contact - finger_step
                slip = slip - np.outer(slip @ normal, normal)
                finger_slide = np.sqrt(np.einsum("pi,pi->p", slip, slip))
            else:
                finger_slide = np.zeros(len(m))
            total = w.momentum * accel + w.gravity * gravity + w.friction * friction + w.penetration * penetration
            total = total + w.finger_friction * finger_slide
            return {
                "momentum": accel,
                "gravity": gravity,
                "friction": friction,
                "penetration": penetration,
                "finger_friction": finger_slide,
                "energy": total,
            }

        return terms


def step_energies(com_twists: Array, tables: tuple) -> Array:
    """E(q) (P,) of candidate twists about the COM (P,6), or (6,), for SimplifiedPhysics.step_energy_tables."""
    x = np.ascontiguousarray(np.atleast_2d(np.asarray(com_twists, dtype=float)))
    return _fused_step_energies(x, *tables)


def step_objective(
    energy_tables: tuple, temperature: float, com_to_body: Array, product: Any = None
) -> tuple[Callable[[Array], Array], Callable | None]:
    """The DE objective of one physics step, -log of Eq. 6.9's product: E(q)/kT minus the experts'
    log density (product None: the physics alone), of candidate twists about the COM (P,6); and
    differential_evolution's run_generations doing the same in one compiled loop
    (_physics_generations), or None where the product's compiled density would not give its values."""

    def objective(x: Array) -> Array:
        cost = step_energies(x, energy_tables) / temperature
        if product is not None:
            cost = cost - product.log_density(x @ com_to_body.T)
        return cost

    if product is not None and not product.compiled_generations:
        return objective, None
    product_tables = _NO_PRODUCT if product is None else product.kernel_tables()

    def run_generations(pop, fit, partners, masks, factor, lower, upper):
        _physics_generations(
            pop, fit, partners, masks, factor, lower, upper, energy_tables,
            float(temperature), com_to_body, product is not None, product_tables,
        )  # fmt: skip

    return objective, run_generations


@njit(cache=True)
def _fused_step_energies(
    twists: Array,
    centroid_c: Array,
    back: Array,
    up: Array,
    ground_c: Array,
    finger_c: Array,
    finger_radii: Array,
    plate_axes: Array,
    plate_offsets: Array,
    plate_half: Array,
    corners_c: Array,
    corner_base: float,
    contact_c: Array,
    contact_normal: Array,
    finger_step: Array,
    weights: Array,
) -> Array:
    """E(q) (P,) of Eq. 6.2 for twists (P,6) about the centre of mass, one candidate at a time
    (SimplifiedPhysics.step_energy prepares the tables; step_terms is the reference). In B_t about
    the centre of mass c a body point v moves by d(v) = (R - I)(v - c) + t."""
    energies = np.empty(len(twists))
    rot = np.empty((3, 3))
    rot_minus = np.empty((3, 3))  # R - I
    trans = np.empty(3)
    slides = np.empty(ground_c.shape[1])
    for p in range(len(twists)):
        se3_exp_into(twists[p], rot, trans)
        for i in range(3):
            for j in range(3):
                rot_minus[i, j] = rot[i, j] - 1.0 if i == j else rot[i, j]
        # Eq. 6.3 / N on the centroid (in B_t axes; the norm is the same), Eq. 6.4 / N, G = (0, 0, -1).
        acc2 = 0.0
        rise = 0.0
        for i in range(3):
            d = rot_minus[i, 0] * centroid_c[0] + rot_minus[i, 1] * centroid_c[1] + rot_minus[i, 2] * centroid_c[2]
            d += trans[i]
            acc2 += (d - back[i]) ** 2
            rise += d * up[i]
        total = weights[0] * np.sqrt(acc2) + weights[1] * rise
        # Eq. 6.5 / N over V_f: the slide |d(v)| of each particle.
        r00, r01, r02, r10, r11, r12 = (
            rot_minus[0, 0],
            rot_minus[0, 1],
            rot_minus[0, 2],
            rot_minus[1, 0],
            rot_minus[1, 1],
            rot_minus[1, 2],
        )
        r20, r21, r22, t0, t1, t2 = rot_minus[2, 0], rot_minus[2, 1], rot_minus[2, 2], trans[0], trans[1], trans[2]
        for g in range(len(slides)):
            x, y, z = ground_c[0, g], ground_c[1, g], ground_c[2, g]
            d0 = r00 * x + r01 * y + r02 * z + t0
            d1 = r10 * x + r11 * y + r12 * z + t1
            d2 = r20 * x + r21 * y + r22 * z + t2
            slides[g] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        slide = sum8(slides)
        total += weights[2] * slide
        # Eq. 6.6: finger points in B_t+1 = M^-1 (points in B_t), their depth in the object
        # (ObjectShape.signed_distance over the plates); corners below the table.
        penetration = 0.0
        for f in range(len(finger_c)):
            r0, r1, r2 = finger_c[f, 0] - trans[0], finger_c[f, 1] - trans[1], finger_c[f, 2] - trans[2]
            local0 = r0 * rot[0, 0] + r1 * rot[1, 0] + r2 * rot[2, 0]
            local1 = r0 * rot[0, 1] + r1 * rot[1, 1] + r2 * rot[2, 1]
            local2 = r0 * rot[0, 2] + r1 * rot[1, 2] + r2 * rot[2, 2]
            signed = np.inf
            for plate in range(len(plate_half)):
                col = 3 * plate
                q0 = local0 * plate_axes[0, col] + local1 * plate_axes[1, col] + local2 * plate_axes[2, col]
                q1 = local0 * plate_axes[0, col + 1] + local1 * plate_axes[1, col + 1] + local2 * plate_axes[2, col + 1]
                q2 = local0 * plate_axes[0, col + 2] + local1 * plate_axes[1, col + 2] + local2 * plate_axes[2, col + 2]
                q0 = abs(q0 - plate_offsets[col]) - plate_half[plate, 0]
                q1 = abs(q1 - plate_offsets[col + 1]) - plate_half[plate, 1]
                q2 = abs(q2 - plate_offsets[col + 2]) - plate_half[plate, 2]
                outside = np.sqrt(max(q0, 0.0) ** 2 + max(q1, 0.0) ** 2 + max(q2, 0.0) ** 2)
                signed = min(signed, outside + min(max(q0, q1, q2), 0.0))
            penetration += max(finger_radii[f] - signed, 0.0)
        base = trans[0] * up[0] + trans[1] * up[1] + trans[2] * up[2] + corner_base
        up_rot0 = up[0] * rot[0, 0] + up[1] * rot[1, 0] + up[2] * rot[2, 0]
        up_rot1 = up[0] * rot[0, 1] + up[1] * rot[1, 1] + up[2] * rot[2, 1]
        up_rot2 = up[0] * rot[0, 2] + up[1] * rot[1, 2] + up[2] * rot[2, 2]
        below = 0.0
        for c in range(len(corners_c)):
            z = up_rot0 * corners_c[c, 0] + up_rot1 * corners_c[c, 1] + up_rot2 * corners_c[c, 2] + base
            below += max(-z, 0.0)
        total += weights[3] * (penetration + below)
        # E^s (weights[4] = 0 when the finger is not in contact): slip of the point under the finger.
        if weights[4] != 0.0:
            x, y, z = contact_c[0], contact_c[1], contact_c[2]
            s0 = r00 * x + r01 * y + r02 * z + t0 - finger_step[0]
            s1 = r10 * x + r11 * y + r12 * z + t1 - finger_step[1]
            s2 = r20 * x + r21 * y + r22 * z + t2 - finger_step[2]
            along = s0 * contact_normal[0] + s1 * contact_normal[1] + s2 * contact_normal[2]
            s0 -= along * contact_normal[0]
            s1 -= along * contact_normal[1]
            s2 -= along * contact_normal[2]
            total += weights[4] * np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        energies[p] = total
    return energies


@njit(cache=True)
def _physics_generations(
    pop: Array,
    fit: Array,
    partners: Array,
    masks: Array,
    factor: float,
    lower: Array,
    upper: Array,
    energy_tables: tuple,
    temperature: float,
    com_to_body: Array,
    with_product: bool,
    product_tables: tuple,
) -> None:
    """The generations of differential evolution (Appendix C.1) on E/kT - log product density
    (Eq. 6.9; the energy alone unless with_product), in place. The same values as
    _PhysicsRollout._solve_step's objective (the same kernels, numpy's matrix product)."""
    for gen in range(len(partners)):
        cross = crossover_vectors(pop, partners[gen], masks[gen], factor, lower, upper)
        keep_better(
            pop, fit, cross, _step_costs(cross, energy_tables, temperature, com_to_body, with_product, product_tables)
        )


@njit(cache=True)
def _step_costs(
    x: Array,
    energy_tables: tuple,
    temperature: float,
    com_to_body: Array,
    with_product: bool,
    product_tables: tuple,
) -> Array:
    """step_objective's objective, compiled: E(q)/kT - log product density (Eq. 6.9) at twists x (P,6)."""
    cost = _fused_step_energies(x, *energy_tables) / temperature
    if with_product:
        cost = cost + negative_log_product_density(x @ com_to_body.T, product_tables)
    return cost


@njit(cache=True)
def _minimise_step(
    seeds: Array,
    fill: Array,
    partners: Array,
    masks: Array,
    refine: bool,
    kept: int,
    refine_fill: Array,
    refine_partners: Array,
    refine_masks: Array,
    bound: Array,
    factor: float,
    refine_width: float,
    polish_iterations: int,
    energy_tables: tuple,
    temperature: float,
    com_to_body: Array,
    with_product: bool,
    product_tables: tuple,
) -> Array:
    """_PhysicsRollout._minimise, compiled: differential evolution over [-bound, bound] from the
    seeds and uniform fills (Appendix C.1), a second one in the box shrunk by refine_width around
    its best from its best `kept` members, a compass search (12 probes, halving the step when none
    is better), and the identity if that is no worse. fill and refine_fill are uniforms in [0, 1)."""
    n = len(bound)
    lower, upper = -bound, bound
    pop = start_population(seeds, fill, lower, upper)
    fit = _step_costs(pop, energy_tables, temperature, com_to_body, with_product, product_tables)
    _physics_generations(
        pop, fit, partners, masks, factor, lower, upper, energy_tables, temperature, com_to_body,
        with_product, product_tables,
    )  # fmt: skip
    if refine:
        best = np.argmin(fit)
        width = bound * refine_width
        low = np.maximum(pop[best] - width, lower)
        high = np.minimum(pop[best] + width, upper)
        pop = start_population(pop[np.argsort(fit)[:kept]], refine_fill, low, high)
        fit = _step_costs(pop, energy_tables, temperature, com_to_body, with_product, product_tables)
        _physics_generations(
            pop, fit, refine_partners, refine_masks, factor, low, high, energy_tables, temperature,
            com_to_body, with_product, product_tables,
        )  # fmt: skip
    best = np.argmin(fit)
    best_x, best_f = pop[best].copy(), fit[best]
    step = bound * refine_width * 0.5
    probes = np.empty((2 * n, n))
    for _ in range(polish_iterations):
        for d in range(2 * n):
            for j in range(n):
                offset = 0.0 if d % n != j else (step[j] if d < n else -step[j])
                probes[d, j] = min(max(best_x[j] + offset, lower[j]), upper[j])
        values = _step_costs(probes, energy_tables, temperature, com_to_body, with_product, product_tables)
        k = np.argmin(values)
        if values[k] < best_f:
            best_x, best_f = probes[k].copy(), values[k]
        else:
            step = step * 0.5
    if (
        _step_costs(np.zeros((1, n)), energy_tables, temperature, com_to_body, with_product, product_tables)[0]
        <= best_f
    ):
        best_x = np.zeros(n)
    return best_x


# Tables of an empty product (physics alone), typed as ProductDensity.kernel_tables.
_NO_PRODUCT = (np.zeros((6, 0)), np.zeros(0), np.zeros((0, 6)), np.zeros(0, np.int64), np.zeros(0, np.int64))


@dataclass
class StepResult:
    body_motion: Array  # (4,4)
    energy: float
    expert_log_density: float  # the experts' log density (physics_poe), 0 for physics alone
    optimised: bool


_DE_PARAMS = (
    "temperature",
    "num_particles",
    "population_size",
    "generations",
    "refine_generations",
    "refine_width",
    "polish_iterations",
    "de_factor",
    "de_crossover",
    "max_rotation",
    "weights",
    "seed",
)


class _PhysicsRollout:
    """Shared open-loop rollout: one minimisation per step (Eq. 6.1, or the product of Eq. 6.9)."""

    method = ""
    _extra_params: tuple[str, ...] = ()

    def _init_physics(
        self,
        temperature: float,
        num_particles: int,
        population_size: int,
        generations: int,
        refine_generations: int,
        refine_width: float,
        polish_iterations: int,
        de_factor: float,
        de_crossover: float,
        max_rotation: float,
        weights: dict[str, float] | None,
        seed: int,
    ) -> None:
        self.temperature = temperature
        self.num_particles = num_particles
        self.population_size = population_size
        self.generations = generations
        self.refine_generations = refine_generations
        self.refine_width = refine_width
        self.polish_iterations = polish_iterations
        self.de_factor = de_factor
        self.de_crossover = de_crossover
        self.max_rotation = max_rotation
        self.weights = dict(weights) if weights is not None else asdict(EnergyWeights())
        self.seed = seed

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        params = {name: getattr(self, name) for name in (*_DE_PARAMS, *self._extra_params)}
        params["weights"] = dict(self.weights)
        return params

    def set_params(self, **params: Any) -> _PhysicsRollout:
        for name, value in params.items():
            if name not in (*_DE_PARAMS, *self._extra_params):
                raise ValueError(f"{type(self).__name__}: unknown hyper-parameter {name!r}")
            setattr(self, name, value)
        return self

    def _check_params(self) -> None:
        if not (isinstance(self.temperature, (int, float)) and self.temperature > 0.0):
            raise PredictionInputError(f"temperature: must be positive, got {self.temperature}")
        unknown = set(self.weights) - set(asdict(EnergyWeights()))
        if unknown:
            raise ValueError(f"weights: unknown work terms {sorted(unknown)}")

    # Hooks for the product with experts (physics_poe).

    def _check_shape(self, shape: ObjectShape, allow_other_kind: bool) -> None:
        return None

    def _step_product(self, shape: ObjectShape, b: Array, a: Array, a1: Array, touched: bool) -> Rollout:
        """A generator (lockstep module) returning (the experts' product for the step: None
        without experts, False before the finger touches the object; whether it has touched)."""
        yield from ()
        return None, touched

    def _rest_is_apart(self) -> bool:
        """True when an at-rest step (finger farther than REST_MARGIN) cannot be a touch (Sec. 5.2.1),
        so its product of experts is not needed."""
        return True

    def _solve_step(
        self,
        physics: SimplifiedPhysics,
        b: Array,
        b_prev: Array,
        a: Array,
        a1: Array,
        rng: np.random.Generator,
        product: Any,
    ) -> StepResult:
        energy_tables = physics.step_energy_tables(b, b_prev, a1, a)
        com_to_body = rb.adjoint(physics.com_frame)  # body twist = Ad_{T_c} (twist about the COM)
        objective, run_generations = step_objective(energy_tables, self.temperature, com_to_body, product)
        finger_step = float(np.linalg.norm(a1[:3, 3] - a[:3, 3]))
        trans = 2.0 * finger_step + 0.002
        bound = np.array([trans] * 3 + [self.max_rotation] * 3)
        # Warm start: identity, the previous motion (momentum), the finger's translation.
        prev_motion = physics.com_twists((rb.transform_inverse(b_prev) @ b)[None])[0]
        follow = np.zeros(6)
        follow[:3] = b[:3, :3].T @ (a1[:3, 3] - a[:3, 3])
        seeds = np.clip(np.stack([np.zeros(6), prev_motion, follow]), -bound, bound)
        if run_generations is not None:
            best_x = self._minimise_compiled(seeds, bound, rng, energy_tables, com_to_body, product)
        else:
            best_x = self._minimise(objective, run_generations, seeds, bound, rng)
        best = physics.body_motions(best_x[None])
        energy = float(step_energies(best_x, energy_tables)[0])
        expert_ld = float(product.log_density((best_x @ com_to_body.T)[None])[0]) if product is not None else 0.0
        return StepResult(best[0], energy, expert_ld, True)

    def _minimise_compiled(
        self,
        seeds: Array,
        bound: Array,
        rng: np.random.Generator,
        energy_tables: tuple,
        com_to_body: Array,
        product: Any,
    ) -> Array:
        """_minimise as one compiled kernel (_minimise_step), from the same draws in the same order
        (differential_evolution's uniform fills are lower + (upper - lower) * a uniform, as numpy's)."""
        size = max(int(self.population_size), 4)
        n = len(bound)
        fill = rng.random((max(size - len(seeds), 0), n))
        partners, masks = generation_draws(rng, int(self.generations), size, n, self.de_crossover)
        refine = int(self.refine_generations) > 0
        kept = min(self.population_size // 2, size)
        refine_fill = rng.random((size - kept, n)) if refine else np.zeros((0, n))
        refine_partners, refine_masks = (
            generation_draws(rng, int(self.refine_generations), size, n, self.de_crossover)
            if refine
            else (np.zeros((0, size, 3), np.int64), np.zeros((0, size, n), np.bool_))
        )
        return _minimise_step(
            np.ascontiguousarray(seeds[:size]),
            fill,
            partners,
            masks,
            refine,
            kept,
            refine_fill,
            refine_partners,
            refine_masks,
            bound,
            float(self.de_factor),
            float(self.refine_width),
            int(self.polish_iterations),
            energy_tables,
            float(self.temperature),
            np.ascontiguousarray(com_to_body),
            product is not None,
            _NO_PRODUCT if product is None else product.kernel_tables(),
        )

    def _minimise(self, objective: Callable, run_generations: Any, seeds: Array, bound: Array, rng) -> Array:
        """The step's minimum of the objective: DE over the box, a second DE in a box shrunk
        around the best, a compass search; the identity if that is no worse."""
        result = differential_evolution(
            objective,
            -bound,
            bound,
            rng,
            population_size=self.population_size,
            generations=self.generations,
            factor=self.de_factor,
            crossover=self.de_crossover,
            initial_population=seeds,
            run_generations=run_generations,
        )
        if self.refine_generations > 0:  # a second DE in a box shrunk around the best (local refinement)
            width = bound * self.refine_width
            result = differential_evolution(
                objective,
                np.maximum(result.x - width, -bound),
                np.minimum(result.x + width, bound),
                rng,
                population_size=self.population_size,
                generations=self.refine_generations,
                factor=self.de_factor,
                crossover=self.de_crossover,
                initial_population=result.population[np.argsort(result.fitness)[: self.population_size // 2]],
                run_generations=run_generations,
            )
        best_x, best_f = result.x, result.fun
        step = bound * self.refine_width * 0.5
        directions = np.concatenate([np.eye(6), -np.eye(6)])
        for _ in range(self.polish_iterations):  # compass search: 12 probes per batch, halving the step
            probes = np.clip(best_x + directions * step, -bound, bound)
            values = objective(probes)
            k = int(np.argmin(values))
            if values[k] < best_f:
                best_x, best_f = probes[k], float(values[k])
            else:
                step = step * 0.5
        if objective(np.zeros((1, 6)))[0] <= best_f:  # keep the object still unless moving is better
            best_x = np.zeros(6)
        return best_x

    def _at_rest_step(self, physics: SimplifiedPhysics, b: Array, b_prev: Array, a: Array, a1: Array) -> bool:
        """An approach step the DE can skip: the object rested in the previous step, stands on the
        table without penetrating it, and the finger stays farther than a margin from it."""
        # np.allclose(b, b_prev, atol=1e-12) for finite poses, without its generic handling (~80 us).
        if not np.all(np.abs(b - b_prev) <= 1e-12 + 1e-5 * np.abs(b_prev)):
            return False
        if physics.ground_depth(b[None])[0] > GROUND_TOLERANCE:
            return False
        margin = 2.0 * float(np.linalg.norm(a1[:3, 3] - a[:3, 3])) + REST_MARGIN
        return float(rep.finger_surface_distance(physics.shape, a1[:3, 3], b)) > margin

    def predict(
        self,
        shape: ObjectShape,
        initial_object_pose: Array,
        finger_stamps_ns: Array,
        finger_poses: Array,
        *,
        num_modes: int = 0,
        allow_other_kind: bool = False,
    ) -> Prediction:
        """Open-loop prediction: the object poses (T,7) at the finger stamps. log_densities are
        each step's unnormalised log density: -E/kT (Eq. 6.7 with log Z dropped), plus the
        experts' log densities for physics_poe. After the call, last_energies_ (T,) holds the
        energies and optimised_steps_ the number of steps the DE ran."""
        prediction, energies, optimised = run_alone(
            self._rollout(shape, initial_object_pose, finger_stamps_ns, finger_poses, allow_other_kind)
        )
        self.last_energies_, self.optimised_steps_ = energies, optimised
        if num_modes > 0:
            prediction.modes = [(1.0, prediction.object_poses.copy())]
        return prediction

    def predict_many(self, pushes: list[PushInput], *, allow_other_kind: bool = False) -> list[Prediction]:
        """predict() of each push (shape, initial object pose, finger stamps, finger poses), without
        modes, the rollouts run side by side (lockstep module: the experts' neighbour searches
        batched); each prediction is the one predict() gives. last_energies_ and
        optimised_steps_ are then those of the last push."""
        rollouts = [self._rollout(*push, allow_other_kind) for push in pushes]
        outcomes = run_in_lockstep(rollouts)
        if outcomes:
            _, self.last_energies_, self.optimised_steps_ = outcomes[-1]
        return [prediction for prediction, _, _ in outcomes]

    def _rollout(
        self,
        shape: ObjectShape,
        initial_object_pose: Array,
        finger_stamps_ns: Array,
        finger_poses: Array,
        allow_other_kind: bool,
    ) -> Rollout:
        """predict's open loop as a generator of the steps' conditioning requests (lockstep
        module), returning (prediction without modes, energies (T,), steps optimised)."""
        self._check_params()
        pose0, _, fingers = validate_push_request(shape, initial_object_pose, finger_stamps_ns, finger_poses)
        self._check_shape(shape, allow_other_kind)
        physics = SimplifiedPhysics(shape, self.num_particles, EnergyWeights(**self.weights), seed=self.seed)
        rng = np.random.default_rng(self.seed)
        a = rep.as_matrices(fingers)
        b = np.empty_like(a)
        b[0] = rb.pose_vector_to_matrix(pose0)
        log_densities = np.zeros(len(a))
        energies = np.zeros(len(a))
        optimised = 0
        touched = False
        for t in range(len(a) - 1):
            b_prev = b[t - 1] if t > 0 else b[t]
            at_rest = self._at_rest_step(physics, b[t], b_prev, a[t], a[t + 1])
            # A skipped step needs no product, unless it is where the finger may start touching.
            product = None
            if not (at_rest and self._rest_is_apart()):
                product, touched = yield from self._step_product(shape, b[t], a[t], a[t + 1], touched)
            if product is False or at_rest:
                b[t + 1] = b[t]  # q = identity, E = 0
                continue
            step = self._solve_step(physics, b[t], b_prev, a[t], a[t + 1], rng, product)
            b[t + 1] = moved_pose(np.ascontiguousarray(b[t]), np.ascontiguousarray(step.body_motion))
            log_densities[t + 1] = -step.energy / self.temperature + step.expert_log_density
            energies[t + 1] = step.energy
            optimised += 1
        prediction = Prediction(object_poses=rb.matrix_to_pose_vector(b), log_densities=log_densities)
        return prediction, energies, optimised


class PhysicsPredictor(_PhysicsRollout):
    """Chapter 6 simplified physics alone ("physics"). fit() learns nothing: it only checks the
    trials (no temperature calibration); the predicted motion is the energy minimum and the
    temperature only scales the reported log densities. Works for any shape kind."""

    method = "physics"

    def __init__(
        self,
        temperature: float = 1e-4,
        num_particles: int = 300,
        population_size: int = 24,
        generations: int = 20,
        refine_generations: int = 10,
        refine_width: float = 0.1,
        polish_iterations: int = 12,
        de_factor: float = 0.5,
        de_crossover: float = 0.9,
        max_rotation: float = 0.25,
        weights: dict[str, float] | None = None,
        seed: int = 0,
    ) -> None:
        self._init_physics(
            temperature,
            num_particles,
            population_size,
            generations,
            refine_generations,
            refine_width,
            polish_iterations,
            de_factor,
            de_crossover,
            max_rotation,
            weights,
            seed,
        )

    def fit(self, trials: list[Trial]) -> PhysicsPredictor:
        for trial in trials:
            if not isinstance(trial, Trial):
                raise ValueError(f"trials: expected Trial objects, got {type(trial).__name__}")
        self._check_params()
        return self

    def get_state(self) -> tuple[dict[str, Array], dict[str, Any]]:
        return {}, {"method": self.method, "shape_kind": None, "hyper_parameters": self.get_params()}

    @classmethod
    def from_state(cls, arrays: dict[str, Array], meta: dict[str, Any]) -> PhysicsPredictor:
        if meta.get("method") != cls.method:
            raise ValueError(f"model state: method {meta.get('method')!r} is not {cls.method!r}")
        return cls(**meta["hyper_parameters"])


class PhysicsPoEPredictor(_PhysicsRollout):
    """Eq. 6.9 ("physics_poe"): the Boltzmann density of the simplified physics in place of the
    global expert, times the learned local contact expert and the shape-contact experts.

    fit() learns those experts exactly as PoEPredictor("poe") does (contact-phase samples, its
    rest-sample limit and per-expert bandwidths; the KDE hyper-parameters left at None take
    PoEPredictor's defaults). The PoE model's global expert is kept in the state but not used.
    Prediction per step: the object rests until the finger touches it (Sec. 5.2.1); then the
    motion minimises E(q)/kT - sum_k log p_k(q) by DE. Low temperature: the physics dominates;
    high temperature: the experts do (Sec. 6.2.2). KDE hyper-parameters as PoEPredictor's.
    """

    method = "physics_poe"
    _extra_params = (
        "bandwidth_scale",
        "d_max",
        "max_neighbours",
        "min_neighbours",
        "rest_fraction",
        "shape_bandwidth_scale",
        "touch_tolerance",
    )

    def __init__(
        self,
        temperature: float = 1e-4,
        num_particles: int = 300,
        population_size: int = 24,
        generations: int = 20,
        refine_generations: int = 10,
        refine_width: float = 0.1,
        polish_iterations: int = 12,
        de_factor: float = 0.5,
        de_crossover: float = 0.9,
        max_rotation: float = 0.25,
        weights: dict[str, float] | None = None,
        seed: int = 0,
        bandwidth_scale: float | None = None,
        d_max: float | None = None,
        max_neighbours: int | None = None,
        min_neighbours: int | None = None,
        rest_fraction: float | None = None,
        shape_bandwidth_scale: float | None = None,
        touch_tolerance: float = rep.TOUCH_TOLERANCE,
    ) -> None:
        self._init_physics(
            temperature,
            num_particles,
            population_size,
            generations,
            refine_generations,
            refine_width,
            polish_iterations,
            de_factor,
            de_crossover,
            max_rotation,
            weights,
            seed,
        )
        self.bandwidth_scale = bandwidth_scale
        self.d_max = d_max
        self.max_neighbours = max_neighbours
        self.min_neighbours = min_neighbours
        self.rest_fraction = rest_fraction
        self.shape_bandwidth_scale = shape_bandwidth_scale
        self.touch_tolerance = touch_tolerance

    def _poe_params(self) -> dict[str, Any]:
        """Hyper-parameters handed to PoEPredictor: those set here (None = PoEPredictor's default)."""
        import inspect

        from poe_predictor.product_of_experts import PoEPredictor

        accepted = inspect.signature(PoEPredictor.__init__).parameters
        params = {name: getattr(self, name) for name in self._extra_params}
        params["seed"] = self.seed
        return {k: v for k, v in params.items() if v is not None and k in accepted}

    def fit(self, trials: list[Trial]) -> PhysicsPoEPredictor:
        from poe_predictor.product_of_experts import PoEPredictor

        self._check_params()
        self._use_poe(PoEPredictor(**self._poe_params()).fit(list(trials)))
        return self

    def _use_poe(self, poe: Any) -> None:
        """Keep the learned PoE model (its state goes into ours) and use its local and shape experts."""
        self.poe_ = poe
        self.shape_kind_ = poe.shape_kind_
        self.experts_ = [e for e in poe.experts_ if not e.name.startswith("global")]  # local + shapes

    def _check_fitted(self) -> None:
        if not hasattr(self, "experts_"):
            raise RuntimeError(f"{type(self).__name__}: not fitted (call fit or load a model)")

    def _check_shape(self, shape: ObjectShape, allow_other_kind: bool) -> None:
        self._check_fitted()
        check_shape_kind(self.shape_kind_, shape, allow_other_kind)

    def _rest_is_apart(self) -> bool:
        return self.touch_tolerance < REST_MARGIN

    def _step_product(self, shape: ObjectShape, b: Array, a: Array, a1: Array, touched: bool) -> Rollout:
        """The experts' product for the step (neighbours found once), False in the approach phase."""
        touched = touched or bool(rep.touching_next(shape, a1, b, self.touch_tolerance))
        if not touched:
            return False, touched
        product = yield from conditioned_product(self.experts_, StepContext(shape, b, a, a1))
        return product, touched

    def get_state(self) -> tuple[dict[str, Array], dict[str, Any]]:
        """The PoE model's state (its expert samples and bandwidths, saved and restored by
        PoEPredictor itself; the global expert's samples come along unused) and our hyper-parameters."""
        self._check_fitted()
        poe_arrays, poe_meta = self.poe_.get_state()
        meta = {
            "method": self.method,
            "shape_kind": self.shape_kind_,
            "hyper_parameters": self.get_params(),
            "experts": [{"name": e.name, "samples": int(e.kde.n_samples)} for e in self.experts_],
            "poe": poe_meta,
        }
        return {f"poe_{k}": v for k, v in poe_arrays.items()}, meta

    @classmethod
    def from_state(cls, arrays: dict[str, Array], meta: dict[str, Any]) -> PhysicsPoEPredictor:
        from poe_predictor.product_of_experts import PoEPredictor

        if meta.get("method") != cls.method:
            raise ValueError(f"model state: method {meta.get('method')!r} is not {cls.method!r}")
        if "poe" not in meta:
            raise ValueError("model state: no 'poe' entry with the learned experts")
        predictor = cls(**meta["hyper_parameters"])
        poe_arrays = {k[len("poe_") :]: v for k, v in arrays.items() if k.startswith("poe_")}
        predictor._use_poe(PoEPredictor.from_state(poe_arrays, meta["poe"]))
        names = [e["name"] for e in meta.get("experts", [])]
        if names != [e.name for e in predictor.experts_]:
            raise ValueError(f"model state: experts {names} do not match method {cls.method!r}")
        return predictor
