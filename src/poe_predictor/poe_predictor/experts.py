"""Experts: conditional densities over the object's motion (thesis Sec. 5.3).

Every expert holds a ConditionalKDE of its joint distribution (Eqs. 5.15-5.17) and, for a step
context (object pose B_t, finger poses A_t, A_t+1, shape), conditions it on its inputs Y and
evaluates the density of the object's motion expressed in its own frame:

- GlobalExpert (Eq. 5.6): p(T^{B_t,B_t+1} | T^{A_t,A_t+1}, T^{A_t,B_t}, T^{B_t,O});
- GlobalContactExpert (Eq. 5.13): T^{A_t,B_t} replaced by the finger's local frame T^{A^l_t,B_t};
- GlobalParamExpert (Eq. 5.14): with a parameter vector X of the object (its shape dimensions
  and mass);
- LocalExpert (Eq. 5.7): p(T^{B^l_t,B^l_t+1} | T^{A^l_t,A^l_t+1}, T^{A^l_t,B^l_t}) at the closest
  surface patches (Fig. 5.8, Eqs. 5.8-5.9);
- ShapeExpert (Eq. 5.11): p(T^{B^s_t,B^s_t+1} | T^{E^s_t,B^s_t}) for object parts and their
  ground patches; identical parts (same PartFrame.kind) share one joint distribution and
  contribute one factor each to the product (Eq. 5.12).

Motions are twists (exponential coordinates, Appendix A) of body-frame transforms. A
candidate object motion xi (the body twist of T^{B_t,B_t+1}) maps to an expert's frame X by the
fixed linear map Ad_{(T^{B,X})^-1} (Eq. 5.8b), so each prepared expert term is a Gaussian
mixture over M xi, with neighbours found once per step (Eqs. 5.21-5.23).

Inputs Y (deviations from the literal 6-number transforms, for a sphere-tipped finger on a
homogeneous ground; the information is the same, minus what cannot matter):
- T^{A_t,B_t} -> the finger sphere centre in B_t (the sphere's orientation is irrelevant);
- T^{A_t,A_t+1} -> the finger's translation expressed in B_t (it does not rotate its tip);
- T^{B_t,O} -> the world up direction in B_t and the height of B's origin (the ground is the
  same under any x, y and yaw).
"""

from __future__ import annotations

import functools
from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from poe_predictor import representation as rep
from poe_predictor.kde import ConditionalKDE, WeightedSamples
from poe_predictor.representation import FINGER_SPHERE_RADIUS
from pushcell_common import rigid_body as rb
from pushcell_common.shapes import ObjectShape

Array = np.ndarray


# Per-shape tables (plates, part frames, parameters) are cached. A unit's rollouts run side by side
# (lockstep module) and each step visits every test trial's shape: with 64 entries the 111 varied
# shapes of an Exp. 6 or 7 fold evicted each other at every step. A few kB a shape.
SHAPE_CACHE_SIZE = 4096


def shape_parameters(shape: ObjectShape) -> Array:
    """The parameter vector X of Eq. 5.14: the shape's dimensions and its mass."""
    return np.array([*shape.dimensions, shape.mass], dtype=float)


@dataclass
class StepContext:
    """What the experts condition on at step t: shape, T^{I,B_t}, T^{I,A_t}, T^{I,A_t+1}."""

    shape: ObjectShape
    object_pose: Array
    finger_pose: Array
    next_finger_pose: Array
    _cache: dict = field(default_factory=dict, repr=False)

    def local(self) -> rep.LocalFrames:
        if "local" not in self._cache:
            self._cache["local"] = rep.local_frames(
                self.shape, self.finger_pose, self.next_finger_pose, self.object_pose
            )
        return self._cache["local"]


@dataclass
class ExpertTerm:
    """One factor of the product: a conditional density over motions in a frame X of the object,
    and the linear map from the object's body twist to that frame's twist (Eq. 5.8b)."""

    motion_map: Array  # (6, 6)
    conditional: WeightedSamples


