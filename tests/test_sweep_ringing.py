"""The ring-down near a lightly damped mode: estimated from the measured response, then
discarded before a point's estimate, waited out by the growth watchdog, allowed for by the
instability detector."""

from __future__ import annotations

import math

import numpy as np
import pytest
from point_support import point_of
from throttle_loops import loop_of, throttle_truth

from benchctl.estimation import PointTracker, SettleCriteria
from benchctl.estimation.settling import CriteriaError
from benchctl.estimation.types import PointEstimate
from benchctl.sweep.amplitude import PRIOR_FACTOR
from benchctl.sweep.ringing import (
    MAX_PRIOR_FACTOR,
    SETTLE_TIME_CONSTANTS,
    ring_down,
    ring_prior_factor,
    ring_time_constant_s,
)
from benchctl.sweep.watchdog import GrowthDetector


def mode_time_constant_s(p_gain: float) -> float:
    """1 / sigma of the closed loop's slowest mode, from the linear truth's spectral radius."""
    truth = throttle_truth(p_gain)
    return -truth.period_s / math.log(truth.spectral_radius)


def points_around(p_gain: float, omega: float, octaves=(-0.1, 0.1)) -> list[PointEstimate]:
    loop = loop_of(p_gain)
    return [point_of(omega * 2 ** o, loop(omega * 2 ** o)) for o in octaves]


@pytest.mark.parametrize("p_gain", [2.1, 2.6])
def test_the_bound_at_the_crossing_finds_the_mode_time_constant(p_gain):
    truth = throttle_truth(p_gain)
    omega = truth.omega_pc_rad_s
    tau = ring_time_constant_s(omega, points_around(p_gain, omega))
    expected = mode_time_constant_s(p_gain)
    assert expected > 0.5  # lightly damped (P = 2.6: about 3 s)
    # the frequency-axis bound meets the pole's decay within the local linearisation's error
    assert 0.6 * expected <= tau <= 1.3 * expected


def test_far_from_the_mode_the_ring_down_is_short():
    truth = throttle_truth(2.6)
    near = ring_time_constant_s(truth.omega_pc_rad_s, points_around(2.6, truth.omega_pc_rad_s))
    far = ring_time_constant_s(2.0, points_around(2.6, 2.0))
    assert far < 0.2 * near


def test_without_own_points_the_previous_tuning_counts_with_the_prior_factor():
    omega = throttle_truth(2.6).omega_pc_rad_s
    previous = points_around(2.1, omega)
    own = ring_time_constant_s(omega, previous)
    assert ring_time_constant_s(omega, [], previous) == pytest.approx(PRIOR_FACTOR * own)
    # one own point near: its L, the previous tuning's slope
    mine = [point_of(omega, loop_of(2.6)(omega))]
    tau = ring_time_constant_s(omega, mine, previous)
    assert tau > ring_time_constant_s(omega, [], previous)  # the own point is nearer -1
    assert ring_time_constant_s(omega, [], []) is None


def test_settle_time_is_three_time_constants_at_most_the_cap():
    omega = throttle_truth(2.6).omega_pc_rad_s
    pts = points_around(2.6, omega)
    tau = ring_time_constant_s(omega, pts)
    assert ring_down(omega, None, pts).settle_s() == pytest.approx(SETTLE_TIME_CONSTANTS * tau)
    assert ring_down(omega, None, pts).settle_s(max_s=1.0) == 1.0


def stationary_blocks(period_s: float, periods: int, ts: float = 0.01):
    t = np.arange(int(round(periods * period_s / ts))) * ts
    w = 2 * math.pi / period_s
    hw = np.sin(w * t)
    ch = -0.5 * np.sin(w * t - 0.3)
    rng = np.random.default_rng(3)
    return t, hw + 0.01 * rng.standard_normal(t.size), ch + 0.01 * rng.standard_normal(t.size)


