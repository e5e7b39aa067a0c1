"""Planners against synthetic loops: the simulated throttle loop's exact response (and a
python-control loop) measured with seeded noise by :mod:`benchctl.sweep.rehearsal`."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from throttle_loops import THESIS_P, THESIS_PERIODS_S, loop_of, throttle_truth

from benchctl.plan import load_plan
from benchctl.plan.model import FrequencyPlan, SettleConfig
from benchctl.sweep.planner import ROLES, PlannedPoint, StaticPlanner, make_planner
from benchctl.sweep.planner_auto import AdaptivePlanner, PlacementSettings
from benchctl.sweep.rehearsal import MeasurementModel, measure, rehearse

MODEL = MeasurementModel(SettleConfig(min_periods=4))
FIXED = MeasurementModel(SettleConfig(mode="fixed", settle_periods=3, measure_periods=20))
BAND = (1.0, 35.0)
LOOPS = [loop_of(p) for p in THESIS_P]
SEEDS = (0, 1, 2)


def _auto(**changes) -> AdaptivePlanner:
    return AdaptivePlanner(PlacementSettings(band_rad_s=BAND, **changes))


def _refined(periods=THESIS_PERIODS_S, **changes) -> AdaptivePlanner:
    return AdaptivePlanner(PlacementSettings(plan_periods_s=periods, plan_amplitudes=(1.0,) * len(periods),
                                             **changes))


def _static(periods=THESIS_PERIODS_S) -> StaticPlanner:
    return StaticPlanner(FrequencyPlan(periods_s=periods, amplitudes=(1.0,) * len(periods)))


def _bracket_octaves(omegas, omega_x):
    """Octaves between the measured frequencies either side of a true crossing."""
    below = [w for w in omegas if w <= omega_x]
    above = [w for w in omegas if w >= omega_x]
    if not below or not above:
        return math.inf
    return math.log2(min(above) / max(below))


def test_static_planner_gives_the_plans_points_in_order():
    planner = _static()
    planner.start_tuning(0, None)
    measured = []
    seen = []
    while (point := planner.next_point(measured)) is not None:
        assert planner.next_point(measured) == point          # asking twice changes nothing
        seen.append(point)
        measured.append(measure(point, LOOPS[0](point.omega_rad_s), MODEL, np.random.default_rng(0))[0])
    assert [p.period_s for p in seen] == list(THESIS_PERIODS_S)
    assert all(p.role == "plan" and not p.added and p.amplitude == 1.0 and p.ci_gain_db is None for p in seen)


def test_make_planner_picks_the_planner_the_plan_asks_for():
    static = load_plan("configs/static-waves-2-fixed.yaml")  # fixed mode: refine off by default
    assert isinstance(make_planner(static), StaticPlanner)
    refined = make_planner(load_plan("configs/static-waves-2.yaml"))
    assert isinstance(refined, AdaptivePlanner) and not refined.auto
    auto = make_planner(load_plan("configs/static-waves-2-auto.yaml"))
    assert isinstance(auto, AdaptivePlanner) and auto.auto and auto.amplitude is not None
    assert auto.settings.band_rad_s == (1.0, 35.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_auto_reads_every_tunings_margins_within_targets(seed):
    """Every tuning of static-waves-2, P = 0.2 included (its -180 deg crossing at 5.5 rad/s
    lies in the thesis's 3-octave gap): GM within 0.5 dB, PM within 2 deg of the truth, each
    reported crossing bracketed within 0.5 octave."""
    runs = rehearse(_auto(), LOOPS, MODEL, seed=seed)
    for p_gain, run in zip(THESIS_P, runs):
        truth = throttle_truth(p_gain)
        m = run.margins
        assert m.gm_db is not None and m.pm_deg is not None, (p_gain, m.notes)
        assert abs(m.gm_db - truth.gm_db) <= 0.5, (p_gain, m.gm_db, truth.gm_db)
        assert abs(m.pm_deg - truth.pm_deg) <= 2.0, (p_gain, m.pm_deg, truth.pm_deg)
        omegas = [p.omega_rad_s for p in run.points]
        assert _bracket_octaves(omegas, truth.omega_pc_rad_s) <= 0.5
        assert _bracket_octaves(omegas, truth.omega_gc_rad_s) <= 0.5
        assert all(BAND[0] - 1e-9 <= w <= BAND[1] + 1e-9 for w in omegas)
        assert len(run.points) <= 20 and all(p.role in ROLES and p.added for p in run.planned)


def test_auto_brackets_every_crossing_in_the_band_at_p_0_2():
    run = rehearse(_auto(), LOOPS[:1], MODEL, seed=0)[0]
    omegas = [p.omega_rad_s for p in run.points]
    truth = throttle_truth(0.2)
    in_band = [w for w in truth.phase_crossings_rad_s + truth.gain_crossings_rad_s if BAND[0] <= w <= BAND[1]]
    assert len(in_band) == 4  # 0 dB at 1.45; -180 deg at 5.52, 9.08 and 20.4 rad/s
    for omega_x in in_band:
        assert _bracket_octaves(omegas, omega_x) <= 0.5, omega_x


def test_auto_costs_less_bench_time_than_the_fixed_protocol_and_later_tunings_skip_the_coarse_pass():
    auto = rehearse(_auto(), LOOPS, MODEL, seed=0)
    fixed = rehearse(_static(), LOOPS, FIXED, seed=0)
    auto_s, fixed_s = sum(r.bench_time_s for r in auto), sum(r.bench_time_s for r in fixed)
    assert auto_s <= 0.5 * fixed_s, (auto_s, fixed_s)
    # the coarse pass, its band's end (1 rad/s) replaced by a point just beyond the 0 dB
    # crossing its two lowest points approach (benchctl.sweep.coarse_end)
    assert [p.role for p in auto[0].planned][:7] == ["coarse"] * 6 + ["bracket"]
    assert "instead of the band's end" in auto[0].planned[6].reason
    for run in auto[2:]:  # P = 0.4 re-searched the crossing P = 0.2 had and P = 0.4 has not
        assert "coarse" not in {p.role for p in run.planned}
        assert len(run.planned) <= 8 and run.bench_time_s < auto[0].bench_time_s


@pytest.mark.parametrize("seed", SEEDS)
def test_a_carried_crossing_that_is_gone_is_not_searched_for_beyond_its_pair(seed):
    """P = 0.2's phase dips through -180 deg at 5.5 rad/s; at P = 0.4 the dip stops near
    -155 deg. The pair around 5.5 rad/s reads 22-36 deg higher than P = 0.2 there, and the
    line through it would reach -180 deg near 3.3 rad/s, where P = 0.2 read -154 deg: the
    crossing is gone, not moved, so neither an extension point nor the coarse pass looks
    for it, and P = 0.6 does not fill 1.9-6 rad/s for it either (P = 0.4's pair found it
    gone). The gap rules still leave no 1.5 octaves unmeasured where P = 0.2 came near a
    crossing, and every margin is right."""
    runs = rehearse(_auto(), LOOPS[:3], MODEL, seed=seed)
    p04 = runs[1]
    reasons = [p.reason for p in p04.planned]
    assert not any("moved: extend the pair" in r or "is not bracketed" in r for r in reasons), reasons
    assert any(r.startswith("bracket the previous tuning's -180 deg crossing near 5.") for r in reasons)
    omegas = sorted(p.omega_rad_s for p in p04.points)
    between = [w for w in omegas if 5.0 <= w <= 21.0]
    assert all(math.log2(b / a) <= 1.5 for a, b in zip(between[:-1], between[1:])), between
    assert not any(2.0 < p.omega_rad_s < 4.8 for p in runs[2].planned), [(p.omega_rad_s, p.reason)
                                                                         for p in runs[2].planned]
    for p_gain, run in zip(THESIS_P[:3], runs):
        truth = throttle_truth(p_gain)
        assert abs(run.margins.gm_db - truth.gm_db) <= 0.5 and abs(run.margins.pm_deg - truth.pm_deg) <= 2.0


@pytest.mark.parametrize("seed", range(6))
def test_a_crossing_that_moved_just_past_its_pairs_end_is_bracketed_by_the_extension(seed):
    """P = 0.4 -> 1.2 (P tripled): the 0 dB crossing moves from 1.45 to 1.35 rad/s, and the
    pair's near end reads about 0 dB, on the wrong side by a hair. The line through the
    pair reaches 0 dB right at that end; the extension goes the pair's own offset beyond
    it (it was placed next to the end, too close to measure, and the phase margin of P =
    1.2 and of every later tuning was lost in 7 of 12 seeded runs)."""
    gains = (0.2, 0.4, 1.2, 1.4)
    runs = rehearse(_auto(), [loop_of(p) for p in gains], MODEL, seed=seed)
    for p_gain, run in zip(gains, runs):
        truth = throttle_truth(p_gain)
        assert run.margins.pm_bracketed and abs(run.margins.pm_deg - truth.pm_deg) <= 2.0, (p_gain, run.margins)
        assert abs(run.margins.gm_db - truth.gm_db) <= 0.5


def test_a_crossing_one_tuning_did_not_find_is_looked_for_where_an_earlier_tuning_had_it():
    """P = 0.4, then the same loop at half the gain (|L| under 1 across the band: no 0 dB
    crossing, its phase margin not measured), then P = 0.4 again: the third tuning
    brackets the 0 dB crossing at 1.45 rad/s where the first had it (it never looked
    there: the gap rules accept 1-4.4 rad/s unmeasured, and it reported no phase margin)."""
    base = loop_of(0.4)
    loops = [base, lambda omega: 0.5 * base(omega), base]
    for seed in SEEDS:
        runs = rehearse(_auto(), loops, MODEL, seed=seed)
        assert not runs[1].margins.pm_bracketed
        third = runs[2]
        assert any(p.reason.startswith("bracket an earlier tuning's 0 dB crossing") for p in third.planned)
        assert third.margins.pm_bracketed and abs(third.margins.pm_deg - throttle_truth(0.4).pm_deg) <= 2.0


def _delay_loop(delay_s: float, gain: float = 2.3, pole_rad_s: float = 10.0):
    """``K e^(-s T) / (s (1 + s / a)^2)``: its -180 deg crossing moves up as ``T`` shrinks."""
    return lambda omega: gain * np.exp(-1j * omega * delay_s) / (1j * omega * (1 + 1j * omega / pole_rad_s) ** 2)


def _exact_margins(loop) -> tuple[float, float, float]:
    """Gain margin (dB), phase margin (deg) and the -180 deg crossing (rad/s) in the band."""
    omega = np.geomspace(BAND[0], BAND[1], 200_000)
    response = np.array([loop(w) for w in omega])
    phase = np.unwrap(np.angle(response))
    gain_db = 20 * np.log10(np.abs(response))
    i_pc = int(np.argmax(phase <= -np.pi))
    i_gc = int(np.argmax(gain_db <= 0.0))
    return float(-gain_db[i_pc]), float(180.0 + np.degrees(phase[i_gc])), float(omega[i_pc])


def test_a_carried_crossing_that_moved_out_of_its_pair_is_followed():
    """Delay 0.1 s -> 0.01 s: the -180 deg crossing moves from 5.6 to 9.1 rad/s (0.7
    octave), and the pair around 5.6 rad/s lies 25-30 deg above -180 deg. The line through
    it points at 9.8 rad/s, where the previous tuning read -235 deg (the other side): the
    crossing moved, it is searched for (here by the coarse pass: the 0 dB pair's far end
    lies within an octave, which counts as the one extension) and bracketed and read."""
    loops = [_delay_loop(0.1), _delay_loop(0.01)]
    for seed in SEEDS:
        runs = rehearse(_auto(), loops, MODEL, seed=seed)
        assert any("moved: extend the pair" in p.reason or "is not bracketed" in p.reason
                   for p in runs[1].planned), [(p.omega_rad_s, p.reason) for p in runs[1].planned]
        margins = runs[1].margins
        assert margins.gm_bracketed and margins.gm_bracket_octaves <= 0.5
        assert abs(math.log2(margins.omega_pc_rad_s / _exact_margins(loops[1])[2])) <= 0.05
        for loop, run in zip(loops, runs):
            gm_db, pm_deg, _ = _exact_margins(loop)
            assert run.margins.gm_db is not None and abs(run.margins.gm_db - gm_db) <= 0.5, (run.margins, gm_db)
            assert abs(run.margins.pm_deg - pm_deg) <= 2.0


def test_static_thesis_plan_misses_the_p_0_2_crossing_and_refine_finds_it():
    truth = throttle_truth(0.2)
    static = rehearse(_static(), LOOPS[:1], MODEL, seed=0)[0].margins
    assert static.gm_db - truth.gm_db > 5.0  # 25.3 dB against 19.2: the crossing at 5.5 is unseen
    assert any("octaves apart" in note for note in static.notes)
    run = rehearse(_refined(), LOOPS[:1], MODEL, seed=0)[0]
    assert [p.period_s for p in run.planned[:8]] == list(THESIS_PERIODS_S)
    assert all(p.role == "plan" and not p.added for p in run.planned[:8])
    added = run.planned[8:]
    assert added and all(p.added for p in added)
    assert any(p.role == "gap" for p in added)
    assert abs(run.margins.gm_db - truth.gm_db) <= 0.5
    assert _bracket_octaves([p.omega_rad_s for p in run.points], truth.omega_pc_rad_s) <= 0.5


def test_refine_adds_a_point_inside_a_wide_bracket():
    """0.4 s and 0.25 s bracket the -180 deg crossing at 20.3 rad/s 0.68 octave wide."""
    periods = (5.0, 4.0, 0.5, 0.4, 0.25, 0.2)
    run = rehearse(_refined(periods), [loop_of(1.0)], MODEL, seed=0)[0]
    added = run.planned[len(periods):]
    assert added and 15.7 < added[0].omega_rad_s < 25.1
    refine = [i for i, p in enumerate(run.planned) if p.added and p.role == "refine"]
    # the plan's targets, tightened near the crossing by the settle rule: the critical CI target
    assert refine and all(run.planned[i].ci_gain_db is None for i in refine)
    assert all(run.points[i].gain_ci_half_width_db <= 0.25 + 1e-9 for i in refine)
    truth = throttle_truth(1.0)
    assert _bracket_octaves([p.omega_rad_s for p in run.points], truth.omega_pc_rad_s) <= 0.5
    assert abs(run.margins.gm_db - truth.gm_db) <= 0.5


def test_refine_resolves_a_phase_step_the_unwrapping_cannot():
    """From 12.6 to 31.4 rad/s the phase falls by 208 deg: unwrapped between two points
    it looks like a rise of 152 deg and the -180 deg crossing at 20.3 rad/s is unseen."""
    periods = (5.0, 4.0, 0.5, 0.2)
    static = rehearse(_static(periods), [loop_of(1.0)], MODEL, seed=0)[0].margins
    assert static.gm_db is None or abs(static.gm_db - throttle_truth(1.0).gm_db) > 1.0
    run = rehearse(_refined(periods), [loop_of(1.0)], MODEL, seed=0)[0]
    steps = [p for p in run.planned if "phase changes by more than 90 deg" in p.reason]
    assert steps and 12.6 < steps[0].omega_rad_s < 31.4
    assert abs(run.margins.gm_db - throttle_truth(1.0).gm_db) <= 0.5


def test_refine_adds_nothing_where_the_plan_already_brackets_and_respects_max_added():
    dense = tuple(2 * math.pi / w for w in np.geomspace(1.0, 35.0, 40))
    run = rehearse(_refined(dense), [loop_of(1.0)], MODEL, seed=0)[0]
    assert len(run.planned) == len(dense)
    capped = rehearse(_refined(max_added=1), LOOPS[:1], MODEL, seed=0)[0]
    assert len(capped.planned) == len(THESIS_PERIODS_S) + 1


def test_coarse_and_gap_points_are_measured_loosely():
    run = rehearse(_auto(), LOOPS[:1], MODEL, seed=0)[0]
    coarse = [p for p in run.planned if p.role == "coarse"]
    assert coarse and all(p.ci_gain_db == 1.0 and p.ci_phase_deg == 6.0 and p.max_periods == 12 for p in coarse)
    refine = [i for i, p in enumerate(run.planned) if p.role == "refine"]
    assert refine and all(run.points[i].gain_ci_half_width_db <= 0.25 + 1e-9
                          and run.points[i].phase_ci_half_width_deg <= 1.5 + 1e-9 for i in refine)
    closer = [run.planned[i] for i in refine if "closer" in run.planned[i].reason]  # the margin's CI asked for more
    assert all(p.ci_gain_db < 0.25 or p.ci_phase_deg < 1.5 for p in closer)
    assert all(p.ci_gain_db is None for i, p in enumerate(run.planned) if i in refine and p not in closer)


def test_next_point_is_a_pure_function_of_what_was_measured():
    planner = _auto()
    planner.start_tuning(0, None)
    rng = np.random.default_rng(3)
    measured = []
    for _ in range(10):
        point = planner.next_point(measured)
        assert isinstance(point, PlannedPoint)
        assert planner.next_point(list(measured)) == point
        measured.append(measure(point, LOOPS[0](point.omega_rad_s), MODEL, rng)[0])


S = ct.tf("s")
TF_LOOPS = {  # name: (loop, band in rad/s)
    "integrator, stable": (0.8 / (S * (S + 1) * (0.5 * S + 1)), (0.1, 10.0)),
    "lag with delay": (ct.tf(*ct.pade(0.1, 4)) * 4 / ((S + 1) * (0.2 * S + 1)), (0.5, 30.0)),
}


@pytest.mark.parametrize("name", sorted(TF_LOOPS))
def test_auto_on_python_control_loops(name):
    sys, band = TF_LOOPS[name]
    gm, pm, _, _ = ct.margin(sys)

    def loop(omega):
        return complex(sys(1j * omega))

    planner = AdaptivePlanner(PlacementSettings(band_rad_s=band))
    run = rehearse(planner, [loop], MODEL, seed=0)[0]
    assert run.margins.gm_db == pytest.approx(20 * math.log10(gm), abs=0.5)
    assert run.margins.pm_deg == pytest.approx(pm, abs=2.0)


def test_a_static_plan_with_an_amplitude_range_but_no_refine_measures_only_its_own_frequencies(tmp_path):
    from plan_fixtures import BASE_PLAN, edit, write

    text = edit(BASE_PLAN, "amplitude: 1.0", "amplitude: {min: 0.2, max: 2}\n  response: {signal: hw, max: 3}\n"
                "  refine: false")
    planner = make_planner(load_plan(write(tmp_path, text)))
    assert isinstance(planner, AdaptivePlanner) and planner.amplitude is not None
    run = rehearse(planner, [loop_of(1.0)], MODEL, seed=0)[0]
    assert [p.period_s for p in run.planned] == [2.0, 0.5]
    assert run.planned[0].amplitude == 0.2  # the start: nothing measured yet


def test_a_point_read_again_is_not_a_near_miss_but_a_dip_is():
    """Two points a hundredth of an octave apart differ by their noise: the one a little
    lower is not a dip of the gain towards 0 dB (it sent P = 0.2 looking either side of a
    monotonic response for 25 s). A dip that stands out of its band is one."""
    import cmath

    from point_support import point_of

    from benchctl.sweep.placement import read_response

    def at(omega: float, gain_db: float, phase_deg: float):
        return point_of(omega, 10 ** (gain_db / 20) * cmath.exp(1j * math.radians(phase_deg)))

    monotonic = [at(1.0, 3.78, -113.0), at(1.44, 0.03, -122.0), at(1.45, 0.04, -122.4), at(1.81, -2.5, -129.0)]
    assert not [m for m in read_response(monotonic).near_misses if m.kind == "gain"]
    dip = [at(1.0, -3.0, -113.0), at(1.45, -0.5, -122.0), at(2.0, -3.0, -130.0)]
    misses = [m for m in read_response(dip).near_misses if m.kind == "gain"]
    assert len(misses) == 1 and misses[0].omega_rad_s == pytest.approx(1.45) and misses[0].distance == pytest.approx(0.5)


def _point(omega, gain_db, phase_deg, ci_gain_db, ci_phase_deg):
    from benchctl.estimation.types import Interval, PointEstimate

    return PointEstimate(period_s=2 * math.pi / omega, omega_rad_s=omega, gain=10 ** (gain_db / 20),
                         gain_db=gain_db, phase_deg=phase_deg,
                         gain_db_ci=Interval(gain_db - ci_gain_db, gain_db + ci_gain_db),
                         phase_deg_ci=Interval(phase_deg - ci_phase_deg, phase_deg + ci_phase_deg),
                         periods_used=4, samples_used=400, settled=True, t_start_s=0.0, t_end_s=1.0)


def _refined_from(rows):
    settings = PlacementSettings(refine=True, plan_periods_s=tuple(2 * math.pi / r[0] for r in rows),
                                 plan_amplitudes=(1.0,) * len(rows), ci_gain_db=0.5, ci_phase_deg=3.0,
                                 critical_ci_factor=0.5)
    planner = AdaptivePlanner(settings)
    planner.start_tuning(0, None)
    measured = []
    for row in rows:
        assert planner.next_point(measured).role == "plan"
        measured.append(_point(*row))
    return planner, measured


# a dry run's P = 0.2 around its shallow -180 deg crossing (0.4 dB per deg): 5.25 and 5.38 rad/s
# lie 0.027 and 0.009 octave from the crossing, 0.036 octave from each other
SHALLOW = [(3.27, -9.9, -154.2, 0.12, 0.8), (5.25, -18.02, -179.01, 0.129, 0.85),
           (5.38, -18.59, -180.34, 0.134, 0.89), (5.92, -20.43, -185.07, 0.25, 1.65)]


def test_a_crossing_between_two_close_points_is_re_measured_once():
    """Two points either side of the crossing, each within min_spacing of it, are not a
    re-measure: the margin's +/-0.34 dB from their CIs (0.54 added linearly) asks for one (that run reported GM
    18.44 dB against 18.94 from the describing function); once it is there, none more, even
    when the settle limits kept it wider than wanted."""
    planner, measured = _refined_from(SHALLOW)
    again = planner.next_point(measured)
    assert again is not None and "closer" in again.reason
    # CIs that bring the margin to 0.25 dB from the re-measured point alone: its gain error
    # and its phase error times the segment's 0.43 dB per deg
    ratio = (18.59 - 18.02) / (180.34 - 179.01)
    assert math.hypot(again.ci_gain_db, ratio * again.ci_phase_deg) == pytest.approx(0.25, rel=0.02)
    assert abs(math.log2(again.omega_rad_s / 5.35)) < 0.01
    measured.append(_point(again.omega_rad_s, -18.5, -180.0, 0.1, 0.6))  # limited: wider than wanted
    following = planner.next_point(measured)
    assert following is None or "closer" not in following.reason


# a dry run's P = 0.2 after its first refine point: 3.27 rad/s below, 10.7 rad/s beyond
# the phase's dip to -192 deg (which no quadratic through the four follows)
DIPPED = [(3.27, -9.9, -154.2, 0.12, 0.8), (5.25, -18.1, -177.5, 0.11, 0.7),
          (5.92, -20.6, -183.5, 0.16, 1.0), (10.7, -36.0, -115.0, 0.3, 2.0)]


def test_four_points_no_quadratic_describes_give_no_local_fit():
    """The four-point phase fit misses 5.25 and 5.92 rad/s by several deg (CIs 0.7-1.0 deg):
    its crossing (5.83 rad/s, 1.2 dB off the line) says nothing, so the bracket counts as
    not fitted and the next point goes where the line crosses (5.5 rad/s), not to 5.83.
    Without the point beyond the dip, the three left fit, and the fit is kept."""
    from benchctl.sweep.placement import read_response

    points = [_point(*row) for row in DIPPED]
    bracket = next(b for b in read_response(points).brackets if b.kind == "phase" and b.omega_rad_s < 6.0)
    assert bracket.margin_fit is None and bracket.omega_fit_rad_s is None
    three = next(b for b in read_response(points[:3]).brackets if b.kind == "phase")
    assert three.margin_fit is not None and abs(three.margin_fit - three.margin) < 0.25
    planner, measured = _refined_from(DIPPED)
    following = planner.next_point(measured)
    assert following is not None and "no local fit yet" in following.reason
    assert abs(math.log2(following.omega_rad_s / bracket.omega_rad_s)) < 0.01


def test_a_bracket_too_narrow_for_another_point_still_gets_the_margin_it_needs():
    """5.25 and 5.45 rad/s around a shallow -180 deg crossing, 0.05 octave apart, and no
    local fit (the points beyond do not lie on one quadratic with them): there is no room
    for a point inside, but the margin's +/-0.35 dB from their CIs asks for a re-measure
    at the crossing (it was left at that)."""
    rows = [(4.0, -14.5, -160.0, 0.05, 0.3), (5.25, -18.1, -177.4, 0.11, 0.7),
            (5.45, -18.9, -180.8, 0.23, 1.5), (6.5, -23.0, -182.0, 0.05, 0.3)]
    planner, measured = _refined_from(rows)
    from benchctl.sweep.placement import read_response

    bracket = next(b for b in read_response(measured).brackets if b.kind == "phase")
    assert bracket.margin_fit is None and bracket.octaves < 0.06 and bracket.margin_half_width > 0.3
    again = planner.next_point(measured)
    assert again is not None and "closer" in again.reason
    assert math.hypot(again.ci_gain_db, bracket.slope_ratio * again.ci_phase_deg) <= 0.25 + 1e-9