def terms_of(maps: Array, conditionals: list[WeightedSamples]) -> list[ExpertTerm]:
    """An expert's factors from its frames' motion maps (F, 6, 6) and their conditionals."""
    return [ExpertTerm(maps[f], c) for f, c in enumerate(conditionals)]


def as_twists(candidates: Array) -> Array:
    c = np.asarray(candidates, float)
    if c.shape[-2:] == (4, 4):
        return rep.transform_to_twist(c)
    if c.shape[-1] != 6:
        raise ValueError(f"candidates: expected (N,6) twists or (N,4,4) body motions, got {c.shape}")
    return c


class Expert:
    """Base class: features(), fit_samples(), prepare(context), log_density(candidates, context)."""

    name = "expert"

    def __init__(self, kde: ConditionalKDE | None = None) -> None:
        self.kde = kde if kde is not None else ConditionalKDE()

    # Geometry (vectorised over steps).

    def features(self, shape: ObjectShape, b: Array, a: Array, a1: Array) -> tuple[Array, Array]:
        """(y (N, F, K), maps (N, F, 6, 6)) for N steps and the F frames of this expert."""
        raise NotImplementedError

    def training_samples(
        self, shape: ObjectShape, b: Array, a: Array, a1: Array, body_twists: Array
    ) -> tuple[Array, Array]:
        """Joint samples (Y, Z) from observed steps with object body twists (N, 6)."""
        y, maps = self.features(shape, b, a, a1)
        z = np.einsum("nfij,nj->nfi", maps, body_twists)
        return y.reshape(-1, y.shape[-1]), z.reshape(-1, 6)

    def fit_samples(self, y: Array, z: Array) -> Expert:
        self.kde.fit(y, z)
        return self

    # Prediction.

    def step_inputs(self, context: StepContext) -> tuple[Array, Array]:
        """(Y (F, K), motion maps (F, 6, 6)) of one step's F frames: what prepare conditions on."""
        b = context.object_pose[None]
        y, maps = self.features(context.shape, b, context.finger_pose[None], context.next_finger_pose[None])
        return y[0], maps[0]

    def prepare(self, context: StepContext) -> list[ExpertTerm]:
        """The expert's factors for one step: neighbours found once (Eqs. 5.21-5.23)."""
        y, maps = self.step_inputs(context)
        return terms_of(maps, self.kde.condition_many(y))

    def log_density(self, candidates: Array, context: StepContext) -> Array:
        """Sum of log conditional densities of candidate object body motions ((N,4,4) or (N,6))."""
        xi = as_twists(candidates)
        total = np.zeros(len(xi))
        for term in self.prepare(context):
            total += term.conditional.log_density(xi @ term.motion_map.T)
        return total

    # State.

    def get_state(self, prefix: str) -> dict[str, Array]:
        return self.kde.get_state(prefix)

    def set_state(self, arrays: dict[str, Array], prefix: str) -> Expert:
        self.kde.set_state(arrays, prefix)
        return self


# Twist (v, omega) dimensions of the object's motion that the global expert's local-linear
# correction moves (kde.ConditionalKDE.linear_correction_dims): all, or the motion in the object's
# x-y plane (v_x, v_y, omega_z; the table's plane while the object stands on its base).
GLOBAL_CORRECTION_MOTIONS = {"full": (0, 1, 2, 3, 4, 5), "planar": (0, 1, 5)}
# Twist (v, omega) dimensions of the contact patch's motion that a local expert models.
LOCAL_MOTIONS = {"full": (0, 1, 2, 3, 4, 5), "translation": (0, 1, 2), "normal": (2,)}
# Inputs of a local expert: the patch relation alone (the thesis) or with the lever arm.
LOCAL_INPUTS = ("patch", "lever")
# Orientation of the local patch frames: the surface's (the thesis) or turned upright.
LOCAL_FRAMES = ("patch", "upright")
# Where a global expert measures the finger and the height from: B's origin (the thesis) or the
# centre of mass.
GLOBAL_ORIGINS = ("body", "com")


