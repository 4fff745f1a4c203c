"""`pushcell launch` and `pushcell run`: stand-ins for `ros2 launch` / `ros2 run`.

The `ros2` CLI and `launch` cannot be installed from PyPI, so these start nodes the way
ros2 run does: executables found through the ament index of the install
(<prefix>/lib/<pkg>/<exe>), or the package's console_scripts where it is installed with pip.

Launch file (YAML):

    nodes:
      - package: sim_bridge          # with executable; or `command: [argv...]`
        executable: sim_node
        name: sim                    # output prefix and ROS node name (optional)
        parameters: {rate: 15.0}     # -p name:=value
        parameter_files: [cfg.yaml]  # --params-file, relative to the launch file or
                                     # package://PKG/config/x.yaml (PKG's share directory)
        arguments: []                # before --ros-args
        env: {KEY: value}
        ready_pattern: "ready"       # optional: line the launcher waits for before the next node
        oneshot: false               # true: a task expected to exit (exit 0 is fine, non-zero stops all)

Strings may use environment variables ($VAR or ${VAR}, e.g. ${ROS_DOMAIN_ID} to keep per-run
paths apart); they are expanded when the file is loaded.

Every node runs in its own process group; Ctrl-C, SIGTERM or the exit of any node stops all
of them (SIGINT, then SIGTERM, then SIGKILL) and the launcher exits non-zero if a node ended
by itself or failed.
"""

from __future__ import annotations

import os
import re
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import yaml

from pushcell_common.ros_env import ensure_localhost_discovery


class LaunchError(RuntimeError):
    """A launch file or a package/executable that cannot be started; the message says why."""


@dataclass
class NodeSpec:
    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    ready_pattern: str | None = None
    oneshot: bool = False


def ament_prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if Path(sys.prefix) not in prefixes:
        prefixes.append(Path(sys.prefix))
    return prefixes


def package_prefix(package: str) -> Path | None:
    for prefix in ament_prefixes():
        if (prefix / "share/ament_index/resource_index/packages" / package).exists():
            return prefix
    return None


def _console_scripts(package: str) -> dict[str, str]:
    try:
        dist = metadata.distribution(package)
    except metadata.PackageNotFoundError:
        return {}
    return {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}


def find_executable(package: str, executable: str) -> list[str]:
    """argv that starts `executable` of `package`, as ros2 run would find it."""
    prefix = package_prefix(package)
    scripts = _console_scripts(package)
    if prefix is None and not scripts:
        raise LaunchError(
            f"unknown package {package!r}: not in the ament index ({', '.join(map(str, ament_prefixes()))})"
        )
    if prefix is not None:
        candidate = prefix / "lib" / package / executable
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return [str(candidate)]
    if executable in scripts:
        module, _, func = scripts[executable].partition(":")
        code = f"import sys; from {module} import {func} as main; sys.exit(main())"
        return [sys.executable, "-c", code]
    available = sorted(set(scripts) | _lib_executables(prefix, package))
    raise LaunchError(
        f"package {package!r} has no executable {executable!r} (available: {', '.join(available) or 'none'})"
    )


def _lib_executables(prefix: Path | None, package: str) -> set[str]:
    if prefix is None or not (prefix / "lib" / package).is_dir():
        return set()
    return {p.name for p in (prefix / "lib" / package).iterdir() if os.access(p, os.X_OK)}


def _ros_value(value: Any) -> str:
    if isinstance(value, str):
        return os.path.expandvars(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_ros_value(v) for v in value) + "]"
    if isinstance(value, str):
        return value
    return repr(value)


def _resolve_file(launch_file: Path, name: str) -> Path:
    """A file named relative to the launch file, or `package://PKG/rel/path` in PKG's share directory."""
    if name.startswith("package://"):
        package, _, rest = name[len("package://") :].partition("/")
        prefix = package_prefix(package)
        if prefix is None:
            raise LaunchError(f"{launch_file}: unknown package {package!r} in {name}")
        return prefix / "share" / package / rest
    return (launch_file.parent / name).resolve()


