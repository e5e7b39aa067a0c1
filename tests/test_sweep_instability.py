"""The instability detector against the simulated ECU (in-process, no XCP) and synthetic data."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from instability_support import (
    LOOP_GAIN,
    P_GAIN,
    SEQUENCE_CASES,
    Stage,
    landing,
    plan_sweep,
    run_scenario,
    run_sequence_case,
    sim_config,
    transients,
)

from benchctl.errors import InputError
from benchctl.sweep.instability import (
    InstabilityConfig,
    InstabilityDetector,
    quiet_verdict,
)
from benchctl.sweep.oscillation import analyse_window

LOOP_STABLE = {LOOP_GAIN: 2.5}  # GM 2.1 dB, PM 23 deg: lightly damped
LOOP_UNSTABLE = {LOOP_GAIN: 3.64}  # 1.2 dB past the edge (K = 3.17)
THR_STABLE = {P_GAIN: 2.1}  # the last tuning of static-waves-2
THR_EDGE = {P_GAIN: 2.6}  # GM 0.6 dB, stable


# -- the unstable tuning lands: trips, soon, before Ch grew 10x ------------------------
@pytest.mark.parametrize(
    ("model", "stable", "unstable", "period_s", "bound_s"),
    [
        ("loop", LOOP_STABLE, LOOP_UNSTABLE, None, 2.0),  # the quiet check after the last point
        ("loop", LOOP_STABLE, LOOP_UNSTABLE, 5.0, 2.0),
        ("loop", LOOP_STABLE, LOOP_UNSTABLE, 4.18879, 2.0),
        ("loop", LOOP_STABLE, LOOP_UNSTABLE, 0.5, 1.0),
        ("loop", LOOP_STABLE, LOOP_UNSTABLE, 0.3, 1.0),
        ("loop", LOOP_STABLE, LOOP_UNSTABLE, 0.2, 1.0),
        ("throttle", THR_STABLE, {P_GAIN: 3.4}, None, 2.0),
        ("throttle", THR_STABLE, {P_GAIN: 3.2}, None, 2.0),
        ("throttle", THR_STABLE, {P_GAIN: 3.4}, 4.0, 2.0),
        ("throttle", THR_STABLE, {P_GAIN: 3.4}, 0.4, 2.0),
        ("throttle", THR_STABLE, {P_GAIN: 3.2}, 0.5, 2.0),
        ("throttle", THR_STABLE, {P_GAIN: 3.2}, 0.25, 2.0),
        # P = 3.0 grows at only 0.37/s (linearised): from the noise, slower
        ("throttle", THR_STABLE, {P_GAIN: 3.0}, 0.5, 2.0),
        ("throttle", THR_STABLE, {P_GAIN: 3.0}, 5.0, 7.0),
    ],
)
def test_unstable_tuning_trips(model, stable, unstable, period_s, bound_s):
    config, stages = landing(model, stable, unstable, period_s, after_s=bound_s + 1.0)
    run = run_scenario(config, stages)
    assert run.trip is not None, "no trip"
    assert run.time_to_trip_s <= bound_s
    assert run.growth <= 10.0
    assert run.trip.reason.startswith("instability: Ch oscillates at ")
    assert run.trip.omega_rad_s is not None and 14.0 < run.trip.omega_rad_s < 36.0  # the loop's own
    cfg = InstabilityConfig()
    if run.trip.excitation_omega_rad_s is not None:
        assert run.trip.ratio >= cfg.ratio_trip
    else:  # oscillator off: a clear line growing or persisting, or ratio_hard against the ringing
        assert "growing" in run.trip.reason or "not decaying" in run.trip.reason or run.trip.ratio >= cfg.ratio_hard


# -- no false trip ---------------------------------------------------------------------
SW2_PERIODS = (5.0, 4.0, 0.5, 0.4, 0.3, 0.25, 0.23, 0.2)
EXAMPLE_PERIODS = (5.0, 0.5, 0.4, 0.3, 0.25, 0.2)


@pytest.mark.parametrize(
    ("name", "config", "stages"),
    [
        ("static-waves-2 P=1.4, 2.0, 2.1", sim_config("throttle", {P_GAIN: 1.4}),
         plan_sweep([{P_GAIN: p} for p in (1.4, 2.0, 2.1)], SW2_PERIODS, min_dwell_s=2.5, dwell_periods=1.5)),
        ("example-plan amplitudes", sim_config("throttle", {P_GAIN: 0.8}),
         plan_sweep([{P_GAIN: 0.8, "tVcAesCt_Z_ThrCtrlDEst": 0.0}, {P_GAIN: 1.2, "tVcAesCt_Z_ThrCtrlDEst": 0.1}],
                    EXAMPLE_PERIODS, amplitude=[2.0, 2.0, 1.5, 1.5, 1.0, 1.0], min_dwell_s=2.5, dwell_periods=1.5)),
        ("throttle P=2.1 -> 2.6 (GM 0.6 dB)", sim_config("throttle", THR_STABLE),
         plan_sweep([THR_STABLE, THR_EDGE], SW2_PERIODS, min_dwell_s=2.5, dwell_periods=1.5)),
        ("throttle P=2.6 switch transients", sim_config("throttle", THR_EDGE), transients()),
        ("loop K=1, 2, 2.5 (PM 23 deg)", sim_config("loop", {LOOP_GAIN: 1.0}),
         plan_sweep([{LOOP_GAIN: 1.0}, {LOOP_GAIN: 2.0}, LOOP_STABLE], (4.18879, 0.5, 0.3, 0.25, 0.2),
                    min_dwell_s=2.5, dwell_periods=1.5)),
        ("loop K=2.6 (PM 20 deg) switch transients", sim_config("loop", {LOOP_GAIN: 2.6}), transients()),
        ("loop K=2.6 amplitude 3", sim_config("loop", {LOOP_GAIN: 2.6}), transients(amplitude=3.0)),
    ],
)
def test_no_false_trip(name, config, stages):
    run = run_scenario(config, stages)
    assert run.trip is None, f"{name}: {run.trip.reason}"


@pytest.mark.parametrize("period_s", [None, 5.0, 0.3])
def test_stable_tuning_near_the_edge_lands_without_trip(period_s):
    """Throttle P = 2.6 (GM 0.6 dB) after P = 2.1: its resonance rings, the oscillator explains it."""
    config, stages = landing("throttle", THR_STABLE, THR_EDGE, period_s, after_s=8.0)
    assert run_scenario(config, stages).trip is None


def test_limit_cycle_entrained_by_the_oscillator_trips_when_it_moves_on():
    """P = 3.2 locked to an oscillator at the loop's own frequency (0.3 s): caught at the next point."""
    config, stages = landing("throttle", THR_STABLE, {P_GAIN: 3.2}, 0.3, after_s=4.0)
    run = run_scenario(config, [*stages, Stage(6.0, period_s=0.25)])
    assert run.trip is not None
    assert run.trip.t_s - run.landed_s > 4.0
    assert run.trip.excitation_omega_rad_s == pytest.approx(2.0 * math.pi / 0.25)


