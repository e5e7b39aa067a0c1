"""What the oscillator runs, as the sweep wrote it and as the ECU shows it, told to the detector.

The instability detector must model the excitation the ECU runs, not the one written (see
:class:`PendingExcitation`): :class:`OscillatorState` keeps the period and amplitude the sweep
last wrote, holds a new period until the ECU's period signal shows it, and tells the detector
then, before it sees that block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from benchctl.sweep.instability import InstabilityDetector
from benchctl.sweep.point import PERIOD_MATCH_REL


@dataclass(frozen=True)
class PendingExcitation:
    """An oscillator period written, not yet seen in effect.

    The instability detector must model the excitation the ECU runs, not the one written:
    a write lands some time after it was sent (a dry run's host latency is multiplied by
    the simulator's speed; an ECU may finish its current period first), and the first
    point of a tuning starts the oscillator with the amplitude write after the period's.
    Told too early, the detector sees the start-up transient of a sine it believes has
    run for a while (the report fixture's loop tripped at 4.4x its baseline at 40x under
    load) or the old sine still running.

    Attributes
    ----------
    omega_rad_s, amplitude : float
        The excitation to tell the detector.
    period_s : float
        The period written.
    t_written_s : float or None
        ECU time before the write was sent; samples before it do not count.
    ring_tau_s : float or None
        The loop's ring-down time constant there (the planner's estimate), for the detector.
    """

    omega_rad_s: float
    amplitude: float
    period_s: float
    t_written_s: float | None
    ring_tau_s: float | None = None

    def in_effect(self, t_s: np.ndarray, period_signal: np.ndarray) -> float | None:
        """ECU time of the first sample of a block showing the period in effect, else None."""
        match = np.abs(np.asarray(period_signal, dtype=float) - self.period_s) <= PERIOD_MATCH_REL * self.period_s
        if self.t_written_s is not None:
            match &= np.asarray(t_s) >= self.t_written_s
        if not match.any():
            return None
        return float(t_s[int(np.argmax(match))])



class OscillatorState:
    """The oscillator as the sweep drives it, and the detector's view of it.

    Parameters
    ----------
    detector : InstabilityDetector
        Told of every excitation change, at the ECU time it took effect.

    Attributes
    ----------
    period_s, amplitude : float
        What the sweep last wrote (amplitude 0: off).
    """

    def __init__(self, detector: InstabilityDetector) -> None:
        self._detector = detector
        self.period_s = 1.0
        self.amplitude = 0.0
        self._pending: PendingExcitation | None = None
        self._period_signal = math.nan  # the ECU's period signal in the last block

    @property
    def running(self) -> bool:
        """The oscillator was last written on (amplitude > 0)."""
        return self.amplitude > 0.0

    def written(self, period_s: float, amplitude: float, t_sent_s: float | None,
                t_amplitude_s: float | None, *, ring_tau_s: float | None = None) -> None:
        """A period and an amplitude written: the detector learns them as the ECU runs them.

        A new period (or the oscillator started) counts from the first sample whose period
        signal shows it (resolved in :meth:`block`), however late the write's stamp (taken
        after its read-back: in a dry run at 40x on a loaded host the period was in effect
        0.6 s of ECU time before it); any sample after ``t_sent_s``, the last sample seen
        before the writes, counts: the period signal showed another period (or 0) until
        then. An amplitude change alone counts from its write (``t_amplitude_s``).
        ``ring_tau_s``: the loop's ring-down time constant at the point (passed on to
        :meth:`InstabilityDetector.set_excitation`).
        """
        omega = 2.0 * math.pi / period_s
        running_same = self.running and abs(self.period_s - period_s) <= PERIOD_MATCH_REL * period_s
        self.period_s, self.amplitude = period_s, amplitude
        if running_same:
            self._pending = None
            self._detector.set_excitation(omega, amplitude, t_amplitude_s, ring_tau_s=ring_tau_s)
            return
        # the period signal already showed this period (an ECU that reports the calibrated
        # period with the oscillator off): the amplitude write starts it, from its stamp
        shown = abs(self._period_signal - period_s) <= PERIOD_MATCH_REL * period_s
        self._pending = PendingExcitation(omega, amplitude, period_s, t_amplitude_s if shown else t_sent_s,
                                          ring_tau_s)

    def stopped(self, t_s: float | None) -> None:
        """The oscillator written to 0 at ``t_s``: the detector's quiet rules from there."""
        self.amplitude = 0.0
        self._pending = None
        self._detector.set_excitation(None, 0.0, t_s)

    def block(self, t_s: np.ndarray, period_signal: np.ndarray) -> None:
        """A DAQ block's period signal, before the detector is fed the block."""
        pending = self._pending
        if pending is not None:
            t_effect = pending.in_effect(t_s, period_signal)
            if t_effect is not None:
                self._pending = None
                self._detector.set_excitation(pending.omega_rad_s, pending.amplitude, t_effect,
                                              ring_tau_s=pending.ring_tau_s)
        self._period_signal = float(period_signal[-1])


__all__ = ["OscillatorState", "PendingExcitation"]