@pytest.mark.parametrize("floor", [0, 6])
def test_the_fewest_discarded_periods_hold_whatever_the_stationarity_test_says(floor):
    criteria = SettleCriteria(min_periods=4, max_periods=40, min_settle_periods=floor, transient_taus_s=())
    tracker = PointTracker(criteria)
    t, hw, ch = stationary_blocks(0.3, 30)
    n = int(round(0.15 / 0.01))
    for i in range(0, t.size, n):
        tracker.feed(t[i:i + n], hw[i:i + n], ch[i:i + n], 0.3)
        if tracker.done:
            break
    assert tracker.done
    assert tracker.first_period is not None and tracker.first_period >= floor
    if floor:
        assert tracker.first_period == floor  # stationary: not one period more


def test_min_settle_periods_is_checked():
    with pytest.raises(CriteriaError, match="min_settle_periods"):
        SettleCriteria(min_settle_periods=-1)


def test_the_growth_watchdog_waits_out_the_ring_down_it_is_given():
    period = 0.3
    t = np.arange(1200) * 0.01
    carrier = np.sin(2 * math.pi * t / period)
    # a rise for the first 3 s that then levels off (what a build-up near the mode can look
    # like through the per-period amplitudes), then steady
    rise = np.exp(0.5 * np.minimum(t, 3.0)) * carrier
    periods = np.full(t.size, period)
    assert GrowthDetector(2.0, 5).feed(t, rise, periods) is not None
    held = GrowthDetector(2.0, 5)
    held.reset(hold_s=SETTLE_TIME_CONSTANTS * 1.0)
    assert held.feed(t, rise, periods) is None
    # a loop that keeps growing after the hold still trips, after it
    still = GrowthDetector(2.0, 5)
    still.reset(hold_s=3.0)
    trip = still.feed(t, np.exp(0.5 * t) * carrier, periods)
    assert trip is not None and trip.ecu_time_s is not None and trip.ecu_time_s > 3.0
    # reset() without a hold forgets it
    still.reset()
    assert still.feed(t, rise, periods) is not None


def baseline_after_switch(ring_tau_s: float | None, after_s: float) -> float:
    from benchctl.sweep.instability import InstabilityDetector

    detector = InstabilityDetector()
    rng = np.random.default_rng(5)
    ts = 0.01
    w1, w2 = 20.2, 1.5
    t = np.arange(int(5.0 / ts)) * ts
    detector.set_excitation(w1, 0.25, 0.0, ring_tau_s=ring_tau_s)
    detector.feed(t, np.zeros_like(t), 3.0 * np.sin(w1 * t) + 0.02 * rng.standard_normal(t.size))
    detector.set_excitation(w2, 1.0, float(t[-1]) + ts)
    t2 = t[-1] + ts + np.arange(int(after_s / ts)) * ts
    detector.feed(t2, np.zeros_like(t2), 0.3 * np.sin(w2 * t2) + 0.02 * rng.standard_normal(t2.size))
    return detector.status().baseline_amplitude


def test_the_detector_lets_the_forced_response_ring_on_for_the_loops_ring_down():
    """Leaving a point near a lightly damped mode (throttle P = 2.6 at 20 rad/s, tau 3 s), the
    forced response rings on for seconds: the allowance decays with the ring-down, not 1 s."""
    default = baseline_after_switch(None, 3.0)
    ringing = baseline_after_switch(3.3, 3.0)
    assert ringing > 4.0 * default
    # a ring-down shorter than the detector's own carry changes nothing
    assert baseline_after_switch(0.2, 3.0) == pytest.approx(default)


def test_a_switch_from_a_long_period_waits_for_the_old_response_to_ring_down():
    """After 4.7 s at throttle P = 2.0 the slow mode (0.7 s) drifts on: a short point next
    waits three of its time constants, more than its own 20 rad/s ring-down needs."""
    measured = points_around(2.0, 1.35) + points_around(2.0, 20.5)
    ring = ring_down(20.5, 1.35, measured)
    assert ring.old_tau_s is not None and ring.new_tau_s is not None
    assert ring.old_tau_s > ring.new_tau_s
    assert ring.tau_s == ring.old_tau_s
    assert 0.4 < ring.old_tau_s < 1.0  # the loop's slowest mode: 0.68 s (spectral radius)
    assert ring.settle_s() == pytest.approx(SETTLE_TIME_CONSTANTS * ring.old_tau_s)
    # from rest (the first point of a tuning) only the new point counts
    assert ring_down(20.5, None, measured).tau_s == ring.new_tau_s


