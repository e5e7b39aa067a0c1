"""The coverage of an interval reported when a sequential stop rule fires.

An adaptive point stops at the first period count ``N`` whose CI half-widths (times
the upper-bound factor of ``stop_confidence``) meet the targets. The half-width is
``t s_N / sqrt(N)``, with ``s_N`` the per-period scatter; stopping when it first dips
under the target selects points whose ``s_N`` happens to be low, so the reported
interval covers less than its level (``benchmarks/settling.py``: 0.89-0.92 at the
0.25 s and 0.5 s periods, where points stop after 8-14 periods; 0.70 for the points
that stopped after 4-7). This is the optional-stopping bias of a sequential fixed-width
interval (Chow and Robbins), not a fault of the variance estimate: the same intervals
over a fixed number of periods cover 93-96 %.

Model (the per-period scatter's own): per period, each of the ``nu`` pooled
components (``nu = 2`` when ln|L| and arg L are pooled, else 1) has i.i.d. Gaussian
error ``sigma``. Then the mean and the sum of squares ``W_K = sigma^2 chi2(nu (K - 1))``
are independent at every ``K`` (Helmert), ``W`` is a random walk with ``chi2(nu)``
increments, and the stop rule depends on the path of ``W`` only. So, with
``dof_K = nu (K - 1)``,

    coverage(c) = sum_K E[ 1{N = K} (2 Phi(c t_K sqrt(W_K / dof_K)) - 1) ],

computed exactly (up to a grid) by propagating the density of ``W`` over the looks and
removing what stops at each. :func:`selection_factor` returns the ``c`` for which it
equals the level. The target over ``sigma`` is unknown; it is plugged in as the one for
which the rule, at the mean scatter, stops after the ``N`` periods observed. With 4-60
periods and ``stop_confidence`` 0.8, over true stopping points from 3 to 100 periods,
this plug-in gives 94.6-95.3 % (``nu = 2``) and 94.0-95.2 % (``nu = 1``), against
93.3-95.0 % and 91.9-94.9 % uncorrected; the shortfall left is largest for points
that stop after 8-14 periods (``tests/test_estimation_sequential.py`` checks 16 and 20).

Not corrected here: the per-period scatter's own bias under noise coloured within the
band 0-2w that one period's window spans (closed-loop noise peaking near the
oscillator frequency): at fixed period counts the intervals cover 93.5-94.5 % there
(0.25 s and 1.5 s cases of ``benchmarks/settling.py``, 1000-2000 segments); it also
breaks the independence of mean and scatter that the model above rests on, so the
stopped points lose more (0.25 s: 0.921 / 0.931 against 0.950 / 0.955 for the same
per-period estimates in shuffled order). :mod:`benchctl.estimation.serialcorr`
widens the reported interval for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy import fft, optimize, special

from benchctl.estimation.types import Interval, PointEstimate

_GRID_STEP = 0.05
"""Grid step of ``W`` in units of ``sigma^2`` (a chi2 of 6 dof spans about 0-20)."""
_TAIL_SIGMAS = 10.0
_OPEN_LAST_FACTOR = 3
"""Without a period limit, the looks are followed to this many times the stop (plus
``_OPEN_LAST_EXTRA``): the rule stops later than that with negligible probability."""
_OPEN_LAST_EXTRA = 10
_MAX_FACTOR = 4.0
"""The widest a selection correction goes."""
_SUPREMUM_SLACK = 0.002
"""Where the coverage levels off below the level: the factor that comes this close to it."""


@dataclass(frozen=True)
class StopRule:
    """The stop rule of an adaptive point (see ``settling.PointTracker``).

    Attributes
    ----------
    dof_per_period : int
        Degrees of freedom each period adds to the scatter: 2 pooled, 1 otherwise.
    first_look : int
        Fewest periods at which the rule may stop.
    last_look : int or None
        Most periods (the point then ends unsettled); ``None`` for no limit.
    confidence : float or None
        The rule's ``stop_confidence`` (the half-width's upper bound at this
        confidence must meet the target), ``None`` for the half-width itself.
    level : float
        Confidence level of the interval, 0.95.
    """

    dof_per_period: int
    first_look: int
    last_look: int | None
    confidence: float | None
    level: float = 0.95


def bound_factor(dof: float, confidence: float | None) -> float:
    """Upper bound at ``confidence`` of ``sigma / s`` for ``s^2`` with ``dof`` dof
    (chi-square law), ``sqrt(dof / chi2_dof(1 - confidence))``; 1 for ``None``."""
    if confidence is None:
        return 1.0
    dof = max(float(dof), 1.0)
    return math.sqrt(dof / float(special.chdtri(dof, confidence)))


def selection_factor(rule: StopRule, periods: int) -> float:
    """Factor on the CI half-widths of a point the rule stopped after ``periods``.

    Parameters
    ----------
    rule : StopRule
        The stop rule.
    periods : int
        Periods measured when it fired.

    Returns
    -------
    float
        ``c >= 1`` such that ``estimate +/- c * half_width`` covers with probability
        ``rule.level`` under the model of the module docstring; 1 when the rule cannot
        select (a stop at its only look).
    """
    periods = int(periods)
    if periods < 2 or rule.dof_per_period < 1:
        return 1.0
    last = (rule.last_look if rule.last_look is not None
            else _OPEN_LAST_FACTOR * periods + _OPEN_LAST_EXTRA)
    last = max(last, periods)
    first = max(rule.first_look, 2)
    if last <= first:
        return 1.0
    return _factor(int(rule.dof_per_period), first, int(last), rule.confidence,
                   float(rule.level), periods)


def widen_for_selection(est: PointEstimate, *, first_look: int, last_look: int | None,
                        confidence: float | None) -> PointEstimate:
    """``est``, stopped by the adaptive rule, with its intervals widened for the selection.

    Parameters
    ----------
    est : PointEstimate
        The point when the rule fired (its CI half-widths met the targets).
    first_look : int
        Fewest periods at which the rule may stop.
    last_look : int or None
        ``max_periods``.
    confidence : float or None
        ``stop_confidence``.

    Returns
    -------
    PointEstimate
        Intervals times :func:`selection_factor` (``ci_dof / (periods - 1)`` dof per
        period: 2 pooled, 1 not), ``ci_selection_factor`` set and a note in ``reason``.
        Unchanged for the white-noise interval (many dof per period: next to no
        selection) and where the factor is 1.
    """
    used = est.periods_used
    if used < 2 or est.gain_db_ci is None or est.phase_deg_ci is None:
        return est
    per_period = 1.0 if est.ci_dof is None else est.ci_dof / (used - 1)
    if per_period > 2.0 + 1e-9:
        return est
    rule = StopRule(dof_per_period=2 if per_period > 1.5 else 1, first_look=first_look,
                    last_look=last_look, confidence=confidence)
    factor = selection_factor(rule, used)
    if factor <= 1.0:
        return est
    half_g = factor * est.gain_ci_half_width_db
    half_p = factor * est.phase_ci_half_width_deg
    note = f"CI x{factor:.3f} for the stop rule's selection"
    return replace(est, gain_db_ci=Interval(est.gain_db - half_g, est.gain_db + half_g),
                   phase_deg_ci=Interval(est.phase_deg - half_p, est.phase_deg + half_p),
                   ci_selection_factor=factor,
                   reason=note if not est.reason else f"{est.reason}; {note}")


@lru_cache(maxsize=1024)
def _factor(nu: int, first: int, last: int, confidence: float | None, level: float,
            periods: int) -> float:
    p = 0.5 + 0.5 * level
    # the target over sigma for which the rule, at the mean scatter, stops at `periods`
    dof_n = nu * (periods - 1)
    r2 = (bound_factor(dof_n, confidence) * float(special.stdtrit(dof_n, p))) ** 2 / periods
    stops = _stopped_mass(nu, first, last, confidence, p, r2)

    def covered(c: float, dof: int, t: float, w: np.ndarray, mass: np.ndarray) -> float:
        return float(np.sum(mass * (2.0 * special.ndtr(c * t * np.sqrt(w / dof)) - 1.0)))

    # a point that reaches the last look ends unsettled and keeps its interval
    unsettled = covered(1.0, *stops[-1])

    def coverage(c: float) -> float:
        return unsettled + sum(covered(c, *look) for look in stops[:-1])

    if coverage(1.0) >= level:
        return 1.0
    # A stop at a look with very few dof (1 dof per period, first look at 2 periods: the
    # loose points of an auto plan) can select a scatter near 0, which no factor widens:
    # the coverage then levels off below ``level``. Widen as far as it helps (to within
    # _SUPREMUM_SLACK of what any factor reaches), never past _MAX_FACTOR.
    target = min(level, coverage(_MAX_FACTOR) - _SUPREMUM_SLACK)
    if coverage(1.0) >= target:
        return 1.0
    return float(optimize.brentq(lambda c: coverage(c) - target, 1.0, _MAX_FACTOR, xtol=1e-4))


def convolve_full(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The full linear convolution of two real 1-D arrays through the FFT.

    The computation of ``scipy.signal.fftconvolve(a, b)`` (real FFTs of the next fast
    length, then cut), result for result (tests/test_estimation_sequential.py), without
    importing :mod:`scipy.signal`: that import (it pulls in :mod:`scipy.stats`) was a
    second of a dry run's start-up.
    """
    shape = a.size + b.size - 1
    n = fft.next_fast_len(shape, True)
    spectrum = fft.rfftn(a, (n,), axes=(0,)) * fft.rfftn(b, (n,), axes=(0,))
    return fft.irfftn(spectrum, (n,), axes=(0,))[:shape]


