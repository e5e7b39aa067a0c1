"""Micro-benchmark of ``SimulatedEcu.step()``: microseconds per base tick, per model.

Run ``python benchmarks/sim_step.py [--seconds 20]``. Prints, for each model, the
mean cost of a 1 ms tick without the loop task, of a tick that also runs the loop
task, and the overall mean, plus the cost of ``truth()``. Targets: < 10 us and
< 60 us (the runner needs 20k steps per wall second at speed 20).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from sim.config import SimConfig
from sim.ecu import SimulatedEcu


def _configs() -> dict[str, SimConfig]:
    base = SimConfig.default()
    return {
        "throttle": base,
        "throttle (linear, no noise)": base.replace(
            nonlinear=dataclasses.replace(base.nonlinear, enabled=False),
            noise=dataclasses.replace(base.noise, scale=0.0),
        ),
        "loop": SimConfig.from_mapping({"model": "loop"}),
    }


def bench(config: SimConfig, seconds: float) -> tuple[float, float, float, float]:
    """Return (fast tick us, loop tick us, mean us per tick, truth ms)."""
    ecu = SimulatedEcu(config)
    ecu.memory.set("cVcAesCo_B_OscrEna", 1)
    ecu.memory.set("cVcAesCo_X_OscrAmp", 1.0)
    ecu.memory.set("cVcAesCo_t_OscrPerd", 0.5)
    ecu.run(1.0)  # warm up
    fast_ns = loop_ns = 0
    fast_n = loop_n = 0
    clock = time.perf_counter_ns
    step = ecu.step
    for _ in range(int(seconds * 1000)):
        t0 = clock()
        fired = step()
        dt = clock() - t0
        if len(fired) == 1:
            fast_ns += dt
            fast_n += 1
        else:
            loop_ns += dt
            loop_n += 1
    t0 = time.perf_counter()
    ecu.truth()
    truth_ms = (time.perf_counter() - t0) * 1e3
    total = (fast_ns + loop_ns) / (fast_n + loop_n)
    return fast_ns / fast_n / 1e3, loop_ns / loop_n / 1e3, total / 1e3, truth_ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per model")
    args = parser.parse_args()
    print(f"{'model':30s} {'1ms tick us':>12s} {'loop tick us':>13s} {'mean us':>8s} {'truth ms':>9s}")
    for name, config in _configs().items():
        fast, loop, mean, truth_ms = bench(config, args.seconds)
        print(f"{name:30s} {fast:12.2f} {loop:13.2f} {mean:8.2f} {truth_ms:9.1f}")


if __name__ == "__main__":
    main()