def _checked_choice(name: str, value: str, allowed: Collection[str]) -> str:
    if value not in allowed:
        raise ValueError(f"{name}: expected one of {sorted(allowed)}, got {value!r}")
    return value


class _Choice:
    """An attribute that takes only one of the allowed strings (ValueError otherwise)."""

    def __init__(self, allowed: Collection[str]) -> None:
        self.allowed = allowed

    def __set_name__(self, owner: type, name: str) -> None:
        self.name, self.slot = name, f"_{name}"

    def __get__(self, obj: object, owner: type | None = None) -> str | _Choice:
        return self if obj is None else getattr(obj, self.slot)

    def __set__(self, obj: object, value: str) -> None:
        setattr(obj, self.slot, _checked_choice(self.name, value, self.allowed))


def _global_inputs(shape: ObjectShape, b: Array, a: Array, a1: Array) -> tuple[Array, Array, Array, Array]:
    rot_t = np.swapaxes(b[:, :3, :3], -1, -2)
    finger = (rot_t @ (a[:, :3, 3] - b[:, :3, 3])[..., None])[..., 0]
    motion = (rot_t @ (a1[:, :3, 3] - a[:, :3, 3])[..., None])[..., 0]
    up = rot_t[:, :, 2]
    height = b[:, 2:3, 3]
    return finger, motion, up, height


def _identity_maps(n: int) -> Array:
    return np.broadcast_to(np.eye(6), (n, 1, 6, 6))


_IDENTITY_MAP = _identity_maps(1)[0]  # (1, 6, 6), read-only: one frame, the object's own


@njit(cache=True)
def _global_step_inputs(b: Array, a: Array, a1: Array, extra: Array) -> Array:
    """_global_inputs of one step, compiled, followed by `extra` (the parameter vector of Eq. 5.14,
    or nothing): (1, 10 + len(extra)). The products sum in numpy's order, so the values are
    features()' to the bit (checked on 2000 random poses)."""
    y = np.empty((1, 10 + len(extra)))
    for i in range(3):
        y[0, i] = (b[0, i] * (a[0, 3] - b[0, 3]) + b[1, i] * (a[1, 3] - b[1, 3])) + b[2, i] * (a[2, 3] - b[2, 3])
        y[0, 3 + i] = (b[0, i] * (a1[0, 3] - a[0, 3]) + b[1, i] * (a1[1, 3] - a[1, 3])) + b[2, i] * (a1[2, 3] - a[2, 3])
        y[0, 6 + i] = b[2, i]  # world up in B: row 2 of B's rotation
    y[0, 9] = b[2, 3]
    for i in range(len(extra)):
        y[0, 10 + i] = extra[i]
    return y


_NO_EXTRA = np.zeros(0)
_NO_MAPS = np.zeros((0, 6, 6))  # an expert that abstains: no frames


def _relative_to_center_of_mass(y: Array, com: Array) -> Array:
    """Global inputs (..., 10) of B's origin -> those of the centre of mass com (in B): the finger
    centre relative to it, and its height (that of B plus up . com). In place; returns y."""
    y[..., 0:3] -= com
    y[..., 9] += (y[..., 6] * com[0] + y[..., 7] * com[1]) + y[..., 8] * com[2]
    return y


