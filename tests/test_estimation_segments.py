"""Tests of benchctl.estimation.segments, end to end on the shipped example recording."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from benchctl.estimation import (
    NoSegmentError,
    SegmentTooShortError,
    compute_margins,
    estimate_segments,
    find_segments,
    unwrap_points,
)
from benchctl.recording.readers import read_recording

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "recordings" / "closed_loop_pi.csv"
TRUTH = json.loads(EXAMPLE.with_suffix(".truth.json").read_text())


@pytest.mark.parametrize("period, expected", [
    ([0, 0, 0.5, 0.5, 0.5, 0, 0.3, 0.3, np.nan, 0.3], [(2, 5, 0.5), (6, 8, 0.3), (9, 10, 0.3)]),
    ([0.5, 0.5, 0.25, 0.25], [(0, 2, 0.5), (2, 4, 0.25)]),           # back to back
    ([0.5, 0.5 * (1 + 1e-9), 0.5], [(0, 3, 0.5)]),                 # float noise
    ([0.0, -1.0, np.nan], []),
    ([], []),
])
def test_find_segments(period, expected):
    period = np.array(period, dtype=float)
    time = np.arange(period.size) * 0.1
    segments = find_segments(time, period)
    assert [(s.start, s.stop, s.period_s) for s in segments] == expected
    for s in segments:
        assert s.t_start_s == pytest.approx(time[s.start])
        assert s.t_end_s == pytest.approx(time[s.stop - 1])


@pytest.fixture(scope="module")
def example():
    return read_recording(EXAMPLE)


@pytest.fixture(scope="module")
def default_results(example):
    return estimate_segments(example.time_s, example.hw, example.ch, example.period_s,
                             example.osc)


def test_example_points_agree_with_the_truth(default_results):
    assert [r.segment.period_s for r in default_results] == [p["period_s"]
                                                             for p in TRUTH["points"]]
    inside = from_switch = 0
    long_points = len(default_results)
    for result, truth in zip(default_results, TRUTH["points"]):
        point = result.point
        err_gain = point.gain_db - truth["gain_db"]
        err_phase = math.remainder(point.phase_deg - truth["phase_deg"], 360.0)
        assert abs(err_gain) < 2 * point.gain_ci_half_width_db
        assert abs(err_phase) < 2 * point.phase_ci_half_width_deg
        inside += point.gain_db_ci.contains(truth["gain_db"])
        inside += abs(err_phase) <= point.phase_ci_half_width_deg
        # from 2 s on the transient after each switch is modelled, not discarded
        if point.period_s >= 2.0:
            assert point.first_period == 0 or "transient" not in point.reason
            from_switch += point.first_period == 0
        else:
            assert point.first_period >= 1
            long_points -= 1
        assert point.t_start_s >= result.segment.t_start_s
        assert point.t_end_s <= result.segment.t_end_s
    assert inside >= 0.85 * 2 * len(default_results)
    assert from_switch >= 0.5 * long_points > 0


def test_example_margins_agree_with_the_truth(default_results):
    margins = compute_margins(unwrap_points([r.point for r in default_results]))
    interpolated, exact = TRUTH["margins_interpolated"], TRUTH["margins"]
    assert margins.gm_db_ci.contains(interpolated["gm_db"])
    assert margins.pm_deg_ci.contains(interpolated["pm_deg"])
    assert margins.gm_db == pytest.approx(exact["gm_db"], abs=0.3)
    assert margins.pm_deg == pytest.approx(exact["pm_deg"], abs=1.5)
    assert margins.omega_pc_rad_s == pytest.approx(exact["omega_pc_rad_s"], rel=0.02)
    assert margins.omega_gc_rad_s == pytest.approx(exact["omega_gc_rad_s"], rel=0.02)
    assert margins.modulus_margin == pytest.approx(exact["modulus_margin"], abs=0.02)


def test_example_with_the_thesis_estimator(example):
    """The baseline: close where the SNR is high; its gain is biased upward by noise at
    the highest frequencies (sum |y| counts the noise), as expected of the method."""
    results = estimate_segments(example.time_s, example.hw, example.ch, example.period_s,
                                example.osc, estimator="thesis")
    for result, truth in zip(results, TRUTH["points"]):
        point = result.point
        err_phase = math.remainder(point.phase_deg - truth["phase_deg"], 360.0)
        if truth["period_s"] >= 0.3:
            assert point.gain_db == pytest.approx(truth["gain_db"], abs=0.5)
            assert abs(err_phase) < 3.0
    assert results[-1].point.gain_db - TRUTH["points"][-1]["gain_db"] > 1.0


def test_too_short_and_missing_segments():
    t = np.arange(300) * 0.01
    period = np.zeros(300)
    period[10:200] = 0.5
    period[250:290] = 1.0    # 0.4 s at a 1 s period
    hw = np.sin(t)
    with pytest.raises(SegmentTooShortError, match="shorter than one period") as info:
        estimate_segments(t, hw, hw, period)
    assert info.value.segment.start == 250 and info.value.segment.period_s == 1.0
    with pytest.raises(NoSegmentError):
        estimate_segments(t, hw, hw, np.zeros(300))
