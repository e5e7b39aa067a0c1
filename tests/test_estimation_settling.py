"""Tests of benchctl.estimation.settling: SettleCriteria and PointTracker."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchctl.errors import EstimationError
from benchctl.estimation import (
    CriteriaError,
    PointTracker,
    SettleCriteria,
    make_estimator,
)
from benchctl.estimation.synthetic import DiscreteLoop, simulate_closed_loop

TS = 0.01
PERIOD = 0.2
SPP = 20   # samples per period


def drifting_loop(n_periods: int, *, deviation_deg: float = 30.0, decay_periods: float = 0.5,
                  noise: float = 0.01, seed: int = 0, trend_deg_per_period: float = 0.0):
    """Hw, Ch with L's phase = -120 deg + a decaying (or trending) deviation, plus noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_periods * SPP) * TS
    w = 2 * math.pi / PERIOD
    dev = np.radians(deviation_deg * np.exp(-t / (decay_periods * PERIOD))
                     + trend_deg_per_period * t / PERIOD)
    loop = 0.5 * np.exp(1j * (math.radians(-120.0) + dev))
    hw = np.cos(w * t)
    ch = np.real(-loop * np.exp(1j * w * t))
    return t, hw + noise * rng.standard_normal(t.size), ch + noise * rng.standard_normal(t.size)


def feed_in_blocks(tracker: PointTracker, t, hw, ch, block: int = SPP, osc=None):
    states = []
    for i in range(0, t.size, block):
        sl = slice(i, i + block)
        tracker.feed(t[sl], hw[sl], ch[sl], PERIOD, None if osc is None else osc[sl])
        states.append(tracker.state)
    return states


@pytest.mark.parametrize("kwargs, message", [
    (dict(mode="sloppy"), "mode"),
    (dict(min_periods=0), "min_periods"),
    (dict(settle_periods=-1), "settle_periods"),
    (dict(measure_periods=2.5), "measure_periods"),
    (dict(ci_gain_db=0.0), "ci_gain_db"),
    (dict(ci_phase_deg=float("nan")), "ci_phase_deg"),
    (dict(max_time_s=-1.0), "max_time_s"),
    (dict(max_periods=3, min_periods=5), "below min_periods"),
    (dict(stationarity_level=1.0), "stationarity_level"),
    (dict(min_periods=True), "min_periods"),
])
def test_criteria_are_validated(kwargs, message):
    with pytest.raises(CriteriaError, match=message):
        SettleCriteria(**kwargs)


def test_unlimited_criteria_are_allowed():
    criteria = SettleCriteria(max_periods=None, max_time_s=None)
    assert criteria.max_periods is None and criteria.max_time_s is None


def test_adaptive_goes_through_the_states_and_meets_the_targets():
    t, hw, ch = drifting_loop(80, noise=0.05)
    tracker = PointTracker(SettleCriteria(ci_gain_db=0.3, ci_phase_deg=1.0, max_periods=None))
    assert tracker.live() is None
    states = feed_in_blocks(tracker, t, hw, ch, block=7)
    assert states[0] == "settling" and states[-1] == "done"
    assert "integrating" in states
    assert states.index("integrating") < states.index("done")
    point = tracker.point()
    assert point.settled and point.reason.startswith("CI targets met")
    # the targets held when it stopped; the reported intervals are then widened for the
    # periods' serial correlation (never narrowed), which the stop does not look at
    assert point.ci_serial_factor_gain >= 1.0 and point.ci_serial_factor_phase >= 1.0
    assert point.gain_ci_half_width_db / point.ci_serial_factor_gain <= 0.3
    assert point.phase_ci_half_width_deg / point.ci_serial_factor_phase <= 1.0
    assert point.periods_used >= 5
    assert point.phase_deg == pytest.approx(-120.0, abs=2.0)
    assert tracker.periods_collected == point.periods_used


