"""The ECU's test oscillator: a sine added to Ch to form Hw.

Semantics (one call of :meth:`Oscillator.step` per loop task, period ``dt``):

* The oscillator is *on* when ``cVcAesCo_B_OscrEna`` is 1, the amplitude
  ``cVcAesCo_X_OscrAmp`` is > 0 and the period ``cVcAesCo_t_OscrPerd`` is > 0.
* When on, the task outputs ``osc = A sin(phi)`` and then advances
  ``phi += 2 pi dt / T``, with ``T`` the period the task read at its start. A
  new period written between two tasks therefore takes effect at the next task
  and the sine stays phase-continuous (no jump in ``phi``). ``phi`` is kept in
  ``[0, 2 pi)``.
* When off, the output is 0, ``phi`` is reset to 0 (so a later start begins
  at a zero crossing, rising) and the reported period is 0.
* The reported period (``rVcAesCo_t_OscrPerd``) is the period in effect at this
  task: a master sees it change at the task where a newly written period was
  first used.

``Hw = Ch + osc`` is formed by the ECU (``sim.ecu``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class OscillatorOutput:
    """What one loop task of the oscillator produced."""

    value: float
    period_s: float
    phase_rad: float


class Oscillator:
    """A phase-continuous sine generator run by the loop task.

    Parameters
    ----------
    task_period_s : float
        Period of the task that calls :meth:`step`.
    """

    def __init__(self, task_period_s: float) -> None:
        self.task_period_s = float(task_period_s)
        self.phase_rad = 0.0
        self.period_s = 0.0
        self.value = 0.0

    def reset(self) -> None:
        """Switch off and return to phase 0."""
        self.phase_rad = 0.0
        self.period_s = 0.0
        self.value = 0.0

    def step(self, enabled: bool, amplitude: float, period_s: float) -> float:
        """Run one task: return the output and advance the phase.

        Parameters
        ----------
        enabled : bool
            The enable calibration.
        amplitude : float
            Amplitude (signal units, % for the throttle model).
        period_s : float
            Period to advance the phase with at this task.

        Returns
        -------
        float
            ``A sin(phi)`` with the phase before this task's advance, or 0 when off.
        """
        if not enabled or not amplitude > 0.0 or not period_s > 0.0:
            self.phase_rad = 0.0
            self.period_s = 0.0
            self.value = 0.0
            return 0.0
        phase = self.phase_rad
        self.value = value = amplitude * math.sin(phase)
        self.period_s = period_s
        phase += TWO_PI * self.task_period_s / period_s
        if phase >= TWO_PI:
            phase -= TWO_PI * math.floor(phase / TWO_PI)
        self.phase_rad = phase
        return value

    def output(self) -> OscillatorOutput:
        """The last task's output, period in effect and phase after the advance."""
        return OscillatorOutput(self.value, self.period_s, self.phase_rad)
