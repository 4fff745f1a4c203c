"""`pushcell sim pushes`: trial bags that read back with rosbags and with mcap alike; same data
for any number of jobs; bad shape files refused naming the field."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pushcell_common.trial_bag import read_trial
from sim_bridge.physics import SIM_VERSION

CONFIG = Path(__file__).resolve().parents[1] / "config"
PUSHCELL = [sys.executable, "-m", "pushcell_common.cli"]


def _pushes(out: Path, *extra: str, shape: Path = CONFIG / "standard_polyflap.yaml") -> subprocess.CompletedProcess:
    cmd = [*PUSHCELL, "sim", "pushes", "--shape", str(shape), "--scenario", "mixed", "--seed", "4", "--out", str(out)]
    return subprocess.run([*cmd, *extra], capture_output=True, text=True, timeout=120)


def _read_with_mcap(bag: Path) -> dict[str, list]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


@pytest.mark.slow
def test_bags_read_back_with_rosbags_and_mcap_and_do_not_depend_on_jobs(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    r1 = _pushes(one, "--count", "3", "--jobs", "1")
    assert r1.returncode == 0, r1.stderr
    r2 = _pushes(two, "--count", "3", "--jobs", "2")
    assert r2.returncode == 0, r2.stderr
    meta = json.loads((one / "pushes.json").read_text())
    assert [t["name"] for t in meta["trials"]] == ["trial_0000", "trial_0001", "trial_0002"]
    assert meta["scenario"] == "mixed" and meta["seed"] == 4 and meta["physics"] == "nominal"
    assert meta["sim_version"] == SIM_VERSION
    assert isinstance(meta["machine"]["numpy_simd_dispatch"], list)  # whose last bits these are
    for name in ("trial_0000", "trial_0001", "trial_0002"):
        a, b = read_trial(one / name, require_object_trajectory=True), read_trial(two / name)
        assert np.array_equal(a.object_poses, b.object_poses) and np.array_equal(a.finger_poses, b.finger_poses)
        assert len(a.finger_poses) == 151 and a.times_s[-1] == pytest.approx(10.0)
        # The same bag read independently with the mcap library: same counts, same values.
        m = _read_with_mcap(one / name)
        assert {k: len(v) for k, v in m.items()} == {
            "/object/shape": 1,
            "/finger/pose": 151,
            "/object/pose": 151,
            "/sim/object_pose": 151,
        }
        for topic, poses, stamps in (
            ("/finger/pose", a.finger_poses, a.finger_stamps_ns),
            ("/object/pose", a.object_poses, a.object_stamps_ns),
        ):
            got = np.array(
                [
                    [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
                    for _, msg in m[topic]
                    for p, q in [(msg.pose.position, msg.pose.orientation)]
                ]
            )
            got_stamps = np.array([msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec for _, msg in m[topic]])
            assert np.array_equal(got, poses) and np.array_equal(got_stamps, stamps)
            assert all(msg.header.frame_id == "world" for _, msg in m[topic])
        sim = np.array([[msg.pose.position.x, msg.pose.position.y] for _, msg in m["/sim/object_pose"]])
        assert np.array_equal(sim, a.object_poses[:, :2])
        shape = m["/object/shape"][0][1]
        assert shape.kind == a.shape.kind and list(shape.dimensions) == list(a.shape.dimensions)
        assert shape.mass == a.shape.mass
    # Existing bags are never overwritten.
    again = _pushes(one, "--count", "3")
    assert again.returncode == 2 and "already exist" in again.stderr


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("kind: sphere\ndimensions: [0.1]\nmass: 0.1\n", "kind"),
        ("kind: box\ndimensions: [0.1, 0.0, 0.1]\nmass: 0.1\n", "size_y"),
        ("kind: box\ndimensions: [0.1, 0.1]\nmass: 0.1\n", "dimensions"),
        (f"kind: polyflap\ndimensions: [0.1, 0.1, 0.1, 0.1, 0.004, {math.pi + 0.1}, 0, 0]\nmass: 0.1\n", "angle"),
        ("kind: box\ndimensions: [0.1, 0.1, 0.1]\nmass: -1\n", "mass"),
        ("kind: [unclosed\n", "cannot read"),
    ],
)
def test_bad_shape_file_is_refused_naming_the_field(tmp_path, capsys, text, field):
    from pushcell_common.cli import main

    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    argv = ["sim", "pushes", "--shape", str(bad), "--scenario", "mixed", "--count", "1", "--seed", "1"]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert field in err and "bad.yaml" in err, err
    assert not (tmp_path / "out" / "trial_0000").exists()


def test_unknown_scenario_and_physics_are_refused(tmp_path, capsys):
    from pushcell_common.cli import main

    argv = ["sim", "pushes", "--shape", str(CONFIG / "box.yaml"), "--count", "1", "--seed", "1", "--out", str(tmp_path)]
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--scenario", "nope"])
    assert exc.value.code == 2 and "scenario" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--scenario", "box", "--physics", "fantasy"])
    assert exc.value.code == 2 and "physics" in capsys.readouterr().err
    # A scenario that varies polyflaps refuses a box.
    assert main([*argv, "--scenario", "angle_variants"]) == 2
    assert "needs a polyflap" in capsys.readouterr().err


def test_sim_version_prints_the_version_pushes_json_records(capsys):
    from pushcell_common.cli import main

    assert main(["sim", "version"]) == 0
    assert capsys.readouterr().out.strip() == str(SIM_VERSION)