@pytest.mark.parametrize("deviation_deg, trend, expected", [
    (0.0, 0.0, 1),      # stationary at once: the minimum of one period is discarded
    (30.0, 0.0, 2),     # 4 deg off in period 1, 0.5 deg in period 2 (noise 0.6 deg)
    (0.0, 3.0, 3),      # never stationary: the cap (settle_periods)
])
def test_transient_detection(deviation_deg, trend, expected):
    # the per-period detection alone (no transient model): whole periods are discarded
    t, hw, ch = drifting_loop(40, deviation_deg=deviation_deg, trend_deg_per_period=trend,
                              noise=0.01, seed=1)
    tracker = PointTracker(SettleCriteria(settle_periods=3, max_periods=None,
                                          transient_taus_s=()))
    head = 10 * SPP  # decided, and fewer than 8 periods used: no split-half check yet
    feed_in_blocks(tracker, t[:head], hw[:head], ch[:head])
    assert tracker.first_period == expected
    assert tracker.point().first_period == expected
    feed_in_blocks(tracker, t[head:], hw[head:], ch[head:])
    if trend:  # the split-half check, run at 8 and 16 periods with the CI not met, drops
        assert tracker.transient_drops >= 1 and tracker.first_period > expected
    else:
        assert tracker.transient_drops == 0 and tracker.first_period == expected


def test_transient_of_a_real_closed_loop_is_skipped():
    loop = DiscreteLoop.from_continuous([1.0], [0.02, 0.3, 1.0], TS, delay_samples=2)
    period = 0.25
    data = simulate_closed_loop(loop, period, 2000, measurement_noise_std=0.01,
                                rng=np.random.default_rng(4))
    tracker = PointTracker(SettleCriteria(settle_periods=4, max_periods=None))
    for i in range(0, 2000, 25):
        sl = slice(i, i + 25)
        tracker.feed(data.t_s[sl], data.hw[sl], data.ch[sl], period, data.osc[sl])
    truth = loop.response(2 * math.pi / period)[0]
    point = tracker.point()
    assert 1 <= tracker.first_period <= 4   # 0.25 s: too short to model the transient
    assert point.gain_db_ci.contains(20 * math.log10(abs(truth)))
    assert point.phase_deg_ci.contains(math.degrees(np.angle(truth)))


def _clear_run(omega_rad_s: float, stop_when_clear: bool):
    loop = DiscreteLoop.from_continuous([1.0], [0.02, 0.3, 1.0], TS, delay_samples=2)
    period = 2 * math.pi / omega_rad_s
    n = int(40 * period / TS)
    data = simulate_closed_loop(loop, period, n, measurement_noise_std=0.02, rng=np.random.default_rng(5))
    criteria = SettleCriteria(ci_gain_db=0.01, ci_phase_deg=0.1, min_periods=4, max_periods=30, max_time_s=None,
                              stop_when_clear=stop_when_clear)
    tracker = PointTracker(criteria)
    for i in range(0, n, 25):
        sl = slice(i, i + 25)
        tracker.feed(data.t_s[sl], data.hw[sl], data.ch[sl], period, data.osc[sl])
        if tracker.done:
            break
    return tracker.point()


def test_a_point_clear_of_both_levels_stops_early_when_asked_and_one_near_a_level_does_not():
    """At 10 rad/s the loop reads -10 dB and -123 deg: clear of 0 dB and of -180 deg by
    far more than the critical distances (3 dB, 30 deg) plus the CIs, long before the
    (unreachable) CI targets. At 20 rad/s (-168 deg) it is not clear, nor at 3 rad/s
    (-1.7 dB): both run on until the futility rule or max_periods, as without the rule."""
    clear = _clear_run(10.0, True)
    assert clear.settled and clear.reason.startswith("clear of 0 dB and -180 deg after")
    assert clear.periods_used < 30
    assert clear.phase_deg == pytest.approx(-122.8, abs=3.0)
    assert not _clear_run(10.0, False).settled
    for omega in (20.0, 3.0):
        point = _clear_run(omega, True)
        assert not point.settled and not point.reason.startswith("clear")
        assert point.periods_used > clear.periods_used
    with pytest.raises(CriteriaError, match="stop_when_clear"):
        SettleCriteria(stop_when_clear=1)  # type: ignore[arg-type]