class GlobalExpert(Expert):
    """Eq. 5.6: Y = (finger centre in B, finger translation in B, up in B, height of B) (10-D).

    origin: where the inputs are measured from. "body" (the default, the thesis's T^{A,B}): B's
    origin (a polyflap's hinge, shapes module). "com" (a deviation, after the thesis's outlook,
    Sec. 6.3: experts "which encode the centre of mass frame"): the object's centre of mass, in
    B's axes; the finger centre is taken relative to it and the height is its height. For one
    shape the two differ by a constant shift of the finger input (which the KDE does not see)
    and the height's; across varied shapes (Exps. 4, 6, 7) the finger's place relative to the
    mass is what decides how a push turns the object. The motion Z stays B's body twist.
    shape_kind: the kind of object the expert learned (set by the predictor; None: any). With
    "com", for an object of another kind (Exp. 5's box for a polyflap model) it abstains: no
    factor, and the other experts of the product decide; alone, it predicts no motion. (From B's
    origin a box's inputs lay so far from a polyflap's samples that the widened conditional was
    near flat, and "body" keeps that; from the centre of mass they do not, and the polyflap's
    motions vetoed the box's: Exp. 5's tuning pools, poe 0.152 -> 1.024.)
    """

    name = "global"

    def __init__(self, kde: ConditionalKDE | None = None, origin: str = "body", shape_kind: str | None = None) -> None:
        super().__init__(kde)
        self.origin = origin
        self.shape_kind = shape_kind

    origin = _Choice(GLOBAL_ORIGINS)

    def features(self, shape, b, a, a1):
        finger, motion, up, height = _global_inputs(shape, b, a, a1)
        extra = self._extra_inputs(shape)
        y = np.concatenate([finger, motion, up, height, np.broadcast_to(extra, (len(b), len(extra)))], axis=-1)
        if self.origin == "com":
            _relative_to_center_of_mass(y, _center_of_mass(shape))
        return y[:, None], _identity_maps(len(b))

    def step_inputs(self, context: StepContext) -> tuple[Array, Array]:
        if self._abstains(context.shape):
            # No frames, of the learned kind's width: rollouts of several kinds query one KDE together.
            return np.zeros((0, len(self.kde.h_y_))), _NO_MAPS
        extra = self._extra_inputs(context.shape)
        y = _global_step_inputs(context.object_pose, context.finger_pose, context.next_finger_pose, extra)
        if self.origin == "com":
            _relative_to_center_of_mass(y, _center_of_mass(context.shape))
        return y, _IDENTITY_MAP

    def _extra_inputs(self, shape: ObjectShape) -> Array:
        """Inputs after the 10 of Eq. 5.6 (GlobalParamExpert: the parameter vector of Eq. 5.14)."""
        return _NO_EXTRA

    def _abstains(self, shape: ObjectShape) -> bool:
        return self.origin == "com" and self.shape_kind is not None and shape.kind != self.shape_kind


class GlobalContactExpert(Expert):
    """Eq. 5.13: the finger-object relation replaced by the finger's local frame T^{A^l,B}:
    Y = (A^l origin in B, contact normal in B, finger translation in B, up in B, height) (13-D)."""

    name = "global_contact"

    def features(self, shape, b, a, a1):
        _, motion, up, height = _global_inputs(shape, b, a, a1)
        lf = rep.local_frames(shape, a, a1, b)
        origin = lf.a_l_in_b[:, :3, 3]
        normal = -lf.a_l_in_b[:, :3, 2]
        y = np.concatenate([origin, normal, motion, up, height], axis=-1)[:, None]
        return y, _identity_maps(len(b))


class GlobalParamExpert(GlobalExpert):
    """Eq. 5.14: the global expert's inputs and the object's parameter vector X (dimensions, mass);
    origin as GlobalExpert's."""

    name = "global_param"

    def _extra_inputs(self, shape: ObjectShape) -> Array:
        return _shape_parameters_of(shape)


@functools.lru_cache(maxsize=SHAPE_CACHE_SIZE)
def _shape_parameters_of(shape: ObjectShape) -> Array:
    """shape_parameters, cached per shape (read-only)."""
    params = shape_parameters(shape)
    params.setflags(write=False)
    return params


