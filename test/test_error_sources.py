"""scripts/error_sources.py: push outcomes from the metric's own R_t, shares of the E_av sum."""

import runpy
from pathlib import Path

import numpy as np
import pytest

from pushcell_common import rigid_body as rb
from pushcell_common.metrics import trajectory_errors
from pushcell_common.shapes import ObjectShape

SCRIPT = runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts/error_sources.py"))


def _poses(transforms: list[np.ndarray]) -> np.ndarray:
    return rb.matrix_to_pose_vector(np.stack(transforms))


def _outcome(poses: np.ndarray, shape: ObjectShape) -> str:
    return SCRIPT["push_outcome"](poses, trajectory_errors(poses, poses, shape)["R_t"])


@pytest.fixture(scope="module")
def shape() -> ObjectShape:
    return ObjectShape.standard_polyflap()


def _slid(metres: np.ndarray) -> np.ndarray:
    return _poses([rb.make_transform(np.eye(3), [0.3 + x, 0.0, 0.0]) for x in metres])


def test_a_resting_object_and_one_pushed_along_are_rest_and_slide(shape):
    assert _outcome(_slid(np.zeros(30)), shape) == "rest"
    assert _outcome(_slid(np.linspace(0.0, 0.004, 30)), shape) == "rest"  # below the 1 cm floor
    assert _outcome(_slid(np.linspace(0.0, 0.05, 30)), shape) == "slide"


def test_a_flap_that_moves_and_comes_back_rocks_back(shape):
    there_and_back = np.concatenate([np.linspace(0.0, 0.03, 15), np.linspace(0.03, 0.002, 15)])
    assert _outcome(_slid(there_and_back), shape) == "rock_back"


def test_a_quarter_turn_about_a_horizontal_axis_topples(shape):
    angles = np.linspace(0.0, np.pi / 2, 30)
    toppled = _poses([rb.make_transform(rb.so3_exp([a, 0.0, 0.0]), [0.3, 0.0, 0.0]) for a in angles])
    assert _outcome(toppled, shape) == "topple"
    turned = _poses([rb.make_transform(rb.so3_exp([0.0, 0.0, a]), [0.3, 0.0, 0.0]) for a in angles])
    assert _outcome(turned, shape) == "slide"  # a turn about the vertical does not tilt it


def test_the_table_splits_the_sum_of_errors_by_true_outcome():
    rows = [("slide", "slide", 0.1), ("slide", "topple", 0.3), ("rock_back", "slide", 0.6)]
    table = SCRIPT["outcome_table"](rows)
    assert table["slide"]["pushes"] == 2 and table["slide"]["mean_E_av"] == pytest.approx(0.2)
    assert table["slide"]["share"] == pytest.approx(0.4)
    assert table["slide"]["mispredicted_share"] == pytest.approx(0.3)
    assert table["rock_back"]["share"] == pytest.approx(0.6) == table["rock_back"]["mispredicted_share"]
    assert table["topple"]["pushes"] == 0
    assert sum(row["share"] for row in table.values()) == pytest.approx(1.0)
