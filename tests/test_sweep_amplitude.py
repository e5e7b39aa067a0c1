"""AmplitudeController: the oscillator amplitude per point keeps the response inside its limit."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from point_support import point_of
from throttle_loops import loop_of, throttle_truth

from benchctl.plan.model import AmplitudeRange, ResponseLimit, SettleConfig
from benchctl.sweep.amplitude import MIN_PHASE_DRIFT_DEG, PRIOR_FACTOR, AmplitudeController, sector_response_bound
from benchctl.sweep.planner import ResponseObservation
from benchctl.sweep.planner_auto import AdaptivePlanner, PlacementSettings
from benchctl.sweep.rehearsal import MeasurementModel, rehearse

MODEL = MeasurementModel(SettleConfig(min_periods=4))


def controller(signal="hw", lo=0.1, hi=2.0, start=0.5, limit=3.0, floor=None) -> AmplitudeController:
    return AmplitudeController(AmplitudeRange(lo, hi, start), ResponseLimit(signal, limit, floor))


def test_nothing_measured_gives_the_start_amplitude():
    choice = controller().choose(10.0, [])
    assert (choice.amplitude, choice.limited_by) == (0.5, "start")


@pytest.mark.parametrize("signal, response, expected", [
    ("hw", -0.8 + 0j, 1.5 * 0.2),               # |1 + L| = 0.2: Hw = 5 osc, aim at 1.5
    ("hw", 2.0 + 0j, 2.0),                       # |1 + L| = 3: 4.5 wanted, range max 2
    ("ch", -0.5 + 0j, 1.5 * 0.5 / 0.5),          # Ch = |L| / |1 + L| osc
    ("hw", -0.99 + 0j, 0.1),                     # range min, response over its limit
])
def test_amplitude_puts_the_response_at_its_target(signal, response, expected):
    points = [point_of(w, response) for w in (9.0, 11.0)]  # not measured at 10: predicted
    choice = controller(signal).choose(10.0, points)
    assert choice.amplitude == pytest.approx(expected)
    if expected == 0.1:
        assert "predicted over its limit" in choice.limited_by


def test_noise_floor_raises_the_target():
    points = [point_of(w, 0.5 + 0j) for w in (9.0, 11.0)]
    choice = controller(limit=3.0, floor=2.0, hi=5.0).choose(10.0, points)
    assert choice.limited_by == "noise floor" and choice.predicted_response == pytest.approx(2.0)


def test_a_distant_prediction_never_raises_the_amplitude_above_start():
    points = [point_of(1.0, 5.0 + 0j)]  # 3.3 octaves away: Hw = osc / 6 there
    assert controller().choose(10.0, points).amplitude == 0.5
    risky = [point_of(1.0, -0.9 + 0j)]  # but it may lower it
    assert controller().choose(10.0, risky).amplitude == pytest.approx(0.15)


def test_the_previous_tuning_is_taken_pessimistically_until_this_one_measures_near():
    previous = [point_of(w, -0.6 + 0j) for w in (9.0, 11.0)]  # |1 + L| = 0.4
    first = controller().choose(10.0, [], previous)
    assert first.amplitude == pytest.approx(1.5 * 0.4 / PRIOR_FACTOR)
    here = [point_of(w, -0.6 + 0j) for w in (9.0, 11.0)]  # near, not a close pair (see below)
    assert controller().choose(10.0, here, previous).amplitude == pytest.approx(1.5 * 0.4)
    far = [point_of(2.0, -0.6 + 0j)]  # this tuning's nearest point is 2.3 octaves away
    assert controller().choose(10.0, far, previous).amplitude == pytest.approx(1.5 * 0.4 / PRIOR_FACTOR)


@pytest.mark.parametrize("signal, response, expected", [
    ("hw", -0.1 + 0j, 1.5 * (1 - 0.2)),      # 2 |1 / (1 + L)| = 2.22; a loop twice as strong: 1.25
    ("hw", 0.1 + 0j, 1.5 * (1 - 0.2)),       # whatever the phase: 1.82 against 1.25
    ("hw", -0.6 + 0j, 1.5 * 0.4 / 2.0),      # twice as strong could be unstable: 2 |1 / (1 + L)|
    ("ch", -0.1 + 0j, 1.5 * 0.9 / (2 * 0.1)),  # Ch: 2 |L / (1 + L)| = 0.222 < 0.2 / 0.8
])
def test_the_previous_tuning_far_from_the_edge_is_bounded_by_a_loop_twice_as_strong(signal, response, expected):
    previous = [point_of(w, response) for w in (9.0, 11.0)]
    choice = controller(signal, hi=10.0).choose(10.0, [], previous)
    assert choice.amplitude == pytest.approx(expected)


def test_a_re_measure_at_a_measured_frequency_or_inside_a_close_pair_keeps_half_the_headroom():
    measured = [point_of(w, -0.1 + 0j) for w in (5.25, 5.5, 5.78)]  # Hw = 1.11 osc
    again = controller(hi=5.0).choose(5.5, measured)
    assert again.predicted_response == pytest.approx(0.75 * 3.0)   # 2.25 of the 3.0 limit
    between = controller(hi=5.0).choose(5.64, measured)             # between two 0.07 octave apart
    assert between.predicted_response == pytest.approx(0.75 * 3.0)
    wide = [point_of(w, -0.1 + 0j) for w in (5.0, 6.0)]               # 0.26 octave apart
    predicted = controller(hi=5.0).choose(5.5, wide)
    assert predicted.predicted_response == pytest.approx(0.5 * 3.0)
    assert again.amplitude == pytest.approx(1.5 * predicted.amplitude, rel=0.01)


def test_a_recorded_signal_is_limited_through_its_observed_ratio_to_hw():
    ctl = controller(signal="Angle", limit=8.0)
    points = [point_of(w, -0.5 + 0j) for w in (9.0, 11.0)]   # |1 + L| = 0.5
    assert ctl.choose(10.0, points).limited_by == "start"  # r unknown yet
    ctl.observe(ResponseObservation(omega_rad_s=10.0, amplitude=0.5, excursion=3.0, hw_amplitude=1.0))
    # the angle moves 3 per unit of Hw; Hw = 2 osc: aim at 4 -> osc = 4 / 6
    assert ctl.choose(10.0, points).amplitude == pytest.approx(4.0 / 6.0)


def test_hw_stays_under_its_limit_near_the_edge_on_the_throttle_loop():
    """P = 2.6 after P = 2.1 (gain margins 0.58 and 2.47 dB, modulus margins 0.064 and
    0.25): Hw = osc / |1 + L| reaches 15.6 osc near 20 rad/s. With the controller every
    point's true |Hw| stays under 3 % and the gain margin is read within 0.3 dB; a fixed
    amplitude of 1 % would drive Hw to 15 %."""
    truth = throttle_truth(2.6)
    assert 1.0 / truth.modulus_margin > 15.0
    ctl = controller(lo=0.05, hi=2.0, start=0.5, limit=3.0)
    planner = AdaptivePlanner(PlacementSettings(band_rad_s=(1.0, 35.0)), ctl)
    runs = rehearse(planner, [loop_of(2.1), loop_of(2.6)], MODEL, seed=0)
    edge = runs[1]
    assert max(edge.hw_amplitudes) <= 3.0, edge.hw_amplitudes
    assert abs(edge.margins.gm_db - truth.gm_db) <= 0.3
    sensitivity = [h / p.amplitude for p, h in zip(edge.planned, edge.hw_amplitudes)]  # 1 / |1 + L|
    near = [p.amplitude for p, k in zip(edge.planned, sensitivity) if k > 2.0]
    away = [p.amplitude for p, k in zip(edge.planned, sensitivity) if k < 1.0]
    assert near and away and max(near) < 0.6 * min(away)  # it drops near the edge only
    assert max(sensitivity) > 3.0  # at a fixed amplitude of 1 % these points would break the limit


@pytest.mark.parametrize("loop", [cmath.rect(1.04, math.radians(-104)), cmath.rect(0.3, math.radians(-170)),
                                  cmath.rect(0.7, math.radians(150)), cmath.rect(2.0, math.radians(-60)),
                                  cmath.rect(0.1, math.radians(20))])
@pytest.mark.parametrize("half_angle_deg", [0.0, 5.0, 20.0, 60.0])
@pytest.mark.parametrize("signal", ["hw", "ch"])
def test_the_sector_bound_is_the_largest_response_of_any_loop_in_the_sector(loop, half_angle_deg, signal):
    """Closed form against a dense search over |z| in [|L| / 2, 2 |L|], arg z within the angle."""
    r = np.exp(np.linspace(math.log(abs(loop) / 2), math.log(abs(loop) * 2), 601))
    theta = cmath.phase(loop) + np.radians(np.linspace(-half_angle_deg, half_angle_deg, 601))
    z = r[None, :] * np.exp(1j * theta[:, None])
    searched = float(np.max((1.0 if signal == "hw" else np.abs(z)) / np.abs(1.0 + z)))
    bound = sector_response_bound(loop, 2.0, half_angle_deg, signal)
    if math.isinf(bound):  # the sector holds -1: the search comes arbitrarily close
        assert searched > 100.0
    else:
        assert bound >= searched * (1 - 1e-9) and bound == pytest.approx(searched, rel=2e-3)


NEAR_0_DB = cmath.rect(1.04, math.radians(-104))  # a later throttle tuning at its 0 dB pair (1.33 rad/s)


def test_two_earlier_tunings_bound_how_far_the_loop_moved_near_0_db():
    """Near 0 dB the loop-gain bound says nothing (|L| = 1): from the previous tuning alone the
    amplitude assumes twice its response. A step of 3 deg and 4 % between the two tunings before
    bounds this one's L to 2x / 10 deg of the previous one's: the worst loop of that sector is
    what the target is aimed at, 1.47x the amplitude."""
    previous = [point_of(w, NEAR_0_DB) for w in (1.3, 1.4)]
    earlier = [point_of(w, NEAR_0_DB / 1.04 * cmath.rect(1.0, math.radians(3.0))) for w in (1.3, 1.4)]
    alone = controller(hi=5.0).choose(1.35, [], previous)
    assert alone.amplitude == pytest.approx(1.5 * abs(1 + NEAR_0_DB) / PRIOR_FACTOR)
    bounded = controller(hi=5.0).choose(1.35, [], previous, earlier)
    worst = sector_response_bound(NEAR_0_DB, 2.0, MIN_PHASE_DRIFT_DEG)
    assert bounded.amplitude == pytest.approx(1.5 / worst)
    assert bounded.amplitude > 1.4 * alone.amplitude


@pytest.mark.parametrize("earlier_loop", [
    cmath.rect(1.04, math.radians(-104 + 40)),  # a 40 deg step: 120 deg either side holds -1
    cmath.rect(1.0, math.radians(-104 + 25)),   # 25 deg: 75 deg either side comes within 1 deg of it
])
def test_a_large_step_between_the_earlier_tunings_leaves_the_previous_one_pessimistic(earlier_loop):
    previous = [point_of(w, NEAR_0_DB) for w in (1.3, 1.4)]
    earlier = [point_of(w, earlier_loop) for w in (1.3, 1.4)]
    alone = controller(hi=5.0).choose(1.35, [], previous)
    assert controller(hi=5.0).choose(1.35, [], previous, earlier).amplitude == pytest.approx(alone.amplitude)


def test_near_minus_180_deg_the_drift_bound_changes_nothing():
    """|L| = 0.8 at -180 deg: a loop twice as strong is unstable whatever the step was."""
    previous = [point_of(w, -0.8 + 0j) for w in (19.0, 21.0)]
    earlier = [point_of(w, -0.78 + 0j) for w in (19.0, 21.0)]
    alone = controller().choose(20.0, [], previous)
    assert controller().choose(20.0, [], previous, earlier).amplitude == pytest.approx(alone.amplitude)


def test_the_drift_bound_needs_both_earlier_tunings_measured_near():
    previous = [point_of(w, NEAR_0_DB) for w in (1.3, 1.4)]
    far = [point_of(w, NEAR_0_DB) for w in (18.0, 21.0)]  # 3.7 octaves away
    alone = controller(hi=5.0).choose(1.35, [], previous)
    assert controller(hi=5.0).choose(1.35, [], previous, far).amplitude == pytest.approx(alone.amplitude)


def test_later_throttle_tunings_run_their_0_db_pair_nearer_the_target_and_never_over_it(monkeypatch):
    """P = 1.2, 1.4, 2.0, 2.1 after P = 0.2 and 0.4: the planner hands the tuning before the
    previous one to the controller. The points it raises run at a true Hw under the target
    (1.5 % of the 3 % limit); the 0 dB pair (1.3-2.1 rad/s, 0.65-0.78 % of the 1.5 % aimed
    at without) higher by as much as the last step allows: 1.4x and more at P = 1.2 and 2.0,
    1.2x at P = 2.1 (after 1.4 -> 2.0, the pair's L moved more), not at P = 1.4, whose last
    step (0.4 -> 1.2, P tripled) leaves a sector that holds the pair's response; the -180 deg
    points are left alone."""
    loops = [loop_of(p) for p in (0.2, 0.4, 1.2, 1.4, 2.0, 2.1)]

    def run():
        ctl = AmplitudeController(AmplitudeRange(0.25, 2.0, 1.0), ResponseLimit("hw", 3.0, None))
        return rehearse(AdaptivePlanner(PlacementSettings(band_rad_s=(1.0, 35.0)), ctl), loops, MODEL, seed=0)

    with_drift = run()
    monkeypatch.setattr(AmplitudeController, "_drift_bound", lambda self, *args: math.inf)
    without = run()
    assert [p.amplitude for r in with_drift[:2] for p in r.planned] == [
        p.amplitude for r in without[:2] for p in r.planned]  # no tuning before the previous one
    ratios = []
    for a, b in zip(with_drift[2:], without[2:]):
        pair_with, pair_without = [], []
        for pa, ha, pb, hb in zip(a.planned, a.hw_amplitudes, b.planned, b.hw_amplitudes):
            if abs(pa.omega_rad_s / pb.omega_rad_s - 1) > 0.01:
                break  # the plans part
            if pa.omega_rad_s > 15.0:
                assert pa.amplitude == pytest.approx(pb.amplitude)
            if pa.amplitude != pytest.approx(pb.amplitude, rel=0.02):
                assert hb < ha <= 1.5 * 1.001, (pa.omega_rad_s, ha, hb)
            if pa.omega_rad_s < 2.2:
                pair_with.append(ha)
                pair_without.append(hb)
        assert len(pair_with) >= 2, (pair_with, pair_without)
        ratios.append(sum(pair_with) / sum(pair_without))
    p12, p14, p20, p21 = ratios
    assert min(p12, p20) >= 1.4 and p21 >= 1.2 and p14 == pytest.approx(1.0, abs=0.05), ratios
