"""Watchdogs on the DAQ stream: limits, NaN, lost samples, growing oscillation.

Each check returns a :class:`Trip` naming the signal, the ECU time and what is wrong,
or ``None``. The sweep turns a trip into an early stop and the safe state.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SignalLimit:
    """Physical limits on one recorded signal (``None``: no limit on that side)."""

    signal: str
    lower: float | None = None
    upper: float | None = None


@dataclass(frozen=True)
class Trip:
    """A watchdog that fired."""

    kind: str  # "limit" | "nan" | "lost_daq" | "growth" | "stall"
    signal: str | None
    ecu_time_s: float | None
    message: str

    def __str__(self) -> str:
        return self.message


def check_limits(
    ecu_time_s: np.ndarray, values: Mapping[str, np.ndarray], limits: Sequence[SignalLimit]
) -> Trip | None:
    """First sample outside its limits, or ``None``.

    Parameters
    ----------
    ecu_time_s : ndarray
        ECU timestamps of the block.
    values : mapping
        Physical values by signal name.
    limits : sequence of SignalLimit
    """
    for limit in limits:
        samples = values.get(limit.signal)
        if samples is None or len(samples) == 0:
            continue
        bad = np.zeros(len(samples), dtype=bool)
        if limit.lower is not None:
            bad |= samples < limit.lower
        if limit.upper is not None:
            bad |= samples > limit.upper
        if bad.any():
            i = int(np.argmax(bad))
            t = float(ecu_time_s[i])
            return Trip(
                "limit",
                limit.signal,
                t,
                f"watchdog: {limit.signal} = {samples[i]:.6g} outside "
                f"[{_fmt(limit.lower)}, {_fmt(limit.upper)}] at t = {t:.3f} s",
            )
    return None


def check_finite(ecu_time_s: np.ndarray, values: Mapping[str, np.ndarray]) -> Trip | None:
    """First NaN or infinite sample in any signal, or ``None``."""
    for name, samples in values.items():
        finite = np.isfinite(samples)
        if not finite.all():
            i = int(np.argmin(finite))
            t = float(ecu_time_s[i])
            return Trip("nan", name, t, f"watchdog: {name} is {samples[i]} at t = {t:.3f} s")
    return None


def _fmt(x: float | None) -> str:
    return "-inf" if x is None else f"{x:g}"


class GrowthDetector:
    """Detects a growing oscillation of Ch at a constant oscillator period.

    Per whole oscillator period the standard deviation of Ch is computed; the detector
    trips when the last ``periods + 1`` per-period amplitudes rise monotonically, the
    last is at least ``factor`` times the first, and the rise is not slowing down (the
    last period's ratio is at least the first's: a lightly damped loop's transient after
    a period switch or a start from rest rises too, but converges). A change of period (or amplitude)
    restarts it, since the loop's answer legitimately changes then.

    Parameters
    ----------
    factor : float
        Growth ratio that trips, > 1.
    periods : int
        Number of consecutive period-to-period increases required, >= 1.
    """

    def __init__(self, factor: float = 2.0, periods: int = 5) -> None:
        if factor <= 1.0 or periods < 1:
            raise ValueError("growth factor must be > 1 and periods >= 1")
        self.factor = float(factor)
        self.periods = int(periods)
        self.reset()

    def reset(self, hold_s: float = 0.0) -> None:
        """Forget everything (call on a new frequency point).

        Parameters
        ----------
        hold_s : float
            Judge only periods that end this long after the period took effect: near a
            lightly damped mode the loop builds up from a switch (or from rest) for
            several of its ring-down time constants (:mod:`benchctl.sweep.ringing`), and
            that build-up, from a small start, may rise 2-4x over 5 periods (throttle
            P = 2.6 at 19 rad/s: 3.8x) before it settles.
        """
        self._hold_s = max(float(hold_s), 0.0)
        self._hold_until_s = -math.inf
        self._restart()

    def _restart(self) -> None:
        self._period_s = math.nan
        self._t0 = math.nan
        self._n = 0
        self._s1 = 0.0
        self._s2 = 0.0
        self._amps: deque[float] = deque(maxlen=self.periods + 1)

    def feed(self, ecu_time_s: np.ndarray, ch: np.ndarray, period_s: np.ndarray) -> Trip | None:
        """Feed a block; returns a trip when the oscillation grows."""
        for i in range(len(ecu_time_s)):
            t = float(ecu_time_s[i])
            p = float(period_s[i])
            if not (p > 0.0):
                if self._n:
                    self._restart()
                continue
            if p != self._period_s:
                self._restart()
                self._period_s = p
                self._t0 = t
                self._hold_until_s = t + self._hold_s
            if t - self._t0 >= self._period_s:
                if self._n > 1 and t >= self._hold_until_s:
                    var = max(self._s2 / self._n - (self._s1 / self._n) ** 2, 0.0)
                    self._amps.append(math.sqrt(var))
                self._t0 += self._period_s * math.floor((t - self._t0) / self._period_s)
                self._n, self._s1, self._s2 = 0, 0.0, 0.0
                trip = self._judge(t)
                if trip is not None:
                    return trip
            x = float(ch[i])
            self._n += 1
            self._s1 += x
            self._s2 += x * x
        return None

    def _judge(self, t: float) -> Trip | None:
        amps = list(self._amps)
        if len(amps) < self.periods + 1 or amps[0] <= 0.0:
            return None
        steps = [b - a for a, b in zip(amps, amps[1:])]
        rising = all(d > 0.0 for d in steps)
        # A resonant transient after a period switch (or the oscillator's start from rest)
        # also rises, but decelerates towards its steady state: its relative growth per
        # period falls; an unstable loop's grows at a constant rate or faster. Compared in
        # ratios, not in steps: near the edge a lightly damped loop builds up almost
        # linearly from rest (equal steps, falling ratios), and equal steps tripped it
        # (the throttle at P = 2.6, GM 0.58 dB: "grew 2.08x over 5 periods of 0.288 s").
        accelerating = amps[-1] / amps[-2] >= amps[1] / amps[0]
        if rising and accelerating and amps[-1] >= self.factor * amps[0]:
            return Trip(
                "growth",
                None,
                t,
                f"watchdog: Ch oscillation grew {amps[-1] / amps[0]:.2f}x over "
                f"{self.periods} periods of {self._period_s:g} s at t = {t:.3f} s "
                "(loop near or past instability)",
            )
        return None
