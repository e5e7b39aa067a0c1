"""How fast can the simulator run with a pyxcp master in the same process?

For each transport (classic CAN and CAN FD, side by side in one run) and speed
factor, one trial runs the simulated bench with a pyxcp master on a virtual CAN
channel, 10 ms DAQ of the static-waves-2 signal set (Hw, Ch, oscillator output and
period, throttle angle, engine speed: six F32 with a 4-byte timestamp, 7 classic CAN
frames or 1 CAN FD frame per sample) for ``--sim-seconds`` of simulated time. A trial
is *sustained* when

* the runner kept pace: it finished the trial's simulated time within 5 % (+ 0.1 s) of
  the nominal wall time, catching up after any stall (the largest lag is reported), and
* the master had decoded every sample within ``--grace`` wall seconds after the
  simulator produced the last one, with timestamps stepping exactly 10 ms (no sample
  lost, none out of order).

The search doubles the speed until a trial fails, then bisects. It also reports CPU
seconds per simulated second (``time.process_time``, the whole process: runner,
pyxcp listener and decoding) for the simulator alone (as fast as possible, no DAQ)
and with the master at the speeds tried.

Run::

    python benchmarks/sim_speed.py [--sim-seconds 60] [--switch-interval 0.001] [--transport both|classic|fd]
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass

import can
import numpy as np

from sim.bench import SimulatedBench
from sim.config import SimConfig
from sim.xcp.can_transport import CAN_FD, CLASSIC_CAN, CanFrameFormat

_hook = sys.excepthook
from pyxcp.config import create_application_from_config, set_application  # noqa: E402
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy  # noqa: E402
from pyxcp.master import Master  # noqa: E402

sys.excepthook = _hook

SIGNALS = ("sVcAesHw_X_ThrTar", "sVcAesCh_X_ThrPosnTar", "sVcAesCo_Z_Oscr", "rVcAesCo_t_OscrPerd", "Scm_EfThrAngl",
           "nEng")
TRANSPORTS = {"classic": CLASSIC_CAN, "fd": CAN_FD}
FRAMES_PER_SAMPLE = {"classic": 1 + len(SIGNALS), "fd": 1}
PERIOD_NS = 10_000_000


class _Counter(DaqOnlinePolicy):
    def __init__(self, daq_lists: list[DaqList]) -> None:
        super().__init__(daq_lists)
        self.stamps: list[int] = []
        self.lock = threading.Lock()

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list) -> None:
        with self.lock:
            self.stamps.append(timestamp1)


@dataclass(frozen=True)
class Trial:
    """Outcome of one speed trial."""

    speed: float
    sustained: bool
    samples_expected: int
    samples_at_end: int
    samples_after_grace: int
    contiguous: bool
    max_lag_s: float
    achieved_speed: float
    cpu_s_per_sim_s: float
    wall_s: float


def simulator_alone_cpu(sim_seconds: float) -> float:
    """CPU seconds per simulated second of the bench alone, as fast as possible."""
    with SimulatedBench(SimConfig.default(), channel="bench-alone", speed=0) as bench:
        cpu0 = time.process_time()
        start = bench.status().sim_time_s
        while bench.status().sim_time_s - start < sim_seconds:
            time.sleep(0.05)
        cpu1, end = time.process_time(), bench.status().sim_time_s
    return (cpu1 - cpu0) / (end - start)


def run_trial(speed: float, sim_seconds: float, grace_s: float, channel: str,
              frame_format: CanFrameFormat = CLASSIC_CAN) -> Trial:
    """One trial at ``speed`` (see the module docstring)."""
    app = create_application_from_config(
        {
            "Transport": {"CAN": {"interface": "virtual", "channel": channel, "can_id_master": 0x7E0,
                                  "can_id_slave": 0x7E1, "fd": frame_format.fd}, "timeout": 2.0},
            "General": {"disable_error_handling": True},
        }
    )  # fmt: skip
    set_application(app)
    bench = SimulatedBench(SimConfig.default(), channel=channel, speed=speed, frame_format=frame_format)
    memory = bench.ecu.memory
    policy = _Counter([DaqList("loop", 0, False, True, [(n, memory.symbol(n).address, 0, "F32") for n in SIGNALS])])
    bench.start()
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    master = Master("can", config=app, policy=policy, transport_layer_interface=bus)
    try:
        master.transport.connect()
        master.connect()
        policy.setup()
        cpu0, wall0 = time.process_time(), time.perf_counter()
        sim0 = bench.status().sim_time_s
        policy.start()
        max_lag_s = 0.0
        while (status := bench.status()).sim_time_s - sim0 < sim_seconds:
            max_lag_s = max(max_lag_s, status.lag_s)
            time.sleep(0.01)
        sim_done_s = status.sim_time_s - sim0
        sim_wall_s = time.perf_counter() - wall0
        with policy.lock:
            at_end = len(policy.stamps)
        expected = int(sim_done_s / 0.01) - 1
        deadline = time.perf_counter() + grace_s
        while time.perf_counter() < deadline:
            with policy.lock:
                if len(policy.stamps) >= expected:
                    break
            time.sleep(0.005)
        with policy.lock:
            after_grace = len(policy.stamps)
        cpu1, wall1 = time.process_time(), time.perf_counter()
        master.startStopSynch(0)
        time.sleep(0.2)
        with policy.lock:
            stamps = np.array(policy.stamps, dtype=np.int64)
    finally:
        master.close()
        bus.shutdown()
        bench.stop()
    contiguous = bool(stamps.size > 1 and np.all(np.diff(stamps) == PERIOD_NS))
    kept_pace = sim_wall_s <= 1.05 * sim_seconds / speed + 0.1
    sustained = contiguous and after_grace >= expected and kept_pace
    return Trial(speed, sustained, expected, at_end, after_grace, contiguous, max_lag_s, sim_done_s / sim_wall_s,
                 (cpu1 - cpu0) / sim_done_s, wall1 - wall0)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seconds", type=float, default=60.0, help="simulated seconds per trial (60)")
    parser.add_argument("--grace", type=float, default=0.5, help="wall seconds the master may lag at the end (0.5)")
    parser.add_argument("--switch-interval", type=float, default=0.001, help="sys.setswitchinterval (0.001)")
    parser.add_argument("--max-speed", type=float, default=1280.0, help="stop the search here (1280)")
    parser.add_argument("--transport", choices=("both", *TRANSPORTS), default="both")
    args = parser.parse_args()
    sys.setswitchinterval(args.switch_interval)
    print(f"switch interval {args.switch_interval * 1e3:g} ms, {args.sim_seconds:g} s simulated per trial, "
          f"10 ms DAQ of {len(SIGNALS)} x F32 + timestamp")  # fmt: skip
    print(f"simulator alone, as fast as possible: {simulator_alone_cpu(20.0) * 1e3:.1f} ms CPU per simulated s")
    names = list(TRANSPORTS) if args.transport == "both" else [args.transport]
    found = {name: search(name, args) for name in names}
    for name, (good, bad) in found.items():
        print(f"{name:8s} ({FRAMES_PER_SAMPLE[name]} frame(s)/sample): highest sustained speed {good:g}x"
              + (f" (failed at {bad:g}x)" if bad else " (search limit)"))


def search(name: str, args: argparse.Namespace) -> tuple[float, float | None]:
    """Double the speed until a trial fails, then bisect three times; (best ok, first failed)."""
    trials: list[Trial] = []
    counter = iter(range(10_000))
    frames = FRAMES_PER_SAMPLE[name]
    print(f"-- {name}: {frames} frame(s) per sample")

    def trial(speed: float) -> Trial:
        result = run_trial(speed, args.sim_seconds, args.grace, f"sim-speed-{name}-{next(counter)}", TRANSPORTS[name])
        trials.append(result)
        print(f"speed {result.speed:7.1f}x: {'ok  ' if result.sustained else 'FAIL'} "
              f"samples {result.samples_after_grace}/{result.samples_expected} "
              f"(at end {result.samples_at_end}), contiguous {result.contiguous}, "
              f"achieved {result.achieved_speed:.1f}x, max lag {result.max_lag_s * 1e3:.0f} ms sim, "
              f"{result.cpu_s_per_sim_s * 1e3:.1f} ms CPU/sim s, "
              f"{result.samples_expected * frames / result.wall_s:,.0f} frames/s", flush=True)  # fmt: skip
        return result

    good, bad = 0.0, None
    speed = 10.0
    while speed <= args.max_speed:
        if trial(speed).sustained:
            good, speed = speed, speed * 2
        else:
            bad = speed
            break
    if bad is not None and good > 0:
        for _ in range(3):
            middle = (good + bad) / 2
            if trial(middle).sustained:
                good = middle
            else:
                bad = middle
    return good, bad


if __name__ == "__main__":
    main()
