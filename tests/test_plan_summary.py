"""summarize: bench time from the settle criteria, calibrations written, as data."""

from __future__ import annotations

import pytest

from benchctl.plan import load_plan, summarize
from benchctl.plan.model import SettleConfig
from benchctl.plan.summary import (
    AMPLITUDE_RAMP_STEPS,
    REST_BETWEEN_TUNINGS_S,
    SWITCH_TYPICAL_S,
    DurationRange,
    point_duration,
    switch_duration,
)
from plan_fixtures import BASE_PLAN, SIM_ONLY_PLAN, edit, write

# (settle criteria, period s, expected min / typical / max s)
DURATIONS = [
    (SettleConfig(mode="fixed", settle_periods=3, measure_periods=20), 0.5, (11.5, 11.5, 11.5)),
    (SettleConfig(mode="adaptive", settle_periods=3, min_periods=5, max_periods=60, max_time_s=120), 0.5,
     (4.0, 17.75, 31.5)),
    (SettleConfig(mode="adaptive", settle_periods=3, min_periods=5, max_periods=60, max_time_s=120), 5.0,
     (40.0, 80.0, 120.0)),  # max capped by max_time_s
    (SettleConfig(mode="adaptive", settle_periods=0, min_periods=10, max_periods=10, max_time_s=50), 1.0,
     (10.0, 10.0, 10.0)),
]


@pytest.mark.parametrize(("settle", "period_s", "expected"), DURATIONS)
def test_point_duration(settle, period_s, expected):
    span = point_duration(period_s, settle)
    assert (span.min_s, span.typical_s, span.max_s) == pytest.approx(expected)


def test_switch_duration_is_bounded_by_the_period_timeout():
    assert switch_duration(SettleConfig(period_timeout_s=10)) == DurationRange(0.0, SWITCH_TYPICAL_S, 10.0)
    assert switch_duration(SettleConfig(period_timeout_s=0.2)) == DurationRange(0.0, 0.2, 0.2)


def test_total_is_tunings_times_the_sum_over_frequencies(tmp_path):
    plan = load_plan(write(tmp_path, edit(BASE_PLAN, "mode: adaptive", "mode: fixed\n    measure_periods: 10\n    settle_periods: 2\n    period_timeout_s: 1")))
    summary = summarize(plan)
    per_point = [(2 + 10) * 2.0, (2 + 10) * 0.5]
    # quiet checks before and per tuning; one kick before the second tuning's write, of one
    # period at one of the plan's points (0.5 s at least, 2 s at most, the median typically)
    quiet = 2.0 * (2 + 1)
    assert (summary.overhead.kicks, summary.overhead.rests) == (1, 0)
    assert summary.overhead.kick == DurationRange(0.5, 2.0, 2.0)
    assert summary.overhead.total.min_s == pytest.approx(quiet + 0.5)
    assert summary.overhead.total.max_s == pytest.approx(quiet + 2.0)
    quiet += 2.0  # the typical kick
    assert summary.per_tuning.min_s == pytest.approx(sum(per_point) + (quiet - 2.0 + 0.5) / 2)
    assert summary.per_tuning.max_s == pytest.approx(sum(per_point) + 2 * 1.0 + quiet / 2)
    assert summary.total.typical_s == pytest.approx(2 * (sum(per_point) + 2 * SWITCH_TYPICAL_S) + quiet)
    assert summary.measurements == 4


def test_calibrations_written_with_values_in_order(tmp_path):
    summary = summarize(load_plan(write(tmp_path, BASE_PLAN)))
    rows = [(row.name, row.role, row.values) for row in summary.calibrations]
    assert rows == [
        ("Sel", "setup", (1.0,)),
        ("P", "tuning", (0.2, 1.0)),
        ("D", "tuning", (0.0, 0.0)),
        ("Per", "oscillator period", (2.0, 0.5)),
        ("Amp", "oscillator amplitude", (1.0,)),
        ("Ena", "oscillator enable", (1.0, 0.0)),
    ]
    assert all(row.restored for row in summary.calibrations)
    assert "XCP on CAN: virtual channel test" in summary.target and not summary.dry_run_only


def test_sim_only_target(tmp_path):
    summary = summarize(load_plan(write(tmp_path, SIM_ONLY_PLAN)))
    assert summary.dry_run_only and "simulator only" in summary.target


