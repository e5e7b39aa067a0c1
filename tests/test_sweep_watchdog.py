"""The watchdogs and the early-stop rule, as pure functions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchctl.estimation.types import Interval
from benchctl.sweep.thresholds import threshold_breach
from benchctl.sweep.watchdog import GrowthDetector, SignalLimit, check_finite, check_limits


def sine_block(amplitudes_per_period, period_s=0.5, dt_s=0.01):
    t, ch = [], []
    n = round(period_s / dt_s)
    for k, a in enumerate(amplitudes_per_period):
        tk = (k * n + np.arange(n)) * dt_s
        t.append(tk)
        ch.append(a * np.sin(2 * math.pi * tk / period_s))
    t = np.concatenate(t)
    return t, np.concatenate(ch), np.full(len(t), period_s)


@pytest.mark.parametrize("amps, trips", [
    ([1.0] * 10, False),                                    # steady
    ([1.0 * 1.25 ** k for k in range(10)], True),           # exponential growth
    ([2.0 * (1 - 0.5 ** (k + 1)) for k in range(10)], False),  # resonant transient converging
    ([1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6], False),           # linear, only 1.6x
    ([1.0, 1.5, 1.4, 2.0, 2.6, 3.3, 4.0], False),           # not monotonic over the window
    # a lightly damped loop near the edge building up from rest: almost equal steps, falling
    # ratios (the throttle at P = 2.6 tripped the step rule: "grew 2.08x over 5 periods")
    ([0.2 + 0.2 * k for k in range(10)], False),
    ([0.3 * 1.18 ** k for k in range(12)], True),           # slower exponential growth: caught later
])
def test_growth_detector(amps, trips):
    t, ch, period = sine_block(amps)
    trip = GrowthDetector(factor=2.0, periods=5).feed(t, ch, period)
    assert (trip is not None) == trips
    if trips:
        assert trip.kind == "growth" and "grew" in trip.message


def test_growth_detector_restarts_on_period_change():
    t, ch, period = sine_block([1.0 * 1.25 ** k for k in range(10)])
    period[len(period) // 2:] = 0.25  # a new frequency halfway: the history is dropped
    assert GrowthDetector(2.0, 5).feed(t, ch, period) is None


def test_limits_and_nan():
    t = np.arange(5) * 0.01
    values = {"a": np.array([0.0, 1.0, 2.0, 5.0, 1.0]), "b": np.zeros(5)}
    trip = check_limits(t, values, [SignalLimit("a", None, 4.0)])
    assert trip.signal == "a" and math.isclose(trip.ecu_time_s, 0.03) and "5" in trip.message
    assert check_limits(t, values, [SignalLimit("a", -1.0, 6.0)]) is None
    values["b"][2] = np.nan
    assert check_finite(t, values).signal == "b"


class M:  # margins stand-in
    def __init__(self, gm_db=None, gm_ci=None, pm_deg=None, pm_ci=None, gm_interp=None, pm_interp=None):
        self.gm_db, self.gm_db_ci, self.pm_deg, self.pm_deg_ci = gm_db, gm_ci, pm_deg, pm_ci
        self.gm_db_interpolated = gm_db if gm_interp is None else gm_interp
        self.pm_deg_interpolated = pm_deg if pm_interp is None else pm_interp
        self.omega_pc_rad_s = 20.0 if self.gm_db_interpolated is not None else None
        self.omega_gc_rad_s = 2.0 if self.pm_deg_interpolated is not None else None


class P:  # point stand-in
    def __init__(self, gain_db, phase_deg, gain_ci=0.2, phase_ci=2.0, omega=10.0):
        self.gain_db, self.phase_deg, self.omega_rad_s = gain_db, phase_deg, omega
        self.gain_db_ci = Interval(gain_db - gain_ci, gain_db + gain_ci)
        self.phase_deg_ci = Interval(phase_deg - phase_ci, phase_deg + phase_ci)


@pytest.mark.parametrize("margins, points, expect", [
    (M(6.0, Interval(5.5, 6.5), 60.0, Interval(58, 62)), [], None),
    (M(6.0, Interval(2.5, 9.0), 60.0, Interval(58, 62)), [], "gain margin"),   # CI lower bound
    (M(6.0, None, 25.0, None), [], "phase margin"),
    (M(), [P(-2.0, -175.0)], "near -180"),          # GM not bracketed, one point says < 3 dB
    (M(), [P(-2.0, 185.0)], "near -180"),           # the same point on another branch
    (M(), [P(-2.0, -140.0)], None),                 # far from -180
    (M(), [P(-6.0, -178.0)], None),                 # gain low enough
    (M(gm_interp=2.0), [], "gain margin not measured"),   # only interpolated, but below: stop
    (M(gm_interp=8.0, pm_interp=20.0), [], "phase margin not measured"),
    (M(gm_interp=8.0, pm_interp=60.0), [], None),
])
def test_threshold_breach(margins, points, expect):
    reason = threshold_breach(margins, points, min_gain_margin_db=3.0, min_phase_margin_deg=30.0)
    if expect is None:
        assert reason is None
    else:
        assert expect in reason


def test_thresholds_disabled():
    assert threshold_breach(M(0.5, None, 5.0, None), [P(0.0, -180.0)],
                            min_gain_margin_db=None, min_phase_margin_deg=None) is None