class LocalExpert(Expert):
    """Eq. 5.7: Y = (gap of T^{A^l,B^l} (Eq. 5.9), finger translation in A^l (Eq. 5.8a)) (4-D;
    8-D with inputs="lever", see below); Z = twist of the object patch B^l (Eq. 5.8b).

    motion: which part of the patch's twist the expert models. "full" (the default) is the
    thesis. "translation" and "normal" (the translation along the contact normal only) are
    deviations that marginalise the other dimensions exactly (their rows of the motion map are
    zero, so every kernel is flat in them): the patch's rotation depends on where the contact is
    relative to the centre of mass and the support, which the local inputs do not see. Measured
    (session 5, results/README.md): on back pushes the full twist learned from front pushes turned
    correctly predicted topples upright, and "normal" fixed that, but over a full run of all
    experiments it was better in Exps. 4 and 6 and worse in 2, 5 and 7, so the thesis' full twist
    stays the default.

    inputs: "patch" is the thesis' Y (the gap and the finger's translation, 4-D); "lever" (the
    default, a deviation) adds the patch's tilt against gravity (up . normal) and the centre of
    mass in B^l (8-D), so the expert sees the lever arm of the push about the centre of mass and
    whether it pushes a wall or a lid, in a frame that still transfers between faces and objects.
    Measured on independent tuning pools (seed 11, 40 test trials, 1000 training trials; session 6,
    results/README.md), poe E_av patch -> lever: Exp. 1 0.137 -> 0.139, Exp. 2 0.431 -> 0.422,
    Exp. 3 0.277 -> 0.256, Exp. 4 0.413 -> 0.412, Exp. 5 (box) 0.295 -> 0.245; trials 1000-1039
    of the Exp. 6 and 7 pools (the experiments' own) 0.157 -> 0.150 and 0.216 -> 0.202. At full size (the
    session-6 run against session 5's with the same widening): Exp. 5 poe 0.243 -> 0.178, Exp. 3
    0.324 -> 0.304, physics_poe Exp. 4 0.480 -> 0.354 and Exp. 8 0.258 -> 0.183; Exp. 1
    0.168 -> 0.172, Exp. 2 0.384 -> 0.393, physics_poe Exp. 9 0.321 -> 0.342.

    frame: "patch" (the thesis, the default here) or "upright" (a deviation, PoEPredictor's
    default: on faces within 60 degrees of vertical the patch frames' z is the normal's
    horizontal part, so x is the world up; representation.local_frames). A novel flap's tilted
    face then gets the frame an upright face has, and motions learned on upright faces keep
    gravity's directions on it (measured: PoEPredictor's docstring). With it, motion="normal"
    is the translation along z of B^l, the normal's horizontal part there.

    reach (m, None: the thesis, always a factor), reach_kind: a deviation; where the gap of Eq.
    5.9 is larger and the object, of kind reach_kind (the learned one, set by the predictor;
    None: any kind), is off every stable resting pose (nothing holds it up), the expert abstains
    (no frames). Its samples with the finger far from the object are nearly all at rest, and it
    held flaps that the finger had left mid-topple hanging tipped (Exp. 3). An object of another kind keeps it:
    its global expert abstains already (GlobalExpert), and the shape experts alone cannot carry
    the motion. See PoEPredictor's local_reach.
    """

    name = "local"

    def __init__(
        self,
        kde: ConditionalKDE | None = None,
        motion: str = "full",
        inputs: str = "lever",
        frame: str = "patch",
        reach: float | None = None,
        reach_kind: str | None = None,
    ) -> None:
        super().__init__(kde)
        self.motion = motion
        self.inputs = inputs
        self.frame = frame
        self.reach = reach
        self.reach_kind = reach_kind

    # Checked when set, so that setting them later (PoEPredictor._make_experts) is checked too.
    frame = _Choice(LOCAL_FRAMES)
    inputs = _Choice(LOCAL_INPUTS)

    @property
    def motion(self) -> str:
        return self._motion

    @motion.setter
    def motion(self, value: str) -> None:
        self._motion = _checked_choice("motion", value, LOCAL_MOTIONS)
        self._unmodelled = [i for i in range(6) if i not in LOCAL_MOTIONS[value]]
        self._unmodelled_mask = np.isin(np.arange(6), self._unmodelled)  # for _local_step_features

    def step_inputs(self, context: StepContext) -> tuple[Array, Array]:
        """One step's inputs from the compiled single-step kernel (the same values as features() to
        rounding; features() where the finger's centre lies on the surface)."""
        centers, rotations, halves = _plate_tables(context.shape)
        y, motion_map, ok = _local_step_features(
            np.ascontiguousarray(context.object_pose, dtype=float),
            np.ascontiguousarray(context.finger_pose, dtype=float),
            np.ascontiguousarray(context.next_finger_pose, dtype=float),
            centers,
            rotations,
            halves,
            _center_of_mass(context.shape),
            self.inputs == "lever",
            self.frame == "upright",
            rep.UPRIGHT_MIN_HORIZONTAL,
            self._unmodelled_mask,
        )
        if not ok:
            return super().step_inputs(context)
        if (
            self.reach is not None
            and y[0] > self.reach
            and self.reach_kind in (None, context.shape.kind)
            and rep.off_every_rest(context.shape, context.object_pose)
        ):
            # No contact, and nothing else holds the object up: it abstains (no frames).
            return np.zeros((0, len(y))), _NO_MAPS
        return y[None], motion_map[None]

    def features(self, shape, b, a, a1):
        lf = rep.local_frames(shape, a, a1, b, upright=self.frame == "upright")
        rot_al_t = np.swapaxes(lf.a_l[:, :3, :3], -1, -2)
        motion = (rot_al_t @ (a1[:, :3, 3] - a[:, :3, 3])[..., None])[..., 0]
        parts = [lf.gap[:, None], motion]
        if self.inputs == "lever":
            normal = lf.normal[:, None]  # (N, 1, 3), in B
            up_dot_normal = (normal @ b[:, 2, :3, None])[:, 0]  # world up in B is row 2 of B's rotation
            rot_bl_t = np.swapaxes(lf.b_l_in_b[:, :3, :3], -1, -2)
            com = (rot_bl_t @ (shape.center_of_mass() - lf.b_l_in_b[:, :3, 3])[..., None])[..., 0]
            parts += [up_dot_normal, com]
        y = np.concatenate(parts, axis=-1)[:, None]
        maps = rep.motion_map(lf.b_l_in_b)
        maps[:, self._unmodelled, :] = 0.0  # marginalised: z = 0 there for every sample and candidate
        return y, maps[:, None]


