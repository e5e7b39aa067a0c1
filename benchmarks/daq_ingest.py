"""How fast can EcuSession ingest DAQ from the simulated bench in the same process?

Runs the simulated ECU + XCP slave and the benchctl session in one process on a python-can
``virtual`` bus and reports

1. the highest simulator speed at which the session keeps up with 10 ms DAQ of four F32
   signals (Hw, Ch, osc, period): no sample lost, the simulator holds its speed, and the
   host backlog stays small;
2. 1 ms DAQ of four F32 signals in real time (speed 1);
3. where the time goes: CPU seconds per simulated second per thread, and the cProfile
   top functions over all threads.

Usage::

    python benchmarks/daq_ingest.py [--seconds 5] [--speeds 5,10,15,20,25,30] [--switch-interval 0.001]

The figures depend on the machine and its load; nothing here asserts.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from ecu_sim_support import LOOP_SIGNALS, sim_config  # noqa: E402

from benchctl.ecu.daq import DaqBlock  # noqa: E402
from benchctl.ecu.session import EcuSession  # noqa: E402
from sim.bench import SimulatedBench  # noqa: E402

CLOCK_TICKS_S = os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class RunResult:
    """One benchmark run."""

    speed: float
    event_period_s: float
    wall_s: float
    sim_s: float
    samples: int
    lost_samples: int
    host_overruns: int
    backlog_s: float
    cpu_s: float
    thread_cpu_s: dict[str, float]

    @property
    def achieved_speed(self) -> float:
        return self.sim_s / self.wall_s

    @property
    def backlog_wall_s(self) -> float:
        return self.backlog_s / self.speed

    @property
    def keeps_up(self) -> bool:
        """Nothing lost, the simulator held 95 % of its speed, and the samples not yet handed
        to the sink at the end cover < 0.25 s of wall time (flush interval is 0.05 s)."""
        return (self.lost_samples == 0 and self.host_overruns == 0
                and self.achieved_speed >= 0.95 * self.speed and self.backlog_wall_s < 0.25)


def thread_cpu_s() -> dict[int, tuple[str, float]]:
    """CPU seconds (user + system) of each live thread of this process: tid -> (name, s)."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    result: dict[int, tuple[str, float]] = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        tid = int(task.name)
        name = names.get(tid, f"native thread {tid}")
        name = "pyxcp listener" if "(listen)" in name else name
        result[tid] = (name, (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_S)
    return result


class Counter:
    """DAQ sink that only counts (the sweep's estimators would go here)."""

    def __init__(self) -> None:
        self.samples = 0
        self.last_ecu_time_s = 0.0

    def __call__(self, block: DaqBlock) -> None:
        self.samples += len(block)
        self.last_ecu_time_s = float(block.ecu_time_s[-1])


def run(speed: float, event: int, seconds: float, channel: str) -> RunResult:
    """Stream LOOP_SIGNALS on ``event`` for ``seconds`` of wall time at ``speed``."""
    with SimulatedBench(channel=channel, speed=speed) as bench:
        with EcuSession(sim_config(bench, channel)) as ecu:
            sink = Counter()
            cpu_before, threads_before = time.process_time(), thread_cpu_s()
            sim_before, wall_before = bench.ecu.time_s, time.perf_counter()
            stream = ecu.start_daq(LOOP_SIGNALS, event, sink)
            time.sleep(seconds)
            sim_now = bench.ecu.time_s
            backlog_s = max(0.0, (bench.ecu.timestamp_us / 1e6) - sink.last_ecu_time_s)
            threads_after = thread_cpu_s()
            stream.stop()
            wall_s, sim_s = time.perf_counter() - wall_before, sim_now - sim_before
            cpu_s = time.process_time() - cpu_before
    per_thread: dict[str, float] = {}
    for tid, (name, cpu) in threads_after.items():
        per_thread[name] = per_thread.get(name, 0.0) + cpu - threads_before.get(tid, (name, 0.0))[1]
    return RunResult(speed, stream.cycle_s or float("nan"), wall_s, sim_s, stream.samples, stream.lost_samples,
                     stream.host_overruns, backlog_s, cpu_s, per_thread)


def print_result(result: RunResult) -> None:
    expected = result.sim_s / result.event_period_s
    print(f"  speed {result.speed:5.1f}: achieved {result.achieved_speed:5.1f}x, "
          f"{result.samples:6d} samples ({expected:7.0f} generated), lost {result.lost_samples}, "
          f"overruns {result.host_overruns}, backlog {result.backlog_wall_s * 1e3:5.0f} ms, "
          f"CPU {result.cpu_s / result.sim_s:5.3f} s per simulated s "
          f"-> {'keeps up' if result.keeps_up else 'FALLS BEHIND'}")


def print_threads(result: RunResult) -> None:
    print(f"  CPU s per simulated s by thread (speed {result.speed:g}):")
    for name, cpu in sorted(result.thread_cpu_s.items(), key=lambda kv: -kv[1]):
        if cpu > 0:
            print(f"    {cpu / result.sim_s:6.3f}  {name}")


def profile(speed: float, event: int, seconds: float, channel: str, top: int) -> None:
    """cProfile every thread (one profiler per thread, merged)."""
    profilers: list[cProfile.Profile] = []
    lock = threading.Lock()

    def start_profiler(frame, event_name, arg):  # runs once in each new thread
        sys.setprofile(None)
        profiler = cProfile.Profile()
        with lock:
            profilers.append(profiler)
        profiler.enable()

    threading.setprofile(start_profiler)
    main = cProfile.Profile()
    main.enable()
    try:
        result = run(speed, event, seconds, channel)
    finally:
        main.disable()
        threading.setprofile(None)
    for profiler in profilers:
        profiler.disable()
    stats = pstats.Stats(main, stream=io.StringIO())
    for profiler in profilers:
        stats.add(profiler)
    out = io.StringIO()
    stats.stream = out
    stats.sort_stats("tottime").print_stats(top)
    print(f"cProfile, all threads, speed {speed:g}, {result.sim_s:.1f} simulated s "
          f"(profiling slows everything down; lock acquire / sleep / queue get = waiting):")
    lines = out.getvalue().splitlines()
    start = next(i for i, line in enumerate(lines) if "ncalls" in line)
    print("\n".join("  " + line for line in lines[start:start + top + 1]))
    out.seek(0)
    out.truncate()
    stats.print_stats("benchctl", top)
    lines = out.getvalue().splitlines()
    start = next(i for i, line in enumerate(lines) if "ncalls" in line)
    print("  benchctl's own functions:")
    print("\n".join("  " + line for line in lines[start:start + top + 1] if line.strip()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="wall seconds per run")
    parser.add_argument("--speeds", default="5,10,15,20,25,30", help="simulator speeds to try (10 ms DAQ)")
    parser.add_argument("--switch-interval", type=float, default=None,
                        help="sys.setswitchinterval for the whole run (default: Python's 0.005)")
    parser.add_argument("--top", type=int, default=15, help="cProfile functions to show")
    args = parser.parse_args()
    if args.switch_interval:
        sys.setswitchinterval(args.switch_interval)
    print(f"Python {sys.version.split()[0]}, {os.cpu_count()} CPUs, switch interval {sys.getswitchinterval()} s, "
          f"{args.seconds:g} s per run")

    print("10 ms DAQ, four F32 signals (5 CAN frames per sample):")
    best: RunResult | None = None
    for index, speed in enumerate(float(s) for s in args.speeds.split(",")):
        result = run(speed, 0, args.seconds, f"bench-daq-10ms-{index}")
        print_result(result)
        if result.keeps_up and (best is None or speed > best.speed):
            best = result
    if best is None:
        print("  no speed kept up")
    else:
        print(f"  highest speed that keeps up: {best.speed:g}x "
              f"({best.samples / best.wall_s:.0f} samples/s, {5 * best.samples / best.wall_s:.0f} frames/s)")
        print_threads(best)

    print("1 ms DAQ, four F32 signals, real time (speed 1):")
    realtime = run(1.0, 1, args.seconds, "bench-daq-1ms")
    print_result(realtime)
    print_threads(realtime)

    profile(best.speed if best else 5.0, 0, args.seconds, "bench-daq-profile", args.top)


if __name__ == "__main__":
    main()
