"""`pushcell track IN_DIR --out OUT_DIR`: the vision tracker over the camera images of trial bags
(entry point group pushcell.commands); see object_tracker.trial_tracking."""

from __future__ import annotations

import argparse
import sys
import time

from object_tracker import TRACKER_VERSION


def _cmd_track(args: argparse.Namespace) -> int:
    from object_tracker.trial_tracking import (
        TrackingFailedError,
        TrackingInputError,
        offline_settings,
        track_directory,
    )

    start = time.perf_counter()
    try:
        if args.recheck_frames < 0:
            raise ValueError(f"--recheck-frames: must be >= 0, got {args.recheck_frames}")
        below = None if args.max_below_table < 0 else args.max_below_table
        settings = offline_settings(args.recheck_frames, below)
        meta = track_directory(args.in_dir, args.out, jobs=args.jobs, init=args.init, settings=settings)
    except (TrackingInputError, TrackingFailedError, FileExistsError, ValueError) as exc:
        print(f"pushcell track: error: {exc}", file=sys.stderr)
        return 2
    t = meta["tracking"]
    print(
        f"tracked {t['trials']} trials ({args.init} initialisation) into {args.out} in "
        f"{time.perf_counter() - start:.1f} s: position error {t['pos_err_mm_mean']:.2f} mm mean "
        f"({t['pos_err_mm_max']:.1f} max), rotation {t['rot_err_deg_mean']:.2f} deg mean "
        f"({t['rot_err_deg_max']:.1f} max), {t['frames_lost_pct']:.1f} % frames lost, "
        f"{t['track_cpu_s_per_trial']:.2f} s CPU per trial"
    )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "track",
        help="track the object through the camera images of trial bags (object_tracker)",
        description="For every trial bag under IN_DIR (with /camera/image_raw, /camera/camera_info and "
        "/camera/pose, e.g. from `pushcell sim pushes --camera-size WxH`) write a trial bag to OUT_DIR whose "
        "/object/pose is the tracked pose at every finger stamp, with the ground truth on /object/true_pose "
        "and no images; OUT_DIR/pushes.json carries the tracker settings and the tracking error.",
    )
    p.add_argument(
        "--version",
        action="version",
        version=str(TRACKER_VERSION),
        help="print the tracker version (raised whenever tracking the same images would give other poses)",
    )
    p.add_argument("in_dir", metavar="IN_DIR", help="a directory of trial bags with images (or one bag)")
    p.add_argument("--out", required=True, help="output directory of tracked trial bags")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (same output for any number)")
    p.add_argument(
        "--init",
        choices=("image", "truth"),
        default="image",
        help="initialise from the first image alone (default) or by refining the bag's first ground-truth pose "
        "(like the thesis's hand initialisation)",
    )
    p.add_argument(
        "--recheck-frames",
        type=int,
        default=5,
        help="try a re-detection after this many frames in a row below the good confidence (0 = never)",
    )
    p.add_argument(
        "--max-below-table",
        type=float,
        default=0.01,
        help="reject fitted poses sunk more than this (m) into the table (negative = no check)",
    )
    p.set_defaults(func=_cmd_track)