class ShapeExpert(Expert):
    """Eq. 5.11 for all part frames of one kind (shared joint distribution, one factor each):
    Y = (height of B^s above its ground patch E^s, up in B^s) of T^{E^s,B^s} (4-D)."""

    name = "shape"

    def __init__(self, part_kind: str, kde: ConditionalKDE | None = None) -> None:
        super().__init__(kde)
        self.part_kind = part_kind
        self.name = f"shape_{part_kind}"

    def frames(self, shape: ObjectShape) -> Array:
        return _part_frames_of_kind(shape, self.part_kind)[0]

    def step_inputs(self, context: StepContext) -> tuple[Array, Array]:
        frames, frame_maps = _part_frames_of_kind(context.shape, self.part_kind)
        # One pose times the F frames, without features()' broadcasting (numpy's product either way).
        return rep.ground_relation_features(context.object_pose @ frames), frame_maps

    def features(self, shape, b, a, a1):
        frames, frame_maps = _part_frames_of_kind(shape, self.part_kind)
        world = b[:, None] @ frames[None]
        y = rep.ground_relation_features(world)
        maps = np.broadcast_to(frame_maps, (len(b), len(frames), 6, 6))
        return y, maps


@functools.lru_cache(maxsize=SHAPE_CACHE_SIZE)
def _plate_tables(shape: ObjectShape) -> tuple[Array, Array, Array]:
    """(centres (L,3), rotations (L,3,3), half extents (L,3)) of a shape's plates (cached per shape)."""
    plates = shape.plates
    return (
        np.ascontiguousarray([p.center for p in plates], dtype=float),
        np.ascontiguousarray([p.rotation for p in plates], dtype=float),
        np.ascontiguousarray([p.half_extents for p in plates], dtype=float),
    )


@functools.lru_cache(maxsize=SHAPE_CACHE_SIZE)
def _center_of_mass(shape: ObjectShape) -> Array:
    return np.asarray(shape.center_of_mass(), dtype=float)