def test_the_prior_factor_follows_the_forecast_gain_margin_towards_the_edge():
    # throttle P = 2.1 (GM 2.3 dB) -> P = 2.6, forecast 0.55 dB: |1 + L| at the crossing 3.8x smaller
    factor = ring_prior_factor(2.33, 0.55)
    assert factor == pytest.approx((1 - 10 ** (-2.33 / 20)) / (1 - 10 ** (-0.55 / 20)))
    assert 3.5 < factor < 4.0
    assert ring_prior_factor(5.9, 2.8) == PRIOR_FACTOR      # a step that gains less than 2x: the floor
    assert ring_prior_factor(2.33, None) == PRIOR_FACTOR    # no forecast
    assert ring_prior_factor(None, 0.5) == PRIOR_FACTOR     # no previous gain margin
    assert ring_prior_factor(2.33, -1.0) == MAX_PRIOR_FACTOR  # forecast past the edge: capped
    omega = throttle_truth(2.6).omega_pc_rad_s
    previous = points_around(2.1, omega)
    assert ring_time_constant_s(omega, [], previous, prior_factor=factor) == pytest.approx(
        factor / PRIOR_FACTOR * ring_time_constant_s(omega, [], previous))


def test_a_point_beside_the_mode_rings_as_long_as_one_at_it():
    """The least damped mode rings after any switch near it, and the frequency-axis bound
    is tightest at the pole: a point 0.1 octave beside the crossing (the throttle's -180 deg
    triple) gets the time constant found at the previous tuning's point there."""
    truth = throttle_truth(2.6)
    omega = truth.omega_pc_rad_s
    previous = points_around(2.6, omega, octaves=(-0.1, 0.0, 0.1))
    beside = omega * 2 ** 0.1
    at_the_pole = ring_time_constant_s(omega, [], previous)
    assert ring_time_constant_s(beside, [], previous) == pytest.approx(at_the_pole)
    assert at_the_pole >= 0.6 * PRIOR_FACTOR * mode_time_constant_s(2.6)


def test_one_own_point_beside_the_frequency_does_not_stand_for_the_loop_there():
    """After the first point of the triple (0.1 octave above the crossing), the second (0.1
    below) took |1 + L| from the first, 5x the pole's, and a third of the P = 2.6 dry runs
    tripped the growth watchdog on its build-up; the previous tuning's points count there."""
    omega = throttle_truth(2.6).omega_pc_rad_s
    previous = points_around(2.1, omega, octaves=(-0.1, 0.0, 0.1))
    first = [point_of(omega * 2 ** 0.1, loop_of(2.6)(omega * 2 ** 0.1))]
    below = omega * 2 ** -0.1
    assert ring_time_constant_s(below, first, previous) >= ring_time_constant_s(below, [], previous)


def test_a_re_measure_a_hair_away_is_merged_not_differentiated():
    """Two points 0.01 octave apart (P = 0.2's 0 dB refine and its re-measure) differ by
    their noise: a slope between them made the next tuning wait 35 s there."""
    loop = loop_of(0.2)
    omega = 1.45
    points = [point_of(w, loop(w)) for w in (1.0, 1.81)]
    twin = [point_of(omega, loop(omega) * 1.01), point_of(omega * 2 ** 0.01, loop(omega * 2 ** 0.01) / 1.01)]
    single = ring_time_constant_s(omega, [], [*points, point_of(omega, loop(omega))])
    merged = ring_time_constant_s(omega, [], [*points, *twin])
    assert merged == pytest.approx(single, rel=0.1)
