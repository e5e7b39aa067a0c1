"""Benchmark: coverage of the margins' 95 % intervals, first-order (errors combined as
independent) against pointwise (the band's range), on the simulated throttle loop.

Each trial measures a few points around a crossing as the auto planner places them: a
bracket of ``--bracket`` octaves with the crossing at a given fraction of it, the points
one octave either side (so the band cannot reach an end of the range), and in the
``remeasure`` layout a further point 0.01 octave from the crossing. Every point is a
seeded closed-loop segment on the throttle loop's exact linear ``L``
(``benchmarks/settling.py``'s :func:`throttle_loop`) with coloured process noise on the
controller's output (first order, 0.3 s), measured from 12 s after the oscillator's start
(the rings died out: only the noise is judged here) by
:class:`~benchctl.estimation.PointTracker` at the critical CI targets (+/-0.25 dB,
+/-1.5 deg, least 2 periods, in half-period blocks), as the sweep measures a point at a
crossing. The truth is the margin read on the line through the true ``L`` at the same
frequencies, so the interpolation error (which the planner bounds with its local fit) is
left out and only the noise is judged.

Printed per tuning, crossing and layout: the coverage of ``compute_margins``'s interval
(first-order) with the points' intervals as the sweep reports them (widened for the mode's
correlation, ``SettleCriteria.noise_tau_s``, the time constant from the exact response at
the layout's frequencies as the planner estimates it from the measured one), the same
without the mode's factor, and the pointwise interval without it (the code before both),
then their median half-widths. The coverage's Monte Carlo standard error is 1.1 % at 400
trials.

Run: ``python benchmarks/margin_coverage.py [--trials 400] [--p 0.2 1.0 2.1]`` (about 10
minutes per tuning at 400 trials).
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
from scipy import optimize, signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from settling import throttle_loop

from benchctl.estimation import Interval, PointEstimate, PointTracker, SettleCriteria, compute_margins
from benchctl.estimation.margins import _band_region, frequency_response
from benchctl.estimation.serialcorr import serial_factor
from benchctl.estimation.synthetic import DiscreteLoop
from benchctl.sweep.ringing import ring_time_constant_s

PROCESS_NOISE = 0.015
PROCESS_TAU_S = 0.3
OSC = 0.8
PREROLL_S = 12.0
"""Each point is measured from this long after the oscillator's start: the loop's rings
(up to 1.1 s time constants near the -180 deg crossing at P = 2.1) have died out, as the
sweep's ring-down discard makes them (benchmarks/settling.py judges the transients)."""
CRITICAL = SettleCriteria(min_periods=2, max_periods=60, ci_gain_db=0.25, ci_phase_deg=1.5)
LAYOUTS = {"middle": (0.5, False), "near end": (0.85, False), "remeasure": (0.5, True)}


def crossing(loop: DiscreteLoop, kind: str) -> float:
    """The loop's lowest -180 deg (``phase``) or 0 dB (``gain``) crossing, in rad/s."""
    omega = np.geomspace(0.3, 60.0, 4000)
    resp = loop.response(omega)
    f = (np.unwrap(np.angle(resp)) + math.pi) if kind == "phase" else np.log(np.abs(resp))
    i = int(np.flatnonzero(np.sign(f[:-1]) != np.sign(f[1:]))[0])

    def g(w: float) -> float:
        r = loop.response(np.array([w]))[0]
        return math.remainder(float(np.angle(r)) + math.pi, 2 * math.pi) if kind == "phase" \
            else math.log(abs(r))
    return float(optimize.brentq(g, omega[i], omega[i + 1]))


def exact_point(loop: DiscreteLoop, omega: float) -> PointEstimate:
    r = loop.response(np.array([omega]))[0]
    gain_db, phase_deg = 20 * math.log10(abs(r)), math.degrees(float(np.angle(r)))
    return PointEstimate(period_s=2 * math.pi / omega, omega_rad_s=omega, gain=abs(r), gain_db=gain_db,
                         phase_deg=phase_deg, gain_db_ci=Interval(gain_db, gain_db),
                         phase_deg_ci=Interval(phase_deg, phase_deg), periods_used=1, samples_used=1,
                         settled=True, t_start_s=0.0, t_end_s=1.0)


