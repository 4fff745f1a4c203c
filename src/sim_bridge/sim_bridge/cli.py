"""`pushcell sim ...`: batch push trials without ROS (entry point group pushcell.commands)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import yaml

from pushcell_common.shapes import ObjectShape, ShapeError
from sim_bridge.physics import PRESETS, SIM_VERSION
from sim_bridge.scenarios import SCENARIOS


def load_shape(path: str | Path) -> ObjectShape:
    """An ObjectShape from a YAML file ({kind, dimensions (list or mapping), mass});
    ShapeError names the file and the bad field."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ShapeError(f"{path}: cannot read shape file: {exc}") from exc
    try:
        return ObjectShape.from_dict(data)
    except (ShapeError, TypeError, ValueError) as exc:
        raise ShapeError(f"{path}: {exc}") from exc


def camera_size(text: str) -> tuple[int, int]:
    """'320x240' -> (320, 240); argparse reports a bad value naming --camera-size."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (e.g. 320x240), got {text!r}") from None
    if width <= 0 or height <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be positive, got {text!r}")
    return width, height


def _cmd_pushes(args: argparse.Namespace) -> int:
    from sim_bridge.pushes import PushSamplingError, generate_pushes  # imports pybullet

    try:
        shape = load_shape(args.shape)
        start = time.perf_counter()
        paths = generate_pushes(
            shape, args.scenario, args.count, args.seed, args.out, args.jobs, args.physics, args.camera_size
        )
    except (ShapeError, ValueError, FileExistsError, PushSamplingError) as exc:
        print(f"pushcell sim pushes: error: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - start
    what = f"{args.scenario}, seed {args.seed}, {args.physics}"
    if args.camera_size:
        what += f", camera {args.camera_size[0]}x{args.camera_size[1]}"
    print(f"wrote {len(paths)} trials ({what}) to {args.out} in {wall:.1f} s")
    return 0


def _cmd_version(args: argparse.Namespace) -> int:
    print(SIM_VERSION)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("sim", help="simulated cell tools (sim_bridge)")
    sub = parser.add_subparsers(dest="sim_command", required=True)
    p = sub.add_parser(
        "pushes",
        help="random straight pushes in pybullet, one trial bag each",
        description="Scenarios: " + "; ".join(f"{n}: {s.description}" for n, s in sorted(SCENARIOS.items())),
    )
    p.add_argument(
        "--shape", required=True, help="ObjectShape YAML (e.g. share/sim_bridge/config/standard_polyflap.yaml)"
    )
    p.add_argument("--scenario", required=True, choices=sorted(SCENARIOS))
    p.add_argument("--count", type=int, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--out", required=True, help="output directory (trial_NNNN bags and pushes.json)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (same data for any number)")
    p.add_argument("--physics", choices=sorted(PRESETS), default="nominal", help="physics settings set")
    p.add_argument(
        "--camera-size",
        type=camera_size,
        default=None,
        metavar="WxH",
        help="also render the cell camera at every sample into the bags (/camera/image_raw, "
        "/camera/camera_info, /camera/pose), e.g. 320x240; default: no images",
    )
    p.set_defaults(func=_cmd_pushes)
    v = sub.add_parser(
        "version",
        help="print the simulation version (recorded in pushes.json; bumped when the trials change)",
    )
    v.set_defaults(func=_cmd_version)