def test_max_periods_ends_an_unsettled_point():
    t, hw, ch = drifting_loop(60, deviation_deg=0.0, noise=0.5)
    tracker = PointTracker(SettleCriteria(ci_gain_db=0.01, ci_phase_deg=0.1, min_periods=5,
                                          max_periods=8, max_time_s=None))
    feed_in_blocks(tracker, t, hw, ch)
    point = tracker.point()
    assert tracker.done and not point.settled
    assert point.reason.startswith("max_periods (8) reached")
    assert point.periods_used == 8


def test_max_time_ends_an_unsettled_point():
    t, hw, ch = drifting_loop(60, deviation_deg=0.0, noise=0.5)
    tracker = PointTracker(SettleCriteria(ci_gain_db=0.01, ci_phase_deg=0.1, max_periods=None,
                                          max_time_s=2.0))
    feed_in_blocks(tracker, t, hw, ch)
    point = tracker.point()
    assert not point.settled and point.reason.startswith("max_time_s (2 s) reached")
    assert point.t_end_s - t[0] == pytest.approx(2.0, abs=PERIOD)


def test_fixed_mode_is_the_thesis_protocol():
    t, hw, ch = drifting_loop(40, deviation_deg=30.0, noise=0.5)
    tracker = PointTracker(SettleCriteria(mode="fixed", settle_periods=3, measure_periods=20))
    feed_in_blocks(tracker, t, hw, ch)
    point = tracker.point()
    assert tracker.first_period == 3
    assert point.settled and point.reason.startswith("fixed protocol")
    assert point.periods_used == 20
    assert point.t_start_s == pytest.approx(t[3 * SPP])
    assert point.samples_used == 20 * SPP


def test_fixed_mode_obeys_max_time():
    t, hw, ch = drifting_loop(40)
    tracker = PointTracker(SettleCriteria(mode="fixed", measure_periods=30, max_time_s=3.0))
    feed_in_blocks(tracker, t, hw, ch)
    assert tracker.done and not tracker.point().settled
    assert "max_time_s" in tracker.point().reason


def test_point_before_done_and_feeding_after_done():
    # the per-period detection (no transient model), which has a settling state to end in
    t, hw, ch = drifting_loop(40, noise=0.05)
    tracker = PointTracker(SettleCriteria(max_periods=None, transient_taus_s=()))
    with pytest.raises(EstimationError, match="no whole"):
        tracker.point()
    tracker.feed(t[:2 * SPP + 5], hw[:2 * SPP + 5], ch[:2 * SPP + 5], PERIOD)
    early = tracker.point()
    assert not early.settled and early.reason.startswith("data ended while settling")
    assert tracker.live() is not None
    feed_in_blocks(tracker, t[2 * SPP + 5:], hw[2 * SPP + 5:], ch[2 * SPP + 5:])
    final = tracker.point()
    assert tracker.done and final.settled
    more = drifting_loop(80, noise=0.05)
    tracker.feed(more[0][-40:] + 100.0, more[1][-40:], more[2][-40:], PERIOD)
    assert tracker.point() is final


def test_one_large_block_uses_the_whole_segment():
    t, hw, ch = drifting_loop(50, noise=0.05)
    tracker = PointTracker(SettleCriteria(max_periods=None, max_time_s=None))
    tracker.feed(t, hw, ch, PERIOD)
    point = tracker.point()
    assert tracker.done and point.settled
    assert point.periods_used == 50 - tracker.first_period


