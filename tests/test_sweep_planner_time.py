"""The auto planner's bench-time rules, against the throttle loop's exact response
(:mod:`benchctl.sweep.rehearsal`, seeded noise): later tunings measure only what the
margins are read from, points that read nothing are loose, an amplitude is held
rather than ramped over a long period, and a gap is skipped only where the previous
tuning's points, moved as this tuning was measured to move, stay far from a crossing."""

from __future__ import annotations

import cmath
import dataclasses
import math

import numpy as np
import pytest
from throttle_loops import THESIS_P, loop_of, throttle_truth

from benchctl.estimation.margins import compute_margins
from benchctl.estimation.serialcorr import mode_factor
from benchctl.plan import load_plan
from benchctl.plan.model import AmplitudeRange, ResponseLimit, SettleConfig
from benchctl.sweep.amplitude import PRIOR_FACTOR, AmplitudeController
from benchctl.sweep.placement import Bracket, clip_inside
from benchctl.sweep.planner_auto import AdaptivePlanner, PlacementSettings
from benchctl.sweep.point import point_criteria
from benchctl.sweep.rehearsal import MeasurementModel, rehearse
from benchctl.sweep.ringing import (
    MAX_PRIOR_FACTOR,
    SWITCH_FAR_OCTAVES,
    SWITCH_SKIP_PERIODS,
    discard_prior_factor,
    ring_prior_factor,
    ring_time_constant_s,
    switch_skip_s,
)

MODEL = MeasurementModel(SettleConfig(min_periods=4))
BAND = (1.0, 35.0)
LOOPS = [loop_of(p) for p in THESIS_P]


def _auto(amplitude: AmplitudeController | None = None) -> AdaptivePlanner:
    return AdaptivePlanner(PlacementSettings(band_rad_s=BAND), amplitude)


def test_later_tunings_measure_the_phase_crossing_first_with_its_fit_point_and_the_0db_pair_last():
    runs = rehearse(_auto(), LOOPS, MODEL, seed=0)
    for p_gain, run in zip(THESIS_P[3:], runs[3:]):
        periods = [p.period_s for p in run.planned]
        assert len(periods) == 5, (p_gain, [(p.role, p.omega_rad_s) for p in run.planned])
        hi, lo, centre = (p.omega_rad_s for p in run.planned[:3])
        assert lo < centre < hi and max(periods[:3]) < 1.0  # short periods first
        assert min(periods[3:]) > 3.0                         # the 0 dB pair last
        truth = throttle_truth(p_gain)
        assert lo <= truth.omega_pc_rad_s <= hi
        gains = sorted(p.omega_rad_s for p in run.planned[3:])
        assert gains[0] <= truth.omega_gc_rad_s <= gains[1]
        assert abs(run.margins.gm_db - truth.gm_db) <= 0.5 and abs(run.margins.pm_deg - truth.pm_deg) <= 2.0


def test_points_around_a_crossing_whose_margin_cannot_be_reported_take_the_loose_targets():
    """P = 0.2's -180 deg crossings at 9.1 and 20.4 rad/s lie 10 dB and more above its
    19.2 dB gain margin: they are bracketed, loosely; the one at 5.5 rad/s is read."""
    runs = rehearse(_auto(), LOOPS[:2], MODEL, seed=0)
    loose = [p for run in runs for p in run.planned
             if "cannot be the reported one" in p.reason or "reads a smaller margin" in p.reason]
    assert {p.role for p in loose} == {"bracket"}
    assert len(loose) >= 3 and all(p.ci_gain_db == 1.0 and p.ci_phase_deg == 6.0 and p.max_periods == 12
                                   for p in loose)
    read = [p for p in runs[0].planned if p.role == "refine" and 5.0 < p.omega_rad_s < 6.0]
    assert read and all(p.max_periods is None for p in read)


def test_an_amplitude_is_held_rather_than_raised_over_a_long_period():
    controller = AmplitudeController(AmplitudeRange(0.05, 2.0, 0.5), ResponseLimit("hw", 3.0))
    runs = rehearse(_auto(controller), LOOPS[:4], MODEL, seed=0)
    held = 0
    for run in runs:
        for a, b in zip(run.planned[:-1], run.planned[1:]):
            if a.period_s >= 1.5:
                assert b.amplitude <= a.amplitude + 1e-12, (a, b)
            held += "amplitude held" in b.reason
        assert max(run.hw_amplitudes) <= 3.0
    assert held >= 1


def _phase_shifted(loop, shift_deg: float):
    factor = cmath.exp(1j * math.radians(shift_deg))
    return lambda omega: loop(omega) * factor


