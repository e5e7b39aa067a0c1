"""Tests of the transient model after a period switch (sine fit + decaying exponentials)
and of the intervals of points measured from the switch on closed-loop data."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from benchctl.estimation import CriteriaError, PointTracker, SettleCriteria, make_estimator
from benchctl.estimation.settling import DEFAULT_TRANSIENT_TAUS_S
from benchctl.estimation.synthetic import DiscreteLoop, simulate_closed_loop

TS = 0.01
LOOP = DiscreteLoop.from_continuous([1.5 * 0.5, 1.5], [0.5 * 0.2, 0.5, 0.0], TS,
                                    delay_samples=4)   # slowest closed-loop mode: 0.7 s


def _truth(period_s: float) -> tuple[float, float]:
    response = LOOP.response(2 * math.pi / period_s)[0]
    return 20 * math.log10(abs(response)), math.degrees(np.angle(response))


@pytest.mark.parametrize("period_s, periods", [(5.0, 2), (3.0, 2), (2.0, 3)])
def test_fit_from_the_switch_is_unbiased_with_the_transient_modelled(period_s, periods):
    """Noiseless loop from rest: the first periods carry the whole transient."""
    n = int(round(periods * period_s / TS))
    data = simulate_closed_loop(LOOP, period_s, n)
    true_db, true_deg = _truth(period_s)
    errors = {}
    for taus in ((), DEFAULT_TRANSIENT_TAUS_S):
        est = make_estimator("default", transient_taus_s=taus)
        est.feed(data.t_s, data.hw, data.ch, period_s)
        point = est.estimate(0)
        errors[taus] = (abs(point.gain_db - true_db),
                        abs(math.remainder(point.phase_deg - true_deg, 360.0)))
    plain, modelled = errors[()], errors[DEFAULT_TRANSIENT_TAUS_S]
    assert modelled[0] < 0.05 and modelled[1] < 0.3          # dB, deg
    assert plain[0] > 5 * modelled[0] or plain[1] > 5 * modelled[1]


def test_transient_terms_are_left_out_where_the_transient_is_gone():
    data = simulate_closed_loop(LOOP, 2.0, 6000)
    est = make_estimator("default", transient_taus_s=DEFAULT_TRANSIENT_TAUS_S)
    est.feed(data.t_s, data.hw, data.ch, 2.0)
    assert est.models_transient
    assert "transient modelled (3" in est.estimate(0).reason
    assert "transient" not in est.estimate(15).reason     # 30 s = 30 tau after the switch


def test_short_periods_are_not_modelled():
    """Under twice the longest time constant the transient spans several periods."""
    data = simulate_closed_loop(LOOP, 0.5, 2000)
    est = make_estimator("default", transient_taus_s=DEFAULT_TRANSIENT_TAUS_S)
    assert est.models_transient           # no period known yet
    est.feed(data.t_s, data.hw, data.ch, 0.5)
    assert not est.models_transient
    assert "transient" not in est.estimate(0).reason
    tracker = PointTracker(SettleCriteria(max_periods=None))
    tracker.feed(data.t_s, data.hw, data.ch, 0.5)
    assert tracker.first_period >= 1      # the per-period detection discards periods


def test_closed_loop_coverage_from_the_switch():
    """95 % intervals of points measured from the switch (transient modelled) in a loop
    with coloured, correlated noise: 400 segments, coverage within 3 binomial sigma."""
    trials, period_s, periods = 400, 2.0, 6
    n = int(round(periods * period_s / TS))
    data = simulate_closed_loop(LOOP, period_s, n, trials=trials, process_noise_std=0.3,
                                process_noise_tau_s=0.2, measurement_noise_std=0.1,
                                rng=np.random.default_rng(21))
    true_db, true_deg = _truth(period_s)
    cover_g = cover_p = 0
    errors = []
    for hw, ch in zip(data.hw, data.ch):
        est = make_estimator("default", transient_taus_s=DEFAULT_TRANSIENT_TAUS_S,
                             ci_method="periods")
        est.feed(data.t_s, hw, ch, period_s)
        point = est.estimate(0)
        d_deg = math.remainder(point.phase_deg - true_deg, 360.0)
        cover_g += point.gain_db_ci.contains(true_db)
        cover_p += abs(d_deg) <= point.phase_ci_half_width_deg
        errors.append(point.gain_db - true_db)
    print(f"coverage gain {cover_g / trials:.3f}, phase {cover_p / trials:.3f}")
    sigma = math.sqrt(0.95 * 0.05 / trials)
    assert abs(cover_g / trials - 0.95) <= 3 * sigma
    assert abs(cover_p / trials - 0.95) <= 3 * sigma
    assert abs(np.mean(errors)) < 4 * np.std(errors) / math.sqrt(trials)


def test_tracker_measures_from_the_switch():
    period_s = 2.0
    data = simulate_closed_loop(LOOP, period_s, 3000, measurement_noise_std=0.01,
                                rng=np.random.default_rng(5))
    trackers = {taus: PointTracker(SettleCriteria(transient_taus_s=taus, min_periods=4))
                for taus in ((), DEFAULT_TRANSIENT_TAUS_S)}
    for tracker in trackers.values():
        for i in range(0, 3000, 100):
            tracker.feed(data.t_s[i:i + 100], data.hw[i:i + 100], data.ch[i:i + 100],
                         period_s)
    old, new = trackers[()].point(), trackers[DEFAULT_TRANSIENT_TAUS_S].point()
    assert old.settled and new.settled
    assert new.first_period == 0 and old.first_period >= 1
    assert new.first_period + new.periods_used < old.first_period + old.periods_used
    true_db, true_deg = _truth(period_s)
    assert new.gain_db_ci.contains(true_db) and new.phase_deg_ci.contains(true_deg)
    assert new.ci_method == "periods"


def test_criteria_check_the_transient_options():
    with pytest.raises(CriteriaError, match="transient_taus_s"):
        SettleCriteria(transient_taus_s=(0.1, -1.0))
    with pytest.raises(CriteriaError, match="transient_taus_s"):
        SettleCriteria(transient_taus_s=[0.1])   # a tuple: the criteria stay hashable
    with pytest.raises(CriteriaError, match="ci_method"):
        SettleCriteria(ci_method="magic")
    with pytest.raises(CriteriaError, match="stop_confidence"):
        SettleCriteria(stop_confidence=1.0)
    assert SettleCriteria(stop_confidence=None).stop_confidence is None
    with pytest.raises(CriteriaError, match="modelled_stop_confidence"):
        SettleCriteria(modelled_stop_confidence=0.4)
    with pytest.raises(ValueError, match="transient_taus_s"):
        make_estimator("default", transient_taus_s=(0.0,))


def _periods_and_cover(period_s: float, criteria: SettleCriteria, trials: int, seed: int,
                       **noise) -> tuple[float, float, float]:
    n = int(round(40 * period_s / TS))
    data = simulate_closed_loop(LOOP, period_s, n, trials=trials, rng=np.random.default_rng(seed), **noise)
    true_db, true_deg = _truth(period_s)
    block = int(round(period_s / TS)) // 2
    periods, cover_g, cover_p = [], 0, 0
    for hw, ch in zip(data.hw, data.ch):
        tracker = PointTracker(criteria)
        for i in range(0, n, block):
            tracker.feed(data.t_s[i:i + block], hw[i:i + block], ch[i:i + block], period_s)
            if tracker.done:
                break
        point = tracker.point()
        periods.append(point.first_period + point.periods_used)
        cover_g += point.gain_db_ci.contains(true_db)
        cover_p += abs(math.remainder(point.phase_deg - true_deg, 360.0)) <= point.phase_ci_half_width_deg
    return float(np.mean(periods)), cover_g / trials, cover_p / trials


def test_a_long_point_stops_sooner_at_the_modelled_stop_confidence_and_its_intervals_still_cover():
    """A 3 s point (transient modelled) at 0.6 against 0.8 on the same 300 seeded segments:
    fewer periods, intervals covering 92 % or more; both rules see the same data."""
    base = SettleCriteria(min_periods=2, max_periods=60, ci_gain_db=0.25, ci_phase_deg=1.5)
    noise = dict(process_noise_std=0.15, measurement_noise_std=0.05)
    strict = _periods_and_cover(3.0, replace(base, modelled_stop_confidence=0.8), 300, 11, **noise)
    loose = _periods_and_cover(3.0, base, 300, 11, **noise)
    assert base.modelled_stop_confidence == 0.6
    assert loose[0] < strict[0] - 0.2, (loose, strict)
    assert min(loose[1:]) >= 0.92, loose


def test_a_short_point_keeps_the_stop_confidence():
    """0.5 s (nothing modelled): the modelled confidence changes nothing."""
    base = SettleCriteria(min_periods=4, max_periods=60, ci_gain_db=0.5, ci_phase_deg=3.0)
    noise = dict(measurement_noise_std=0.2)
    a = _periods_and_cover(0.5, replace(base, modelled_stop_confidence=0.5), 60, 3, **noise)
    b = _periods_and_cover(0.5, replace(base, modelled_stop_confidence=0.9), 60, 3, **noise)
    assert a == b