def test_settle_periods_zero_discards_nothing():
    t, hw, ch = drifting_loop(20, deviation_deg=0.0)
    tracker = PointTracker(SettleCriteria(settle_periods=0, max_periods=None))
    feed_in_blocks(tracker, t, hw, ch)
    assert tracker.first_period == 0


@pytest.mark.parametrize("estimator", ["default", "thesis"])
def test_trackers_work_with_both_estimators(estimator):
    # 100 periods: +/-0.3 deg is met around period 60 since a point stops on the upper
    # bound of its CI half-width (STOP_CONFIDENCE)
    t, hw, ch = drifting_loop(100, noise=0.02)
    osc = np.sin(2 * math.pi * t / PERIOD)
    tracker = PointTracker(SettleCriteria(ci_phase_deg=0.3, max_periods=None),
                           estimator=estimator)
    feed_in_blocks(tracker, t, hw, ch, osc=osc)
    point = tracker.point()
    assert point.estimator == estimator and point.settled
    assert point.phase_deg == pytest.approx(-120.0, abs=0.6)   # 4 x the +/-0.3 deg CI


def test_estimator_instance_or_name_with_options():
    est = make_estimator("default", drift=True)
    assert PointTracker(estimator=est).estimator is est
    assert PointTracker(estimator="default", drift=True).estimator.drift
    with pytest.raises(TypeError):
        PointTracker(estimator=est, drift=True)


def test_max_time_while_settling():
    t, hw, ch = drifting_loop(20, deviation_deg=0.0, trend_deg_per_period=5.0, noise=0.001)
    tracker = PointTracker(SettleCriteria(settle_periods=10, max_periods=None, max_time_s=0.5,
                                          transient_taus_s=()))
    states = feed_in_blocks(tracker, t, hw, ch)
    assert "integrating" not in states and tracker.done
    point = tracker.point()
    assert not point.settled and point.reason.startswith("max_time_s (0.5 s) reached while")
    assert point.periods_used >= 1


@pytest.mark.parametrize("response, critical", [
    (0.5 * np.exp(1j * math.radians(-175.0)), True),    # near -180 deg
    (0.95 * np.exp(1j * math.radians(-120.0)), True),   # near 0 dB
    (0.3 * np.exp(1j * math.radians(-120.0)), False),   # neither
])
def test_points_near_a_crossing_get_tighter_ci_targets(response, critical):
    from benchctl.estimation.synthetic import sine_pair

    data = sine_pair(response, PERIOD, 200 * SPP, TS, snr_db=10.0)
    used = {}
    for factor in (1.0, 0.5):
        criteria = SettleCriteria(min_periods=3, max_periods=200, ci_gain_db=0.5,
                                  ci_phase_deg=3.0, critical_ci_factor=factor)
        tracker = PointTracker(criteria)
        feed_in_blocks(tracker, data.t_s, data.hw, data.ch)
        point = tracker.point()
        assert point.settled
        used[factor] = point.periods_used
        if factor == 0.5 and critical:
            assert point.gain_db_ci.half_width <= 0.25 and "tightened" in point.reason
    assert (used[0.5] > used[1.0]) == critical