def test_a_gap_is_skipped_only_where_the_measured_change_keeps_the_prediction_far_from_a_crossing():
    """P = 0.6 measures inside 1.5-19 rad/s (its phase there stays 45 deg and more above
    -180 deg); the same loop again skips that gap. A loop 40 deg lower in phase
    everywhere moves the prediction there within reach of -180 deg, measured at the
    gap's ends: the gap is measured (from the older tuning's points, the one before
    skipped it) and the crossings it hides are bracketed."""
    l6 = LOOPS[2]
    same = rehearse(_auto(), [*LOOPS[:3], l6, l6], MODEL, seed=0)
    assert any(p.role == "gap" for p in same[2].planned)
    assert not any(p.role == "gap" for run in same[3:] for p in run.planned)
    shifted = _phase_shifted(l6, -40.0)
    runs = rehearse(_auto(), [*LOOPS[:3], l6, shifted], MODEL, seed=0)
    assert not any(p.role == "gap" for p in runs[3].planned)
    assert not any(2.0 < p.omega_rad_s < 15.0 for p in runs[3].points)
    # measured inside: as a gap, or (its -180 deg pair at 20 rad/s reading 24 deg and more
    # beyond -180, so no fit point between them) by the refinement and near misses first
    assert sum(2.0 < p.omega_rad_s < 15.0 for p in runs[4].points) >= 3
    omegas = sorted(p.omega_rad_s for p in runs[4].points)
    grid = np.geomspace(1.6, 17.0, 2000)
    phase = np.unwrap(np.angle([shifted(w) for w in grid]))
    hidden = grid[1:][np.diff(np.floor((np.degrees(phase) + 180.0) / 360.0)) != 0]
    assert hidden.size  # the shifted loop does cross -180 deg inside the gap
    for omega_x in hidden:
        below = [w for w in omegas if w <= omega_x]
        above = [w for w in omegas if w >= omega_x]
        assert below and above and math.log2(min(above) / max(below)) <= 0.5, omega_x


def test_after_a_long_period_the_crossing_next_to_it_is_refined_before_the_sweep_leaves():
    """Over 1-32 rad/s P = 0.2's coarse pass ends at 1 rad/s (6.3 s), next to the 0 dB
    crossing at 1.45 rad/s (its point at 2 rad/s is too far above the crossing for the
    band's end to be replaced, see coarse_end): that crossing is refined there and then,
    not after the short periods."""
    run = rehearse(AdaptivePlanner(PlacementSettings(band_rad_s=(1.0, 32.0))), LOOPS[:1], MODEL, seed=0)[0]
    roles = [p.role for p in run.planned]
    assert roles[:6] == ["coarse"] * 6 and run.planned[5].period_s > 6.0
    after = run.planned[6:8]
    assert all(p.role == "refine" and "0 dB crossing" in p.reason and p.period_s > 3.0 for p in after)
    truth = throttle_truth(0.2)
    assert abs(run.margins.pm_deg - truth.pm_deg) <= 2.0 and abs(run.margins.gm_db - truth.gm_db) <= 0.5


def test_points_that_read_nothing_take_the_loose_min_periods_and_read_points_the_plans():
    # the shipped auto plan asks for 2 periods, as many as the loose points: with 4 (the
    # thesis plan's) the two kinds differ
    shipped = load_plan("configs/static-waves-2-auto.yaml")
    plan = dataclasses.replace(shipped, settle=dataclasses.replace(shipped.settle, min_periods=4))
    runs = rehearse(_auto(), LOOPS[:4], MODEL, seed=0)
    loose = read = 0
    for run in runs:
        for planned, point in zip(run.planned, run.points):
            nothing_read = (planned.role in ("coarse", "gap") or "cannot be the reported one" in planned.reason
                            or "reads a smaller margin" in planned.reason or "the far end" in planned.reason)
            criteria = point_criteria(plan, planned)
            if nothing_read:
                loose += 1
                assert planned.min_periods == 2 and criteria.min_periods == 2, planned
            else:
                read += 1
                assert planned.min_periods is None and criteria.min_periods == plan.settle.min_periods == 4
            assert point.periods_used >= criteria.min_periods
    assert loose >= 10 and read >= 10
    far = [p for run in runs[1:] for p in run.planned if "the far end" in p.reason]
    loose_factor = PlacementSettings().loose_ci_factor
    assert far and all(p.ci_gain_db == loose_factor * plan.settle.ci_gain_db
                       and p.ci_phase_deg == loose_factor * plan.settle.ci_phase_deg for p in far)


