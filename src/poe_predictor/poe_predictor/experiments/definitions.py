"""The thesis experiments (Sec. 5.4, Tables 5.1 and 6.1) as ONE declarative table.

Protocol (Sec. 5.4.1.1): random pushes of about 25 cm, 10 s trials at 15 Hz (about 150 open-loop
predicted steps), 10-fold cross-validation. Where training and test trials come from the same
distribution (Experiments 1, 6, 7, 8) the trials are one pool partitioned into K folds: each fold
is predicted by a model learned on the other K-1. Where they differ (2, 3, 4, 5, 9) both pools are
partitioned into K folds with the same seed: fold k of the test pool is predicted by a model
learned on the training pool without its fold k (so the K models see the same amount of data as
in the pooled case). Training sizes of a convergence curve take the first n trials of a seeded
permutation of each fold's training indices. The largest size is run on all K folds; the smaller
sizes of a curve on the first `curve_folds` folds only (their test trials are still hundreds of
pushes at full size): a deviation from the thesis, which does not say how many folds its curves
used, made to fit the full run into the time budget (issue 7: 2 hours on 2 cores).

Trial pools are scenarios of `pushcell sim pushes` (sim_bridge/scenarios.py) at a physics preset
("nominal" = the simulator, "reality" = the perturbed physics standing in for the real cell of
Sec. 5.4.4) and a seed; trial i of a (scenario, seed) has the same sampled push and object pose
for any count and any physics preset, so caches are shared between experiments and the nominal
trial i is the nominal physics engine's replay of reality trial i's push.

A `tracked` pool stands for the real cell's recordings (Sec. 5.4.4: the real robot's object poses
came from a model-based vision tracker): the pushes are rendered by the cell camera
(`pushcell sim pushes --camera-size WxH`) and tracked with `pushcell track` (object_tracker's
edge tracker, initialised from the first image alone), so its /object/pose is the tracked pose,
the ground truth kept aside on /object/true_pose (the camera sees the finger, not the rest of
the arm: batch pushes move a free finger). As in the thesis, the tracked poses are then
everything the experiment knows: the training data, the test trials' initial poses and the
"ground truth" the predictions are scored against.

Method names are the predictor CLI's `--method` names; a ":variant" suffix names a
hyper-parameter variant (physics_poe:low_t / :high_t = the Boltzmann temperature of Eq. 6.7).
`sim_nominal` is not a learned predictor: the nominal physics engine's own trajectory for the
same push (Experiment 9, Fig. 5.28's blue wire frame).

The simplified physics's constants C_* are set per experiment (`physics_weights`), as the thesis
did: "manually tuned to match the real data" in Experiments 8 and 9 (Sec. 6.3.2), to the
simulator in 4 and 5 (Sec. 6.3.3). Here the simulator's experiments keep the original code's
defaults (facts.md), and the reality ones add the finger-friction work E^s (physics module),
tuned by hand on a tuning pool of reality ground truth (mixed, seed 41), never on a test pool.
"""

from __future__ import annotations

from dataclasses import dataclass, field

DEFAULT_FOLDS = 10


@dataclass(frozen=True)
class TrialPool:
    """The trials of one `pushcell sim pushes` call: scenario, shape file (share/sim_bridge/config), physics, seed;
    tracked: rendered at camera_size (width, height) and the object poses replaced by `pushcell track`'s."""

    scenario: str
    physics: str = "nominal"
    seed: int = 1
    shape: str = "standard_polyflap"
    tracked: bool = False
    camera_size: tuple[int, int] = (320, 240)


@dataclass(frozen=True)
class MethodVariant:
    """One row of the table: a CLI method name plus constructor hyper-parameters."""

    name: str  # table name, e.g. "physics_poe:low_t"
    method: str  # CLI --method name
    params: dict = field(default_factory=dict)
    label: str = ""  # the thesis's wording


@dataclass(frozen=True)
class Experiment:
    id: int
    title: str
    train: TrialPool
    test: TrialPool | None  # None: K-fold CV inside the training pool
    methods: tuple[str, ...]
    trials: int  # trials in the training pool (and in the CV pool)
    test_trials: int = 0  # trials in a separate test pool (0 = same as trials)
    sizes: tuple[int, ...] = ()  # training sizes of a convergence curve (Fig. 5.15, 5.24)
    curve_folds: int = 3  # folds the sizes below the largest are run on (all K for the largest)
    quick_methods: tuple[str, ...] = ("global", "poe")  # cheap ones: --quick checks structure, not accuracy
    quick_trials: int = 6
    figures: tuple[str, ...] = ()
    notes: str = ""
    allow_other_kind: bool = False  # the test objects are of another kind than the training ones
    physics_weights: tuple[tuple[str, float], ...] = ()  # C_* of the simplified physics (module docstring)


