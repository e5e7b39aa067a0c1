"""Prediction across tunings: margins of the next tuning and the critical value."""

from __future__ import annotations

import math

import pytest

from benchctl.sweep.prediction import MarginSample, critical_value, predict, swept_calibration

P_CRIT = 2.75


def gm_db(p: float) -> float:
    """A loop scaled by P: GM = 20 log10(P_crit / P)."""
    return 20 * math.log10(P_CRIT / p)


def sample(p: float, half: float = 0.05, bias: float = 0.0) -> MarginSample:
    m = gm_db(p) + bias
    return MarginSample(p, m, m - half, m + half)


@pytest.mark.parametrize(("tunings", "expect"), [
    ([{"P": 1.0, "D": 0}, {"P": 2.0, "D": 0}], "P"),
    ([{"P": 1.0, "D": 0}, {"P": 2.0, "D": 1}], None),   # two calibrations differ
    ([{"P": 1.0}], None),                               # one tuning: nothing swept
    ([{"P": 0.0}, {"P": 1.0}], None),                   # a zero cannot be on a log axis
    ([{"P": 1.0}, {"P": 1.0, "D": 0}], None),           # different names
])
def test_swept_calibration(tunings, expect):
    assert swept_calibration(tunings) == expect


def test_one_tuning_predicts_with_the_scaling_slope_and_a_wide_interval():
    pred = predict([sample(1.0)], 2.0)
    assert pred.margin == pytest.approx(gm_db(2.0), abs=1e-6)
    assert pred.lo < gm_db(2.0) - 1.0 and pred.hi > gm_db(2.0) + 1.0  # slope uncertain: +/- 0.5
    assert predict([sample(1.0)], 2.0, gain=False) is None


@pytest.mark.parametrize("values", [[1.0, 1.4], [1.0, 1.4, 1.8, 2.2], [1.0, 1.8, 2.6]])
def test_several_tunings_predict_the_next_within_the_interval(values):
    samples = [sample(p) for p in values]
    nxt = values[-1] + (values[-1] - values[-2])
    pred = predict(samples, nxt)
    assert pred.lo <= gm_db(nxt) <= pred.hi
    assert pred.hi - pred.lo < 1.5
    crit = critical_value("P", samples)
    assert crit.value == pytest.approx(P_CRIT, rel=0.02)
    assert crit.lo < P_CRIT < crit.hi


def test_a_calibration_that_scales_the_loop_half_as_much_is_followed():
    # margin = a - 0.5 x: three tunings are enough to leave the prior behind
    samples = [MarginSample(p, 10 - 0.5 * 20 * math.log10(p), None, None) for p in (1.0, 1.5, 2.0)]
    pred = predict(samples, 3.0)
    assert pred.margin == pytest.approx(10 - 10 * math.log10(3.0), abs=0.01)


def test_no_critical_value_when_the_margin_rises_with_the_value():
    samples = [MarginSample(p, 5 + 20 * math.log10(p), None, None) for p in (1.0, 2.0, 3.0)]
    assert critical_value("P", samples) is None


def test_scatter_widens_the_interval():
    tight = [sample(p, bias=b) for p, b in ((1.0, 0), (1.4, 0), (1.8, 0))]
    scattered = [sample(p, bias=b) for p, b in ((1.0, 0.5), (1.4, -0.5), (1.8, 0.5))]
    w_tight = predict(tight, 2.2)
    w_scat = predict(scattered, 2.2)
    assert (w_scat.hi - w_scat.lo) > 3 * (w_tight.hi - w_tight.lo)


def test_a_tuning_predicted_below_the_threshold_is_not_written_even_with_a_wide_interval(tmp_path):
    # the throttle's measured margins bend near the edge (the nonlinearity lifts P = 2.6 to
    # 1.61 dB): the fit's scatter widens the bound above the threshold, the prediction is below
    from types import SimpleNamespace

    from benchctl.plan import load_plan
    from benchctl.sweep.forecast import TuningForecaster
    from tests.fake_ecu import FAKE_PLAN

    text = FAKE_PLAN.replace("  - {name: P=1, calibration: {P: 1.0}}\n",
                             "  - {name: P=1, calibration: {P: 1.0}}\n  - {name: P=1.8, calibration: {P: 1.8}}\n"
                             "  - {name: P=2.6, calibration: {P: 2.6}}\n  - {name: P=3.4, calibration: {P: 3.4}}\n")
    text = text.replace("  - {name: P=0.5, calibration: {P: 0.5}}\n", "")
    text = text.replace("min_gain_margin_db: null", "min_gain_margin_db: 0.3")
    path = tmp_path / "plan.yaml"
    path.write_text(text)
    forecaster = TuningForecaster(load_plan(path))
    for index, gm in enumerate((9.04, 3.70, 1.61)):  # measured in a dry run (safety benchmark)
        forecaster.tuning_measured(index, SimpleNamespace(gm_db=gm, gm_db_ci=(gm - 0.1, gm + 0.1),
                                                          pm_deg=60.0, pm_deg_ci=(59.0, 61.0)))
    forecast = forecaster.before(3)
    assert forecast is not None and forecast.gain is not None
    assert forecast.gain.margin < 0.3 < forecast.gain.hi  # the bound alone would let it through
    assert forecast.stop_reason is not None and forecast.stop_reason.startswith("tuning P=3.4 not written")