def test_a_point_near_a_crossing_that_runs_out_names_the_tightened_targets():
    from benchctl.estimation.synthetic import sine_pair

    data = sine_pair(0.5 * np.exp(1j * math.radians(-175.0)), PERIOD, 40 * SPP, TS, snr_db=0.0)
    criteria = SettleCriteria(min_periods=3, max_periods=6, ci_gain_db=0.5, ci_phase_deg=3.0,
                              critical_ci_factor=0.5)
    tracker = PointTracker(criteria)
    feed_in_blocks(tracker, data.t_s, data.hw, data.ch)
    point = tracker.point()
    assert not point.settled and point.reason.startswith("max_periods (6) reached")
    assert "targets +/-0.25 dB, +/-1.5 deg (x0.5, near a crossing)" in point.reason, point.reason


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_transient_taken_for_stationary_is_dropped_before_the_ci_is_met(seed):
    """Two periods of a transient accepted (no settle periods) keep the scatter, and so the
    CI, wide for good: the split-half check runs at 8 periods, not only once the CI is met."""
    from benchctl.estimation.synthetic import sine_pair

    spp, period = 50, 0.5
    data = sine_pair(0.5 * np.exp(1j * math.radians(-150.0)), period, 40 * spp, TS, snr_db=20.0,
                     rng=np.random.default_rng(seed))
    ch = data.ch.copy()
    ch[:spp] *= 1.4          # the loop still moving: +2.9 dB, then +1.2 dB
    ch[spp:2 * spp] *= 1.15
    tracker = PointTracker(SettleCriteria(settle_periods=0, min_periods=4, max_periods=12,
                                          ci_gain_db=0.5, ci_phase_deg=3.0))
    for i in range(0, data.t_s.size, 25):
        tracker.feed(data.t_s[i:i + 25], data.hw[i:i + 25], ch[i:i + 25], period)
    point = tracker.point()
    assert point.settled, point.reason
    assert tracker.transient_drops == 1 and tracker.first_period == 4
    assert point.gain_db_ci.contains(20 * math.log10(0.5))


def test_critical_factor_is_validated():
    with pytest.raises(CriteriaError, match="critical_ci_factor"):
        SettleCriteria(critical_ci_factor=1.5)


@pytest.mark.parametrize("taus, ci_method, fraction", [
    ((), "auto", 0.3),                  # the former defaults: whole periods discarded
    ((0.1, 0.3, 1.0), "periods", 0.5),  # the defaults: measured from the switch
])
def test_a_slow_transient_is_dropped_by_the_split_half_check(taus, ci_method, fraction):
    # phase deviation of L itself decaying over ~6 periods: too slow for the
    # period-by-period test, and not an additive transient the exponentials capture
    t, hw, ch = drifting_loop(200, deviation_deg=6.0, decay_periods=6.0, noise=0.002)
    tracker = PointTracker(SettleCriteria(min_periods=5, max_periods=150, ci_gain_db=0.5,
                                          ci_phase_deg=1.0, transient_taus_s=taus,
                                          ci_method=ci_method))
    feed_in_blocks(tracker, t, hw, ch)
    point = tracker.point()
    assert point.settled
    assert tracker.transient_drops >= 1
    # the point accepted without the check (5 periods from where integration started)
    # carried the transient; the accepted one carries a fraction of it
    start = 3 if not taus else 0
    naive = tracker.estimator.estimate(start, start + 5)
    assert abs(point.phase_deg + 120.0) < fraction * abs(naive.phase_deg + 120.0)


def test_a_stationary_point_is_not_dropped():
    t, hw, ch = drifting_loop(200, deviation_deg=0.0, noise=0.02, seed=3)
    tracker = PointTracker(SettleCriteria(min_periods=5, ci_gain_db=0.5, ci_phase_deg=3.0))
    feed_in_blocks(tracker, t, hw, ch)
    assert tracker.point().settled and tracker.transient_drops == 0


@pytest.mark.parametrize("snr_db, gives_up", [(-10.0, True), (20.0, False)])
def test_a_point_whose_targets_are_out_of_reach_is_given_up_early(snr_db, gives_up):
    from benchctl.estimation.synthetic import sine_pair

    data = sine_pair(0.3 * np.exp(1j * math.radians(-120.0)), PERIOD, 200 * SPP, TS,
                     snr_db=snr_db)
    tracker = PointTracker(SettleCriteria(min_periods=5, max_periods=100, ci_gain_db=0.2,
                                          ci_phase_deg=1.0, critical_ci_factor=1.0))
    feed_in_blocks(tracker, data.t_s, data.hw, data.ch)
    point = tracker.point()
    if gives_up:
        assert not point.settled and "out of reach" in point.reason
        assert point.periods_used < 100
    else:
        assert point.settled


