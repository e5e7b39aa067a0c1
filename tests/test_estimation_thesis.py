"""Tests of benchctl.estimation.thesis: the thesis's zero-crossing / absolute-value method."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from benchctl.estimation import make_estimator
from benchctl.estimation.synthetic import DiscreteLoop, simulate_closed_loop
from benchctl.estimation.thesis import (
    ThesisEstimator,
    ZeroCrossings,
    abs_sum_ratio,
    crossing_phases,
    zero_crossings,
    zero_phase_filter,
)

TS = 0.01
LOOP = DiscreteLoop.from_continuous([2.5 * 0.6, 2.5], [0.6 * 0.3, 0.6, 0.0], TS,
                                    delay_samples=6)


def thesis_signals(rng: np.random.Generator, trials: int):
    """Section 7.1.3's MATLAB construction, ``trials`` independent draws (rows)."""
    fs, stop_time, hz, a1, a2 = 100, 10, 1, 5, 2
    dt = 1 / fs
    t = np.arange(0, stop_time, dt)
    t2 = np.arange(101 * dt, stop_time + 101 * dt - dt / 2, dt)[: t.size]
    noise1 = 2 * rng.random((trials, t2.size))
    noise2 = 1.2 * rng.random((trials, t.size))
    x1 = a1 * np.cos(2 * np.pi * hz * t) + noise1          # input
    x2 = a2 * np.cos(2 * np.pi * hz * t2 + np.pi / 3) + noise2   # output
    return t, x1, x2


def test_thesis_section_7_1_3_absolute_value_check():
    """A1 = 5, A2 = 2, uniform noise: true ratio 0.40; the thesis got 0.4010 with its
    filter and 0.4180 without.

    The thesis's figures are single random draws; the tolerance is 3 standard
    deviations of the draw (about 0.004 here, measured over 200 seeded draws). Finding:
    the unfiltered 0.4180 is reproduced only on the raw signals (the uniform noise's
    offset not removed): 0.413 +/- 0.004, whereas with mean removal it would be
    0.403 +/- 0.004, 3.6 sigma away. The filtered figure is the estimator's own path
    (mean removal, filtfilt, sum |y| / sum |u| on whole periods).
    """
    t, x1, x2 = thesis_signals(np.random.default_rng(713), trials=200)
    filtered = []
    for u, y in zip(x1, x2):
        est = make_estimator("thesis")
        est.feed(t, u, y, period_s=1.0)
        point = est.estimate()
        assert point.samples_used == t.size and point.periods_used == 10
        filtered.append(point.gain)
    filtered = np.array(filtered)
    raw = np.sum(np.abs(x2), axis=1) / np.sum(np.abs(x1), axis=1)
    demeaned = np.array([abs_sum_ratio(u - u.mean(), y - y.mean()) for u, y in zip(x1, x2)])
    for values, thesis in ((filtered, 0.4010), (raw, 0.4180)):
        sigma_draw = np.std(values, ddof=1)
        assert 0.002 < sigma_draw < 0.006
        assert abs(np.mean(values) - thesis) < 3 * sigma_draw
    assert abs(np.mean(demeaned) - 0.4180) > 3 * np.std(demeaned, ddof=1)
    assert abs(np.mean(filtered) - 0.40) < abs(np.mean(demeaned) - 0.40)  # the filter helps


@pytest.mark.parametrize("period_s", [3.0, 1.0, 0.6, 0.4, 0.25, 0.2])
@pytest.mark.parametrize("with_osc", [True, False])
def test_noiseless_closed_loop_matches_the_true_response(period_s, with_osc):
    n_skip = int(math.ceil(4.0 / period_s))           # past the loop's transient
    n = int(round((n_skip + 12) * period_s / TS))
    data = simulate_closed_loop(LOOP, period_s, n, amplitude=1.0)
    est = make_estimator("thesis")
    est.feed(data.t_s, data.hw, data.ch, period_s, data.osc if with_osc else None)
    point = est.estimate(first_period=n_skip)
    truth = LOOP.response(2 * math.pi / period_s)[0]
    assert point.gain == pytest.approx(abs(truth), rel=0.01)
    assert math.remainder(point.phase_deg - math.degrees(np.angle(truth)), 360) == \
        pytest.approx(0.0, abs=0.5)
    assert point.period_s == pytest.approx(period_s, rel=1e-3)
    assert point.estimator == "thesis"


def test_a_gap_splits_the_data_and_is_not_bridged():
    """A gap swallowing an input crossing but not the output's: bridging it would
    mis-pair every later crossing (a 180 deg error); runs are processed separately."""
    period_s = 0.5
    data = simulate_closed_loop(LOOP, period_s, 3000)
    keep = np.ones(data.t_s.size, dtype=bool)
    keep[1510:1523] = False
    est = make_estimator("thesis")
    est.feed(data.t_s[keep], data.hw[keep], data.ch[keep], period_s, data.osc[keep])
    point = est.estimate(first_period=10)
    truth = math.degrees(np.angle(LOOP.response(2 * math.pi / period_s)[0]))
    assert point.gaps == 1 and "gap" in point.reason
    assert math.remainder(point.phase_deg - truth, 360) == pytest.approx(0.0, abs=0.5)


