"""The stop rule's selection and its correction (benchctl.estimation.sequential)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special

from benchctl.estimation import PointTracker, SettleCriteria
from benchctl.estimation.sequential import StopRule, bound_factor, convolve_full, selection_factor
from benchctl.estimation.synthetic import sine_pair

TRIALS = 20000


def _simulate_rule(nu: int, stop_periods: int, first: int = 4, last: int = 60,
                   confidence: float | None = 0.8, seed: int = 3):
    """The adaptive stop rule on i.i.d. Gaussian per-period errors (``nu`` pooled
    components, sigma 1), the target set so that the rule stops after about
    ``stop_periods``. Returns the error, raw half-width and periods of each trial."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((TRIALS, last, nu))
    k = np.arange(1, last + 1)[None, :, None]
    mean = np.cumsum(x, axis=1) / k
    ss = (np.cumsum(x * x, axis=1) - k * mean * mean).sum(axis=2)      # (trials, last)
    dof = nu * (np.arange(1, last + 1) - 1.0)
    dof[0] = 1.0
    t = special.stdtrit(dof, 0.975)
    factor = np.array([bound_factor(d, confidence) for d in dof])
    half = t * np.sqrt(ss / dof) / np.sqrt(np.arange(1, last + 1))
    n_dof = nu * (stop_periods - 1)
    target = bound_factor(n_dof, confidence) * special.stdtrit(n_dof, 0.975) / math.sqrt(
        stop_periods)
    ok = factor * half <= target
    ok[:, :first - 1] = False
    ok[:, -1] = True
    stop = np.argmax(ok, axis=1)
    rows = np.arange(TRIALS)
    return mean[rows, stop, 0], half[rows, stop], stop + 1


@pytest.mark.parametrize("nu, stop_periods", [(2, 16), (1, 20)])
def test_selection_factor_restores_the_coverage_of_stopped_intervals(nu, stop_periods):
    """Stopping on the scatter selects narrow intervals (about 93 % instead of 95 %);
    widened by the factor, they cover 95 % within 3 binomial sigma."""
    error, half, periods = _simulate_rule(nu, stop_periods)
    rule = StopRule(dof_per_period=nu, first_look=4, last_look=60, confidence=0.8)
    factors = np.array([selection_factor(rule, n) if n < 60 else 1.0 for n in periods])
    raw = np.mean(np.abs(error) <= half)
    corrected = np.mean(np.abs(error) <= factors * half)
    sigma = math.sqrt(0.95 * 0.05 / TRIALS)
    print(f"nu={nu}: raw {raw:.4f}, corrected {corrected:.4f}, median factor "
          f"{np.median(factors):.3f}")
    assert raw < 0.95 - 3 * sigma
    assert abs(corrected - 0.95) <= 3 * sigma


def test_selection_factor_is_one_where_nothing_is_selected():
    rule = StopRule(dof_per_period=2, first_look=4, last_look=60, confidence=0.8)
    assert selection_factor(rule, 1) == 1.0
    assert selection_factor(StopRule(2, 4, 4, 0.8), 4) == 1.0     # a single look
    assert 1.0 <= selection_factor(rule, 4) < selection_factor(rule, 10)
    assert selection_factor(rule, 50) < selection_factor(rule, 10)
    # no period limit: the looks are followed far enough
    assert selection_factor(StopRule(2, 4, None, 0.8), 10) == pytest.approx(
        selection_factor(StopRule(2, 4, 80, 0.8), 10), abs=2e-3)


def test_tracker_widens_a_stopped_point_by_the_factor():
    period_s = 0.25
    data = sine_pair(0.5 * np.exp(-2.0j), period_s, 60 * 25, 0.01, snr_db=10.0,
                     rng=np.random.default_rng(5))
    criteria = SettleCriteria(min_periods=4, max_periods=60, ci_gain_db=0.5,
                              ci_phase_deg=3.0)
    tracker = PointTracker(criteria)
    for i in range(0, data.t_s.size, 25):
        tracker.feed(data.t_s[i:i + 25], data.hw[i:i + 25], data.ch[i:i + 25], period_s)
        if tracker.done:
            break
    point = tracker.point()
    assert point.settled
    raw = tracker.estimator.estimate(point.first_period, point.first_period + point.periods_used)
    nu = 2 if point.ci_dof == 2 * (point.periods_used - 1) else 1
    factor = selection_factor(StopRule(nu, 4, 60, criteria.stop_confidence),
                              point.periods_used)
    assert factor > 1.01
    assert point.ci_selection_factor == pytest.approx(factor)
    assert point.gain_ci_half_width_db == pytest.approx(factor * raw.gain_ci_half_width_db)
    assert point.phase_ci_half_width_deg == pytest.approx(factor * raw.phase_ci_half_width_deg)
    assert point.gain_db == raw.gain_db and point.gain_db_ci.contains(point.gain_db)
    assert "selection" in point.reason


def test_a_whole_segment_at_once_is_not_widened():
    """Offline (one block, one look) nothing is selected: the interval is the estimate's."""
    data = sine_pair(0.5 * np.exp(-2.0j), 0.25, 30 * 25, 0.01, snr_db=10.0,
                     rng=np.random.default_rng(5))
    tracker = PointTracker(SettleCriteria(min_periods=4, max_periods=60))
    tracker.feed(data.t_s, data.hw, data.ch, 0.25)
    point = tracker.point()
    assert point.settled and point.ci_selection_factor == 1.0
    assert "selection" not in point.reason


@pytest.mark.parametrize("periods", [2, 3, 6, 30])
def test_a_rule_whose_selection_no_factor_corrects_widens_as_far_as_it_helps(periods):
    # 1 dof per period from a first look at 2 periods (an auto plan's loose points): the
    # coverage levels off below 95 % (a scatter near 0 is selected); this used to raise
    # from brentq and stop a dry run with an internal error (1 in 7 quick-start runs)
    rule = StopRule(dof_per_period=1, first_look=2, last_look=60, confidence=0.8)
    factor = selection_factor(rule, periods)
    assert 1.0 <= factor <= 4.0 and math.isfinite(factor)


@pytest.mark.parametrize(("size", "nu"), [(3, 2), (400, 2), (2001, 4), (6000, 8)])
def test_convolve_full_is_scipy_fftconvolve(size: int, nu: int) -> None:
    """The start-up saving (no scipy.signal import) changes no bit of the stopping masses."""
    from scipy import signal

    edges = np.concatenate(([0.0], (np.arange(size) + 0.5) * 0.05))
    kernel = np.diff(special.chdtr(nu, edges))
    mass = np.random.default_rng(size).random(size)
    assert np.array_equal(convolve_full(mass, kernel), signal.fftconvolve(mass, kernel))
    assert np.array_equal(convolve_full(kernel[:7], mass), signal.fftconvolve(kernel[:7], mass))
