"""`pushcell bench driver`: the driver against the firmware emulator over a real pty.

For each injected byte-error rate (0, 1e-4, 1e-3; bit flips on every byte in both directions,
seeded) a fresh emulator process (`python -m sim_bridge.firmware_emulator --pty`, started as a
process so the driver package never imports sim_bridge) serves the link, and the benchmark runs:

- `segments_per_s`: segments per second sustained over a 10 s push-like trajectory sampled at the
  10 ms quantum (one segment per tick, the firmware's finest), i.e. acknowledged segments / the
  trajectory's execution time;
- `link_segments_per_s`: how fast the link can fill a large firmware buffer (burst of slow segments);
- `command_latency_ms`: from `execute()` returning (trajectory accepted) to the first state whose
  encoders differ from the previous ones (median of several trials; the state is polled every 2 ms);
- `max_tracking_error_rad`: largest |commanded - measured| joint position over the 10 s push
  (driver side: commanded = the segment at the tick the firmware reports);
- `lost_segments`, `duplicated_segments`: the executed segment ids the emulator logged against the
  ids the driver sent.
Fields for the non-zero rates carry the suffix `_at_1e-4` / `_at_1e-3`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from katana_driver.executor import TrajectoryExecutor
from katana_driver.link import KatanaLink
from katana_driver.segments import hermite_segments, to_counts

HOME = np.array([0.0, -0.6, 1.2, 0.6, 0.0])
RATES = (0.0, 1e-4, 1e-3)


def push_trajectory(
    start: np.ndarray, duration_s: float = 10.0, dt: float = 0.01
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A push-like joint motion: smooth start, constant-speed sweep, smooth stop (about 25 cm of finger travel).

    Joint 1 sweeps 0.7 rad (about 25 cm at 0.35 m reach); the pitch joints lower and extend a little.
    Trapezoidal speed profile with cosine blends of 1.5 s.
    """
    t = np.arange(0.0, duration_s + 1e-9, dt)
    blend = 1.5
    v_peak = 1.0 / (duration_s - blend)
    speed = np.where(
        t < blend,
        0.5 * v_peak * (1 - np.cos(np.pi * t / blend)),
        np.where(t > duration_s - blend, 0.5 * v_peak * (1 - np.cos(np.pi * (duration_s - t) / blend)), v_peak),
    )
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    s /= s[-1]
    ds = speed / np.trapezoid(speed, t)
    delta = np.array([0.7, 0.15, -0.2, 0.05, 0.1])
    return t, start + s[:, None] * delta, ds[:, None] * delta


