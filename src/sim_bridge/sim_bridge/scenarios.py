"""Every push-scenario distribution of the simulated experiments, in this one file.

Thesis Sec. 5.4.1.1: "a robotic arm equipped with a finger performs a random pushing movement of
length approximately 25 cm towards an object placed at a random initial pose; each trial lasts
10 seconds, data samples are stored every 1/15th of a second". Experiments (Sec. 5.4.2-5.4.3):
1 orthogonal and oblique pushes (interpolative); 2 train orthogonal front+back, test oblique;
3 train front orthogonal + oblique, test back orthogonal; 4 random polyflap variants (angle,
flange widths, transverse offset); 5 a box; 6 square flanges at random angles, with downward
pushes; 7 the upright flange shifted along the bottom flange.

Conventions (body frame of ObjectShape, push_interfaces/msg/ObjectShape.msg):
- polyflap faces: "front" = the upright flange's hinge-side face (normal -thick_dir, for the
  standard polyflap -y: the side with no bottom flange), "back" = its inner face above the bottom
  flange (normal +thick_dir). A front push moves the flap over its bottom flange (slides, tips
  forward), a back push can topple it backwards over the hinge.
- box faces: "side" = one of the four vertical faces, chosen uniformly.
- push direction: orthogonal = the face's inward horizontal normal rotated about z by
  N(0, orthogonal_spread); oblique = rotated by +-U(oblique_angle); downward = mostly -z onto the
  upright flange's top edge, tilted by U(downward_tilt) towards front or back.
- contact point: at height fraction U(height) of the face (upright flange: along its height),
  lateral offset U(lateral) times the half width along the hinge.
- path: the finger sphere centre starts `approach` before touching and moves `length` in a
  straight line; still from 0 to move_start, linear from move_start to move_end, still after.
- object pose: the stable resting pose of the shape with the lowest centre of mass (polyflap on
  its bottom flange), centre at object_xy + U(+-object_xy_spread), yaw U(-pi, pi); then, with
  push_yaw set (the default, +y: away from the arm's base), object and push are turned together
  about the object's vertical axis until the push runs along push_yaw, so the object's world yaw
  is set by the face and the push angle.

Why push_yaw: Bullet's friction is anisotropic in world axes (its friction directions are fixed
to the world, and its cone friction only approximates isotropy). Measured with the nominal
physics: a polyflap sliding from 0.3 m/s stops after 8.54 mm along a world axis and after 9.52 mm
at 45 degrees; the same central front push with the whole scene turned by 0/10/30/45/90 degrees
ends with object yaws of -21.7/-11.5/35.4/-35.3/-22.2 degrees (std of the final yaw over scene
turns 19 degrees over 6 pushes; the same with a 4x smaller time step or 300 solver iterations).
Predictors see the push relative to the object, so that dependence on the world yaw was noise
they could not learn. Pools made before (simulation version 3) had random world yaws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from pushcell_common.shapes import ObjectShape

DEG = math.pi / 180.0
BOX_DENSITY = 200.0  # kg/m^3 (a light wooden or foam box) for random boxes


@dataclass(frozen=True)
class Scenario:
    """One push distribution; every field is a distribution parameter (ranges are uniform)."""

    name: str
    description: str
    # Which face and which direction: list of (face, direction, probability weight).
    push_types: tuple[tuple[str, str, float], ...]
    orthogonal_spread: float = 8.0 * DEG  # std of the rotation about z
    oblique_angle: tuple[float, float] = (25.0 * DEG, 50.0 * DEG)
    downward_tilt: tuple[float, float] = (10.0 * DEG, 25.0 * DEG)
    height: tuple[float, float] = (0.15, 0.9)  # fraction of the face height
    lateral: tuple[float, float] = (-0.6, 0.6)  # fraction of the face half width
    length: tuple[float, float] = (0.22, 0.28)  # m, "about 25 cm"
    approach: tuple[float, float] = (0.02, 0.08)  # m before contact
    finger_elevation: float = 60.0 * DEG  # rod elevation above the horizontal, behind the sphere
    object_xy: tuple[float, float] = (0.0, 0.35)
    object_xy_spread: tuple[float, float] = (0.04, 0.04)
    object_yaw: tuple[float, float] = (-math.pi, math.pi)
    # World direction (yaw, rad) of every push's horizontal motion: the sampled object pose and
    # push are turned together about the object's vertical axis until the push runs along it
    # (None: keep the uniformly random object yaw). Why: "Why push_yaw" in the module docstring.
    push_yaw: float | None = 90.0 * DEG
    duration: float = 10.0
    rate_hz: float = 15.0
    move_start: float = 1.0
    move_end: float = 9.0
    shape_variation: str | None = None
    variation: dict = field(default_factory=dict, compare=False)


_BOTH_ORTHOGONAL = (("front", "orthogonal", 1.0), ("back", "orthogonal", 1.0))
_BOTH_OBLIQUE = (("front", "oblique", 1.0), ("back", "oblique", 1.0))

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        Scenario(
            "mixed",
            "Experiment 1: orthogonal and oblique pushes on the front and back faces",
            _BOTH_ORTHOGONAL + _BOTH_OBLIQUE,
        ),
        Scenario(
            "mixed_central",
            "Experiment 1's pushes narrowed to the middle of the face (height 40-60 %, lateral +-10 %):"
            " a diagnostic of how much of the prediction error the variety of the pushes makes",
            _BOTH_ORTHOGONAL + _BOTH_OBLIQUE,
            height=(0.4, 0.6),
            lateral=(-0.1, 0.1),
        ),
        Scenario("orthogonal", "Experiment 2 training: orthogonal pushes, front and back", _BOTH_ORTHOGONAL),
        Scenario("oblique", "Experiment 2 testing: oblique pushes, front and back", _BOTH_OBLIQUE),
        Scenario(
            "front_orthogonal_and_oblique",
            "Experiment 3 training: orthogonal pushes on the front, oblique pushes",
            (("front", "orthogonal", 2.0), ("front", "oblique", 1.0), ("back", "oblique", 1.0)),
        ),
        Scenario("front_orthogonal", "orthogonal pushes on the front face", (("front", "orthogonal", 1.0),)),
        Scenario(
            "back_orthogonal", "Experiment 3 testing: orthogonal pushes on the back", (("back", "orthogonal", 1.0),)
        ),
        Scenario("downward", "downward pushes onto the upright flange's top edge", (("top", "downward", 1.0),)),
        Scenario(
            "polyflap_variants",
            "Experiment 4: random polyflaps (angle, flange widths, transverse offset), mixed pushes",
            _BOTH_ORTHOGONAL + _BOTH_OBLIQUE,
            shape_variation="polyflap_variants",
            variation={"angle": (60.0 * DEG, 120.0 * DEG), "width": (0.07, 0.13), "offset": (-0.03, 0.03)},
        ),
        Scenario(
            "box",
            "Experiment 5: a box (the --shape box, or a random box), pushes on its vertical faces",
            (("side", "orthogonal", 1.0), ("side", "oblique", 1.0)),
            height=(0.15, 0.85),
            lateral=(-0.7, 0.7),
            shape_variation="box",
            variation={"size_xy": (0.06, 0.12), "size_z": (0.05, 0.12)},
        ),
        Scenario(
            "angle_variants",
            "Experiment 6: square flanges joined at random angles, downward and mixed pushes",
            (("top", "downward", 2.0), ("front", "orthogonal", 1.0), ("back", "orthogonal", 1.0)),
            shape_variation="angle_variants",
            variation={"angle": (60.0 * DEG, 120.0 * DEG)},
        ),
        Scenario(
            "shifted_flange",
            "Experiment 7: the upright flange shifted randomly along the bottom flange, mixed pushes",
            _BOTH_ORTHOGONAL + _BOTH_OBLIQUE,
            shape_variation="shifted_flange",
            variation={"shift_fraction": (0.0, 1.0)},
        ),
    ]
}


def get_scenario(name: str) -> Scenario:
    """The named scenario; ValueError lists the names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"scenario: unknown {name!r} (expected one of {', '.join(sorted(SCENARIOS))})") from None


