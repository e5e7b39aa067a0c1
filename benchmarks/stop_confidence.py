"""Benchmark: the stop rule's confidence at a long point (transient modelled), 0.8 vs 0.6.

A later auto tuning's 0 dB pair: the near end (1.35 rad/s, 4.65 s) right after the
-180 deg triple at 20.3 rad/s, on the simulated throttle loop's exact linear ``L``
(``benchmarks/settling.py``'s :func:`throttle_loop`), with coloured process noise on the
controller's output (first order, 0.3 s; 0.015). It is measured as the sweep measures it:
from 3/8 of a period after the switch (``skip_s``), at the critical CI targets
(+/-0.25 dB, +/-1.5 deg), least 2 periods, max 60, in 0.15 s DAQ blocks. Each
confidence sees the same seeded segments. Printed per tuning and confidence: periods from
the switch to the stop (the skip included), the share of points whose period 0 was
dropped, the coverage of the reported 95 % intervals (gain, phase) and the rms error.

Run: ``python benchmarks/stop_confidence.py [--trials 1000] [--p 0.4 0.6 1.0 1.4 2.0 2.1]``
(about 2 minutes at 1000 trials). The coverage's Monte Carlo standard error at 1000
trials is 0.7 %.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from settling import throttle_loop

from benchctl.estimation import PointTracker, SettleCriteria

NEAR_RAD_S = 1.35
BEFORE_RAD_S = 20.3
BEFORE_S = 3.0
SKIP_PERIODS = 0.375
PROCESS_NOISE = 0.015
PROCESS_TAU_S = 0.3
OSC = 0.8
BLOCK = 15
CRITICAL = SettleCriteria(min_periods=2, max_periods=60, ci_gain_db=0.25, ci_phase_deg=1.5)


def run(p_gain: float, confidences: list[float], trials: int, seed: int) -> dict[float, np.ndarray]:
    """Rows ``(periods, dropped, covered gain, covered phase, error dB, error deg)`` per confidence."""
    loop = throttle_loop(p_gain)
    ts = loop.sample_interval_s
    period_s = 2 * math.pi / NEAR_RAD_S
    n = int((BEFORE_S + 12 * period_s) / ts)
    t = np.arange(n) * ts
    omega = np.where(t < BEFORE_S, BEFORE_RAD_S, NEAR_RAD_S)
    osc = OSC * np.sin(np.concatenate(([0.0], np.cumsum(omega[:-1] * ts))))
    start = int(round(BEFORE_S / ts)) + int(round(SKIP_PERIODS * period_s / ts))
    num, den = loop.sensitivity_filter()
    truth = loop.response(NEAR_RAD_S)[0]
    true_db, true_deg = 20 * math.log10(abs(truth)), math.degrees(np.angle(truth))
    rng = np.random.default_rng(seed)
    k = math.exp(-ts / PROCESS_TAU_S)
    rows: dict[float, list[tuple[float, ...]]] = {c: [] for c in confidences}
    for _ in range(trials):
        v = signal.lfilter([1 - k], [1, -k], rng.standard_normal(n) * math.sqrt((1 + k) / (1 - k)))
        hw = signal.lfilter(num, den, osc + PROCESS_NOISE * v)
        ch = hw - osc
        for confidence in confidences:
            tracker = PointTracker(replace(CRITICAL, modelled_stop_confidence=confidence))
            for j in range(start, n, BLOCK):
                tracker.feed(t[j:j + BLOCK], hw[j:j + BLOCK], ch[j:j + BLOCK], period_s)
                if tracker.done:
                    break
            p = tracker.point()
            d_db = p.gain_db - true_db
            d_deg = math.remainder(p.phase_deg - true_deg, 360.0)
            rows[confidence].append((SKIP_PERIODS + p.first_period + p.periods_used, p.first_period > 0,
                                     abs(d_db) <= p.gain_ci_half_width_db,
                                     abs(d_deg) <= p.phase_ci_half_width_deg, d_db, d_deg))
    return {c: np.array(r, dtype=float) for c, r in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--p", type=float, nargs="*", default=[0.4, 0.6, 1.0, 1.4, 2.0, 2.1])
    parser.add_argument("--confidence", type=float, nargs="*", default=[0.8, 0.6])
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    print(f"near end {NEAR_RAD_S} rad/s after {BEFORE_RAD_S} rad/s, skip {SKIP_PERIODS} period, "
          f"targets +/-{CRITICAL.ci_gain_db} dB +/-{CRITICAL.ci_phase_deg} deg, {args.trials} segments; "
          f"coverage's standard error {math.sqrt(0.95 * 0.05 / args.trials):.4f}")
    print(f"{'P':>4} {'conf':>5} {'periods':>8} {'p0 drop':>8} {'cover g':>8} {'cover p':>8} "
          f"{'rms dB':>7} {'rms deg':>8}")
    for i, p_gain in enumerate(args.p):
        result = run(p_gain, args.confidence, args.trials, seed=7 + i)
        for confidence, a in result.items():
            print(f"{p_gain:4g} {confidence:5g} {a[:, 0].mean():8.2f} {a[:, 1].mean():8.2f} "
                  f"{a[:, 2].mean():8.3f} {a[:, 3].mean():8.3f} {np.sqrt(np.mean(a[:, 4] ** 2)):7.3f} "
                  f"{np.sqrt(np.mean(a[:, 5] ** 2)):8.2f}")


if __name__ == "__main__":
    main()