def measure(loop: DiscreteLoop, omega: float, rng: np.random.Generator,
            noise_tau_s: float | None) -> PointEstimate:
    ts = loop.sample_interval_s
    period_s = 2 * math.pi / omega
    start = int(round(PREROLL_S / ts))
    n = start + int(round(62 * period_s / ts))
    t = np.arange(n) * ts
    k = math.exp(-ts / PROCESS_TAU_S)
    v = signal.lfilter([1 - k], [1, -k], rng.standard_normal(n) * math.sqrt((1 + k) / (1 - k)))
    osc = OSC * np.sin(omega * t)
    num, den = loop.sensitivity_filter()
    hw = signal.lfilter(num, den, osc + PROCESS_NOISE * v)
    ch = hw - osc
    block = max(int(round(period_s / ts)) // 2, 1)
    tracker = PointTracker(replace(CRITICAL, noise_tau_s=noise_tau_s))
    for j in range(start, n, block):
        tracker.feed(t[j:j + block], hw[j:j + block], ch[j:j + block], period_s)
        if tracker.done:
            break
    return tracker.point()


def without_mode(p: PointEstimate) -> PointEstimate:
    """``p``'s intervals with only the lag-1 serial factor (as before ``noise_tau_s``)."""
    def rescale(ci: Interval | None, applied: float, lag1: float | None) -> Interval | None:
        if ci is None or applied == 1.0:
            return ci
        scale = serial_factor(lag1, p.periods_used) / applied
        centre, half = 0.5 * (ci.lo + ci.hi), 0.5 * (ci.hi - ci.lo) * scale
        return Interval(centre - half, centre + half)
    return replace(p, gain_db_ci=rescale(p.gain_db_ci, p.ci_serial_factor_gain, p.ci_lag1_gain),
                   phase_deg_ci=rescale(p.phase_deg_ci, p.ci_serial_factor_phase, p.ci_lag1_phase))


def pointwise(points: list[PointEstimate], kind: str, u0: float, level: float) -> tuple[float, float] | None:
    """The pointwise interval of the value read (the code before the first-order one)."""
    fr = frequency_response(points)
    u = fr.log_omega
    if kind == "phase":
        band, value = (fr.phase_deg_lo, fr.phase_deg_hi), (fr.gain_db_lo, fr.gain_db_hi)
    else:
        band, value = (fr.gain_db_lo, fr.gain_db_hi), (fr.phase_deg_lo, fr.phase_deg_hi)
    region = _band_region(u, band[0], band[1], level, u0)
    if region is None:
        return None
    return float(np.min(np.interp(region, u, value[0]))), float(np.max(np.interp(region, u, value[1])))


def margin_of(m, kind: str) -> tuple[float | None, Interval | None]:
    return (m.gm_db, m.gm_db_ci) if kind == "phase" else (m.pm_deg, m.pm_deg_ci)


def run(p_gain: float, kind: str, fraction: float, remeasure: bool, bracket_octaves: float,
        trials: int, seed: int) -> np.ndarray:
    """Rows ``(covered, covered without the mode factor, covered pointwise, and the three
    half-widths)``; NaN where an interval is missing."""
    loop = throttle_loop(p_gain)
    w_x = crossing(loop, kind)
    lo = w_x * 2.0 ** (-fraction * bracket_octaves)
    omegas = [w_x / 2.0, lo, lo * 2.0 ** bracket_octaves, w_x * 2.0]
    if remeasure:
        omegas.append(w_x * 2.0 ** 0.01)
    exact = [exact_point(loop, w) for w in omegas]
    truth, _ = margin_of(compute_margins(exact), kind)
    # the mode's time constant as the planner estimates it from the response around
    taus = [ring_time_constant_s(w, exact, prior_factor=1.0) for w in omegas]
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(trials):
        points = [measure(loop, w, rng, tau) for w, tau in zip(omegas, taus)]
        row = [math.nan] * 6
        for j, pts in enumerate((points, [without_mode(p) for p in points])):
            m = compute_margins(pts)
            value, ci = margin_of(m, kind)
            if value is None or ci is None or truth is None:
                continue
            row[j], row[3 + j] = float(ci.contains(truth)), 0.5 * (ci.hi - ci.lo)
            if j == 0:
                continue
            if kind == "phase":
                bounds = pointwise(pts, kind, math.log(m.omega_pc_rad_s), m.phase_crossings[0].phase_deg)
                old = None if bounds is None else (-bounds[1], -bounds[0])
            else:
                bounds = pointwise(pts, kind, math.log(m.omega_gc_rad_s), 0.0)
                offset = value - m.gain_crossings[0].phase_deg
                old = None if bounds is None else (bounds[0] + offset, bounds[1] + offset)
            if old is not None:
                row[2], row[5] = float(old[0] <= truth <= old[1]), 0.5 * (old[1] - old[0])
        rows.append(row)
    return np.array(rows, dtype=float)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=400)
    parser.add_argument("--p", type=float, nargs="*", default=[0.2, 1.0, 2.1])
    parser.add_argument("--bracket", type=float, default=0.25, help="bracket width, octaves")
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    print(f"bracket {args.bracket} octave, targets +/-{CRITICAL.ci_gain_db} dB +/-{CRITICAL.ci_phase_deg} deg, "
          f"{args.trials} trials; coverage's standard error {math.sqrt(0.95 * 0.05 / args.trials):.4f}")
    print(f"{'P':>4} {'margin':>6} {'layout':>10} | {'cover':>6} {'no mode':>7} {'pointw':>6} | "
          f"{'half':>6} {'no mode':>7} {'pointw':>6}")
    seed = 11
    for p_gain in args.p:
        for kind, name in (("phase", "GM dB"), ("gain", "PM deg")):
            for layout, (fraction, remeasure) in LAYOUTS.items():
                a = run(p_gain, kind, fraction, remeasure, args.bracket, args.trials, seed)
                seed += 1
                cover = [np.nanmean(a[:, j]) for j in range(3)]
                half = [np.nanmedian(a[:, j]) for j in range(3, 6)]
                missing = int(np.isnan(a[:, 0]).sum())
                print(f"{p_gain:4g} {name:>6} {layout:>10} | {cover[0]:6.3f} {cover[1]:7.3f} {cover[2]:6.3f} | "
                      f"{half[0]:6.3f} {half[1]:7.3f} {half[2]:6.3f}" + (f"  ({missing} without)" if missing else ""))


if __name__ == "__main__":
    main()