def start_emulator(rate: float, seed: int, capacity: int = 16) -> tuple[subprocess.Popen, str]:
    cmd = [
        sys.executable,
        "-m",
        "sim_bridge.firmware_emulator",
        "--pty",
        "--capacity",
        str(capacity),
        "--corrupt-rate",
        str(rate),
        "--seed",
        str(seed),
        "--initial",
        *map(str, HOME),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line.startswith("DEVICE "):
        proc.kill()
        raise RuntimeError(f"emulator did not print its device: {line!r}")
    return proc, line.split(" ", 1)[1].strip()


def stop_emulator(proc: subprocess.Popen) -> dict:
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    for line in out.splitlines():
        if line.startswith("STATS "):
            return json.loads(line[6:])
    raise RuntimeError("emulator printed no STATS line")


def wait_idle(link: KatanaLink, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = link.state
        if s is not None and s.status == 0 and link.pending_segments() == 0:
            return
        time.sleep(0.01)


def measure_latency(link: KatanaLink, executor: TrajectoryExecutor, trials: int) -> list[float]:
    """Accept -> first encoder change, for short brisk moves out and back."""
    latencies = []
    for k in range(trials):
        wait_idle(link)
        time.sleep(0.05 + 0.0037 * k)  # de-phase from the 10 ms tick
        start = link.state.setpoints.copy()
        step = np.array([0.05, 0.0, 0.0, 0.0, 0.0]) * (1 if k % 2 == 0 else -1)
        t = np.array([0.0, 0.1, 0.2])
        p = np.array([start, start + step / 2, start + step])
        v = np.array([np.zeros(5), step / 0.2 * 1.5, np.zeros(5)])
        before = link.state.encoders.copy()
        motion = executor.execute(t, p, v)
        accepted = time.monotonic()
        deadline = accepted + 1.0
        last = accepted
        while time.monotonic() < deadline:
            s = link.wait_state(last, 0.5)
            if s is None:
                break
            last = s.stamp
            if np.any(s.encoders != before):
                latencies.append((s.stamp - accepted) * 1000.0)
                break
        motion.wait(2.0)
    return latencies


def measure_burst(link: KatanaLink, n: int = 200) -> float:
    """Segments per second the link pushes into an emulator buffer of n segments (slow segments)."""
    wait_idle(link)
    start = link.state.setpoints.copy()
    t = np.arange(n + 1) * 1.0  # 1 s segments: nothing drains during the burst
    p = start + np.linspace(0, 0.01, n + 1)[:, None] * np.array([1, 0, 0, 0, 0])
    v = np.gradient(p, t, axis=0)
    v[0] = 0.0
    counts = to_counts(hermite_segments(t, p, v))
    link.high_mark, link.window = n, 32
    t0 = time.monotonic()
    link.append(counts.durations, counts.coeffs, first=True, last=True)
    while link.pending_segments() and time.monotonic() - t0 < 20:
        time.sleep(0.0005)
    elapsed = time.monotonic() - t0
    link.stop()
    link.clear()
    return n / elapsed


def run_rate(rate: float, seed: int, quick: bool) -> dict:
    proc, path = start_emulator(rate, seed)
    link = KatanaLink(path, state_period_s=0.002)
    executor = TrajectoryExecutor(link)
    out: dict = {}
    try:
        link.start()
        if not link.wait_connected(10):
            raise RuntimeError(f"driver did not connect to {path}: {link.last_error}")
        link.wait_state(time.monotonic(), 2.0)
        latencies = measure_latency(link, executor, 6 if quick else 12)
        wait_idle(link)
        duration = 3.0 if quick else 10.0
        t, p, v = push_trajectory(link.state.setpoints.copy(), duration)
        t0 = time.monotonic()
        motion = executor.execute(t, p, v)
        motion.wait(duration + 10)
        elapsed = time.monotonic() - t0
        seg_ids = list(motion.seg_ids)
        out["push_success"] = motion.success
        out["push_message"] = motion.message
        out["max_tracking_error_rad"] = motion.max_tracking_error
        out["segments_per_s"] = len(seg_ids) / elapsed
        out["command_latency_ms"] = float(np.median(latencies)) if latencies else None
        out["command_latency_max_ms"] = float(np.max(latencies)) if latencies else None
        out["retransmissions"] = link.stats.retransmissions
        out["underruns"] = motion.underruns
    finally:
        link.close()
        stats = stop_emulator(proc)
    executed = stats["executed_ids"]
    ids = set(seg_ids)
    run = [i for i in executed if i in ids]
    out["lost_segments"] = len(ids - set(run))
    out["duplicated_segments"] = len(run) - len(set(run))
    out["out_of_order"] = int(run != sorted(run))
    # burst throughput in a second emulator with a big buffer
    proc, path = start_emulator(rate, seed + 1, capacity=255)
    link = KatanaLink(path)
    try:
        link.start()
        if not link.wait_connected(10):
            raise RuntimeError(f"driver did not connect to {path}")
        link.wait_state(time.monotonic(), 2.0)
        out["link_segments_per_s"] = measure_burst(link, 100 if quick else 240)
    finally:
        link.close()
        stop_emulator(proc)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pushcell bench driver")
    parser.add_argument("--quick", action="store_true", help="3 s push, fewer latency trials")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    result: dict = {}
    for rate in RATES:
        figures = run_rate(rate, args.seed, args.quick)
        suffix = "" if rate == 0 else f"_at_{rate:.0e}".replace("e-0", "e-")
        print(f"rate {rate}: {json.dumps(figures)}", flush=True)
        for key, value in figures.items():
            result[key + suffix] = value
    lost = sum(v for k, v in result.items() if k.startswith(("lost_segments", "duplicated_segments")))
    errors = [v for k, v in result.items() if k.startswith("max_tracking_error_rad")]
    latencies = [v for k, v in result.items() if k.startswith("command_latency_ms") and v is not None]
    result["targets_met"] = bool(lost == 0 and max(errors) <= 0.002 and latencies and max(latencies) <= 30.0)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
