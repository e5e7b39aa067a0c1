"""The online estimator interface and what every estimator shares.

:class:`SineEstimator` is a template method (as python-can's ``BusABC``): the public
:meth:`~SineEstimator.feed` checks and normalises a block of samples (lengths, finite
values, increasing ECU time, one constant oscillator period), assigns each sample to
its oscillator period, detects time gaps, drops the samples of a late task's catch-up
burst but its last, and hands a :class:`Block` to the subclass's
``_feed_block``. Subclasses implement ``_feed_block``, ``_reset_state``,
``estimate`` and ``period_responses``.

Periods are counted from the first sample fed: period ``k`` covers ECU time
``[t0 + k T, t0 + (k + 1) T)`` (shifted by half a sample so that a sample falling on a
boundary is not split by rounding). Period ``k`` is *complete* once its last sample has
arrived (the next sample, one nominal interval later, would fall into period ``k + 1``).

:func:`make_estimator` builds an estimator by name from a lazy table (name -> module,
class), so importing this module does not import every estimator.
"""

from __future__ import annotations

import importlib
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from benchctl.errors import EstimationError
from benchctl.estimation.types import PointEstimate

GAP_FACTOR = 1.5
"""A time step longer than this many nominal sample intervals is a gap."""

CATCH_UP_FACTOR = 0.5
"""A sample followed by the next within this many nominal sample intervals is part of a
task's catch-up burst and is not used (the burst's last sample is)."""

PERIOD_REL_TOL = 1e-6
"""Relative change of ``period_s`` that counts as a new oscillator period."""

_NOMINAL_DT_SAMPLES = 64
"""Number of first time steps whose median is the nominal sample interval."""

ESTIMATORS: dict[str, tuple[str, str]] = {
    "default": ("benchctl.estimation.sinefit", "SineFitEstimator"),
    "thesis": ("benchctl.estimation.thesis", "ThesisEstimator"),
}
"""Estimator name -> (module, class), imported on first use."""


class SampleError(EstimationError, ValueError):
    """Samples fed to an estimator are unusable: lengths differ, a value is not finite,
    time does not increase, or the oscillator period is off or changed."""


class UnknownEstimatorError(EstimationError, ValueError):
    """``make_estimator`` got an unknown name or an option the estimator lacks."""


@dataclass(frozen=True)
class Block:
    """One checked block of samples, as a subclass receives it.

    Attributes
    ----------
    t_s, hw, ch : numpy.ndarray
        ECU time (s, strictly increasing) and the two channels, float64.
    osc : numpy.ndarray or None
        Oscillator output, if given.
    period_index : numpy.ndarray
        Oscillator period of each sample (int64, non-decreasing, from 0).
    run_start : numpy.ndarray
        True where a sample starts a contiguous run (the first sample ever, or the
        first after a gap).
    """

    t_s: np.ndarray
    hw: np.ndarray
    ch: np.ndarray
    osc: np.ndarray | None
    period_index: np.ndarray
    run_start: np.ndarray


