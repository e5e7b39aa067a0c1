"""Split a recording's arrays into oscillator segments and estimate each one.

A segment is a run of samples whose oscillator period is the same nonzero value (0 or
NaN means the oscillator is off). Each segment is fed, whole, to a
:class:`~benchctl.estimation.settling.PointTracker`: the transient is detected as
online, and the rest of the segment is used (offline there is no reason to stop early);
``settled`` then says whether the CI targets were met.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from benchctl.errors import EstimationError
from benchctl.estimation.base import PERIOD_REL_TOL
from benchctl.estimation.settling import PointTracker, SettleCriteria
from benchctl.estimation.types import PointEstimate

OFFLINE_CRITERIA = SettleCriteria(max_periods=None, max_time_s=None)
"""Adaptive criteria for offline analysis: targets as online, no length limits."""


class SegmentTooShortError(EstimationError):
    """A segment holds less than one whole oscillator period.

    Attributes
    ----------
    segment : Segment
        The offending segment (``start`` is its first sample's index).
    """

    def __init__(self, message: str, segment: Segment) -> None:
        super().__init__(message)
        self.segment = segment


class NoSegmentError(EstimationError):
    """The oscillator is never on: no sample has a nonzero period."""


@dataclass(frozen=True)
class Segment:
    """A run of samples at one oscillator period.

    Attributes
    ----------
    start, stop : int
        Sample indices ``[start, stop)``.
    period_s : float
        The oscillator period in s.
    t_start_s, t_end_s : float
        Time of the first and the last sample, in s.
    """

    start: int
    stop: int
    period_s: float
    t_start_s: float
    t_end_s: float

    @property
    def duration_s(self) -> float:
        """Time covered, one sample interval included when there are several samples."""
        n = self.stop - self.start
        if n < 2:
            return 0.0
        return (self.t_end_s - self.t_start_s) * n / (n - 1)


@dataclass(frozen=True)
class SegmentResult:
    """One segment and its estimated point."""

    segment: Segment
    point: PointEstimate


def find_segments(time_s: np.ndarray, period_s: np.ndarray) -> list[Segment]:
    """Runs of constant nonzero oscillator period.

    Parameters
    ----------
    time_s : numpy.ndarray
        Sample times in s.
    period_s : numpy.ndarray
        Oscillator period per sample in s; 0, negative or NaN when off. Values within a
        relative 1e-6 of each other count as the same period.

    Returns
    -------
    list of Segment
        In time order.
    """
    period = np.asarray(period_s, dtype=float)
    time = np.asarray(time_s, dtype=float)
    n = period.size
    if n == 0:
        return []
    on = np.isfinite(period) & (period > 0.0)
    value = np.where(on, period, 0.0)
    change = np.ones(n, dtype=bool)
    change[1:] = (on[1:] != on[:-1]) | (np.abs(value[1:] - value[:-1])
                                        > PERIOD_REL_TOL * np.abs(value[:-1]))
    starts = np.flatnonzero(change)
    stops = np.append(starts[1:], n)
    return [Segment(int(a), int(b), float(period[a]), float(time[a]), float(time[b - 1]))
            for a, b in zip(starts, stops) if on[a]]


def estimate_segments(time_s: np.ndarray, hw: np.ndarray, ch: np.ndarray,
                      period_s: np.ndarray, osc: np.ndarray | None = None, *,
                      estimator: str = "default", criteria: SettleCriteria | None = None,
                      skip_short: bool = False,
                      **estimator_options) -> list[SegmentResult]:
    """Estimate one point per segment.

    Parameters
    ----------
    time_s, hw, ch, period_s : numpy.ndarray
        The recording's arrays (same length, time increasing).
    osc : numpy.ndarray, optional
        Oscillator output.
    estimator : {"default", "thesis"}
        Which estimator.
    criteria : SettleCriteria, optional
        Default :data:`OFFLINE_CRITERIA`.
    skip_short : bool
        Leave out segments with no whole period (e.g. a point cut by an early stop)
        instead of raising.
    **estimator_options
        Options of the estimator.

    Returns
    -------
    list of SegmentResult
        In time order.

    Raises
    ------
    NoSegmentError
        No sample with the oscillator on.
    SegmentTooShortError
        A segment holds no whole period.
    """
    criteria = OFFLINE_CRITERIA if criteria is None else criteria
    segments = find_segments(time_s, period_s)
    if not segments:
        raise NoSegmentError("no segment: the oscillator period is 0 or empty everywhere")
    results = []
    for seg in segments:
        sl = slice(seg.start, seg.stop)
        tracker = PointTracker(criteria, estimator, **estimator_options)
        tracker.feed(time_s[sl], hw[sl], ch[sl], seg.period_s,
                     None if osc is None else osc[sl])
        if tracker.estimator.periods_complete == 0:
            if skip_short:
                continue
            raise SegmentTooShortError(
                f"segment at t = {seg.t_start_s:.6g} s (period {seg.period_s:g} s) lasts "
                f"{seg.duration_s:.3g} s, shorter than one period", seg)
        results.append(SegmentResult(seg, _nominal_fallback(tracker.point(), seg)))
    return results


def _nominal_fallback(point: PointEstimate, seg: Segment) -> PointEstimate:
    """Keep the segment's period when an estimator could not measure one."""
    if math.isfinite(point.period_s) and point.period_s > 0:
        return point
    return replace(point, period_s=seg.period_s, omega_rad_s=2.0 * math.pi / seg.period_s)