# Temperatures of the Boltzmann density (Eq. 6.7) relative to the energy scale of the simplified
# physics; "low" lets physics dominate the product with the local and shape experts (Eq. 6.9),
# "high" lets the learned experts dominate (Sec. 6.3.3).
LOW_TEMPERATURE = 0.01
HIGH_TEMPERATURE = 1.0

METHODS: dict[str, MethodVariant] = {
    v.name: v
    for v in [
        MethodVariant("global", "global", label="single expert (global)"),
        MethodVariant("poe_local", "poe_local", label="multiple experts (global+local)"),
        MethodVariant("poe", "poe", label="multiple experts (global+local+shapes)"),
        MethodVariant("lwpr", "lwpr", label="regression (LWPR)"),
        MethodVariant("knn", "knn", label="regression (k-NN, reference)"),
        MethodVariant("global_contact", "global_contact", label="single expert (global+contact frame)"),
        MethodVariant("global_param", "global_param", label="single expert (global+parameter)"),
        MethodVariant("poe_param", "poe_param", label="multiple experts (global+local+shapes+parameter)"),
        MethodVariant("physics", "physics", {"temperature": LOW_TEMPERATURE}, "simplified physics alone"),
        MethodVariant(
            "physics_poe:low_t", "physics_poe", {"temperature": LOW_TEMPERATURE}, "physics low T+local+shapes"
        ),
        MethodVariant(
            "physics_poe:high_t", "physics_poe", {"temperature": HIGH_TEMPERATURE}, "physics high T+local+shapes"
        ),
        MethodVariant("sim_nominal", "sim_nominal", label="nominal physics engine replaying the push"),
    ]
}

_CORE = ("global", "poe", "lwpr")
MIXED = TrialPool("mixed")
# "The real cell": reality physics seen through the camera and the vision tracker.
TRACKED_REALITY_MIXED = TrialPool("mixed", physics="reality", tracked=True)
# C_* for the reality cell, over the original defaults: the finger-friction work E^s. On 200 reality
# pushes with ground truth (mixed, seed 41, not a test pool) the physics alone (low T) has E_av
# 0.361 +- 0.015 without it and 0.290 / 0.286 / 0.302 / 0.304 with finger_friction 3 / 5 / 8 / 10
# (+- 0.03-0.05: a few pushes that topple the flap in reality are dragged along instead).
REALITY_PHYSICS_WEIGHTS = (("finger_friction", 5.0),)
REALITY_PHYSICS_NOTE = "simplified physics: C_* tuned to reality (finger_friction 5, the others the defaults)"

TRACKED_NOTE = (
    "reality poses are the vision tracker's (pushcell track, {}x{} camera, initialised from the first image), "
    "used as the ground truth the predictions are scored against, as the thesis did with its real robot"
).format(*TRACKED_REALITY_MIXED.camera_size)