def test_refined_plan_counts_the_points_its_gaps_make_certain(tmp_path):
    """BASE_PLAN's 2 s and 0.5 s are 2 octaves apart: refine (on in adaptive mode) adds
    their geometric mean, 1 s, for sure; up to max_added points at 2 s at most."""
    plan = load_plan(write(tmp_path, BASE_PLAN))
    summary = summarize(plan)
    ex = summary.excitation
    assert ex.mode == "refined" and ex.certain_added_periods_s == pytest.approx((1.0,))
    certain = point_duration(1.0, plan.settle) + switch_duration(plan.settle)
    assert ex.added_per_tuning.typical_s == pytest.approx(certain.typical_s)
    most = (point_duration(2.0, plan.settle) + switch_duration(plan.settle)).scaled(plan.frequencies.refine.max_added)
    assert ex.added_per_tuning.max_s == pytest.approx(most.max_s)
    plain = sum((p.total for p in summary.points), DurationRange(0.0, 0.0, 0.0))
    assert summary.per_tuning.typical_s == pytest.approx(plain.typical_s + certain.typical_s
                                                         + summary.overhead.total.typical_s / 2)
    off = summarize(load_plan(write(tmp_path, edit(BASE_PLAN, "amplitude: 1.0", "amplitude: 1.0\n  refine: false"))))
    assert off.excitation.mode == "static" and off.excitation.added_per_tuning.max_s == 0.0


def test_auto_plan_estimates_its_coarse_pass_and_later_tunings(tmp_path):
    plan = load_plan(write(tmp_path, edit(BASE_PLAN, "periods_s: [2, 0.5]", "auto: {band_rad_s: [1, 16]}")))
    summary = summarize(plan)
    ex = summary.excitation
    assert ex.mode == "auto" and ex.band_rad_s == (1.0, 16.0) and not summary.points
    assert [round(p, 4) for p in ex.coarse_periods_s] == [round(2 * 3.14159265 / w, 4) for w in (16, 8, 4, 2, 1)]
    first = sum((point_duration(p, plan.settle) + switch_duration(plan.settle) for p in ex.coarse_periods_s),
                DurationRange(0.0, 0.0, 0.0))
    assert ex.first_tuning.min_s == pytest.approx(first.min_s)
    assert summary.total.min_s == pytest.approx(first.min_s + ex.added_per_tuning.min_s * (len(plan.tunings) - 1)
                                                + summary.overhead.total.min_s)


def test_the_overhead_counts_quiet_checks_rests_and_amplitude_ramps(tmp_path):
    """Two tunings: a quiet check before them and after each write, one rest between them; the
    plan's amplitude falls from 1 to 0.5 between its 2 s and 0.5 s points: a ramp over 3/4 of 2 s."""
    text = edit(BASE_PLAN, "amplitude: 1.0", "amplitudes: [1.0, 0.5]\n  refine: false")
    overhead = summarize(load_plan(write(tmp_path, edit(text, "stop:", "stop:\n  quiet_s: 1.5\n  kick_periods: 0")))).overhead
    assert (overhead.quiet_checks, overhead.quiet_s, overhead.rests, overhead.rest_s) == (3, 1.5, 1, 0.25)
    assert overhead.kicks == 0  # the kick off: the rest instead
    ramp = (AMPLITUDE_RAMP_STEPS - 1) / AMPLITUDE_RAMP_STEPS * 2.0
    assert overhead.ramps_per_tuning == DurationRange(ramp, ramp, ramp)
    assert overhead.total.typical_s == pytest.approx(3 * 1.5 + 0.25 + 2 * ramp)
    off = summarize(load_plan(write(tmp_path, edit(BASE_PLAN, "stop:", "stop:\n  quiet_s: 0")))).overhead
    assert (off.quiet_checks, off.rests, off.total.max_s) == (0, 0, 0.0)  # no quiet check, no rest either


def test_an_amplitude_range_may_ramp_every_point_but_the_first(tmp_path):
    text = edit(BASE_PLAN, "amplitude: 1.0", "amplitude: {min: 0.2, max: 2}\n  response: {signal: hw, max: 3}")
    summary = summarize(load_plan(write(tmp_path, text)))
    ramps = summary.overhead.ramps_per_tuning
    points = summary.excitation.max_points_per_tuning
    assert ramps.min_s == 0.0 and ramps.max_s == pytest.approx((points - 1) * 0.75 * 2.0)
    assert 0.0 < ramps.typical_s < ramps.max_s


def test_the_summary_uses_the_sweeps_own_constants():
    from benchctl.plan import summary
    from benchctl.sweep import engine

    assert summary.REST_BETWEEN_TUNINGS_S == engine.REST_BETWEEN_TUNINGS_S
    assert summary.AMPLITUDE_RAMP_STEPS == engine.AMPLITUDE_RAMP_STEPS
    assert summary.AMPLITUDE_STEP_REL == engine.AMPLITUDE_STEP_REL