def test_the_0db_pair_reads_its_near_end_first_and_its_far_end_last_at_a_shorter_period():
    """The first long point after the short ones loses period 0 to the switch's
    transient: that is the near end, where the phase margin is read; the far end, a
    shorter period above the crossing at the loose targets, keeps its period 0."""
    settings = PlacementSettings(band_rad_s=BAND)
    runs = rehearse(_auto(), LOOPS, MODEL, seed=0)
    for p_gain, run in zip(THESIS_P[3:], runs[3:]):
        near, far = run.planned[3:5]
        assert "the far end" not in near.reason and "the far end" in far.reason
        assert near.ci_gain_db is None and far.ci_phase_deg == settings.loose_ci_factor * settings.ci_phase_deg
        assert far.period_s < near.period_s
        spread = math.log2(far.omega_rad_s / near.omega_rad_s)
        assert spread == pytest.approx(settings.far_end_octaves + settings.read_offset_octaves, abs=0.02)
        truth = throttle_truth(p_gain)
        assert near.omega_rad_s <= truth.omega_gc_rad_s <= far.omega_rad_s
        assert abs(run.margins.pm_deg - truth.pm_deg) <= 2.0


def test_the_near_end_after_the_short_periods_leaves_out_the_start_of_its_period_0():
    """The near end follows the -180 deg triple (20 rad/s, 3.9 octaves away): its
    estimate starts SWITCH_SKIP_PERIODS of its period after the switch. The far end,
    switched to from the near end (0.45 octave), and the short points start at theirs."""
    runs = rehearse(_auto(), LOOPS, MODEL, seed=0)
    plan = load_plan("configs/static-waves-2-auto.yaml")
    for run in runs[3:]:
        triple, (near, far) = run.planned[:3], run.planned[3:5]
        assert near.skip_s == pytest.approx(SWITCH_SKIP_PERIODS * near.period_s)
        assert point_criteria(plan, near).skip_s == near.skip_s and point_criteria(plan, far).skip_s == 0.0
        assert "left out" in near.reason
        assert far.skip_s is None and all(p.skip_s is None for p in triple)
    assert switch_skip_s(4.7, None, 2.0) == pytest.approx(SWITCH_SKIP_PERIODS * 4.7)  # from rest
    assert switch_skip_s(4.7, 2 * math.pi / 4.7 * 2.0 ** SWITCH_FAR_OCTAVES * 0.99, 2.0) is None
    assert switch_skip_s(4.7, 20.0, None) is None  # the transient is not modelled
    assert switch_skip_s(1.9, 20.0, 2.0) is None


def test_points_that_only_look_for_crossings_may_stop_once_clear_of_both_levels():
    """Coarse and gap points (nothing is read there) carry stop_when_clear to their settle
    criteria; the points a margin is read from, and the far end of a 0 dB pair, do not."""
    plan = load_plan("configs/static-waves-2-auto.yaml")
    runs = rehearse(_auto(), LOOPS[:3], MODEL, seed=0)
    roles = set()
    for run in runs:
        for planned in run.planned:
            looks = planned.role in ("coarse", "gap") or "loose targets" in planned.reason
            assert planned.stop_when_clear == looks, planned
            assert point_criteria(plan, planned).stop_when_clear == looks
            roles.add((planned.role, looks))
    assert {("coarse", True), ("bracket", False)} <= roles


def test_the_fit_point_of_a_carried_phase_crossing_is_skipped_when_its_pair_shows_it_gone():
    """P = 0.2's phase dips to -192 deg near 5.5-8 rad/s; P = 0.4's stays above -160
    deg there. Its pair around the carried crossing at 5.5 rad/s reads 25 deg and more
    above -180 deg: no fit point between them; the crossing at 20 rad/s, still there,
    gets its fit point and every margin is right."""
    runs = rehearse(_auto(), LOOPS[:3], MODEL, seed=0)
    carried = [p for p in runs[1].planned if p.reason.startswith("bracket the previous tuning's -180 deg crossing near 5.5")]
    assert len(carried) == 2, [(p.omega_rad_s, p.reason) for p in runs[1].planned]
    measured = {round(p.omega_rad_s, 6): p for p in runs[1].points}
    for planned in carried:
        point = measured[round(planned.omega_rad_s, 6)]
        assert math.remainder(point.phase_deg + 180.0, 360.0) > 20.0 + point.phase_ci_half_width_deg
    assert not any(p.reason.startswith("at the previous tuning's -180 deg crossing near 5.5") for p in runs[1].planned)
    assert any(p.reason.startswith("at the previous tuning's -180 deg crossing near 2") for p in runs[2].planned)
    for p_gain, run in zip(THESIS_P[:3], runs):
        truth = throttle_truth(p_gain)
        assert abs(run.margins.gm_db - truth.gm_db) <= 0.5 and abs(run.margins.pm_deg - truth.pm_deg) <= 2.0