@njit(cache=True, inline="always")
def _times(m: Array, v: Array) -> Array:
    """m v for a 3x3 m (explicit: numba's @ on such small arrays goes through BLAS)."""
    return np.array([m[i, 0] * v[0] + m[i, 1] * v[1] + m[i, 2] * v[2] for i in range(3)])


@njit(cache=True, inline="always")
def _transposed_times(m: Array, v: Array) -> Array:
    """m^T v for a 3x3 m."""
    return np.array([m[0, i] * v[0] + m[1, i] * v[1] + m[2, i] * v[2] for i in range(3)])


@njit(cache=True)
def _local_step_features(
    b: Array,
    a: Array,
    a1: Array,
    centers: Array,
    rotations: Array,
    halves: Array,
    com: Array,
    lever: bool,
    upright: bool,
    min_horizontal: float,
    unmodelled: Array,
) -> tuple[Array, Array, bool]:
    """LocalExpert.features for one step, compiled: (Y (4,) or (8,), the motion map
    Ad_{(T^{B,B^l})^-1} (6,6) with unmodelled rows zeroed, ok). rep.local_frames and
    ObjectShape.closest_surface_points written out for one point; ok is False where the finger's
    centre lies on the surface (the normal is then the distance field's gradient: use features()).
    upright, min_horizontal: rep.local_frames' upright and rep.UPRIGHT_MIN_HORIZONTAL (an argument,
    not a global: numba's cache would keep a global of another module as it was compiled)."""
    r = b[:3, :3]
    # Finger centre and translation in B; world up in B (row 2 of R).
    centre = _transposed_times(r, a[:3, 3] - b[:3, 3])
    step = a1[:3, 3] - a[:3, 3]
    motion = _transposed_times(r, step)
    up = r[2].copy()
    # Closest surface point over the plates (inside any plate wins, else the nearest).
    best_d, best_abs = np.inf, np.inf
    closest = np.zeros(3)
    for k in range(len(centers)):
        rot = rotations[k]
        h = halves[k]
        local = _transposed_times(rot, centre - centers[k])
        q = np.abs(local) - h
        inside = q[0] <= 0.0 and q[1] <= 0.0 and q[2] <= 0.0
        surf = np.empty(3)
        if inside:
            axis = int(np.argmax(q))
            surf[:] = local
            surf[axis] = np.sign(local[axis] + 1e-300) * h[axis]
        else:
            for j in range(3):
                surf[j] = min(max(local[j], -h[j]), h[j])
        diff = local - surf
        dist = np.sqrt(diff[0] ** 2 + diff[1] ** 2 + diff[2] ** 2)
        signed = -dist if inside else dist
        better = signed < best_d if signed < 0 else (best_d >= 0 and dist < best_abs)
        if better:
            best_d, best_abs = signed, dist
            closest = _times(rot, surf) + centers[k]
    offset = centre - closest
    length = np.sqrt(offset[0] ** 2 + offset[1] ** 2 + offset[2] ** 2)
    if length < 1e-9:
        return np.zeros(8 if lever else 4), np.zeros((6, 6)), False
    normal = offset / max(length, 1e-12)
    if best_d < 0:
        normal = -normal
    z_axis = normal
    if upright:  # rep.local_frames(upright=True)
        horizontal = normal - np.sum(normal * up) * up
        size = np.sqrt(horizontal[0] ** 2 + horizontal[1] ** 2 + horizontal[2] ** 2)
        if size >= min_horizontal:
            z_axis = horizontal / size
    # Tangent x: up, else the finger's motion, else body x, else body y, projected on the patch.
    x_axis = np.zeros(3)
    for c in range(4):
        if c == 0:
            candidate = up
        elif c == 1:
            candidate = motion
        else:
            candidate = np.zeros(3)
            candidate[c - 2] = 1.0
        tangent = candidate - np.sum(candidate * z_axis) * z_axis
        size = np.sqrt(tangent[0] ** 2 + tangent[1] ** 2 + tangent[2] ** 2)
        if size > 1e-9:
            x_axis = tangent / max(size, 1e-12)
            break
    y_axis = np.cross(z_axis, x_axis)
    rot_bl = np.empty((3, 3))  # T^{B,B^l}: columns x, y, z; origin at the closest point
    rot_bl[:, 0], rot_bl[:, 1], rot_bl[:, 2] = x_axis, y_axis, z_axis
    rot_al = np.empty((3, 3))  # T^{B,A^l}: x, -y, -z
    rot_al[:, 0], rot_al[:, 1], rot_al[:, 2] = x_axis, -y_axis, -z_axis
    # Eq. 5.8a: the finger's translation in A^l (world rotation of A^l = R rot_al), from it in B.
    finger_in_al = _transposed_times(rot_al, motion)
    y = np.empty(8 if lever else 4)
    y[0] = best_d - FINGER_SPHERE_RADIUS  # the gap of Eq. 5.9
    y[1:4] = finger_in_al
    if lever:
        y[4] = np.sum(normal * up)
        y[5:8] = _transposed_times(rot_bl, com - closest)
    # Eq. 5.8b: Ad of (T^{B,B^l})^-1 = (rot_bl^T, -rot_bl^T closest).
    inv_rot = rot_bl.T.copy()
    p = -_times(inv_rot, closest)
    motion_map = np.zeros((6, 6))
    skew = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    motion_map[:3, :3] = inv_rot
    for i in range(3):
        for j in range(3):
            motion_map[i, 3 + j] = skew[i, 0] * inv_rot[0, j] + skew[i, 1] * inv_rot[1, j] + skew[i, 2] * inv_rot[2, j]
    motion_map[3:, 3:] = inv_rot
    for i in range(6):
        if unmodelled[i]:
            motion_map[i] = 0.0
    return y, motion_map, True