def load_launch_file(path: str | os.PathLike) -> list[NodeSpec]:
    """Parse a launch YAML into node specs; raises LaunchError naming the problem."""
    path = Path(path)
    if not path.is_file():
        raise LaunchError(f"{path}: launch file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise LaunchError(f"{path}: malformed YAML: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), list) or not data["nodes"]:
        raise LaunchError(f"{path}: expected a mapping with a non-empty list 'nodes'")
    specs = []
    for i, entry in enumerate(data["nodes"]):
        where = f"{path}: nodes[{i}]"
        if not isinstance(entry, dict):
            raise LaunchError(f"{where}: expected a mapping")
        unknown = set(entry) - {
            "package",
            "executable",
            "command",
            "name",
            "parameters",
            "parameter_files",
            "arguments",
            "env",
            "ready_pattern",
            "oneshot",
        }
        if unknown:
            raise LaunchError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
        if "command" in entry:
            if not isinstance(entry["command"], list) or not entry["command"]:
                raise LaunchError(f"{where}: 'command' must be a non-empty list")
            argv = [os.path.expandvars(str(a)) for a in entry["command"]]
            default_name = Path(argv[0]).name
        else:
            if "package" not in entry or "executable" not in entry:
                raise LaunchError(f"{where}: needs 'package' and 'executable' (or 'command')")
            argv = find_executable(str(entry["package"]), str(entry["executable"]))
            default_name = str(entry["executable"])
        name = str(entry.get("name", default_name))
        argv += [os.path.expandvars(str(a)) for a in entry.get("arguments", [])]
        ros_args = []
        params = entry.get("parameters", {}) or {}
        if not isinstance(params, dict):
            raise LaunchError(f"{where}: 'parameters' must be a mapping")
        for key, value in params.items():
            ros_args += ["-p", f"{key}:={_ros_value(value)}"]
        for pf in entry.get("parameter_files", []) or []:
            pf_path = _resolve_file(path, os.path.expandvars(str(pf)))
            if not pf_path.is_file():
                raise LaunchError(f"{where}: parameter file {pf_path} not found")
            ros_args += ["--params-file", str(pf_path)]
        if "name" in entry and "command" not in entry:
            ros_args += ["-r", f"__node:={name}"]
        if ros_args:
            argv += ["--ros-args", *ros_args]
        env = {str(k): os.path.expandvars(str(v)) for k, v in (entry.get("env") or {}).items()}
        specs.append(
            NodeSpec(
                name=name,
                argv=argv,
                env=env,
                ready_pattern=entry.get("ready_pattern"),
                oneshot=bool(entry.get("oneshot", False)),
            )
        )
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise LaunchError(f"{path}: node names must be unique, got {names}")
    return specs