def test_a_bracket_only_located_is_brought_within_the_limit_by_one_point():
    """P = 0.2's phase dips to -197 deg past 5.9 rad/s and rises through -180 deg near 9
    rad/s: the line through the coarse points puts the crossing next to 5.9 rad/s. Its
    margin is not the reported one, so the point inside goes where both halves are within
    max_bracket_octaves, not to the prediction (6.7 rad/s, which missed it and needed a
    second point): one point, and the crossing is bracketed within the limit."""
    settings = PlacementSettings(band_rad_s=BAND)
    for seed in (0, 1, 2):
        run = rehearse(_auto(), LOOPS[:1], MODEL, seed=seed)[0]
        inside = sorted(p.omega_rad_s for p in run.planned if 6.2 < p.omega_rad_s < 10.0)
        assert len(inside) == 1, inside
        omegas = sorted(p.omega_rad_s for p in run.points)
        below, above = max(w for w in omegas if w < 9.08), min(w for w in omegas if w > 9.08)
        assert math.log2(above / below) <= settings.max_bracket_octaves
        truth = throttle_truth(0.2)
        assert abs(run.margins.gm_db - truth.gm_db) <= 0.5 and abs(run.margins.pm_deg - truth.pm_deg) <= 2.0


def test_after_a_narrowing_point_lands_on_the_wrong_side_the_next_one_halves_the_bracket():
    """A wide bracket whose margin is read goes to the predicted crossing (a fifth of its
    width from the ends at least); once a point placed to narrow it is one of its ends
    (the prediction missed), the next goes far enough in that both halves are within
    0.9 max_bracket_octaves, as a located-only bracket's first point does."""
    planner = _auto()
    s = planner.settings
    bracket = Bracket("phase", -180.0, 5.9, 10.7, 6.1, 22.0)  # 0.86 octave
    assert planner._keep_off_ends(bracket) == 0.2
    located = planner._keep_off_ends(bracket, located_only=True)
    assert located == pytest.approx((bracket.octaves - 0.9 * s.max_bracket_octaves) / bracket.octaves)
    planner._narrowing_omegas.append(5.9)  # the low end was a narrowing point
    assert planner._keep_off_ends(bracket) == located
    omega = clip_inside(bracket.predicted_omega_rad_s, 5.9, 10.7, located)
    halves = (math.log2(omega / 5.9), math.log2(10.7 / omega))
    assert max(halves) <= 0.9 * s.max_bracket_octaves + 1e-9
    narrow = Bracket("phase", -180.0, 5.9, 7.5, 6.1, 22.0)  # within the limit: a fifth
    assert planner._keep_off_ends(narrow, located_only=True) == 0.2


def test_the_forecast_gain_margin_lengthens_the_first_points_ring_down_near_the_edge():
    """P = 2.1 -> 2.6: the forecast puts the next gain margin at about 0.55 dB, and the
    first point of the -180 deg triple waits the ring-down that margin means (the loop's
    slowest mode, about 3 s), not twice P = 2.1's; without a forecast, twice P = 2.1's."""
    previous = rehearse(_auto(), [loop_of(2.1)], MODEL, seed=0)[0].points
    with_forecast, without = _auto(), _auto()
    with_forecast.start_tuning(1, previous, predicted_gm_db=0.55)
    without.start_tuning(1, previous)
    first, plain = with_forecast.next_point([]), without.next_point([])
    assert first is not None and plain is not None and first.period_s == plain.period_s
    assert first.settle_s is not None and plain.settle_s is not None
    assert first.settle_s == pytest.approx(plain.settle_s * ring_prior_factor(
        compute_margins(previous).gm_db, 0.55) / PRIOR_FACTOR, rel=1e-6)
    assert first.settle_s > 1.5 * plain.settle_s


