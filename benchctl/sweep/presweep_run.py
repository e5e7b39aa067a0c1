"""Running a ramp pre-sweep in the sweep: the period writes as the ECU's DAQ time advances.

:class:`RampRun` drives one :class:`~benchctl.sweep.presweep.RampSchedule` through the
engine's own plumbing (its write, its next-block and its oscillator state), so everything
that guards a point guards the ramp: every block goes through the engine's
``_next_block`` (recorded, the watchdogs and the instability detector fed; the detector
is told each held period as the ECU shows it, through
:class:`~benchctl.sweep.excitation.OscillatorState`), and every write is logged. The
period is written when a block shows that the schedule's next step is due (at least
``step_s`` apart: the detector analyses every hold), the oscillator is switched off
(amplitude 0) at the ramp's end and the tail recorded; time is the ECU's.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from benchctl.errors import BenchError
from benchctl.plan.model import Plan
from benchctl.sweep.excitation import OscillatorState
from benchctl.sweep.ports import DaqBlockLike
from benchctl.sweep.presweep import RampReading, RampSchedule, estimate_ramp

EVENT_RAMP_START = "presweep ramp: start"
EVENT_RAMP_OFF = "presweep ramp: oscillator off"
EVENT_RAMP_DONE = "presweep ramp: done"


class RampRun:
    """One ramp pre-sweep (see the module docstring).

    Parameters
    ----------
    plan : Plan
    schedule : RampSchedule
    write : callable
        ``write(name, value) -> ECU time of the write or None`` (the engine's).
    next_block : callable
        The next DAQ block, recorded and watched (the engine's).
    oscillator : OscillatorState
        Told of every write.
    event : callable
        Records an event text.
    now_s : callable
        ECU time of the last block seen.
    """

    def __init__(self, plan: Plan, schedule: RampSchedule, *, write: Callable[[str, float], float | None],
                 next_block: Callable[[], DaqBlockLike], oscillator: OscillatorState,
                 event: Callable[[str], None], now_s: Callable[[], float | None]) -> None:
        self.plan = plan
        self.schedule = schedule
        self._write = write
        self._next_block = next_block
        self._osc = oscillator
        self._event = event
        self._now_s = now_s
        self._parts: dict[str, list[np.ndarray]] = {"t": [], "hw": [], "ch": [], "osc": [], "period": []}

    def run(self, *, start_oscillator: bool) -> RampReading:
        """Run the ramp and read its rough response; the oscillator is off (amplitude 0) after it."""
        osc, sched = self.plan.oscillator, self.schedule
        sig = self.plan.signals
        if not sig.osc:
            raise BenchError("frequencies.auto.presweep needs signals.osc (the oscillator's output) to read the ramp")
        self._event(EVENT_RAMP_START)
        t_sent = self._now_s()
        period = sched.period_at(0.0)
        t_period = self._write(osc.period, period)
        t_amplitude = self._write(osc.amplitude, sched.amplitude)
        if start_oscillator and osc.enable:
            t_amplitude = self._write(osc.enable, 1)
        self._osc.written(period, sched.amplitude, t_sent, t_amplitude)
        t0 = next((t for t in (t_amplitude, t_period, t_sent) if t is not None), 0.0)
        self._t_from = t_sent if t_sent is not None else t0
        last_write_s = t0
        while True:
            now = self._collect()
            elapsed = now - t0
            if elapsed >= sched.duration_s:
                break
            if now - last_write_s >= sched.config.step_s - 1e-9:
                new = sched.period_at(elapsed)
                if abs(new - period) > 1e-6 * period:
                    t_sent = now
                    t_w = self._write(osc.period, new)
                    self._osc.written(new, sched.amplitude, t_sent, t_w)
                    period = new
                    last_write_s = t_w if t_w is not None else now
        t_off = self._write(osc.amplitude, 0.0)
        self._osc.stopped(t_off)
        self._event(EVENT_RAMP_OFF)
        t_off_s = t_off if t_off is not None else now
        while self._collect() - t_off_s < sched.config.tail_s:
            pass
        parts = {k: np.concatenate(v) if v else np.empty(0) for k, v in self._parts.items()}
        reading = estimate_ramp(parts["t"], parts["hw"], parts["ch"], parts["osc"], parts["period"], sched)
        self._event(EVENT_RAMP_DONE)
        return reading

    def _collect(self) -> float:
        """Take the next block's loop-task samples from the first write on; its last ECU time."""
        block = self._next_block()
        sig = self.plan.signals
        t = np.asarray(block.ecu_time_s, dtype=float)
        keep = t >= self._t_from
        self._parts["t"].append(t[keep])
        for key, name in (("hw", sig.hw), ("ch", sig.ch), ("osc", sig.osc or sig.hw), ("period", sig.period)):
            self._parts[key].append(np.asarray(block.values[name], dtype=np.float64)[keep])
        return float(t[-1])


__all__ = ["EVENT_RAMP_DONE", "EVENT_RAMP_OFF", "EVENT_RAMP_START", "RampRun"]