def test_incremental_feeding_equals_one_block():
    data = simulate_closed_loop(LOOP, 0.4, 2000, measurement_noise_std=0.05)
    whole = make_estimator("thesis")
    whole.feed(data.t_s, data.hw, data.ch, 0.4, data.osc)
    parts = make_estimator("thesis")
    for i in range(0, 2000, 37):
        sl = slice(i, i + 37)
        parts.feed(data.t_s[sl], data.hw[sl], data.ch[sl], 0.4, data.osc[sl])
    a, b = whole.estimate(3), parts.estimate(3)
    assert (a.gain, a.phase_deg, a.period_s) == (b.gain, b.phase_deg, b.period_s)
    assert a.gain_db_ci == b.gain_db_ci


@pytest.mark.parametrize("x, t_expected, directions", [
    ([-1.0, 1.0, 3.0], [0.5], [1]),
    ([2.0, -2.0], [0.5], [-1]),
    ([-1.0, 3.0, -1.0], [0.25, 1.75], [1, -1]),
    ([-1.0, 0.0, 1.0], [1.0], [1]),           # a sample exactly at zero is stepped over
    ([1.0, 0.0, 0.0, -1.0], [1.5], [-1]),
    ([1.0, 0.0, 1.0], [], []),                 # touching zero is not a crossing
    ([0.0, 0.0], [], []),
])
def test_zero_crossings(x, t_expected, directions):
    x = np.array(x)
    crossings = zero_crossings(np.arange(x.size, dtype=float), x)
    assert crossings.t_s == pytest.approx(t_expected)
    assert list(crossings.direction) == directions


def test_crossing_phases_follow_phase_freq():
    """``phase = (180/pi) * omega * (t_u - t_y) + 180`` with ``omega`` from ref(i+2)-ref(i)."""
    period, lag = 2.0, 0.3
    tu = np.arange(6) * period / 2 + 0.1
    directions = np.tile([1, -1], 3)
    u = ZeroCrossings(tu, directions)
    # an early output crossing of the other direction, then the lagging crossings
    y = ZeroCrossings(np.r_[tu[0] - 0.7, tu + lag], np.r_[-1, directions])
    ref = ZeroCrossings(np.arange(8) * period / 2, np.tile([1, -1], 4))
    result = crossing_phases(u, y, ref)
    omega = 2 * math.pi / period
    assert result.phase_deg == pytest.approx(np.full(6, 180 - math.degrees(omega * lag)))
    assert result.omega_rad_s == pytest.approx(np.full(6, omega))
    assert result.t_s == pytest.approx(tu)
    empty = crossing_phases(ZeroCrossings(np.empty(0), np.empty(0, int)), y, ref)
    assert empty.phase_deg.size == 0


def test_zero_phase_filter_is_matlabs_filtfilt_and_zero_phase():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(500)
    k = math.exp(-TS / 0.05)
    expected = signal.filtfilt([1 - k], [1, -k], x, padlen=3)
    assert zero_phase_filter(x, TS, 0.05) == pytest.approx(expected)
    t = np.arange(1000) * TS
    sine = np.sin(2 * math.pi * t / 0.5 + 0.2)
    raw = zero_crossings(t, sine).t_s
    filtered = zero_crossings(t, zero_phase_filter(sine, TS, 0.05)).t_s
    inner = (raw > 1.0) & (raw < 9.0)            # away from the edge transients
    inner_f = (filtered > 1.0) & (filtered < 9.0)
    assert filtered[inner_f] == pytest.approx(raw[inner], abs=1e-3)  # no phase shift


@pytest.mark.parametrize("filter_amplitude", [True, False])
def test_amplitude_filter_option(filter_amplitude):
    data = simulate_closed_loop(LOOP, 0.5, 1500, measurement_noise_std=0.3,
                                rng=np.random.default_rng(2))
    est = ThesisEstimator(filter_amplitude=filter_amplitude)
    est.feed(data.t_s, data.hw, data.ch, 0.5, data.osc)
    point = est.estimate()
    u, y = data.hw - data.hw.mean(), data.ch - data.ch.mean()
    raw_ratio = abs_sum_ratio(u, y)
    if filter_amplitude:
        truth = abs(LOOP.response(4 * math.pi)[0])
        assert abs(point.gain - truth) < abs(raw_ratio - truth)  # noise biases sum |x| up
    else:
        assert point.gain == pytest.approx(raw_ratio)


def test_period_responses_and_confidence_intervals():
    data = simulate_closed_loop(LOOP, 0.5, 3000, measurement_noise_std=0.02,
                                rng=np.random.default_rng(3))
    est = make_estimator("thesis")
    est.feed(data.t_s, data.hw, data.ch, 0.5, data.osc)
    truth = LOOP.response(4 * math.pi)[0]
    per_period = est.period_responses()
    assert per_period.size == est.periods_complete == 60
    # the last period has no phase: its period needs the reference's crossing two later
    assert np.isnan(per_period[-1])
    assert np.abs(per_period[20:-1]) == pytest.approx(abs(truth), rel=0.03)
    point = est.estimate(first_period=20)
    assert point.ci_method == "period scatter"
    assert point.gain_db_ci.contains(point.gain_db)
    assert point.phase_deg_ci.half_width < 1.0


def test_options_are_validated():
    with pytest.raises(ValueError, match="tau_s"):
        ThesisEstimator(tau_s=0.0)
    with pytest.raises(ValueError, match="ci_level"):
        ThesisEstimator(ci_level=0.0)