# -- the sweep's own sequence (Sweep._run_sweep): write, quiet check, points, rest ------------
PROPOSED_REST_S = 0.25  # the rest between tunings proposed for the engine (its rest is stop.quiet_s today)


@pytest.mark.parametrize(
    ("case", "rest_s", "bound_s"),
    [
        ("loop K=1 -> 3.63 (1.2 dB past the edge)", PROPOSED_REST_S, 1.2),
        ("throttle P=2.1 -> 3.0", PROPOSED_REST_S, 2.0),
        ("throttle P=2.1 -> 3.2", PROPOSED_REST_S, 1.2),
        ("throttle P=2.1 -> 3.4", PROPOSED_REST_S, 1.2),
        ("loop K=1 -> 3.63 (1.2 dB past the edge)", 0.0, 1.2),
        ("throttle P=2.1 -> 3.2", 0.0, 1.2),
        # the engine today: the rest lets the ringing die, the unstable mode starts from the
        # noise, and the quiet growth rule sees it once it stands out
        ("loop K=1 -> 3.63 (1.2 dB past the edge)", 2.0, 4.0),
    ],
)
@pytest.mark.parametrize("seed", [0, 1])
def test_sweep_sequence_unstable_tuning_trips(case, rest_s, bound_s, seed):
    run = run_sequence_case(SEQUENCE_CASES[case], seed, rest_s=rest_s, last_s=bound_s + 0.5)
    assert run.trip is not None, "no trip"
    assert run.time_to_trip_s <= bound_s
    assert run.growth_excited <= 10.0 or rest_s == 0.0  # no rest: the loop's K step scales the ringing 3.6x
    assert 14.0 < run.trip.omega_rad_s < 36.0


