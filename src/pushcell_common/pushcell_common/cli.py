"""The `pushcell` command line: launch/run here, everything else from the project's packages.

Packages add subcommands through the entry-point group `pushcell.commands` (value
`module:register`, where register(subparsers) adds one argparse sub-parser and sets its
`func`), and benchmarks through `pushcell.benchmarks` (value `module:main`, main(argv) -> int,
run as `pushcell bench NAME [--quick] ...`). So the CLI never imports a node package itself.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from pushcell_common.launcher import LaunchError, launch, run

COMMAND_GROUP = "pushcell.commands"
BENCH_GROUP = "pushcell.benchmarks"


class VersionQueryError(RuntimeError):
    """An installed component did not say its version."""


def pushcell_command() -> list[str]:
    """The pushcell CLI of this interpreter: its console script beside it, else `python -m`."""
    script = Path(sys.executable).parent / "pushcell"
    return [str(script)] if script.exists() else [sys.executable, "-m", "pushcell_common.cli"]


def query_version(*subcommand: str) -> str:
    """The one-word version an installed component prints (`pushcell sim version`,
    `pushcell track --version`). Cached trials and models are named by it, so a caller that
    skips a failure here would reuse data from another simulator or tracker: it raises."""
    done = subprocess.run([*pushcell_command(), *subcommand], capture_output=True, text=True)
    version = done.stdout.strip()
    if done.returncode != 0 or not re.fullmatch(r"\w+", version):
        what = " ".join(("pushcell", *subcommand))
        raise VersionQueryError(f"{what} failed (exit {done.returncode}): {done.stderr.strip()[-2000:]}")
    return version


def _entry_points(group: str) -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=group)}


def _cmd_launch(args: argparse.Namespace) -> int:
    try:
        return launch(args.file)
    except LaunchError as exc:
        print(f"pushcell launch: error: {exc}", file=sys.stderr)
        return 2


def _cmd_run(args: argparse.Namespace) -> int:
    try:
        return run(args.package, args.executable, args.args)
    except LaunchError as exc:
        print(f"pushcell run: error: {exc}", file=sys.stderr)
        return 2


def _cmd_bench(args: argparse.Namespace) -> int:
    benches = _entry_points(BENCH_GROUP)
    if args.name not in benches:
        print(
            f"pushcell bench: unknown benchmark {args.name!r} (available: {', '.join(sorted(benches)) or 'none'})",
            file=sys.stderr,
        )
        return 2
    main = benches[args.name].load()
    argv = (["--quick"] if args.quick else []) + args.args
    return int(main(argv) or 0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pushcell", description="PushCell robot cell tools")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("launch", help="start the nodes of a launch YAML file as separate processes")
    p.add_argument("file")
    p.set_defaults(func=_cmd_launch)

    p = sub.add_parser("run", help="start one node executable, like `ros2 run`")
    p.add_argument("package")
    p.add_argument("executable")
    p.add_argument("args", nargs=argparse.REMAINDER, help="arguments, e.g. --ros-args -p name:=value")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("bench", help="run a benchmark; its last output line is one JSON object")
    p.add_argument("name")
    p.add_argument("--quick", action="store_true", help="a short run")
    p.add_argument("args", nargs=argparse.REMAINDER)
    p.set_defaults(func=_cmd_bench)

    for name, ep in sorted(_entry_points(COMMAND_GROUP).items()):
        try:
            register = ep.load()
        except Exception as exc:
            print(f"pushcell: warning: command {name!r} unavailable: {exc}", file=sys.stderr)
            continue
        register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in argv and argv[:1] != ["run"]:
        # Started as a node by a launch file: ROS arguments (node name remaps) are not ours.
        argv = argv[: argv.index("--ros-args")]
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
