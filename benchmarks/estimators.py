"""Benchmark: the default (sine fit) and the thesis estimator side by side.

For SNRs from 0 to 30 dB and 5 to 50 periods, on Hw and Ch sines with white noise of
that SNR on each channel (``benchctl.estimation.synthetic.sine_pair``), prints per
estimator: the empirical standard deviation of gain (dB) and phase (deg) divided by the
Cramer-Rao bound (``var(ln|L|) = var(arg L) = 2 / (N SNR)``, both channels), the bias,
the 95 % CI coverage of the truth, and samples processed per second (one block per
trial; the thesis re-filters at each estimate). Then the online throughput: blocks of
10 samples with an estimate after every completed period.

Run: ``python benchmarks/estimators.py [--trials 1000]`` (about 2 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from benchctl.estimation import make_estimator
from benchctl.estimation.synthetic import cramer_rao_std, sine_pair

TS_S = 0.01
PERIOD_S = 0.2            # 20 samples per period
TRUTH = 0.5 * np.exp(-2.6j)
SNRS_DB = (0.0, 10.0, 20.0, 30.0)
PERIODS = (5, 20, 50)


def run_case(name: str, snr_db: float, periods: int, trials: int, seed: int) -> dict:
    n = periods * int(round(PERIOD_S / TS_S))
    data = sine_pair(TRUTH, PERIOD_S, n, TS_S, snr_db=snr_db, trials=trials,
                     rng=np.random.default_rng(seed))
    true_db, true_deg = 20 * math.log10(abs(TRUTH)), math.degrees(np.angle(TRUTH))
    gains, phases, cover_g, cover_p = [], [], 0, 0
    start = time.perf_counter()
    for hw, ch in zip(data.hw, data.ch):
        est = make_estimator(name)
        est.feed(data.t_s, hw, ch, PERIOD_S, data.osc)
        point = est.estimate()
        gains.append(point.gain_db)
        phases.append(math.remainder(point.phase_deg - true_deg, 360.0))
        cover_g += point.gain_db_ci is not None and point.gain_db_ci.contains(true_db)
        cover_p += point.phase_deg_ci is not None and abs(phases[-1]) <= \
            point.phase_ci_half_width_deg
    elapsed = time.perf_counter() - start
    bound = cramer_rao_std(n, snr_db)
    gains = np.array(gains)
    phases = np.array(phases)
    return {"std_g": np.std(gains) / bound.gain_db, "std_p": np.std(phases) / bound.phase_deg,
            "bias_g": np.mean(gains) - true_db, "bias_p": np.mean(phases),
            "cov_g": cover_g / trials, "cov_p": cover_p / trials,
            "rate": trials * n / elapsed}


def online_rate(name: str, periods: int = 50, block: int = 10) -> float:
    """Samples per second fed in DAQ-sized blocks, estimating after each period."""
    n = periods * int(round(PERIOD_S / TS_S))
    data = sine_pair(TRUTH, PERIOD_S, n, TS_S, snr_db=10.0, rng=np.random.default_rng(1))
    repeats = 5
    start = time.perf_counter()
    for _ in range(repeats):
        est = make_estimator(name)
        seen = 0
        for i in range(0, n, block):
            sl = slice(i, i + block)
            est.feed(data.t_s[sl], data.hw[sl], data.ch[sl], PERIOD_S, data.osc[sl])
            if est.periods_complete != seen:
                seen = est.periods_complete
                est.estimate()
    return repeats * n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000,
                        help="Monte Carlo trials per case for the default estimator "
                             "(the thesis gets a third of them)")
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    print(f"Hw, Ch sines, white noise on both, Ts = {TS_S} s, period {PERIOD_S} s "
          f"({int(PERIOD_S / TS_S)} samples), L = {abs(TRUTH):g} at "
          f"{math.degrees(np.angle(TRUTH)):.1f} deg; trials: default {args.trials}, thesis "
          f"{max(args.trials // 3, 50)}")
    header = (f"{'SNR dB':>6} {'periods':>7} | {'estimator':<8} {'sd/CRB g':>8} "
              f"{'sd/CRB p':>8} {'bias dB':>8} {'bias deg':>8} {'cover g':>7} {'cover p':>7} "
              f"{'samples/s':>10}")
    print(header)
    print("-" * len(header))
    for snr in SNRS_DB:
        for periods in PERIODS:
            for name, trials in (("default", args.trials), ("thesis", max(args.trials // 3, 50))):
                r = run_case(name, snr, periods, trials, seed=int(snr) * 100 + periods)
                print(f"{snr:6.0f} {periods:7d} | {name:<8} {r['std_g']:8.3f} {r['std_p']:8.3f} "
                      f"{r['bias_g']:+8.3f} {r['bias_p']:+8.2f} {r['cov_g']:7.3f} "
                      f"{r['cov_p']:7.3f} {r['rate']:10.3g}")
    for name in ("default", "thesis"):
        print(f"online, blocks of 10 samples, estimate per period, 50 periods: {name}: "
              f"{online_rate(name):.3g} samples/s")


if __name__ == "__main__":
    main()