def _long_point_after_short_ones(seed: int):
    """The simulated throttle (P = 1.0, its noise) at 0.31 s, then switched to 4.05 s: the
    first long point after short ones, with the loop's transient at the switch."""
    from dataclasses import replace

    from sim.config import SimConfig
    from sim.ecu import SimulatedEcu

    ecu = SimulatedEcu(replace(SimConfig(), seed=seed))
    for name, value in {"cVcAesCt_B_ThrCtrlFbSel": 1, "cVcAesCt_tc_ImcCorrnCyl": 0.05,
                        "cVcAesMo_t_CylPresPredAdj": 0.03, "tVcAesCt_Z_ThrCtrlDEst": 0,
                        "tVcAesMo_rt_MafCorrnDynLvl": 1, "tVcAesCt_fac_ThrCtrlPCmp": 1.0}.items():
        ecu.memory.set(name, value)

    def run(period_s: float, amplitude: float, seconds: float):
        ecu.memory.set("cVcAesCo_t_OscrPerd", period_s)
        ecu.memory.set("cVcAesCo_X_OscrAmp", amplitude)
        ecu.memory.set("cVcAesCo_B_OscrEna", 1)
        hw, ch = [], []
        for _ in range(int(round(seconds / 0.01))):
            ecu.run(0.01)
            hw.append(ecu.hw)
            ch.append(ecu.ch)
        return np.array(hw), np.array(ch)

    run(0.31, 1.0, 3.0)
    period_s = 2 * math.pi / 1.55
    hw, ch = run(period_s, 0.75, 8 * period_s)
    return np.arange(hw.size) * 0.01, hw, ch, period_s


def _track(t, hw, ch, period_s, **criteria):
    tracker = PointTracker(SettleCriteria(**criteria))
    for i in range(0, t.size, 10):
        tracker.feed(t[i:i + 10], hw[i:i + 10], ch[i:i + 10], period_s)
        if tracker.done:
            break
    return tracker


def test_the_first_long_point_after_short_ones_drops_period_0_and_keeps_its_stationary_periods():
    """With the transient modelled, the loop's slow pair (-1.4 +/- 1.5j rad/s, ringing near
    the 1.55 rad/s excitation) leaves period 0 1 dB off, which the exponentials do not
    capture: kept in, it widened the scatter (7 periods, -1.38 dB, CI +/-0.78 dB on every
    seed). Period 0 is dropped, and the stationary periods after it are kept (the split-half
    check compares the later half with the periods after period 0, and a one-period later
    half takes the whole's scatter, not its own white-noise interval)."""
    drops = 0
    for seed in range(10, 16):
        t, hw, ch, period_s = _long_point_after_short_ones(seed)
        tracker = _track(t, hw, ch, period_s, min_periods=2, max_periods=8, ci_gain_db=0.5, ci_phase_deg=3.0)
        point = tracker.point()
        assert point.settled
        assert tracker.period_zero_dropped and tracker.first_period == 1
        assert point.periods_used <= 3
        assert point.gain_db == pytest.approx(-1.261, abs=0.08)  # the loop's response there (noise-free)
        assert point.phase_deg == pytest.approx(-111.5, abs=0.5)
        drops += tracker.transient_drops
    assert drops <= 1