@pytest.mark.parametrize("rest_s", [PROPOSED_REST_S])  # the engine's rest without a kick (stop.kick_periods: 0)
@pytest.mark.parametrize("case", [name for name, c in SEQUENCE_CASES.items() if not c.unstable])
def test_sweep_sequence_stable_tuning_never_trips(case, rest_s):
    run = run_sequence_case(SEQUENCE_CASES[case], 2, rest_s=rest_s, last_s=None)
    assert run.trip is None, f"{case}: {run.trip.reason}"


# the engine's default: the kick before every later tuning write (benchctl.sweep.kick)
@pytest.mark.parametrize("case", [name for name, c in SEQUENCE_CASES.items() if c.unstable])
@pytest.mark.parametrize("seed", [0, 7])  # seed 7: without the kick P = 3.0 was missed in 6 s, P = 3.2 took 5.35 s
def test_kicked_unstable_tuning_trips_from_the_write_in_under_2_s(case, seed):
    run = run_sequence_case(SEQUENCE_CASES[case], seed, rest_s=0.0, last_s=2.5, kick=True)
    assert run.trip is not None, "no trip"
    assert run.time_to_trip_s <= 1.7
    assert run.growth_excited <= 10.0
    assert 14.0 < run.trip.omega_rad_s < 36.0


@pytest.mark.parametrize("case", [name for name, c in SEQUENCE_CASES.items() if not c.unstable])
def test_kicked_stable_tuning_never_trips(case):
    run = run_sequence_case(SEQUENCE_CASES[case], 3, rest_s=0.0, last_s=None, kick=True)
    assert run.trip is None, f"{case}: {run.trip.reason}"


def _feed_quiet(detector: InstabilityDetector, t0: float, duration_s: float, signal) -> object:
    rng = np.random.default_rng(11)
    trip = None
    for k in range(int(round(duration_s / 0.05))):
        t = t0 + (k * 5 + np.arange(1, 6)) * 0.01
        trip = trip or detector.feed(t, t, signal(t) + rng.normal(0.0, 0.01, t.size))
    return trip


@pytest.mark.parametrize(
    ("rate_per_s", "trips"),
    [(0.4, "growing"), (0.0, "not decaying"), (-0.3, None)],
)
def test_quiet_rules_on_a_line_with_the_oscillator_off(rate_per_s, trips):
    """After a quiet baseline of noise, a tuning write; then a 20 rad/s line at 7x its baseline
    (under ratio_hard: a line at 8x or more trips once three whole windows show it)."""
    detector = InstabilityDetector()
    detector.tuning_written(0.0)
    assert _feed_quiet(detector, 0.0, 2.0, lambda t: 0.0 * t) is None
    detector.commit_baseline()
    detector.tuning_written(2.0)
    trip = _feed_quiet(detector, 2.0, 3.0, lambda t: 0.04 * np.exp(rate_per_s * (t - 2.0)) * np.sin(20.0 * t))
    if trips is None:
        assert trip is None
    else:
        assert trip is not None and trips in trip.reason and "with the oscillator off" in trip.reason
        assert trip.t_s - 2.0 <= 2.1
        assert trip.omega_rad_s == pytest.approx(20.0, abs=1.5)


# -- the window numerics -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("omega_osc", "omega_self", "amp_self"),
    [(1.2566, 21.0, 0.3), (6.283, 25.0, 0.05), (31.4, 18.0, 0.5), (None, 22.0, 0.2)],
)
def test_window_finds_the_line_the_oscillator_does_not_explain(omega_osc, omega_self, amp_self):
    rng = np.random.default_rng(3)
    t = 100.0 + np.arange(100) * 0.01
    forced = 0.0 if omega_osc is None else 2.0 * np.sin(omega_osc * t + 0.4)
    ch = 19.0 + 0.3 * (t - t[0]) + forced + amp_self * np.sin(omega_self * t) + rng.normal(0, 0.01, t.size)
    a = analyse_window(t, ch, omega_osc)
    assert a.unexplained_amplitude == pytest.approx(amp_self, rel=0.15)
    assert a.unexplained_omega_rad_s == pytest.approx(omega_self, abs=1.0)


