"""The interface every plant model of the simulated ECU implements.

A model is the part of the ECU's software and of the physical plant that lies
between the throttle-position demand Hw and the controller output Ch. The ECU
core (``sim.ecu``) owns time, memory, the oscillator and the noise on the
reported Hw/Ch; each base tick it calls

1. ``fast_task(hw)``: advance the plant over one 1 ms tick with the inputs held,
   then run the 1 ms task (e.g. the throttle servo's position loop);
2. every ``task_period_s``: ``loop_task()``, which returns Ch; the ECU forms
   ``Hw = Ch + osc`` and holds it for the fast tasks until the next loop task.

Models never touch memory themselves: the ECU reads and sanitises their
calibrations (``apply_calibration``) and publishes the values the model reports
(``fast_outputs``/``loop_outputs``, in the order of ``fast_measurements``/
``loop_measurements``). This keeps a model a pure state machine that the truth
(``sim.truth``) can copy and linearise: ``get_state``/``set_state`` expose the
complete dynamic state as a flat list of floats.
"""

from __future__ import annotations

import random
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence

from sim.config import SimConfig
from sim.memory import SymbolSpec


class PlantModel(ABC):
    """Base class of the plant models.

    Parameters
    ----------
    config : SimConfig
        The simulator configuration.
    linear : bool
        Build the model's linear part only: nonlinearities and noise off. The truth
        linearises such a copy.
    rng : random.Random, optional
        Source of the model's own noise (ignored when ``linear``).
    """

    #: measurements published after each 1 ms task, in the order of ``fast_outputs``
    fast_measurements: tuple[str, ...] = ()
    #: measurements published after each loop task, in the order of ``loop_outputs``
    loop_measurements: tuple[str, ...] = ()
    #: unit and physical limits of Hw, Ch and the oscillator signal
    signal_unit: str = "%"
    signal_limits: tuple[float, float] = (-10.0, 110.0)

    def __init__(self, config: SimConfig, *, linear: bool = False, rng: random.Random | None = None) -> None:
        self.config = config
        self.linear = linear
        self.rng = rng if rng is not None else random.Random(config.seed + 1)

    @classmethod
    @abstractmethod
    def symbol_specs(cls, config: SimConfig) -> list[SymbolSpec]:
        """The model's own measurements and calibrations, with boot values."""

    @classmethod
    def calibration_names(cls, config: SimConfig) -> tuple[str, ...]:
        """Names of the calibrations ``apply_calibration`` expects."""
        return tuple(s.name for s in cls.symbol_specs(config) if s.kind == "calibration")

    @abstractmethod
    def apply_calibration(self, values: Mapping[str, float]) -> None:
        """Take the (sanitised) calibration values the loop task read at its start."""

    @abstractmethod
    def fast_task(self, hw: float) -> None:
        """Advance the plant one base tick with ``hw`` held, then run the 1 ms task."""

    def fast_ticks(self, hw: float, count: int) -> None:
        """``count`` calls of :meth:`fast_task` with ``hw`` held, as one call.

        The ECU runs the 1 ms ticks between two loop tasks through it when nothing
        needs service between them. A model may override it with a tighter loop; the
        state afterwards must be exactly (bit for bit) that of ``count`` calls.
        """
        fast_task = self.fast_task
        for _ in range(count):
            fast_task(hw)

    @abstractmethod
    def loop_task(self) -> float:
        """Run the loop task and return Ch."""

    def fast_outputs(self) -> Sequence[float]:
        """Values of ``fast_measurements`` after the last 1 ms task."""
        return ()

    def loop_outputs(self) -> Sequence[float]:
        """Values of ``loop_measurements`` after the last loop task."""
        return ()

    @property
    @abstractmethod
    def hw_operating_point(self) -> float:
        """The Hw (= Ch) of the model's equilibrium with the oscillator off."""

    @abstractmethod
    def get_state(self) -> list[float]:
        """The complete dynamic state as a flat list (length may depend on calibration)."""

    @abstractmethod
    def set_state(self, state: Sequence[float]) -> None:
        """Restore a state returned by ``get_state`` (same calibration)."""


class DelayLine:
    """A delay of a whole number of samples, cheap per sample.

    ``push(x)`` returns the value pushed ``delay`` calls earlier (``x`` itself for
    delay 0). The delay can change at run time up to ``capacity``; a longer delay
    then first returns values already in the buffer.

    Parameters
    ----------
    capacity : int
        Largest delay in samples.
    initial : float
        Value the buffer is filled with.
    """

    def __init__(self, capacity: int, initial: float = 0.0) -> None:
        self.capacity = max(int(capacity), 0)
        self._buffer = [float(initial)] * (self.capacity + 1)
        self._index = 0
        self.delay = 0

    def fill(self, value: float) -> None:
        """Set every stored sample to ``value``."""
        self._buffer = [float(value)] * (self.capacity + 1)

    def push(self, value: float) -> float:
        """Store ``value`` and return the sample from ``delay`` pushes ago."""
        buf = self._buffer
        size = len(buf)
        index = self._index + 1
        if index == size:
            index = 0
        self._index = index
        buf[index] = value
        out = index - self.delay
        return buf[out if out >= 0 else out + size]

    def get_state(self) -> list[float]:
        """The last ``delay`` samples, oldest first (those still to come out)."""
        buf, size = self._buffer, len(self._buffer)
        return [buf[(self._index - lag) % size] for lag in range(self.delay - 1, -1, -1)]

    def set_state(self, state: Sequence[float]) -> None:
        """Restore ``get_state`` output (oldest first)."""
        size = len(self._buffer)
        for lag, value in zip(range(len(state) - 1, -1, -1), state):
            self._buffer[(self._index - lag) % size] = float(value)
