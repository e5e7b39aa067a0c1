"""The sweep's live display (rich) and its plain log lines."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from rich.console import Console

from benchctl.commands._display import PlainDisplay, RichDisplay, _branch
from benchctl.estimation.types import Interval
from benchctl.plan import load_plan
from benchctl.sweep.observer import PointStatus

PLAN = Path(__file__).parent / "data" / "plans" / "loop-short.yaml"


class Point:
    def __init__(self, period_s, gain_db, phase_deg, t_end_s, settled=True):
        self.period_s, self.gain_db, self.phase_deg, self.t_end_s = period_s, gain_db, phase_deg, t_end_s
        self.gain_db_ci = Interval(gain_db - 0.1, gain_db + 0.1)
        self.phase_deg_ci = Interval(phase_deg - 1.0, phase_deg + 1.0)
        self.periods_used, self.settled, self.reason = 7, settled, "max_periods (60) reached"


class Margins:
    gm_db, gm_db_ci, pm_deg, pm_deg_ci = 4.0, Interval(3.9, 4.1), None, None
    gm_bracketed, pm_bracketed = True, False


@pytest.mark.parametrize("phase, reference, expected", [
    (164.0, None, -196.0), (-53.0, None, -53.0), (60.0, None, 60.0),
    (164.0, -150.0, -196.0), (-170.0, -300.0, -170.0), (-100.0, -400.0, -460.0),
    (10.0, -340.0, -350.0),
])
def test_branch(phase, reference, expected):
    assert _branch(phase, reference) == pytest.approx(expected)


def feed(display):
    plan = load_plan(PLAN)
    display.sweep_started(plan, 2, 5)
    display.tuning_started(0, plan.tunings[0])
    fp = plan.frequencies.points[0]
    display.point_update(PointStatus(0, 0, fp, "waiting for period", 0, None, 10.0))
    display.point_update(PointStatus(0, 0, fp, "integrating", 3, Point(1.0, -0.8, -66.0, 13.0), 10.0))
    display.point_done(0, 0, Point(1.0, -0.85, -66.7, 15.0), Margins())
    display.point_done(0, 1, Point(0.2, -11.4, 164.3, 20.0, settled=False), Margins())
    display.note("speed lowered")
    display.sweep_finished("completed", None)


def test_margins_against_thresholds():
    from benchctl.commands._display import _against_thresholds

    class Stop:
        min_gain_margin_db, min_phase_margin_deg = 4.0, 30.0

    assert _against_thresholds(Margins(), Stop()) == "BELOW: GM"  # lower bound 3.9 < 4
    Stop.min_gain_margin_db = 3.0
    assert _against_thresholds(Margins(), Stop()) == "ok"


def test_plain_display_lines():
    out = io.StringIO()
    feed(PlainDisplay(out))
    text = out.getvalue()
    assert "sweep loop-short: 2 tunings x 5 frequencies" in text
    assert "tuning 1/2 K=1: loop_gain = 1" in text
    assert "T = 1 s: waiting for period" in text and "T = 1 s: integrating" in text
    assert "phase -66.7 ±1.0 deg" in text
    assert "phase -195.7 ±1.0 deg" in text  # unwrapped along the tuning, not 164.3
    assert "NOT settled (max_periods (60) reached)" in text
    assert "GM 4.00 ±0.10 dB, PM not bracketed" in text
    assert "note: speed lowered" in text and text.rstrip().endswith("sweep completed")


def test_rich_display_renders():
    out = io.StringIO()
    feed(RichDisplay(Console(file=out, width=140, force_terminal=False)))
    text = out.getvalue()
    assert "loop-short" in text and "2/10 points" in text
    assert "K=1" in text and "4.00 ±0.10 dB" in text and "not bracketed" in text
    assert "vs thresholds" in text and "ok" in text  # GM 3.9 dB lower bound >= 1 dB
