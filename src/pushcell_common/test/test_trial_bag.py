"""The trial format: the example bags written by an independent tool read exactly."""

from pathlib import Path

import numpy as np
import pytest

from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import (
    FINGER_TOPIC,
    OBJECT_TOPIC,
    TrialFormatError,
    load_trials,
    read_trial,
    write_trial,
)

EXAMPLES = Path(__file__).resolve().parents[3] / ".." / "shared" / "examples" / "trial-bags"


def example_bags():
    if not EXAMPLES.is_dir():
        pytest.skip(f"example bags not found at {EXAMPLES}")
    return sorted(p for p in EXAMPLES.iterdir() if p.is_dir())


def mcap_messages(bag: Path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap_file,) = bag.glob("*.mcap")
    with mcap_file.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(ch.topic, msg.log_time, ros) for _s, ch, msg, ros in reader.iter_decoded_messages()]


def test_example_bags_read_exactly():
    for bag in example_bags():
        trial = read_trial(bag, require_object_trajectory=True)
        assert trial.shape.kind == "polyflap" and len(trial.shape.dimensions) == 8
        assert len(trial.finger_poses) == 151 and trial.has_object_trajectory
        assert np.allclose(np.diff(trial.finger_stamps_ns), 1e9 / 15, atol=1)
        # Values agree with an independent reader (mcap + mcap_ros2).
        msgs = mcap_messages(bag)
        fingers = [m for t, _, m in msgs if t == FINGER_TOPIC]
        objects = [m for t, _, m in msgs if t == OBJECT_TOPIC]
        shape = next(m for t, _, m in msgs if t == "/object/shape")
        assert tuple(shape.dimensions) == trial.shape.dimensions and shape.mass == trial.shape.mass
        assert fingers[0].header.frame_id == "world"
        f = np.array(
            [
                [
                    m.pose.position.x,
                    m.pose.position.y,
                    m.pose.position.z,
                    m.pose.orientation.x,
                    m.pose.orientation.y,
                    m.pose.orientation.z,
                    m.pose.orientation.w,
                ]
                for m in fingers
            ]
        )
        assert np.array_equal(f, trial.finger_poses)
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in objects]
        assert np.array_equal(stamps, trial.object_stamps_ns)


def test_write_read_round_trip_and_mcap(tmp_path):
    trial = read_trial(example_bags()[0])
    out = write_trial(tmp_path / "copy", trial)
    again = read_trial(out)
    assert again.shape == trial.shape
    assert np.array_equal(again.finger_poses, trial.finger_poses)
    assert np.array_equal(again.object_stamps_ns, trial.object_stamps_ns)
    msgs = mcap_messages(out)
    assert sum(t == FINGER_TOPIC for t, _, _ in msgs) == 151
    assert sum(t == OBJECT_TOPIC for t, _, _ in msgs) == 151
    with pytest.raises(FileExistsError):
        write_trial(out, trial)


def test_cache_matches_bags_and_is_rebuilt(tmp_path):
    trial = read_trial(example_bags()[0])
    for i in range(2):
        write_trial(tmp_path / f"t{i}", trial)
    first = load_trials(tmp_path)
    assert (tmp_path / "trials_cache.npz").is_file()
    second = load_trials(tmp_path)
    assert [t.name for t in first] == [t.name for t in second] == ["t0", "t1"]
    assert np.array_equal(first[1].object_poses, second[1].object_poses)
    write_trial(tmp_path / "t2", trial)
    assert len(load_trials(tmp_path)) == 3


def test_bad_bags_are_refused_by_name(tmp_path):
    with pytest.raises(TrialFormatError, match="no such trial bag"):
        read_trial(tmp_path / "missing")
    shape = ObjectShape.standard_polyflap()
    from pushcell_common.trial_bag import Trial

    # No object pose at all -> written without /object/pose messages -> refused naming the topic.
    t = Trial(shape, [0, 66_666_667], np.tile([0, 0, 0.1, 0, 0, 0, 1.0], (2, 1)), [], np.zeros((0, 7)))
    write_trial(tmp_path / "noobj", t)
    with pytest.raises(TrialFormatError, match="/object/pose"):
        read_trial(tmp_path / "noobj")
    # A truncated MCAP file is refused naming the bag.
    bag = write_trial(tmp_path / "trunc", read_trial(example_bags()[0]))
    (mcap_file,) = bag.glob("*.mcap")
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 3])
    with pytest.raises(TrialFormatError, match="trunc"):
        read_trial(bag)