def test_the_forecast_s_lower_bound_scales_the_first_points_discard_but_not_the_watchdog_s_time_constant():
    """P = 2.0 -> 2.1: the forecast's lower bound (1.75 dB against P = 2.0's 2.75 dB) says the
    mode rings 1.25x longer, not twice: the first point of the -180 deg triple discards
    3 time constants of that; the time constant it hands the growth watchdog and the
    detector keeps the factor of 2 (at least), and without the bound nothing changes."""
    previous = rehearse(_auto(), [loop_of(2.0)], MODEL, seed=0)[0].points
    gm_db = compute_margins(previous).gm_db
    bounded, plain = _auto(), _auto()
    bounded.start_tuning(1, previous, predicted_gm_db=2.44, predicted_gm_lo_db=1.75)
    plain.start_tuning(1, previous, predicted_gm_db=2.44)
    first, usual = bounded.next_point([]), plain.next_point([])
    assert first is not None and usual is not None and first.period_s == usual.period_s
    assert first.ring_tau_s == usual.ring_tau_s
    factor = discard_prior_factor(gm_db, 1.75)
    assert 1.0 < factor < PRIOR_FACTOR
    assert first.settle_s == pytest.approx(usual.settle_s * factor / ring_prior_factor(gm_db, 2.44), rel=1e-6)


def test_the_discard_factor_follows_the_forecast_s_lower_bound_up_to_the_watchdog_s():
    assert discard_prior_factor(None, 1.0) == PRIOR_FACTOR == discard_prior_factor(3.0, None)
    assert discard_prior_factor(2.75, 1.75, 2.44) == pytest.approx(
        (1 - 10 ** (-2.75 / 20)) / (1 - 10 ** (-1.75 / 20)))
    assert discard_prior_factor(5.0, 8.0, 9.0) == 1.0      # predicted safer: the previous tuning's own
    assert discard_prior_factor(5.91, 1.96, 3.0) == PRIOR_FACTOR  # a big step: the watchdog's, no more
    # near the edge the bound says nothing: the watchdog's factor (throttle P = 2.1 -> 2.6)
    assert discard_prior_factor(2.36, 0.04, 0.47) == ring_prior_factor(2.36, 0.47) > PRIOR_FACTOR
    assert discard_prior_factor(2.36, -0.5, 0.47) == ring_prior_factor(2.36, 0.47) < MAX_PRIOR_FACTOR


def test_points_carry_the_mode_s_best_estimated_time_constant_to_their_intervals():
    """Each planned point carries the ring-down time constant without the prior factor
    (``noise_tau_s``, for the reported intervals) and its criteria get it. At P = 2.1 the
    -180 deg triple (20 rad/s, 0.3 s periods) sits next to the loop's least damped mode:
    its periods are correlated (mode_factor > 1.5); the 0 dB pair's 3-5 s periods are
    not (mode_factor under 1.01)."""
    plan = load_plan("configs/static-waves-2-auto.yaml")
    runs = rehearse(_auto(), LOOPS, MODEL, seed=0)
    for k, run in enumerate(runs):
        previous = list(runs[k - 1].points) if k else None
        for i, planned in enumerate(run.planned):
            expected = ring_time_constant_s(planned.omega_rad_s, list(run.points[:i]), previous,
                                            prior_factor=1.0)
            assert planned.noise_tau_s == expected
            assert point_criteria(plan, planned).noise_tau_s == expected
            if planned.ring_tau_s is not None and expected is not None:
                assert expected <= planned.ring_tau_s + 1e-12
    last = runs[-1]
    assert all(mode_factor(p.period_s, p.noise_tau_s, 4) > 1.5 for p in last.planned[:3])
    assert all(mode_factor(p.period_s, p.noise_tau_s, 2) < 1.01 for p in last.planned[3:5])


def test_a_wide_bracket_beside_a_closely_bracketed_smaller_margin_is_narrowed_at_the_loose_targets():
    """P = 0.2's phase rises back through -180 deg past 5.9 rad/s (0.85 octave between its
    coarse points), 2-3 dB above the reported crossing on the line: once the reported one
    is closely bracketed, the other is only located, at the loose targets; the gain margin
    still comes out right."""
    settings = PlacementSettings(band_rad_s=BAND)
    run = rehearse(_auto(), LOOPS[:1], MODEL, seed=0)[0]
    narrowing = [p for p in run.planned if "reads a smaller margin" in p.reason]
    assert len(narrowing) == 1
    point = narrowing[0]
    assert point.role == "bracket" and point.stop_when_clear
    assert (point.ci_gain_db, point.ci_phase_deg) == (settings.loose_ci_factor * settings.ci_gain_db,
                                                      settings.loose_ci_factor * settings.ci_phase_deg)
    # it comes after the reported crossing's own refinement, above it
    first = run.planned.index(point)
    assert any(p.role == "refine" and p.omega_rad_s < point.omega_rad_s for p in run.planned[:first])
    assert abs(run.margins.gm_db - throttle_truth(0.2).gm_db) <= 0.25