EXPERIMENTS: dict[int, Experiment] = {
    e.id: e
    for e in [
        Experiment(
            1,
            "Interpolative push directions (orthogonal + oblique in training and test), convergence",
            MIXED,
            None,
            ("global", "poe_local", "poe", "lwpr", "knn"),
            trials=1112,  # 9/10 of 1112 = 1000 training trials per fold
            sizes=(10, 30, 100, 300, 1000),
            quick_methods=("global", "poe", "knn"),
            figures=("fig_5_15",),
        ),
        Experiment(
            2,
            "Extrapolative push directions: train orthogonal front+back, test oblique",
            TrialPool("orthogonal"),
            TrialPool("oblique", seed=2),
            _CORE,
            trials=1112,
            test_trials=200,
            figures=("fig_5_17",),
        ),
        Experiment(
            3,
            "Extrapolative push directions: train orthogonal front + oblique, test orthogonal back",
            TrialPool("front_orthogonal_and_oblique"),
            TrialPool("back_orthogonal", seed=2),
            _CORE,
            trials=1112,
            test_trials=200,
            figures=("fig_5_17",),
        ),
        Experiment(
            4,
            "Shape extrapolation: train standard polyflap, test random polyflaps (angle, widths, offset)",
            MIXED,
            TrialPool("polyflap_variants", seed=2),
            (*_CORE, "physics_poe:low_t", "physics_poe:high_t", "physics"),
            trials=1112,
            test_trials=200,
            figures=("fig_5_20", "fig_6_4"),
        ),
        Experiment(
            5,
            "Shape extrapolation: train standard polyflap, test a box",
            MIXED,
            TrialPool("box", seed=2, shape="box"),
            (*_CORE, "physics_poe:low_t", "physics_poe:high_t", "physics"),
            trials=1112,
            test_trials=200,
            figures=("fig_5_20", "fig_6_4"),
            allow_other_kind=True,
            notes="models learned on the polyflap predict the box (predict(..., allow_other_kind=True))",
        ),
        Experiment(
            6,
            "Shape interpolation: square flanges at random angles, downward pushes, contact/parameter variants",
            TrialPool("angle_variants"),
            None,
            (*_CORE, "global_contact", "global_param"),
            trials=1112,
            quick_methods=("global", "poe", "global_param"),
            figures=("fig_5_20", "fig_5_21"),
        ),
        Experiment(
            7,
            "Upright flange shifted along the bottom flange, parameter variants",
            TrialPool("shifted_flange"),
            None,
            (*_CORE, "global_contact", "global_param", "poe_param"),
            trials=1112,
            quick_methods=("global", "poe", "poe_param"),
            figures=("fig_5_23",),
        ),
        Experiment(
            8,
            "'Real': train and test on reality physics (9, 90, 900 trials)",
            TRACKED_REALITY_MIXED,
            None,
            (*_CORE, "physics_poe:low_t"),
            trials=1000,  # 9/10 of 1000 = 900 training trials per fold
            sizes=(9, 90, 900),
            figures=("fig_5_24", "fig_6_2"),
            notes=TRACKED_NOTE + "; training poses are tracked too; " + REALITY_PHYSICS_NOTE,
            physics_weights=REALITY_PHYSICS_WEIGHTS,
        ),
        Experiment(
            9,
            "'Real': train on nominal simulation ground truth, test on reality",
            MIXED,
            TRACKED_REALITY_MIXED,
            (*_CORE, "physics_poe:low_t", "sim_nominal"),
            trials=1000,
            test_trials=1000,
            quick_methods=("global", "poe", "sim_nominal"),
            figures=("fig_6_2",),
            notes=(
                "training poses are the nominal simulator's ground truth; test: " + TRACKED_NOTE + "; sim_nominal = "
                "the nominal trial with the same seed and index (same sampled push, nominal physics), not a replay "
                "of the recorded finger poses; " + REALITY_PHYSICS_NOTE
            ),
            physics_weights=REALITY_PHYSICS_WEIGHTS,
        ),
    ]
}

# Plots: name -> (title, experiments, kind). Bars: E_av and E_f per method; curve: over training sizes.
FIGURES: dict[str, tuple[str, tuple[int, ...], str]] = {
    "fig_5_15": ("Experiment 1: errors over the number of training trials", (1,), "curve"),
    "fig_5_17": ("Experiments 2 and 3: extrapolative push directions", (2, 3), "bars"),
    "fig_5_20": ("Experiments 4, 5 and 6: shape generalisation", (4, 5, 6), "bars"),
    "fig_5_21": ("Experiment 6: global expert with contact frame / parameter", (6,), "bars"),
    "fig_5_23": ("Experiment 7: shifted upright flange", (7,), "bars"),
    "fig_5_24": ("Experiment 8 ('real'): errors over the number of training trials", (8,), "curve"),
    "fig_6_2": ("Experiments 8 and 9: simplified physics vs learned on reality / on nominal sim", (8, 9), "bars"),
    "fig_6_4": ("Experiments 4 and 5: simplified physics at low and high temperature", (4, 5), "bars"),
}


def experiment_ids(spec: str) -> list[int]:
    """'all' -> every id; '3' -> [3]; '1,2,3' -> [1, 2, 3]; ValueError names the choices."""
    if spec == "all":
        return sorted(EXPERIMENTS)
    ids = []
    for part in spec.split(","):
        try:
            ident = int(part)
        except ValueError:
            ident = -1
        if ident not in EXPERIMENTS:
            raise ValueError(
                f"experiment: unknown {part!r} "
                f"(expected one of {', '.join(map(str, EXPERIMENTS))}, a comma list or all)"
            )
        if ident not in ids:
            ids.append(ident)
    return ids