class Launcher:
    """Runs node processes, prefixes their output, and stops them all together."""

    def __init__(self, specs: list[NodeSpec], out=None, ready_timeout: float = 60.0) -> None:
        self.specs = specs
        self.out = out or sys.stdout
        self.ready_timeout = ready_timeout
        self.processes: dict[str, subprocess.Popen] = {}
        self._selector = selectors.DefaultSelector()
        self._buffers: dict[str, bytes] = {}
        self._stop_requested = False
        self._finished: set[str] = set()

    def _print(self, name: str, line: str) -> None:
        self.out.write(f"[{name}] {line}\n")
        self.out.flush()

    def start(self) -> None:
        env_base = ensure_localhost_discovery(dict(os.environ))
        env_base.setdefault("AMENT_PREFIX_PATH", sys.prefix)
        env_base["PYTHONUNBUFFERED"] = "1"
        for spec in self.specs:
            env = dict(env_base, **spec.env)
            proc = subprocess.Popen(
                spec.argv,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
            self.processes[spec.name] = proc
            os.set_blocking(proc.stdout.fileno(), False)
            self._selector.register(proc.stdout, selectors.EVENT_READ, spec.name)
            self._buffers[spec.name] = b""
            self._print("launch", f"started {spec.name} (pid {proc.pid}): {' '.join(spec.argv)}")
            if spec.ready_pattern:
                self._wait_ready(spec)

    def _wait_ready(self, spec: NodeSpec) -> None:
        pattern = re.compile(spec.ready_pattern)
        deadline = time.monotonic() + self.ready_timeout
        while time.monotonic() < deadline:
            for line in self._pump(0.1):
                if line[0] == spec.name and pattern.search(line[1]):
                    return
            if self.processes[spec.name].poll() is not None:
                raise LaunchError(
                    f"{spec.name} exited with code {self.processes[spec.name].returncode} before it was ready"
                )
        raise LaunchError(f"{spec.name} not ready within {self.ready_timeout} s")

    def _pump(self, timeout: float) -> list[tuple[str, str]]:
        lines = []
        for key, _ in self._selector.select(timeout):
            name = key.data
            try:
                chunk = key.fileobj.read()
            except (BlockingIOError, ValueError):
                chunk = None
            if chunk:
                data = self._buffers[name] + chunk
                *complete, rest = data.split(b"\n")
                self._buffers[name] = rest
                for raw in complete:
                    text = raw.decode(errors="replace").rstrip("\r")
                    self._print(name, text)
                    lines.append((name, text))
            elif chunk == b"":
                self._selector.unregister(key.fileobj)
        return lines

    def check(self, timeout: float = 0.0) -> list[tuple[str, int]]:
        """Forward pending output and return the nodes that ended on their own (name, exit code).

        A oneshot task that exits 0 is marked finished and not reported.
        """
        self._pump(timeout)
        died = []
        for spec in self.specs:
            proc = self.processes.get(spec.name)
            if proc is None or spec.name in self._finished or proc.poll() is None:
                continue
            if spec.oneshot and proc.returncode == 0:
                self._finished.add(spec.name)
                self._print("launch", f"{spec.name} finished")
                continue
            died.append((spec.name, proc.returncode))
        return died

    def wait(self) -> int:
        """Run until Ctrl-C/SIGTERM or until a node exits; returns the launcher's exit code."""
        died: list[tuple[str, int]] = []

        def request_stop(signum, _frame):
            self._stop_requested = True

        old_int = signal.signal(signal.SIGINT, request_stop)
        old_term = signal.signal(signal.SIGTERM, request_stop)
        try:
            while not self._stop_requested:
                died = self.check(0.1)
                if died:
                    for name, code in died:
                        self._print("launch", f"{name} exited with code {code}; stopping the others")
                    break
        finally:
            self.shutdown()
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
        return 1 if died else 0

    def shutdown(self, grace: float = 5.0) -> None:
        """Stop every node: SIGINT, then SIGTERM, then SIGKILL, to each whole process group."""
        for sig, wait_s in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            alive = [p for p in self.processes.values() if p.poll() is None]
            for proc in alive:
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait_s
            while time.monotonic() < deadline and any(p.poll() is None for p in alive):
                self._pump(0.05)
            # Children of a node (its own helpers) share its group; clear any left over.
        for proc in self.processes.values():
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            proc.wait()
        for _ in range(3):
            if not self._pump(0.0):
                break
        for name, buf in self._buffers.items():
            if buf:
                self._print(name, buf.decode(errors="replace"))
                self._buffers[name] = b""


def launch(path: str, out=None) -> int:
    specs = load_launch_file(path)
    launcher = Launcher(specs, out=out)
    try:
        launcher.start()
    except LaunchError:
        launcher.shutdown()
        raise
    return launcher.wait()


def run(package: str, executable: str, args: list[str]) -> int:
    """Start one executable in the foreground, like ros2 run."""
    argv = find_executable(package, executable) + list(args)
    env = ensure_localhost_discovery(dict(os.environ))
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    proc = subprocess.Popen(argv, env=env)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()
