"""Serial correlation of the periods' contributions (benchctl.estimation.serialcorr)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import special

from benchctl.estimation import PointTracker, SettleCriteria, make_estimator
from benchctl.estimation.serialcorr import (
    MAX_MODE_FACTOR,
    MIN_PERIODS_SERIAL,
    lag1_autocorr,
    mode_factor,
    serial_factor,
    widen_for_mode,
    widen_for_serial_correlation,
)
from benchctl.estimation.synthetic import DiscreteLoop, simulate_closed_loop
from benchctl.estimation.types import Interval, PointEstimate

TS_S = 0.01
LOOP = DiscreteLoop.from_continuous([1.5 * 0.5, 1.5], [0.5 * 0.2, 0.5, 0.0], TS_S,
                                    delay_samples=4)


def ma1(rng: np.random.Generator, draws: int, periods: int, rho: float) -> np.ndarray:
    """``(draws, periods)`` MA(1) sequences of unit variance and lag-1 correlation
    ``rho`` (``rho <= 0.5``)."""
    theta = (1.0 - math.sqrt(1.0 - 4.0 * rho * rho)) / (2.0 * rho) if rho else 0.0
    e = rng.standard_normal((draws, periods + 1))
    return (e[:, 1:] + theta * e[:, :-1]) / math.sqrt(1.0 + theta * theta)


def interval_cover(x: np.ndarray, corrected: bool) -> tuple[float, float]:
    """Coverage of 0 by mean +/- t s / sqrt(K) over each row of ``x`` (the residual
    scores as the estimator has them: deviations from the row mean), and the median
    serial factor."""
    k = x.shape[1]
    mean = x.mean(axis=1)
    dev = x - mean[:, None]
    half = special.stdtrit(k - 1, 0.975) * dev.std(axis=1, ddof=1) / math.sqrt(k)
    factors = np.ones(x.shape[0])
    if corrected:
        factors = np.array([serial_factor(float(lag1_autocorr(d[:, None])[0]), k)
                            for d in dev])
    return float(np.mean(np.abs(mean) <= half * factors)), float(np.median(factors))


def test_lag1_autocorr_is_unbiased_for_white_and_correlated_contributions():
    rng = np.random.default_rng(1)
    for rho in (0.0, 0.3):
        x = ma1(rng, 2000, 20, rho)
        dev = x - x.mean(axis=1, keepdims=True)
        estimates = np.array([lag1_autocorr(d[:, None])[0] for d in dev])
        # the plain ratio is biased by -1/K = -0.05 (the zero sum); the estimate is not
        assert np.mean(estimates) == pytest.approx(rho, abs=0.03)


def test_lag1_autocorr_needs_three_periods_and_survives_no_scatter():
    assert lag1_autocorr(np.zeros((2, 2))) is None
    assert lag1_autocorr(np.zeros((5, 2))) == pytest.approx([0.0, 0.0])


@pytest.mark.parametrize("lag1, periods, expected", [
    (0.2, 20, math.sqrt(1.0 + 0.4 * 20 / 19)),
    (-0.3, 20, 1.0),                      # floored: a negative estimate never narrows
    (0.2, MIN_PERIODS_SERIAL - 1, 1.0),   # too few periods to use it
    (None, 20, 1.0),
    (math.nan, 20, 1.0),
    (0.9, 20, math.sqrt(1.0 + 20 / 19)),  # capped at MAX_LAG1
])
def test_serial_factor(lag1, periods, expected):
    assert serial_factor(lag1, periods) == pytest.approx(expected)


def test_correlated_periods_get_an_interval_that_covers_and_white_ones_keep_theirs():
    rng = np.random.default_rng(7)
    correlated = ma1(rng, 800, 40, 0.3)
    plain, _ = interval_cover(correlated, corrected=False)
    fixed, _ = interval_cover(correlated, corrected=True)
    # expected 0.879 and 0.941 (4000 draws); Monte Carlo error here 0.008
    assert plain < 0.91
    assert fixed >= 0.915 and fixed - plain >= 0.04
    white = ma1(rng, 800, 40, 0.0)
    plain_w, _ = interval_cover(white, corrected=False)
    fixed_w, median_w = interval_cover(white, corrected=True)
    assert median_w <= 1.01               # half the estimates are floored at 0
    assert 0.92 <= plain_w <= fixed_w <= plain_w + 0.03


def point(**kwargs) -> PointEstimate:
    base = dict(period_s=1.0, omega_rad_s=2 * math.pi, gain=1.0, gain_db=0.0, phase_deg=-90.0,
                gain_db_ci=Interval(-0.5, 0.5), phase_deg_ci=Interval(-93.0, -87.0),
                periods_used=12, samples_used=1200, settled=True, t_start_s=0.0,
                t_end_s=12.0, ci_method="periods", ci_lag1_gain=0.2, ci_lag1_phase=-0.1)
    return PointEstimate(**{**base, **kwargs})


def test_widening_is_per_component_about_the_centre_and_once():
    est = widen_for_serial_correlation(point())
    factor = math.sqrt(1.0 + 0.4 * 12 / 11)
    assert est.gain_db_ci == pytest.approx((-0.5 * factor, 0.5 * factor))
    assert est.phase_deg_ci == (-93.0, -87.0)
    assert est.ci_serial_factor_gain == pytest.approx(factor)
    assert est.ci_serial_factor_phase == 1.0
    assert "serial correlation" in est.reason
    assert widen_for_serial_correlation(est) is est


@pytest.mark.parametrize("kwargs", [
    dict(periods_used=MIN_PERIODS_SERIAL - 1),
    dict(ci_method="white"),
    dict(ci_lag1_gain=None, ci_lag1_phase=None),
    dict(ci_lag1_gain=-0.2),
])
def test_no_widening_where_there_is_nothing_to_correct(kwargs):
    est = point(**{"ci_lag1_phase": -0.1, **kwargs})
    assert widen_for_serial_correlation(est) is est


def test_mixed_methods_widen_only_the_scatter_interval():
    est = widen_for_serial_correlation(point(ci_method="white/periods", ci_lag1_phase=0.2))
    assert est.gain_db_ci == (-0.5, 0.5)
    assert est.ci_serial_factor_phase == pytest.approx(math.sqrt(1.0 + 0.4 * 12 / 11))


def test_the_closed_loop_correlates_neighbouring_periods():
    # 0.25 s on the benchmark's loop: the noise peaks near the oscillator frequency
    period_s, spp = 0.25, 25
    data = simulate_closed_loop(LOOP, period_s, 62 * spp, trials=150,
                                rng=np.random.default_rng(3), process_noise_std=0.1,
                                measurement_noise_std=0.05)
    lag1 = []
    for hw, ch in zip(data.hw, data.ch):
        est = make_estimator("default", ci_method="periods")
        est.feed(data.t_s, hw, ch, period_s)
        result = est.estimate(2)
        lag1.append((result.ci_lag1_gain, result.ci_lag1_phase))
    mean = np.mean(lag1, axis=0)
    # measured +0.045 / +0.057 over 1000 segments; standard error here about 0.011
    assert mean[0] > 0.01 and mean[1] > 0.02
    assert np.all(mean < 0.12)


def test_the_tracker_widens_what_it_reports_and_stops_where_it_did():
    period_s, spp = 0.25, 25
    data = simulate_closed_loop(LOOP, period_s, 70 * spp, trials=12,
                                rng=np.random.default_rng(11), process_noise_std=0.1,
                                measurement_noise_std=0.05)
    criteria = SettleCriteria(min_periods=4, max_periods=60, ci_gain_db=0.5, ci_phase_deg=3.0)
    widened = 0
    for hw, ch in zip(data.hw, data.ch):
        points = []
        for crit in (criteria, replace(criteria, serial_correction=False)):
            tracker = PointTracker(crit)
            for i in range(0, hw.size, spp // 2):
                tracker.feed(data.t_s[i:i + spp // 2], hw[i:i + spp // 2],
                             ch[i:i + spp // 2], period_s)
                if tracker.done:
                    break
            points.append(tracker.point())
        on, off = points
        assert (on.periods_used, on.first_period) == (off.periods_used, off.first_period)
        assert on.gain_db == off.gain_db and on.phase_deg == off.phase_deg
        assert off.ci_serial_factor_gain == off.ci_serial_factor_phase == 1.0
        assert on.gain_ci_half_width_db == pytest.approx(
            on.ci_serial_factor_gain * off.gain_ci_half_width_db)
        assert on.phase_ci_half_width_deg == pytest.approx(
            on.ci_serial_factor_phase * off.phase_ci_half_width_deg)
        widened += on.ci_serial_factor_gain > 1.0 or on.ci_serial_factor_phase > 1.0
    assert widened > 0


def test_serial_correction_is_validated():
    from benchctl.estimation.settling import CriteriaError
    with pytest.raises(CriteriaError, match="serial_correction"):
        SettleCriteria(serial_correction=1)


def ar1(rng: np.random.Generator, draws: int, periods: int, rho: float) -> np.ndarray:
    """``(draws, periods)`` stationary AR(1) sequences of unit variance."""
    x = np.empty((draws, periods))
    x[:, 0] = rng.standard_normal(draws)
    for k in range(1, periods):
        x[:, k] = rho * x[:, k - 1] + math.sqrt(1.0 - rho * rho) * rng.standard_normal(draws)
    return x


@pytest.mark.parametrize("periods, rho", [(4, 0.63), (4, 0.3), (8, 0.8), (2, 0.5)])
def test_mode_factor_is_what_an_ar1_sequence_needs(periods, rho):
    """The mean's variance over the scatter's estimate of it, by Monte Carlo."""
    x = ar1(np.random.default_rng(4), 200_000, periods, rho)
    ratio = np.mean(x.mean(axis=1) ** 2) / np.mean(x.var(axis=1, ddof=1) / periods)
    tau = -1.0 / math.log(rho)  # period 1 s
    assert mode_factor(1.0, tau, periods) ** 2 == pytest.approx(ratio, rel=0.03)


def test_mode_factor_is_one_where_nothing_is_correlated():
    assert mode_factor(0.3, None, 4) == 1.0
    assert mode_factor(0.3, 0.5, 1) == 1.0
    assert mode_factor(5.0, 0.5, 4) == 1.0  # rho = exp(-10)
    assert mode_factor(0.3, 1.0, 4) < mode_factor(0.3, 2.0, 4) <= MAX_MODE_FACTOR
    assert mode_factor(0.001, 100.0, 4) == MAX_MODE_FACTOR


def lightly_damped_loop() -> DiscreteLoop:
    """``30 / (s (1 + s/5) (1 + s/40))``: its -180 deg crossing at 12.8 rad/s with a gain
    margin of 1.8 dB, the closed loop's mode there decaying with a 2.4 s time constant."""
    return DiscreteLoop.from_continuous([30.0], [1 / 200, 1 / 5 + 1 / 40, 1.0, 0.0], TS_S)


