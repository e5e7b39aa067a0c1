"""Watchers: judges of every DAQ block, each able to stop the sweep with its reason.

A watcher sees each block (and the ECU time of the block before) and returns a
:class:`~benchctl.sweep.watchdog.Trip` or ``None``; the sweep turns a trip into an early
stop and the safe state. Watchers are registered, not written into the loop: the plan's
signal limits, NaN, lost DAQ samples and gaps of ECU time ship here; the instability
detector and the operating-point check join the same list.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from benchctl.errors import SweepStopped
from benchctl.plan.model import OperatingPointRule, Plan
from benchctl.sweep.ports import DaqBlockLike
from benchctl.sweep.watchdog import SignalLimit, Trip, check_finite, check_limits

StopSweep = SweepStopped
"""Raised inside the sweep by a threshold or a watcher (exit status 3)."""


class BlockWatcher(Protocol):
    """Judges one DAQ block."""

    def check(self, block: DaqBlockLike, t_prev_s: float | None) -> Trip | None:
        """A trip, or None; ``t_prev_s`` is the ECU time of the previous block's last sample."""


class LossWatcher:
    """DAQ samples the stream counted as lost (the ECU link decides what a loss is)."""

    def check(self, block: DaqBlockLike, t_prev_s: float | None) -> Trip | None:
        if not block.lost_samples:
            return None
        t0 = float(block.ecu_time_s[0])
        return Trip("lost_daq", None, float(block.ecu_time_s[-1]),
                    f"watchdog: {block.lost_samples} DAQ samples lost before t = {t0:.3f} s")


class EcuGapWatcher:
    """A gap of ECU time between two blocks longer than ``stop.daq_timeout_s``."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = float(timeout_s)

    def check(self, block: DaqBlockLike, t_prev_s: float | None) -> Trip | None:
        if t_prev_s is None:
            return None
        gap_s = float(block.ecu_time_s[0]) - t_prev_s
        if gap_s <= self.timeout_s:
            return None
        return Trip("stall", None, float(block.ecu_time_s[-1]),
                    f"watchdog: DAQ gap of {gap_s:.3f} s of ECU time at t = {t_prev_s:.3f} s")


class LimitWatcher:
    """NaN or infinite samples, and the plan's signal limits (``stop.watchdogs``)."""

    def __init__(self, limits: list[SignalLimit]) -> None:
        self.limits = limits

    def check(self, block: DaqBlockLike, t_prev_s: float | None) -> Trip | None:
        return check_finite(block.ecu_time_s, block.values) or check_limits(
            block.ecu_time_s, block.values, self.limits)


def block_watchers(plan: Plan) -> list[BlockWatcher]:
    """The watchers every sweep runs, from the plan's ``stop:`` section."""
    limits = [SignalLimit(w.signal, w.lower, w.upper) for w in plan.stop.watchdogs]
    return [LossWatcher(), EcuGapWatcher(plan.stop.daq_timeout_s), LimitWatcher(limits)]




class OperatingPointWatch:
    """Whether the operating point held while a point was measured (``stop.operating_point``).

    The reference of each signal is its mean over the first DAQ block of the sweep, before
    anything is written. A DAQ block whose mean leaves the tolerance marks the point being
    measured as off the operating point; the sweep throws such a point away and measures
    it again (``stop.remeasure`` times at most).

    Parameters
    ----------
    rules : sequence of OperatingPointRule
    """

    def __init__(self, rules: tuple[OperatingPointRule, ...]) -> None:
        self.rules = rules
        self.reference: dict[str, float] = {}
        self.drift: list[dict[str, float | str]] = []
        self._watching = False

    def check(self, block: DaqBlockLike, t_prev_s: float | None) -> Trip | None:
        if not self.rules:
            return None
        if not self.reference:
            self.reference = {r.signal: float(np.mean(block.values[r.signal])) for r in self.rules}
            return None
        if not self._watching:
            return None
        for rule in self.rules:
            mean = float(np.mean(block.values[rule.signal]))
            ref = self.reference[rule.signal]
            if abs(mean - ref) > rule.tolerance:
                self.drift.append({"signal": rule.signal, "value": mean, "reference": ref,
                                   "tolerance": rule.tolerance, "t_s": float(block.ecu_time_s[-1])})
                self._watching = False  # one record per point is enough
        return None

    def point_started(self) -> int:
        """Watch the point now being measured; returns how many drifts were recorded before."""
        self._watching = bool(self.rules)
        return len(self.drift)

    def point_drift(self, since: int) -> list[dict[str, float | str]]:
        """What drifted since :meth:`point_started` returned ``since`` (empty: the point is good)."""
        self._watching = False
        return self.drift[since:]


__all__ = ["BlockWatcher", "EcuGapWatcher", "LimitWatcher", "LossWatcher", "OperatingPointWatch", "StopSweep",
           "block_watchers"]
