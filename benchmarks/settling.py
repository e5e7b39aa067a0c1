"""Benchmark: settling after a period switch, old (whole periods discarded) vs new
(transient modelled in the regressors, measured from the switch).

Closed-loop segments from ``benchctl.estimation.synthetic.simulate_closed_loop`` (PI x
first-order lag x delay, slowest closed-loop mode tau = 0.7 s; the oscillator switched on
at t = 0 from rest, so every segment starts with the loop's transient), fed to
:class:`~benchctl.estimation.PointTracker` in half-period blocks as the sweep does, with
the criteria of ``configs/static-waves-2.yaml`` (min 4 periods, +/-0.5 dB, +/-3 deg,
max 60). Printed per case, old and new side by side: coverage of the 95 % gain and phase
intervals, periods from the switch to the end of the point (discarded + measured), the
share of points accepted (settled), bias. Then the efficiency: std / Cramer-Rao bound of
the default estimator on stationary sines in white noise, without and with the
transient regressors (what modelling costs when there is no transient).

Run: ``python benchmarks/settling.py [--trials 300] [--cases-only]`` (about 3 minutes on 2
cores at 300 trials). The coverage's Monte Carlo standard error is 1.3 % at 300 trials, so
the 93-97 % band is +/-1.6 standard errors there: judge coverage at ``--trials 1000`` or
more (0.7 %).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
from dataclasses import replace

import numpy as np

from benchctl.estimation import PointTracker, SettleCriteria, make_estimator
from benchctl.estimation.synthetic import (
    DiscreteLoop,
    cramer_rao_std,
    simulate_closed_loop,
    sine_pair,
)

TABLE_4 = {"cVcAesCt_B_ThrCtrlFbSel": 1, "cVcAesCt_tc_ImcCorrnCyl": 0.05,
           "cVcAesMo_t_CylPresPredAdj": 0.03, "tVcAesCt_Z_ThrCtrlDEst": 0,
           "tVcAesMo_rt_MafCorrnDynLvl": 1}

TS_S = 0.01
LOOP = DiscreteLoop.from_continuous([1.5 * 0.5, 1.5], [0.5 * 0.2, 0.5, 0.0], TS_S,
                                    delay_samples=4)
CRITERIA = SettleCriteria(min_periods=4, max_periods=60, ci_gain_db=0.5, ci_phase_deg=3.0)
CASES = (
    (5.0, dict(process_noise_std=0.05, measurement_noise_std=0.02)),
    (2.0, dict(process_noise_std=0.3, measurement_noise_std=0.1)),
    (1.5, dict(process_noise_std=0.2, process_noise_tau_s=0.3)),
    (0.5, dict(measurement_noise_std=0.2)),
    (0.5, dict(process_noise_std=0.2, process_noise_tau_s=0.05)),
    (0.25, dict(process_noise_std=0.1, measurement_noise_std=0.05)),
)


def run_case(period_s: float, noise: dict, criteria: SettleCriteria, trials: int,
             seed: int) -> dict:
    n = int(round(70 * period_s / TS_S))
    data = simulate_closed_loop(LOOP, period_s, n, trials=trials,
                                rng=np.random.default_rng(seed), **noise)
    truth = LOOP.response(2 * math.pi / period_s)[0]
    true_db, true_deg = 20 * math.log10(abs(truth)), math.degrees(np.angle(truth))
    block = max(int(round(period_s / TS_S)) // 2, 1)
    cover_g = cover_p = settled = 0
    periods, err_g, err_p, half_g, half_p = [], [], [], [], []
    for hw, ch in zip(data.hw, data.ch):
        tracker = PointTracker(criteria)
        for i in range(0, n, block):
            tracker.feed(data.t_s[i:i + block], hw[i:i + block], ch[i:i + block], period_s)
            if tracker.done:
                break
        point = tracker.point()
        d_deg = math.remainder(point.phase_deg - true_deg, 360.0)
        cover_g += point.gain_db_ci.contains(true_db)
        cover_p += abs(d_deg) <= point.phase_ci_half_width_deg
        settled += point.settled
        periods.append(point.first_period + point.periods_used)
        err_g.append(point.gain_db - true_db)
        err_p.append(d_deg)
        half_g.append(point.gain_ci_half_width_db)
        half_p.append(point.phase_ci_half_width_deg)
    return {"cov_g": cover_g / trials, "cov_p": cover_p / trials, "settled": settled / trials,
            "periods": float(np.mean(periods)), "bias_g": float(np.mean(err_g)),
            "bias_p": float(np.mean(err_p)), "half_g": float(np.median(half_g)),
            "half_p": float(np.median(half_p))}


def efficiency(snr_db: float, periods: int, taus: tuple[float, ...], trials: int) -> tuple:
    period_s = 2.0   # the transient terms are fitted from 2 s on
    n = periods * int(round(period_s / TS_S))
    truth = 0.5 * np.exp(-2.6j)
    data = sine_pair(truth, period_s, n, TS_S, snr_db=snr_db, trials=trials,
                     rng=np.random.default_rng(int(snr_db) + periods))
    gains, phases = [], []
    for hw, ch in zip(data.hw, data.ch):
        est = make_estimator("default", transient_taus_s=taus)
        est.feed(data.t_s, hw, ch, period_s)
        point = est.estimate()
        gains.append(point.gain_db)
        phases.append(point.phase_deg)
    bound = cramer_rao_std(n, snr_db)
    return np.std(gains) / bound.gain_db, np.std(phases) / bound.phase_deg


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=300, help="segments per case")
    parser.add_argument("--cases-only", action="store_true",
                        help="only the coverage table (no efficiency, no throttle bias)")
    parser.add_argument("--min-periods", type=int, default=CRITERIA.min_periods,
                        help="settle.min_periods of the new criteria (the settle rule's own "
                             "floor still holds: 2 with the transient modelled, else 4)")
    args = parser.parse_args()
    criteria_new = replace(CRITERIA, min_periods=args.min_periods)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    print(f"closed loop from rest, {args.trials} segments per case; criteria: min "
          f"{args.min_periods} periods (old: 4), "
          f"+/-0.5 dB, +/-3 deg, max 60; old = transient_taus_s=(), ci_method='auto', "
          f"stop_confidence=None, serial_correction=False "
          f"(whole periods discarded), new = transient_taus_s={CRITERIA.transient_taus_s}, "
          f"serial_correction={CRITERIA.serial_correction}")
    print(f"coverage's Monte Carlo standard error at 95 %: "
          f"{math.sqrt(0.95 * 0.05 / args.trials):.4f}; hw = median CI half-width")
    header = (f"{'T s':>5} {'noise':<44} | {'':<3} {'cover g':>7} {'cover p':>7} "
              f"{'hw dB':>6} {'hw deg':>6} "
              f"{'periods':>7} {'settled':>7} {'bias dB':>8} {'bias deg':>8}")
    print(header)
    print("-" * len(header))
    old_crit = replace(CRITERIA, transient_taus_s=(), ci_method="auto", stop_confidence=None,
                       serial_correction=False)
    for k, (period_s, noise) in enumerate(CASES):
        text = ", ".join(f"{key.replace('_noise', '').replace('_std', '')}={value:g}"
                         for key, value in noise.items())
        for name, criteria in (("old", old_crit), ("new", criteria_new)):
            r = run_case(period_s, noise, criteria, args.trials, seed=100 + k)
            print(f"{period_s:5g} {text:<44} | {name:<3} {r['cov_g']:7.3f} {r['cov_p']:7.3f} "
                  f"{r['half_g']:6.3f} {r['half_p']:6.2f} {r['periods']:7.1f} {r['settled']:7.2f} {r['bias_g']:+8.3f} "
                  f"{r['bias_p']:+8.2f}")
    if args.cases_only:
        return
    print()
    print("efficiency on stationary sines in white noise (no transient), std / CRB gain, phase")
    for snr_db, periods in ((0.0, 2), (0.0, 5), (10.0, 5), (10.0, 20)):
        old = efficiency(snr_db, periods, (), 1000)
        new = efficiency(snr_db, periods, CRITERIA.transient_taus_s, 1000)
        print(f"  SNR {snr_db:4.0f} dB, {periods:3d} periods of 2 s: without transient terms "
              f"{old[0]:.3f} {old[1]:.3f}, with {new[0]:.3f} {new[1]:.3f}")
    throttle_transient_bias()


def throttle_loop(p_gain: float) -> DiscreteLoop:
    """The simulated throttle loop's exact linear ``L`` (sim.truth) as a DiscreteLoop."""
    from scipy import signal

    from sim.config import SimConfig
    from sim.ecu import SimulatedEcu
    from sim.truth import linearise

    ecu = SimulatedEcu(SimConfig.default())
    model = ecu._model_cls(ecu.config, linear=True)
    model.apply_calibration({**ecu.calibration_values(), **TABLE_4,
                             "tVcAesCt_fac_ThrCtrlPCmp": p_gain})
    ticks = ecu.config.ticks_per_task

    def step(hw: float) -> float:
        for _ in range(ticks):
            model.fast_task(hw)
        return model.loop_task()

    ss = linearise(model.get_state, model.set_state, step, model.hw_operating_point,
                   ecu.config.task_period_s)
    num, den = signal.ss2tf(ss.a, ss.b, ss.c, ss.d)
    # Ch/Hw = z^-1 (C (zI - A)^-1 B + D), L = -Ch/Hw, in powers of z^-1
    b = -np.concatenate(([0.0], np.atleast_1d(np.squeeze(num))))
    return DiscreteLoop(b, np.concatenate((np.atleast_1d(den), [0.0])), ss.period_s)