def test_points_next_to_a_lightly_damped_mode_cover_once_widened_for_it():
    """4-period points at the -180 deg crossing, 20 s after the start (the ring has died):
    the mode's narrow-band noise correlates the periods and the scatter's intervals cover
    about 0.6; given the mode's time constant, the reported intervals cover, the estimate
    and the stop unchanged."""
    loop = lightly_damped_loop()
    omega = 12.78
    period_s, spp = 2 * math.pi / omega, 2 * math.pi / omega / TS_S
    start, n = 2000, 2000 + int(30 * spp)
    data = simulate_closed_loop(loop, period_s, n, trials=200, rng=np.random.default_rng(1),
                                process_noise_std=0.05, process_noise_tau_s=0.3)
    truth = loop.response(np.array([omega]))[0]
    true_db, true_deg = 20 * math.log10(abs(truth)), math.degrees(float(np.angle(truth)))
    criteria = SettleCriteria(min_periods=4, max_periods=60, ci_gain_db=0.25, ci_phase_deg=1.5)
    block = int(spp) // 2
    covered = np.zeros((2, 2))
    for hw, ch in zip(data.hw, data.ch):
        points = []
        for crit in (criteria, replace(criteria, noise_tau_s=2.36)):
            tracker = PointTracker(crit)
            for i in range(start, n, block):
                tracker.feed(data.t_s[i:i + block], hw[i:i + block], ch[i:i + block], period_s)
                if tracker.done:
                    break
            points.append(tracker.point())
        off, on = points
        assert (on.periods_used, on.gain_db, on.phase_deg) == (off.periods_used, off.gain_db, off.phase_deg)
        late = widen_for_mode(off, 2.36)  # offline: the same widening, learnt afterwards
        assert late.gain_db_ci.lo == pytest.approx(on.gain_db_ci.lo) and late.phase_deg_ci.hi == pytest.approx(
            on.phase_deg_ci.hi)
        assert late.ci_serial_factor_gain == pytest.approx(on.ci_serial_factor_gain)
        assert widen_for_mode(late, 2.36) is late
        for row, p in enumerate(points):
            covered[row] += (abs(p.gain_db - true_db) <= p.gain_ci_half_width_db,
                             abs(math.remainder(p.phase_deg - true_deg, 360.0)) <= p.phase_ci_half_width_deg)
    covered /= 200
    assert np.all(covered[0] < 0.8)
    assert np.all(covered[1] >= 0.93)
    assert "time constant" in on.reason


def test_noise_tau_is_validated():
    from benchctl.estimation.settling import CriteriaError
    with pytest.raises(CriteriaError, match="noise_tau_s"):
        SettleCriteria(noise_tau_s=0.0)
    assert SettleCriteria(noise_tau_s=1.5).noise_tau_s == 1.5
