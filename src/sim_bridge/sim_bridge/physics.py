"""Physics settings of the simulated cell, in one place.

toolchain.md lists the pybullet settings that gave plausible slides, rotations, tips and topples
of a pushed polyflap: time step 1/240 s, 100 solver iterations, deterministic overlapping pairs,
restitution 0, lateral friction table 1.0 / object 0.5 / finger 0.3 (Bullet multiplies the two
bodies' coefficients, so object-table is 0.5 and finger-object 0.15). Outcomes depend on the
solver iterations and the step size, so they are fixed here and every world is built from a
`PhysicsSettings` value.

Deviation from toolchain.md: the nominal table's contacts are compliant (1e4 N/m, 35 N s/m; the
flap sinks 40 um at rest), not rigid; the object's and the finger's stay rigid. With rigid
contacts the normal forces under a flat flap's four corners are statically indeterminate:
Bullet's split of them depended on the spawn pose to the last bit and persisted through the push,
and it sets the friction torque that turns the flap. Turning a push's starting flap by 1e-7 rad
about the vertical moved its trajectory by E_av 0.068 on average (60 pushes; moving it 1 mm:
0.022), an outcome no predictor could see. Compliance under the flap makes the split follow the
geometry: the same 1e-7 rad moves it by 0.005 (object compliant at 3e4 N/m: 0.014, 1e5 N/m:
0.032), while tips, topples, travel and turns stay as they were (mixed seed 1, 1112 pushes: 18.5
against 18.8 % toppled, median travel 59 mm). Version 6 made the object's contacts compliant
instead, which softened the finger's contact as well: a downward push pressed the finger into the
flap, and Experiment 6's pushes came out other (E_av 0.107 mean between the two, 300 pushes;
horizontal mixed pushes 0.0016) and harder to predict (poe 0.301 against 0.230 with only the table
compliant, folds 0-1; results/README.md). Bullet combines two bodies' contact stiffnesses in
series and a body without one counts as rigid, so the table's setting alone sets the
object-table contact and leaves finger-object contacts rigid.

`REALITY` stands in for "the real cell" of Experiments 8 and 9: a real sheet-metal polyflap on a
real table, with other friction and an offset centre of mass (thesis Sec. 5.4.4: a
simulator tuned by hand does not match reality, especially its frictional interactions).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

# Version of the simulated trials: bump it with every change that alters what `pushcell sim
# pushes` writes for the same scenario, seed and preset (physics, sampling, finger control), so
# cached trial pools made by an older simulator are regenerated. pushes.json records it and
# `pushcell sim version` prints it. 1: pools without a recorded version; 2: contact ERP 0.2
# (was 1.0), finger limited to 40 N and 0.5 m/s (was 200 N, unlimited speed); 3: REALITY a real
# sheet-metal flap on a real table (friction, centre of mass); 4: every batch push runs along
# one world direction (scenarios.Scenario.push_yaw: Bullet's friction is anisotropic in world axes);
# 5: camera frames drawn over a cached image of the table (camera.py; the physics and every pose
# are version 4's, the images differ from a whole-scene render in about one pixel per 180 frames);
# 6: NOMINAL's object contacts compliant; 7: NOMINAL's table contacts compliant instead, object and
# finger rigid (module docstring). REALITY's settings unchanged by 6 and 7.
SIM_VERSION = 7


@dataclass(frozen=True)
class PhysicsSettings:
    """Every setting that changes the outcome of a simulated push.

    time_step: physics step (s); solver_iterations: Bullet's numSolverIterations;
    deterministic_overlapping_pairs: Bullet's deterministicOverlappingPairs (1 = reproducible
    contact order); gravity (m/s^2, along -z); *_friction: lateral friction coefficients (Bullet
    multiplies the two bodies' values); restitution for every body; spinning/rolling friction of
    the object; object_mass_scale multiplies the ObjectShape mass; object_com_offset (m, body
    frame) moves the centre of mass away from the uniform-density one; contact_stiffness and
    contact_damping (N/m, N s/m) soften the object's contacts, with the table and with the finger;
    table_contact_stiffness and table_contact_damping the table's only (None = Bullet's rigid
    contacts; both None: the flat flap's corner forces indeterminate, module docstring); Bullet
    puts two bodies' stiffnesses in series and adds their dampings; erp is Bullet's error
    reduction parameter. Bullet uses it for the constraints and also for every contact shallower
    than its split-impulse threshold (4 cm), so it is the fraction of a penetration turned into
    separating velocity per step: 0.2 is Bullet's default (with 1.0 an object pinned between the
    finger and the table was thrown 44-123 m once the finger slipped). The free finger is still
    exactly kinematic: CellWorld.set_finger_target places the constraint target ahead by the ERP
    lag. finger_max_force bounds the finger constraint (N): about what the arm's joint torques
    allow at the finger (URDF efforts J2 20, J3 15, J4 10 N m over levers of 0.25-0.45 m:
    35-60 N; facts.md has no force figure, the thesis says the Katana has no current limit).
    finger_max_speed (m/s) bounds the finger's speed when it catches up with its path after being
    blocked (facts.md: Katana speed limit about 180 encoder counts per 10 ms, J2 1.2 rad/s, about
    0.5 m/s at the finger); arm_*_gain are the joint position controller gains of the simulated
    arm.
    """

    time_step: float = 1.0 / 240.0
    solver_iterations: int = 100
    deterministic_overlapping_pairs: int = 1
    gravity: float = 9.81
    table_friction: float = 1.0
    object_friction: float = 0.5
    finger_friction: float = 0.3
    restitution: float = 0.0
    object_spinning_friction: float = 0.0
    object_rolling_friction: float = 0.0
    object_mass_scale: float = 1.0
    object_com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    contact_stiffness: float | None = None
    contact_damping: float | None = None
    table_contact_stiffness: float | None = 1.0e4
    table_contact_damping: float | None = 35.0
    erp: float = 0.2
    finger_max_force: float = 40.0
    finger_max_speed: float = 0.5
    arm_position_gain: float = 0.3
    arm_velocity_gain: float = 1.0

    def to_dict(self) -> dict:
        return asdict(self)


NOMINAL = PhysicsSettings()

# The "reality" set: a real sheet-metal polyflap on a real table.
# - object-table friction 0.30 (table 0.6 x object 0.5; sheet steel on a wooden or laminated table
#   is about 0.2-0.35, nominal 0.5): the flap slides where the nominal one tips over;
# - finger-object friction 0.80 (1.6 x 0.5; a rubber fingertip on sheet metal, nominal 0.15,
#   nearly PTFE): the finger drags the flap along instead of slipping over its face;
# - the centre of mass 2 mm along the hinge, 4 mm towards it and 3 mm higher (a heavier upright
#   flange: sheet thickness and bend tolerances);
# - 8 % heavier, stiffer contacts than the nominal table's (3e4 N/m, 60 N s/m, against 1e4 and 35: a steel
#   flap on a hard table top), a little spinning friction (2 mm).
# Simulation version 5's nominal trials (rigid contacts) predicted these (mixed, seed 1, trials
# 0-99) with E_av 0.33 (the previous, near nominal set: 0.13); 4 of the 100 topple (nominal: 18).
# Versions 6 and 7 left every REALITY value as it was (its table rigid, its object compliant).
REALITY = replace(
    NOMINAL,
    table_friction=0.6,
    finger_friction=1.6,
    object_mass_scale=1.08,
    object_com_offset=(0.002, -0.004, 0.003),
    object_spinning_friction=0.002,
    contact_stiffness=3.0e4,
    contact_damping=60.0,
    table_contact_stiffness=None,
    table_contact_damping=None,
)

PRESETS: dict[str, PhysicsSettings] = {"nominal": NOMINAL, "reality": REALITY}


def physics_preset(name: str) -> PhysicsSettings:
    """The named settings set ('nominal' or 'reality'); ValueError names the choices."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"physics: unknown preset {name!r} (expected one of {sorted(PRESETS)})") from None