def throttle_transient_bias() -> None:
    print()
    print("transient bias on the throttle loop (linear, noiseless, from rest): error of "
          "gain dB / phase deg estimated from the switch")
    for p_gain in (0.2, 2.1):
        loop = throttle_loop(p_gain)
        for period_s in (5.0, 4.0, 0.5, 0.25):
            spp = int(round(period_s / loop.sample_interval_s))
            data = simulate_closed_loop(loop, period_s, 4 * spp)
            truth = loop.response(2 * math.pi / period_s)[0]
            true_db, true_deg = 20 * math.log10(abs(truth)), math.degrees(np.angle(truth))
            cells = []
            for name, taus in (("none", ()), ("new", CRITERIA.transient_taus_s)):
                for periods in (1, 2, 4):
                    est = make_estimator("default", transient_taus_s=taus)
                    n = periods * spp
                    est.feed(data.t_s[:n], data.hw[:n], data.ch[:n], period_s)
                    point = est.estimate(0)
                    cells.append(f"{name} {periods}: {point.gain_db - true_db:+.3f}/"
                                 f"{math.remainder(point.phase_deg - true_deg, 360.0):+.2f}")
            print(f"  P={p_gain:g} T={period_s:g} s: " + "  ".join(cells))


if __name__ == "__main__":
    main()