def test_the_first_long_point_after_short_ones_measured_from_skip_s_keeps_its_period_0():
    """``skip_s`` (3/8 of the period) leaves the slow pair's ringing out: the estimate
    starts there, keeps its period 0 and ends earlier than measured from the switch (in 5 of
    these 6 seeds after 2.4 periods instead of 3; the sixth took a third period)."""
    kept = early = 0
    for seed in range(10, 16):
        t, hw, ch, period_s = _long_point_after_short_ones(seed)
        skip_s = 0.375 * period_s
        tracker = _track(t, hw, ch, period_s, min_periods=2, max_periods=8, ci_gain_db=0.5, ci_phase_deg=3.0,
                         skip_s=skip_s)
        point = tracker.point()
        assert point.settled
        assert tracker.estimator.start_time_s == pytest.approx(skip_s, abs=0.011)
        assert point.t_start_s == pytest.approx(skip_s, abs=0.011)
        kept += not tracker.period_zero_dropped
        early += point.t_end_s - t[0] < 2.5 * period_s  # from the switch: 3 (period 0 dropped, 2 more)
        assert point.gain_db == pytest.approx(-1.261, abs=0.08)
        assert point.phase_deg == pytest.approx(-111.5, abs=0.5)
    assert kept >= 5 and early >= 5


def test_skip_s_drops_the_samples_before_it_across_blocks():
    """Blocks wholly inside ``skip_s`` feed nothing; the one across it feeds its tail."""
    period_s = 4.0
    t = np.arange(0.0, 3 * period_s, 0.01)
    hw = np.sin(2 * math.pi * t / period_s)
    tracker = PointTracker(SettleCriteria(min_periods=2, skip_s=1.234))
    for i in range(0, 150, 50):
        tracker.feed(t[i:i + 50], hw[i:i + 50], -0.5 * hw[i:i + 50], period_s)
    assert tracker.estimator.samples_seen == 150 - 124
    assert tracker.estimator.start_time_s == pytest.approx(1.24)
    with pytest.raises(CriteriaError, match="skip_s"):
        SettleCriteria(skip_s=-1.0)


def _long_point_after_a_long_one(seed: int):
    """The same loop at 4.05 s for three periods, then switched to 4.65 s (the 0 dB pair's
    second point): next to no transient at the switch."""
    from dataclasses import replace

    from sim.config import SimConfig
    from sim.ecu import SimulatedEcu

    ecu = SimulatedEcu(replace(SimConfig(), seed=seed))
    for name, value in {"cVcAesCt_B_ThrCtrlFbSel": 1, "cVcAesCt_tc_ImcCorrnCyl": 0.05,
                        "cVcAesMo_t_CylPresPredAdj": 0.03, "tVcAesCt_Z_ThrCtrlDEst": 0,
                        "tVcAesMo_rt_MafCorrnDynLvl": 1, "tVcAesCt_fac_ThrCtrlPCmp": 1.0}.items():
        ecu.memory.set(name, value)
    ecu.memory.set("cVcAesCo_X_OscrAmp", 0.75)
    ecu.memory.set("cVcAesCo_B_OscrEna", 1)
    ecu.memory.set("cVcAesCo_t_OscrPerd", 2 * math.pi / 1.55)
    ecu.run(3 * 2 * math.pi / 1.55)
    period_s = 2 * math.pi / 1.35
    ecu.memory.set("cVcAesCo_t_OscrPerd", period_s)
    hw, ch = [], []
    for _ in range(int(round(6 * period_s / 0.01))):
        ecu.run(0.01)
        hw.append(ecu.hw)
        ch.append(ecu.ch)
    return np.arange(len(hw)) * 0.01, np.array(hw), np.array(ch), period_s


def test_a_long_point_after_a_long_one_keeps_period_0():
    """Without a transient left in it, period 0 is used: the point is accepted after two
    periods from the switch."""
    for seed in range(20, 24):
        t, hw, ch, period_s = _long_point_after_a_long_one(seed)
        tracker = _track(t, hw, ch, period_s, min_periods=2, max_periods=8, ci_gain_db=0.5, ci_phase_deg=3.0)
        point = tracker.point()
        assert point.settled and not tracker.period_zero_dropped and tracker.first_period == 0
        assert point.periods_used == 2
        assert point.gain_db == pytest.approx(0.31, abs=0.08)
