"""scripts/tuning_study.py: tuning pools apart from the experiments', checked specs, paired scores."""

import runpy
from pathlib import Path

import pytest

from poe_predictor.experiments.definitions import EXPERIMENTS
from poe_predictor.synthetic_pushes import generate_pushes

SCRIPT = runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts/tuning_study.py"))


def test_tuning_pools_mirror_each_experiment_with_their_own_seeds():
    experiment_seeds = {p.seed for e in EXPERIMENTS.values() for p in (e.train, e.test) if p is not None}
    for e in range(1, 8):
        train, held_out = SCRIPT["tuning_pools"](e)
        assert (train.seed, held_out.seed) == (11, 12)
        assert not {train.seed, held_out.seed} & experiment_seeds
        assert train.scenario == EXPERIMENTS[e].train.scenario
    assert SCRIPT["tuning_pools"](1)[1].scenario == "mixed"  # CV experiment: its own scenario
    assert SCRIPT["tuning_pools"](2)[1].scenario == "oblique"  # separate test pool's scenario
    assert SCRIPT["tuning_pools"](5)[1].shape == "box"


def test_specs_are_typed_and_checked_against_the_constructor():
    parse = SCRIPT["parse_spec"]
    assert parse("default", "poe") == {}
    assert parse("bandwidth_scale=0.07,max_neighbours=24,linear_correction_motion=full", "poe") == {
        "bandwidth_scale": 0.07,
        "max_neighbours": 24,
        "linear_correction_motion": "full",
    }
    assert parse("local_max_neighbours=None", "poe") == {"local_max_neighbours": None}
    with pytest.raises(ValueError, match="takes no 'bandwidth'"):
        parse("bandwidth=0.1", "poe")  # make_predictor would drop it and score the defaults
    with pytest.raises(ValueError, match="name=value"):
        parse("bandwidth_scale", "poe")


def test_a_spec_is_scored_push_by_push_against_the_defaults():
    trials = generate_pushes(14, seed=5)
    train, test = trials[:10], trials[10:]
    default, e_f, _ = SCRIPT["score_trials"]("knn", {}, train, test)
    again, _, _ = SCRIPT["score_trials"]("knn", {}, train, test)
    other, _, _ = SCRIPT["score_trials"]("knn", {"n_neighbors": 1}, train, test)
    assert len(default) == 4 and default == again and e_f > 0
    same = SCRIPT["summary"](again, default, e_f, 1.0)
    assert same["paired_difference"] == 0.0 and same["better_share"] == 0.0
    row = SCRIPT["summary"](other, default, e_f, 1.0)
    assert row["paired_difference"] == pytest.approx(sum(other) / 4 - sum(default) / 4)