def vary_shape(scenario: Scenario, base: ObjectShape, rng: np.random.Generator) -> ObjectShape:
    """The trial's object: base, or a random variant of it (mass scaled with the volume)."""
    kind = scenario.shape_variation
    if kind is None:
        return base
    v = scenario.variation
    density = base.mass / base.volume
    if kind == "box":
        if base.kind == "box":
            return base
        sx, sy = rng.uniform(*v["size_xy"], size=2)
        sz = rng.uniform(*v["size_z"])
        shape = ObjectShape("box", (sx, sy, sz), 1.0)
        return replace_mass(shape, BOX_DENSITY * shape.volume)
    if base.kind != "polyflap":
        raise ValueError(f"scenario {scenario.name}: shape variation {kind!r} needs a polyflap, got {base.kind}")
    d = base.named_dimensions()
    if kind == "polyflap_variants":
        d["angle"] = rng.uniform(*v["angle"])
        d["upright_width"], d["bottom_width"] = rng.uniform(*v["width"], size=2)
        d["offset"] = rng.uniform(*v["offset"])
    elif kind == "angle_variants":
        d["angle"] = rng.uniform(*v["angle"])
    elif kind == "shifted_flange":
        d["shift"] = rng.uniform(*v["shift_fraction"]) * (d["bottom_length"] - d["thickness"])
    else:
        raise ValueError(f"scenario {scenario.name}: unknown shape variation {kind!r}")
    shape = ObjectShape("polyflap", tuple(d.values()), 1.0)
    return replace_mass(shape, density * shape.volume)


def replace_mass(shape: ObjectShape, mass: float) -> ObjectShape:
    return ObjectShape(shape.kind, shape.dimensions, float(mass))


def with_timing(scenario: Scenario, **changes: float) -> Scenario:
    """A copy with other timing (e.g. shorter pushes for a quick benchmark)."""
    return replace(scenario, **changes)
