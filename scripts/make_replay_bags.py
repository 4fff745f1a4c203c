"""Regenerate the small bags of the rosbag-driven replay tests (test/data/replay/).

Runs the whole cell (`pushcell demo`, 2 pushes, camera at 320x240) and records each push with
`pushcell record --compress`: camera images and info, /object/shape, the tracker's /object/pose,
/finger/pose (forward kinematics of the driver's /joint_states), the ground truth /sim/*.
Each recorded push is also converted into the trial format (trial_N: /finger/pose and
/object/pose at the tracked stamps, /object/shape) for the predictor replay test.

    .venv/bin/python scripts/make_replay_bags.py [--out test/data/replay] [--seed 1]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from pushcell_bringup.demo import align
from pushcell_bringup.recording import read_pose_topic, read_topic_messages
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import Trial, write_trial

PUSHCELL = [sys.executable, "-m", "pushcell_common.cli"]  # the CLI of this interpreter, PATH or not
ROOT = Path(__file__).resolve().parents[1]


def to_trial(bag: Path, out: Path) -> None:
    """A recorded push as a trial bag: the tracked object and the finger (latest FK sample at or
    before each tracked stamp)."""
    shape_msg = read_topic_messages(bag, "/object/shape")[0][1]
    shape = ObjectShape(shape_msg.kind, tuple(shape_msg.dimensions), shape_msg.mass)
    object_stamps, objects = read_pose_topic(bag, "/object/pose")
    finger_stamps, fingers = read_pose_topic(bag, "/finger/pose")
    keep = object_stamps >= finger_stamps[0]
    object_stamps, objects = object_stamps[keep], objects[keep]
    fingers_at_objects = align(finger_stamps, fingers, object_stamps)
    write_trial(out, Trial(shape, object_stamps, fingers_at_objects, object_stamps, objects, name=out.name))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "test" / "data" / "replay"))
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    out = Path(args.out)
    with tempfile.TemporaryDirectory() as tmp:
        record_dir = Path(tmp) / "bags"
        cmd = [
            *PUSHCELL,
            "demo",
            "--pushes",
            "2",
            "--seed",
            str(args.seed),
            "--out",
            str(Path(tmp) / "demo"),
            "--param",
            "sim_node.camera_width=320",
            "--param",
            "sim_node.camera_height=240",
            "--record-dir",
            str(record_dir),
        ]
        print("$", " ".join(cmd), flush=True)
        if subprocess.run(cmd).returncode != 0:
            print("make_replay_bags: the demo failed; bags not replaced", file=sys.stderr)
            return 1
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        for k in (1, 2):
            shutil.copytree(record_dir / f"push_{k}", out / f"push_{k}")
            to_trial(out / f"push_{k}", out / f"trial_{k}")
    for path in sorted(out.iterdir()):
        size = sum(f.stat().st_size for f in path.iterdir())
        print(f"{path}: {size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