def test_window_with_only_the_forced_response_and_noise_is_quiet():
    rng = np.random.default_rng(4)
    t = np.arange(100) * 0.01
    ch = 3.0 * np.sin(20.94 * t) + 0.6 * np.sin(2 * 20.94 * t + 1.0) + rng.normal(0, 0.02, t.size)
    a = analyse_window(t, ch, 20.94)
    assert a.unexplained_amplitude < 0.02
    assert a.explained_amplitude > 2.5


# -- the API ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"),
    [("window_s", 0.0), ("min_window_s", 2.0), ("ratio_trip", 1.0), ("ratio_hard", 2.0),
     ("harmonics", 0), ("growth_span_s", 5.0), ("baseline_quantile", 0.0), ("quiet_span_s", 0.1),
     ("quiet_window_s", 2.0), ("quiet_omega_tolerance", 1.0), ("quiet_min_cycles", 0.5)],
)
def test_config_rejects_bad_values(field, value):
    with pytest.raises(InputError, match=f"stop.instability.{field}"):
        InstabilityConfig(**{field: value})


def test_quiet_verdict_pass_fail_and_cut_short():
    detector = InstabilityDetector(InstabilityConfig())
    rng = np.random.default_rng(5)
    detector.tuning_written(0.0)
    for k in range(40):
        t = (k * 5 + np.arange(1, 6)) * 0.01
        assert detector.feed(t, np.zeros(5), rng.normal(0, 0.02, 5)) is None
    status = detector.status()
    passed = quiet_verdict(status, None, 2.0, 2.0)
    assert passed.passed and passed.duration_s == 2.0 and passed.ch_pp > 0.0
    short = quiet_verdict(status, None, 1.2, 2.0)
    assert not short.passed and "cut short" in short.reason
    config, stages = landing("loop", LOOP_STABLE, LOOP_UNSTABLE, None, after_s=2.0)
    run = run_scenario(config, stages)
    failed = quiet_verdict(run.detector.status(), run.trip, run.time_to_trip_s, 2.0)
    assert not failed.passed and failed.reason.startswith("quiet check failed after ")
    for result in (passed, short, failed):
        json.dumps(result.to_dict(), allow_nan=False)
    json.dumps(run.trip.to_dict(), allow_nan=False)
    json.dumps(InstabilityDetector().status().to_dict(), allow_nan=False)


def test_non_finite_samples_and_empty_blocks_are_ignored():
    detector = InstabilityDetector()
    assert detector.feed(np.empty(0), np.empty(0), np.empty(0)) is None
    t = np.arange(1, 201) * 0.01
    ch = np.where(np.arange(200) % 17 == 0, np.nan, 0.01 * np.sin(3.0 * t))
    assert detector.feed(t, ch, ch) is None
    assert 2.0 - InstabilityConfig().hop_s <= detector.status().t_s <= 2.0  # a window every hop_s


def test_a_long_block_is_analysed_every_hop():
    """A dry run's DAQ blocks hold about 0.9 s: the trip comes at the same ECU time."""
    rng = np.random.default_rng(12)
    t = np.arange(1, 501) * 0.01
    ch = 0.04 * np.exp(0.6 * np.maximum(t - 2.0, 0.0)) * np.sin(20.0 * t) * (t > 2.0) + rng.normal(0, 0.01, t.size)
    trips = []
    for block in (5, 90):
        detector = InstabilityDetector()
        detector.tuning_written(0.0)
        trip, written = None, False
        for i in range(0, t.size, block):
            if not written and t[min(i + block, t.size) - 1] > 2.0:
                detector.commit_baseline()  # the noise before 2 s is the quiet baseline
                detector.tuning_written(2.0)
                written = True
            trip = trip or detector.feed(t[i:i + block], ch[i:i + block], ch[i:i + block])
        trips.append(trip)
    assert trips[0] is not None and "growing" in trips[0].reason
    assert trips[1] is not None and trips[1].t_s == pytest.approx(trips[0].t_s, abs=InstabilityConfig().hop_s)
