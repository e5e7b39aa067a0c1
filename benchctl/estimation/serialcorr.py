"""Serial correlation of the per-period contributions, and the widening it calls for.

The ``"periods"`` interval of :mod:`benchctl.estimation.sinefit` takes the variance of
the estimate from the scatter of the per-period contributions (the scores), which is
right when those are independent from period to period. In a closed loop the noise is
shaped by the loop, and a one-period window spans the band 0-2w: when the noise
spectrum is not flat there (a peak near the oscillator frequency), neighbouring
periods' contributions are correlated. Measured on the closed loop of
``benchmarks/settling.py`` (lag-1 autocorrelation of the per-period ln|L| and arg L,
60 periods, 400-1000 segments): +0.045 / +0.057 at 0.25 s, +0.055 / +0.080 at 0.5 s
with coloured process noise, about 0 with white measurement noise only, -0.04 / -0.06
at 5 s. Lag 2 and beyond are about 0. A positive lag-1 correlation ``rho`` makes the
variance of the mean ``(1 + 2 rho)`` times what the scatter says, and under the stop
rule the effect grows: replaying the same per-period estimates of the 0.25 s case in
shuffled period order lifts the stopped points' coverage from 0.921 / 0.931 to
0.950 / 0.955 (2000 segments).

The correction here is the first-order (lag-1, MA(1)) one: variances times
``1 + 2 rho K / (K - 1)``, ``rho`` the lag-1 autocorrelation of the point's own
contributions (bias-corrected for the zero sum of residual scores), floored at 0 so that
a negative estimate never narrows an interval, and used from
:data:`MIN_PERIODS_SERIAL` periods on. With ``K`` periods the estimate's standard
error is about ``1 / sqrt(K)`` (0.3 at 12 periods), far above the ``rho`` it is after:
per point it is mostly noise, and the floor makes it a widening on average under white
noise too (not in the median: half the estimates are floored). It is therefore applied
to the *reported* interval only, never to the stop decision (which it would bias
towards low estimates, and lengthen by about 20 %), like the selection factor of
:mod:`benchctl.estimation.sequential`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from benchctl.estimation.types import Interval, PointEstimate

MIN_PERIODS_SERIAL = 8
"""Fewest periods whose lag-1 autocorrelation is used (its standard error is about
``1 / sqrt(K)``: 0.35 at 8 periods; below, it would only add noise to the interval)."""

MAX_LAG1 = 0.5
"""Largest lag-1 autocorrelation used (variance at most doubled)."""


def lag1_autocorr(contributions: np.ndarray) -> np.ndarray | None:
    """Bias-corrected lag-1 autocorrelation of per-period contributions, per column.

    Parameters
    ----------
    contributions : numpy.ndarray
        Shape ``(K, m)``: per period (in time order), each quantity's share of the
        estimate's error (e.g. the scores projected on ln|L| and arg L), summing to
        about zero over the periods.

    Returns
    -------
    numpy.ndarray or None
        Shape ``(m,)``: ``(r + 1/K) / (1 - 2/K)`` with ``r = sum u_k u_{k+1} /
        sum u_k^2``, which the zero sum biases to ``rho - (1 + 2 rho) / K`` (first
        order); ``None`` with fewer than 3 periods. A column with no scatter gives 0.
    """
    u = np.asarray(contributions, dtype=float)
    if u.ndim != 2 or u.shape[0] < 3:
        return None
    k = u.shape[0]
    num = np.sum(u[1:] * u[:-1], axis=0)
    den = np.sum(u * u, axis=0)
    safe = np.where(den > 0.0, den, 1.0)
    r = np.where(den > 0.0, num / safe, -1.0 / k)
    return (r + 1.0 / k) / (1.0 - 2.0 / k)


def serial_factor(lag1: float | None, periods: int,
                  min_periods: int = MIN_PERIODS_SERIAL) -> float:
    """Factor on a CI half-width for a lag-1 autocorrelation ``lag1`` over ``periods``.

    ``sqrt(1 + 2 rho K / (K - 1))`` with ``rho = lag1`` clipped to ``[0, MAX_LAG1]``
    and ``K = periods``: the variance of the mean of ``K`` MA(1) terms over what their
    scatter (itself ``1 - 2 rho / K`` low) says, to first order in ``rho``. 1 when
    ``lag1`` is ``None`` or not finite, or with fewer than ``min_periods`` periods.
    """
    if lag1 is None or not math.isfinite(lag1) or periods < max(min_periods, 2):
        return 1.0
    rho = min(max(float(lag1), 0.0), MAX_LAG1)
    return math.sqrt(1.0 + 2.0 * rho * periods / (periods - 1.0))


def mode_factor(period_s: float, noise_tau_s: float | None, periods: int) -> float:
    """Factor on a CI half-width from the per-period scatter when the noise is shaped by a
    lightly damped mode of time constant ``noise_tau_s``.

    Near such a mode the closed loop's noise is narrow-band around it, and its slowly
    varying envelope makes the periods' contributions correlated as an AR(1) sequence,
    ``rho_k = rho ** k`` with ``rho = exp(-period_s / noise_tau_s)``. Over ``K`` periods
    the mean's variance is ``A sigma^2 / K`` with ``A = 1 + 2 sum_{k<K} (1 - k/K) rho^k``,
    while the scatter estimates ``sigma^2 (K - A) / (K - 1)``: the interval is
    ``sqrt(A (K - 1) / (K - A))`` too narrow. Unlike the lag-1 estimate of
    :func:`serial_factor`, ``rho`` comes from the loop's response (the sweep's
    :func:`~benchctl.sweep.ringing.ring_time_constant_s`), so it applies from 2 periods.
    Throttle P = 2.1 at its -180 deg crossing (20.3 rad/s, tau 0.67 s, rho 0.63): 4-period
    points covered 0.71 (gain) and 0.71 (phase), widened (2.2x) 0.955 and 0.96.

    Returns
    -------
    float
        1 without a time constant, with fewer than 2 periods or ``rho`` below 1e-3;
        at most :data:`MAX_MODE_FACTOR`.
    """
    if noise_tau_s is None or not (math.isfinite(noise_tau_s) and noise_tau_s > 0.0) or periods < 2:
        return 1.0
    rho = math.exp(-period_s / noise_tau_s)
    if rho < 1e-3:
        return 1.0
    k = np.arange(1, periods)
    a = 1.0 + 2.0 * float(np.sum((1.0 - k / periods) * rho ** k))
    if a >= periods:
        return MAX_MODE_FACTOR
    return min(math.sqrt(a * (periods - 1) / (periods - a)), MAX_MODE_FACTOR)


MAX_MODE_FACTOR = 10.0
"""Largest :func:`mode_factor` (a mode so slow that the periods are nearly one sample)."""


def widen_for_serial_correlation(est: PointEstimate, *, min_periods: int = MIN_PERIODS_SERIAL,
                                 noise_tau_s: float | None = None) -> PointEstimate:
    """``est`` with its intervals widened for the per-period contributions' correlation.

    Parameters
    ----------
    est : PointEstimate
        A final point (``ci_lag1_gain`` / ``ci_lag1_phase`` set by the estimator).
    min_periods : int
        Fewest periods for the lag-1 correction.
    noise_tau_s : float or None
        The time constant of a lightly damped mode near the point
        (:func:`mode_factor`); ``None``: none known.

    Returns
    -------
    PointEstimate
        Each of the gain and phase intervals whose method is ``"periods"`` times the
        larger of :func:`serial_factor` of its own lag-1 estimate and
        :func:`mode_factor` (about its centre), ``ci_serial_factor_gain`` / ``_phase``
        set and a note in ``reason``; ``est`` itself when both factors are 1
        (white-noise interval, too few periods, estimates at or below 0, no mode) or a
        factor was already applied.
    """
    if est.ci_serial_factor_gain != 1.0 or est.ci_serial_factor_phase != 1.0:
        return est
    methods = est.ci_method.split("/")
    gain_method, phase_method = methods[0], methods[-1]
    used = est.periods_used
    f_mode = mode_factor(est.period_s, noise_tau_s, used)
    f_gain = (max(serial_factor(est.ci_lag1_gain, used, min_periods), f_mode)
              if gain_method == "periods" else 1.0)
    f_phase = (max(serial_factor(est.ci_lag1_phase, used, min_periods), f_mode)
               if phase_method == "periods" else 1.0)
    return _widened(est, f_gain, f_phase, f_mode, noise_tau_s)


def widen_for_mode(est: PointEstimate, noise_tau_s: float | None) -> PointEstimate:
    """``est``, already final, with its ``"periods"`` intervals widened for a mode's
    correlation learnt afterwards (offline, from the whole tuning's response).

    Each component ends widened by the larger of the factor it carries
    (``ci_serial_factor_gain`` / ``_phase``) and :func:`mode_factor`, as
    :func:`widen_for_serial_correlation` with ``noise_tau_s`` would have widened it;
    ``est`` itself when the mode's factor adds nothing.
    """
    f_mode = mode_factor(est.period_s, noise_tau_s, est.periods_used)
    methods = est.ci_method.split("/")
    f_gain = max(est.ci_serial_factor_gain, f_mode) if methods[0] == "periods" else est.ci_serial_factor_gain
    f_phase = max(est.ci_serial_factor_phase, f_mode) if methods[-1] == "periods" else est.ci_serial_factor_phase
    return _widened(est, f_gain, f_phase, f_mode, noise_tau_s)


def _widened(est: PointEstimate, f_gain: float, f_phase: float, f_mode: float,
             noise_tau_s: float | None) -> PointEstimate:
    """``est`` with its intervals carrying the serial factors ``f_gain`` / ``f_phase``
    (rescaled from the ones it carries) and a note; ``est`` itself when they are its own."""
    if f_gain == est.ci_serial_factor_gain and f_phase == est.ci_serial_factor_phase:
        return est
    note = f"CI x{f_gain:.3f} (gain), x{f_phase:.3f} (phase) for serial correlation"
    if f_mode > 1.0:
        note += f" (a mode's {noise_tau_s:.2g} s time constant: x{f_mode:.3f})"
    return replace(est, gain_db_ci=_scaled(est.gain_db_ci, f_gain / est.ci_serial_factor_gain),
                   phase_deg_ci=_scaled(est.phase_deg_ci, f_phase / est.ci_serial_factor_phase),
                   ci_serial_factor_gain=f_gain, ci_serial_factor_phase=f_phase,
                   reason=note if not est.reason else f"{est.reason}; {note}")


def _scaled(interval: Interval | None, factor: float) -> Interval | None:
    """``interval`` widened ``factor`` times about its centre."""
    if interval is None or factor == 1.0:
        return interval
    centre, half = 0.5 * (interval.lo + interval.hi), factor * interval.half_width
    return Interval(centre - half, centre + half)