@functools.lru_cache(maxsize=SHAPE_CACHE_SIZE)
def _part_frames_of_kind(shape: ObjectShape, kind: str) -> tuple[Array, Array]:
    """(T^{B,B^s} (F,4,4), motion maps (F,6,6)) of a shape's part frames of one kind (cached per shape)."""
    poses = [p.pose_in_body for p in rep.part_frames(shape) if p.kind == kind]
    frames = np.stack(poses) if poses else np.zeros((0, 4, 4))
    maps = rep.motion_map(frames) if poses else np.zeros((0, 6, 6))
    frames.setflags(write=False)
    maps.setflags(write=False)
    return frames, maps


def make_experts(method: str, shape_kind: str, kde_params: dict | None = None) -> list[Expert]:
    """The experts of a PoE method: poe, poe_local, global, global_contact, global_param, poe_param."""
    kde_params = kde_params or {}

    def kde(**overrides) -> ConditionalKDE:
        return ConditionalKDE(**{**kde_params, **overrides})

    global_cls = {
        "poe": GlobalExpert,
        "poe_local": GlobalExpert,
        "global": GlobalExpert,
        "global_contact": GlobalContactExpert,
        "global_param": GlobalParamExpert,
        "poe_param": GlobalParamExpert,
    }
    if method not in global_cls:
        raise ValueError(f"method: unknown PoE method {method!r} (expected one of {sorted(global_cls)})")
    experts: list[Expert] = [global_cls[method](kde())]
    if method in ("poe", "poe_local", "poe_param"):
        experts.append(LocalExpert(kde()))
    if method in ("poe", "poe_param"):
        kinds = sorted({p.kind for p in rep.part_frames(_example_shape(shape_kind))})
        experts += [ShapeExpert(kind, kde()) for kind in kinds]
    return experts


def _example_shape(kind: str) -> ObjectShape:
    if kind == "polyflap":
        return ObjectShape.standard_polyflap()
    if kind == "box":
        return ObjectShape("box", (0.1, 0.1, 0.1), 0.1)
    raise ValueError(f"shape kind: unknown kind {kind!r}")


def body_twists_of(object_poses: Array) -> Array:
    """Body twists (T-1, 6) of T^{B_t,B_t+1} of an object trajectory (T,4,4)."""
    return rep.transform_to_twist(rb.transform_inverse(object_poses[:-1]) @ object_poses[1:])