class SineEstimator(ABC):
    """Estimates ``L(jw) = -Ch/Hw`` at one oscillator frequency from streamed samples.

    Feed blocks of any length with :meth:`feed`; ask :meth:`estimate` at any time. The
    same object serves the live sweep (small DAQ blocks) and offline analysis (one
    large block); work per sample is O(1).
    """

    name: str = ""

    def __init__(self) -> None:
        self.reset()

    # ------------------------------------------------------------------ public API

    def reset(self) -> None:
        """Forget every sample fed; the estimator is as new."""
        self._t0_s: float | None = None
        self._period_s: float | None = None
        self._boundary_offset_s: float | None = None
        self._last_t_s: float | None = None
        self._first_steps: list[float] = []
        self._nominal_dt_s: float | None = None
        self._has_osc: bool | None = None
        self._samples = 0
        self._last_period = -1
        self._gap_periods: list[int] = []
        self._catch_up_periods: list[int] = []
        self._held: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None = None
        self._reset_state()

    def feed(self, t_s, hw, ch, period_s, osc=None) -> None:
        """Add a block of samples.

        Parameters
        ----------
        t_s : array_like
            ECU time of each sample in s, strictly increasing (also across blocks).
            Jitter is fine; a step longer than 1.5 nominal sample intervals is a gap
            (counted in ``PointEstimate.gaps``, never bridged by interpolation). A late
            ECU task stamps its samples late and then catches up, sending the missed
            cycles' samples a few us apart: a sample followed within half a nominal
            interval by the next one is not used (only the burst's last sample, the
            task's current cycle, is), and is counted in the estimate's notes. Its time
            stamp does not say when its values were taken. A block's last sample after
            an irregular step waits for the next block to be judged.
        hw, ch : array_like
            The superimposed signal Hw and the controller output Ch.
        period_s : array_like or float
            Oscillator period of each sample in s (or one value for the block). It must
            stay the same for the estimator's lifetime: feed one frequency per
            estimator.
        osc : array_like, optional
            Oscillator output. Give it in every block or in none.

        Raises
        ------
        SampleError
            Inconsistent lengths, a non-finite value, time not increasing, the
            oscillator off (period <= 0) or its period changed, ``osc`` given in some
            blocks only.
        """
        t = _as_1d(t_s, "t_s")
        n = t.size
        hw_a = _as_1d(hw, "hw", n)
        ch_a = _as_1d(ch, "ch", n)
        period = np.asarray(period_s, dtype=float).reshape(-1)
        if period.size not in (1, n):
            raise SampleError(f"period_s has {period.size} samples, t_s has {n}")
        period = np.broadcast_to(period, (n,))
        osc_a = None if osc is None else _as_1d(osc, "osc", n)
        if self._has_osc is not None and (osc_a is not None) != self._has_osc:
            raise SampleError("osc must be given in every block or in none")
        if n == 0:
            return
        period_s = self._check_period(period, t)
        self._check_time(t)
        self._period_s = period_s
        if self._t0_s is None:
            self._t0_s = float(t[0])
            self._has_osc = osc_a is not None
        last_seen = self._last_seen_s
        steps = np.diff(t, prepend=last_seen if last_seen is not None else t[0])
        self._learn_nominal_dt(steps[1:] if last_seen is None else steps)
        if self._boundary_offset_s is None and self._nominal_dt_s is not None:
            self._boundary_offset_s = 0.5 * self._nominal_dt_s
        offset = self._boundary_offset_s or 0.0
        if self._held is not None:  # the last block's last sample, judged by this block
            held, self._held = self._held, None
            t, hw_a, ch_a = (np.concatenate((a, b)) for a, b in zip(held[:3], (t, hw_a, ch_a)))
            if osc_a is not None and held[3] is not None:
                osc_a = np.concatenate((held[3], osc_a))
        t, hw_a, ch_a, osc_a = self._without_catch_up(t, hw_a, ch_a, osc_a, offset)
        if t.size == 0:
            return
        n = t.size
        steps = np.diff(t, prepend=self._last_t_s if self._last_t_s is not None else t[0])
        k = np.floor((t - self._t0_s + offset) / self._period_s).astype(np.int64)
        if self._samples == 0:
            k[0] = 0
        run_start = steps > GAP_FACTOR * (self._nominal_dt_s or math.inf)
        if self._samples == 0:
            run_start[0] = True
        gap_periods = k[run_start]
        if self._samples == 0:
            gap_periods = gap_periods[1:]
        self._gap_periods.extend(int(p) for p in gap_periods)
        self._last_t_s = float(t[-1])
        self._samples += n
        self._last_period = int(k[-1])
        self._feed_block(Block(t, hw_a, ch_a, osc_a, k, run_start))

    def _without_catch_up(self, t: np.ndarray, hw: np.ndarray, ch: np.ndarray,
                          osc: np.ndarray | None, offset: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """The block without its catch-up samples, and without its last sample if the step
        into it was irregular (a late one, or inside a burst): that one is held until the
        next block says whether a burst follows it."""
        dt = self._nominal_dt_s
        if dt is None:
            return t, hw, ch, osc
        keep = np.ones(t.size, dtype=bool)
        keep[:-1] = np.diff(t) >= CATCH_UP_FACTOR * dt
        prev = t[-2] if t.size > 1 else self._last_t_s
        if prev is not None and not CATCH_UP_FACTOR * dt <= t[-1] - prev <= GAP_FACTOR * dt:
            self._held = (t[-1:], hw[-1:], ch[-1:], None if osc is None else osc[-1:])
            keep[-1] = False
        dropped = t[:-1][~keep[:-1]]
        if dropped.size:
            t0, period_s = self._t0_s, self._period_s
            assert t0 is not None and period_s is not None  # set by feed() before this
            self._catch_up_periods.extend(
                int(p) for p in np.floor((dropped - t0 + offset) / period_s))
        if keep.all():
            return t, hw, ch, osc
        return t[keep], hw[keep], ch[keep], None if osc is None else osc[keep]

    @property
    def _last_seen_s(self) -> float | None:
        """ECU time of the latest sample received: the held one, else the latest fed."""
        return float(self._held[0][0]) if self._held is not None else self._last_t_s

    @property
    def samples_seen(self) -> int:
        """Number of samples fed since the last reset."""
        return self._samples

    @property
    def period_s(self) -> float | None:
        """The oscillator period in s (``None`` before the first sample)."""
        return self._period_s

    @property
    def periods_complete(self) -> int:
        """Number of whole periods seen.

        The periods before the current one, plus the current one once its last sample
        is in (the next sample, one nominal interval later, would start a new period).
        """
        if self._last_period < 0:
            return 0
        if (self._nominal_dt_s is not None and self._period_s is not None
                and self._last_t_s is not None and self._t0_s is not None):
            offset = self._boundary_offset_s or 0.0
            next_t = self._last_t_s + self._nominal_dt_s - self._t0_s + offset
            if next_t >= (self._last_period + 1) * self._period_s:
                return self._last_period + 1
        return self._last_period

    @property
    def start_time_s(self) -> float | None:
        """ECU time of the first sample fed, in s."""
        return self._t0_s

    @property
    def last_time_s(self) -> float | None:
        """ECU time of the latest sample fed, in s."""
        return self._last_t_s

    def gaps_in(self, first_period: int, stop_period: int) -> int:
        """Number of gaps that start a sample in periods ``[first_period, stop_period)``."""
        return sum(1 for p in self._gap_periods if first_period <= p < stop_period)

    def catch_up_in(self, first_period: int, stop_period: int) -> int:
        """Samples of a catch-up burst not used in periods ``[first_period, stop_period)``."""
        return sum(1 for p in self._catch_up_periods if first_period <= p < stop_period)

    def data_notes(self, first_period: int, stop_period: int) -> list[str]:
        """What the estimate's data lacks in periods ``[first_period, stop_period)``."""
        notes = []
        gaps = self.gaps_in(first_period, stop_period)
        if gaps:
            notes.append(f"{gaps} gap(s) in the data")
        catch_up = self.catch_up_in(first_period, stop_period)
        if catch_up:
            notes.append(f"{catch_up} sample(s) of a late task's catch-up not used")
        return notes

    @abstractmethod
    def estimate(self, first_period: int = 0, stop_period: int | None = None
                 ) -> PointEstimate | None:
        """Estimate from the whole periods ``[first_period, stop_period)``.

        Parameters
        ----------
        first_period : int
            First period to use (periods before it are the transient).
        stop_period : int, optional
            One past the last period; default all complete periods.

        Returns
        -------
        PointEstimate or None
            ``None`` until at least one whole period lies in the range. ``settled`` is
            False and ``reason`` holds only data notes: judging settling is the job of
            :class:`~benchctl.estimation.settling.PointTracker`.
        """

    @abstractmethod
    def period_responses(self) -> np.ndarray:
        """``L(jw)`` estimated from each complete period alone.

        Returns
        -------
        numpy.ndarray
            Complex, one per complete period (index = period number); NaN where a
            period has too few samples.
        """

    # ------------------------------------------------------------------ subclass hooks

    @abstractmethod
    def _reset_state(self) -> None:
        """Forget the subclass's accumulated state."""

    @abstractmethod
    def _feed_block(self, block: Block) -> None:
        """Accumulate a checked block."""

    # ------------------------------------------------------------------ helpers

    def _stop(self, stop_period: int | None) -> int:
        complete = self.periods_complete
        return complete if stop_period is None else min(int(stop_period), complete)

    def _check_period(self, period: np.ndarray, t: np.ndarray) -> float:
        """The block's (constant) period; SampleError if off or changed."""
        if not np.all(np.isfinite(period)) or np.any(period <= 0.0):
            i = int(np.flatnonzero(~(np.isfinite(period) & (period > 0.0)))[0])
            raise SampleError(f"oscillator off (period_s = {period[i]:g}) at t = {t[i]:.6g} s; "
                              "feed only samples with the oscillator on")
        ref = self._period_s if self._period_s is not None else float(period[0])
        changed = np.abs(period - ref) > PERIOD_REL_TOL * ref
        if np.any(changed):
            i = int(np.flatnonzero(changed)[0])
            raise SampleError(f"oscillator period changed from {ref:g} s to {period[i]:g} s at "
                              f"t = {t[i]:.6g} s; feed one frequency per estimator")
        return ref

    def _check_time(self, t: np.ndarray) -> None:
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise SampleError(f"time does not increase at t = {t[i]:.9g} s "
                              f"(previous sample t = {t[i - 1]:.9g} s)")
        last_s = self._last_seen_s
        if last_s is not None and t[0] <= last_s:
            raise SampleError(f"time does not increase across blocks: t = {t[0]:.9g} s after "
                              f"{last_s:.9g} s")

    def _learn_nominal_dt(self, steps: np.ndarray) -> None:
        if self._nominal_dt_s is not None and len(self._first_steps) >= _NOMINAL_DT_SAMPLES:
            return
        need = _NOMINAL_DT_SAMPLES - len(self._first_steps)
        self._first_steps.extend(float(s) for s in steps[:need])
        if self._first_steps:
            self._nominal_dt_s = float(np.median(self._first_steps))


def _as_1d(values, name: str, n: int | None = None) -> np.ndarray:
    """``values`` as a 1-D float64 array of finite numbers (and length ``n``)."""
    array = np.asarray(values, dtype=float).reshape(-1)
    if n is not None and array.size != n:
        raise SampleError(f"{name} has {array.size} samples, t_s has {n}")
    if not np.all(np.isfinite(array)):
        i = int(np.flatnonzero(~np.isfinite(array))[0])
        raise SampleError(f"{name}[{i}] is not a finite number ({array[i]!r})")
    return array


def make_estimator(name: str, **options) -> SineEstimator:
    """Build an estimator by name.

    Parameters
    ----------
    name : {"default", "thesis"}
        ``"default"``: the least-squares sine fit
        (:class:`~benchctl.estimation.sinefit.SineFitEstimator`); ``"thesis"``: the
        thesis's zero-crossing / absolute-value method
        (:class:`~benchctl.estimation.thesis.ThesisEstimator`).
    **options
        Keyword options of that estimator's constructor.

    Returns
    -------
    SineEstimator
        A fresh estimator.

    Raises
    ------
    UnknownEstimatorError
        Unknown ``name`` or an option the estimator does not take.
    """
    try:
        module_name, class_name = ESTIMATORS[name]
    except (KeyError, TypeError):
        known = ", ".join(sorted(ESTIMATORS))
        raise UnknownEstimatorError(f"unknown estimator {name!r} (known: {known})") from None
    cls = getattr(importlib.import_module(module_name), class_name)
    try:
        return cls(**options)
    except TypeError as exc:
        raise UnknownEstimatorError(f"estimator {name!r}: {exc}") from exc
