"""Lost DAQ samples, counted: samples received against the ECU time elapsed.

An ECU task on a general-purpose OS stamps its DAQ samples when it runs, and it runs
late: a 17 ms step between two 10 ms samples and a 3 ms one after it, or 58 ms and then
three samples 30 us apart (the task catching up). Nothing is lost, so single timestamp
steps cannot tell a loss. Counting can:

Sample ``k`` (the k-th received) stamped ``t_k`` has the *residual*
``r_k = t_k - k * cycle``. A late sample raises its own residual only; a lost sample
raises the residual of every sample after it by one cycle. The *baseline* at ``k`` is
the smallest residual of the ``window`` samples from ``k`` on (``window`` cycles of
jitter can hide only if no sample among them is on time), and the samples lost so far
are ``round((baseline - origin) / cycle)``. So a loss is counted once ``window``
samples have followed it (at :meth:`LossCounter.feed` with ``final=True`` once
:data:`FINAL_LOOKAHEAD_SAMPLES` have), and jitter shorter than the window never is.
The origin follows the fractional part of the baseline slowly, so a cycle time a
little off (clock drift, a rounded A2L cycle) does not accumulate into losses.

A baseline that falls by a whole cycle or more means the clock jumped back (an ECU
reset) or an earlier count was wrong; the origin is moved, never the count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Samples after a loss before it is counted (the jitter the count sees through).
LOSS_WINDOW_SAMPLES = 32

#: At the end of a stream: samples that must follow a loss for it to be counted.
FINAL_LOOKAHEAD_SAMPLES = 8

#: How fast the origin follows the baseline's fractional part (per sample).
ORIGIN_FOLLOW = 0.02


@dataclass(frozen=True)
class DaqGap:
    """Samples missing between two consecutive samples.

    Attributes
    ----------
    after_ecu_time_s : float
        ECU time of the last sample before the gap.
    before_ecu_time_s : float
        ECU time of the first sample after it.
    lost_samples : int
        Samples missing in between.
    """

    after_ecu_time_s: float
    before_ecu_time_s: float
    lost_samples: int


class LossCounter:
    """Counts lost samples of one DAQ stream from its (unwrapped) timestamps.

    Parameters
    ----------
    cycle_ns : int
        The event's cycle time in ns.
    window : int
        :data:`LOSS_WINDOW_SAMPLES` by default.

    Attributes
    ----------
    lost_samples : int
        Counted so far.
    clock_jumps : int
        Times the timestamps went back by a cycle or more.
    """

    def __init__(self, cycle_ns: int, window: int = LOSS_WINDOW_SAMPLES) -> None:
        if cycle_ns <= 0:
            raise ValueError("cycle_ns must be positive")
        self.cycle_ns = int(cycle_ns)
        self.window = max(2, int(window))
        self.lost_samples = 0
        self.clock_jumps = 0
        self._pending = np.zeros(0, dtype=np.int64)  # timestamps not decided yet
        self._index = 0  # received index of _pending[0]
        self._origin: float | None = None
        self._last_decided_ns: int | None = None

    def feed(self, timestamps_ns: np.ndarray, final: bool = False) -> list[DaqGap]:
        """Take the next samples' timestamps; return the losses now counted.

        Parameters
        ----------
        timestamps_ns : numpy.ndarray
            Unwrapped ECU times of the next samples received, in order.
        final : bool
            The stream ends: decide what can be decided with a shorter look-ahead.

        Returns
        -------
        list of DaqGap
            Each with the samples lost between two received samples (possibly samples
            of an earlier call: a loss is counted ``window`` samples after it).
        """
        ts = np.concatenate((self._pending, np.asarray(timestamps_ns, dtype=np.int64)))
        n = ts.size
        decide = n - self.window + 1
        if final:
            decide = max(decide, n - FINAL_LOOKAHEAD_SAMPLES + 1)
        if decide <= 0:
            self._pending = ts
            return []
        residual = ts - (self._index + np.arange(n, dtype=np.int64)) * self.cycle_ns
        full = max(0, min(decide, n - self.window + 1))
        baselines = np.empty(decide, dtype=np.int64)
        if full:
            baselines[:full] = np.lib.stride_tricks.sliding_window_view(residual, self.window)[:full].min(axis=1)
        for position in range(full, decide):  # the end of a stream: shorter windows
            baselines[position] = residual[position:].min()
        gaps = self._account(ts, baselines)
        self._pending = ts[decide:]
        self._index += decide
        return gaps

    def _account(self, ts: np.ndarray, baselines: np.ndarray) -> list[DaqGap]:
        cycle = float(self.cycle_ns)
        gaps: list[DaqGap] = []
        origin = float(baselines[0]) if self._origin is None else self._origin
        for position, baseline in enumerate(baselines.tolist()):
            offset = baseline - origin
            level = round(offset / cycle)
            if level > self.lost_samples:
                lost = level - self.lost_samples
                after = self._last_decided_ns if position == 0 else int(ts[position - 1])
                before = int(ts[position])
                gaps.append(DaqGap((before if after is None else after) / 1e9, before / 1e9, lost))
                self.lost_samples = level
            elif level < self.lost_samples:
                if level < self.lost_samples - 1:
                    self.clock_jumps += 1
                origin = baseline - self.lost_samples * cycle
                continue
            origin += ORIGIN_FOLLOW * (offset - level * cycle)
        self._origin = origin
        self._last_decided_ns = int(ts[baselines.size - 1])
        return gaps
