"""One planned point's settings and side measurements, for the sweep's point loop.

:func:`point_criteria` turns a :class:`~benchctl.sweep.planner.PlannedPoint`'s per-point
targets into the estimator's settle criteria; :class:`ResponseFit` measures the
amplitude of the signal the plan limits (``frequencies.response``) and of Hw at the
point's frequency, for the amplitude controller.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from benchctl.errors import BenchError
from benchctl.estimation import PointTracker, SettleCriteria
from benchctl.plan.model import Plan
from benchctl.sweep.criteria import settle_criteria
from benchctl.sweep.planner import PlannedPoint, ResponseObservation
from benchctl.sweep.ports import DaqBlockLike
from benchctl.sweep.stops import InstabilityStop
from benchctl.sweep.watchdog import GrowthDetector

PERIOD_MATCH_REL = 1e-5
"""Relative tolerance between a written period and the period signal (F32 rounding)."""


def point_criteria(plan: Plan, planned: PlannedPoint) -> SettleCriteria:
    """The plan's settle criteria with the planned point's overrides.

    A planner's CI targets replace the plan's, and ``critical_ci_factor`` is not applied
    on top of them (the planner already chose them for the point's role); its
    ``max_periods`` and ``min_periods`` replace the plan's; its ``settle_s`` becomes the
    fewest periods discarded (``min_settle_periods``), its ``skip_s``,
    ``stop_when_clear`` and ``noise_tau_s`` the criteria's.
    """
    criteria = settle_criteria(plan.settle)
    changes: dict[str, object] = {}
    if planned.ci_gain_db is not None:
        changes["ci_gain_db"] = planned.ci_gain_db
    if planned.ci_phase_deg is not None:
        changes["ci_phase_deg"] = planned.ci_phase_deg
    if changes:
        changes["critical_ci_factor"] = 1.0
    if planned.max_periods is not None:
        changes["max_periods"] = planned.max_periods
    if planned.min_periods is not None:
        changes["min_periods"] = planned.min_periods
    if planned.settle_s is not None and planned.settle_s > 0:
        changes["min_settle_periods"] = math.ceil(planned.settle_s / planned.period_s - 1e-9)
    if planned.skip_s is not None and planned.skip_s > 0:
        changes["skip_s"] = planned.skip_s
    if planned.stop_when_clear:
        changes["stop_when_clear"] = True
    if planned.noise_tau_s is not None and planned.noise_tau_s > 0:
        changes["noise_tau_s"] = planned.noise_tau_s
    return dataclasses.replace(criteria, **changes) if changes else criteria  # type: ignore[arg-type]


class ResponseFit:
    """Least-squares amplitude at the point's frequency of the limited signal and of Hw.

    Only active when the plan limits a recorded signal other than Hw and Ch (for Hw and Ch
    the point's estimate itself says the amplitude).
    """

    def __init__(self, plan: Plan, planned: PlannedPoint) -> None:
        response = plan.frequencies.response
        self._signal = response.signal if response is not None and response.signal not in ("hw", "ch") else None
        self._hw = plan.signals.hw
        self._omega = 2.0 * math.pi / planned.period_s
        self._amplitude = planned.amplitude
        self._t: list[np.ndarray] = []
        self._x: list[np.ndarray] = []
        self._h: list[np.ndarray] = []

    def feed(self, t_s: np.ndarray, values: Mapping[str, np.ndarray], sl: slice) -> None:
        if self._signal is None:
            return
        self._t.append(np.asarray(t_s, dtype=float))
        self._x.append(np.asarray(values[self._signal][sl], dtype=float))
        self._h.append(np.asarray(values[self._hw][sl], dtype=float))

    def observation(self) -> ResponseObservation | None:
        if self._signal is None or not self._t:
            return None
        t = np.concatenate(self._t)
        if t.size < 8:
            return None
        return ResponseObservation(self._omega, self._amplitude, _amplitude(t, np.concatenate(self._x), self._omega),
                                   _amplitude(t, np.concatenate(self._h), self._omega))


def _amplitude(t: np.ndarray, x: np.ndarray, omega: float) -> float:
    design = np.column_stack([np.ones_like(t), np.sin(omega * t), np.cos(omega * t)])
    coef, *_ = np.linalg.lstsq(design, x, rcond=None)
    return float(math.hypot(coef[1], coef[2]))


class PointWindow:
    """One point's measurement window: from the period in effect to the point settled.

    Fed every DAQ block after the point's writes: it waits until the ECU's period signal
    shows the new period (on samples after the write), then feeds the growth watchdog,
    the point's tracker and the response fit.

    Parameters
    ----------
    plan : Plan
    planned : PlannedPoint
    t_written_s : float or None
        ECU time of the period write.
    growth : GrowthDetector
        Reset here; trips raise :class:`~benchctl.sweep.stops.InstabilityStop`.
    """

    def __init__(self, plan: Plan, planned: PlannedPoint, t_written_s: float | None, growth: GrowthDetector) -> None:
        self.plan = plan
        self.planned = planned
        self.t_written_s = t_written_s
        self.tracker = PointTracker(point_criteria(plan, planned), estimator=plan.frequencies.estimator)
        self.response = ResponseFit(plan, planned)
        self.growth = growth
        growth.reset(hold_s=planned.settle_s or 0.0)  # the ring-down near a lightly damped mode
        self.started = False

    def feed(self, block: DaqBlockLike) -> bool:
        """Feed one block; True when the measurement window began in it."""
        sig, period_s = self.plan.signals, self.planned.period_s
        t = block.ecu_time_s
        period = block.values[sig.period]
        i0, began = 0, False
        if not self.started:
            match = np.abs(period - period_s) <= PERIOD_MATCH_REL * period_s
            if self.t_written_s is not None:  # samples from before the write do not count (same period again)
                match &= t >= self.t_written_s
            if not match.any():
                timeout_s = self.plan.settle.period_timeout_s
                if self.t_written_s is not None and t[-1] - self.t_written_s > timeout_s:
                    raise BenchError(
                        f"{sig.period} did not show the new period {period_s:g} s within {timeout_s:g} s of "
                        f"writing {self.plan.oscillator.period} (it shows {period[-1]:g} s)")
                return False
            i0 = int(np.argmax(match))
            self.started = began = True
        sl = slice(i0, None)
        trip = self.growth.feed(t[sl], block.values[sig.ch][sl], period[sl])
        if trip is not None:
            raise InstabilityStop(str(trip))
        self.tracker.feed(t[sl], block.values[sig.hw][sl], block.values[sig.ch][sl], period[sl],
                          block.values[sig.osc][sl] if sig.osc else None)
        self.response.feed(t[sl], block.values, sl)
        return began


__all__ = ["PERIOD_MATCH_REL", "PointWindow", "ResponseFit", "point_criteria"]