def _stopped_mass(nu: int, first: int, last: int, confidence: float | None, p: float,
                  r2: float) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
    """Per look from ``first`` to ``last``: (dof, t quantile, W grid, probability mass
    of stopping there at each W) for the target ``d^2 / sigma^2 = r2``; the grid is cut
    where the stop region ends."""
    dof_max = nu * (last - 1)
    w_max = dof_max + _TAIL_SIGMAS * math.sqrt(2.0 * dof_max) + 10.0
    size = int(math.ceil(w_max / _GRID_STEP)) + 1
    w = np.arange(size) * _GRID_STEP
    # chi2(nu) increment as masses on the grid points (each point holds +/- half a step)
    edges = np.concatenate(([0.0], (np.arange(size) + 0.5) * _GRID_STEP))
    kernel = np.diff(special.chdtr(nu, edges))
    mass = np.zeros(size)
    mass[0] = 1.0                      # one period: no scatter yet
    out = []
    for n in range(2, last + 1):
        mass = np.maximum(convolve_full(mass, kernel)[:size], 0.0)
        if n < first:
            continue
        dof = nu * (n - 1)
        t = float(special.stdtrit(dof, p))
        if n < last:
            bound = dof * n * r2 / (bound_factor(dof, confidence) * t) ** 2
            # share of each point's +/- half step below the bound (the region's edge
            # to second order)
            share = np.clip((bound - w) / _GRID_STEP + 0.5, 0.0, 1.0)
        else:
            share = np.ones(size)
        end = int(np.count_nonzero(share))       # the stop region is a prefix of the grid
        stopped = mass[:end] * share[:end]
        out.append((dof, t, w[:end], stopped))
        mass[:end] -= stopped
    return out
