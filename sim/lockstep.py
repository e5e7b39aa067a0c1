"""Pacing the simulated ECU's clock: free-running, or in lockstep with what the master consumed.

A real ECU's clock runs at real time whatever its master does. A dry run's simulator
runs faster than real time, and with a free-running clock (:class:`FreeRunningPacer`:
``speed`` simulated seconds per wall second) every host latency of the master (a file
write, an XCP round trip, a wait for the GIL) is multiplied by ``speed`` in ECU time.

In lockstep (:class:`LockstepPacer`) the clock may lead the ECU time the master has
*consumed* -- the last DAQ sample it took, reported through :meth:`LockstepGate.consumed`
-- by at most :attr:`LockstepGate.lead_s`. Within the lead the clock runs as fast as the
host allows (``speed`` is an upper bound: ``inf`` for none); beyond it, it keeps
advancing at real time (1x), never stops: a wait that consumes no DAQ (DAQ not started
or stopped, a safe state, an XCP timeout, a reconnect, an ECU reset or a silence) goes
on as on a real ECU. A host stall of ``w`` wall seconds then costs at most
``lead_s + w`` of ECU time, as on a real bench.

The gate is written by the master's thread (one float store: atomic under the GIL) and
read by the runner's; it compares on the XCP clock modulo its 32-bit wrap, the clock the
DAQ timestamps carry.

Example
-------
>>> gate = LockstepGate(lead_s=0.3)
>>> gate.consumed(1.0)
>>> round(gate.headroom_s(daq_clock_us=1_100_000), 6)
0.2
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass

DEFAULT_LEAD_S = 0.09
"""How far (ECU seconds) the clock may lead the consumed DAQ: three dry-run DAQ blocks of
0.03 s (``benchctl.sweep.wiring.lockstep_timing``), so the stream's pipeline (slave ->
pyxcp -> buffer -> consumer -> sweep) always holds a full block the consumer can take
without waiting for its wall-clock flush, and a decision lands about as late in ECU time
as on a real bench (whose stream hands samples over every 50 ms)."""

REAL_TIME = 1.0
"""The clock's speed beyond the lead: simulated seconds per wall second."""

TIMESTAMP_MODULUS_US = 1 << 32
"""The XCP clock wraps at 2**32 us (4-byte DAQ timestamps)."""


class LockstepGate:
    """The ECU time the master has consumed, and how far the simulated clock may lead it.

    Parameters
    ----------
    lead_s : float
        Largest lead of the simulated clock over the consumed ECU time, seconds (> 0).

    Raises
    ------
    ValueError
        If ``lead_s`` is not a positive finite number.
    """

    def __init__(self, lead_s: float = DEFAULT_LEAD_S) -> None:
        if not (math.isfinite(lead_s) and lead_s > 0):
            raise ValueError(f"lead_s must be > 0 and finite, not {lead_s}")
        self.lead_s = float(lead_s)
        self._consumed_us: int | None = None
        self._held = False

    def hold(self, held: bool) -> None:
        """The master works without taking DAQ (an XCP command, a file written): while
        held the clock gets no headroom and runs at real time, as a real ECU's does while
        its master works; released, it may lead the consumed DAQ again.

        Without it a host latency of ``w`` wall seconds cost ``min(lead_s, speed * w)`` of
        ECU time: a calibration write's 10-20 ms at 20x took 0.2-0.3 s (the master's own
        work between blocks still may, within the lead).
        """
        self._held = bool(held)

    @contextlib.contextmanager
    def holding(self) -> Iterator[None]:
        """:meth:`hold` for the duration of a ``with`` block."""
        self.hold(True)
        try:
            yield
        finally:
            self.hold(False)

    @property
    def held(self) -> bool:
        """Whether the master said it works without taking DAQ (:meth:`hold`)."""
        return self._held

    def consumed(self, ecu_time_s: float) -> None:
        """The master took the DAQ sample stamped ``ecu_time_s`` (its unwrapped ECU time)."""
        self._consumed_us = round(ecu_time_s * 1e6) % TIMESTAMP_MODULUS_US

    @property
    def consumed_s(self) -> float | None:
        """The last consumed ECU time modulo the clock's wrap, seconds; None before any."""
        consumed = self._consumed_us
        return None if consumed is None else consumed * 1e-6

    def headroom_s(self, daq_clock_us: int) -> float:
        """ECU seconds the clock may still run ahead of real time from ``daq_clock_us``.

        Parameters
        ----------
        daq_clock_us : int
            The XCP clock now (what a DAQ sample taken now would be stamped), any width.

        Returns
        -------
        float
            ``consumed + lead - now`` (negative when the lead is used up); ``-inf``
            before anything was consumed and while :meth:`held`.
        """
        consumed = self._consumed_us
        if consumed is None or self._held:
            return -math.inf
        ahead_us = (daq_clock_us - consumed) % TIMESTAMP_MODULUS_US
        if ahead_us >= TIMESTAMP_MODULUS_US // 2:
            ahead_us -= TIMESTAMP_MODULUS_US  # the master is ahead of this clock (a reset)
        return self.lead_s - ahead_us * 1e-6


@dataclass
class FreeRunningPacer:
    """``speed`` simulated seconds per wall second from the (re)start, catching up when late.

    Attributes
    ----------
    speed : float
        Simulated seconds per wall second; ``inf``: as fast as possible.
    tick_s : float
        Simulated seconds per base tick.
    """

    speed: float
    tick_s: float
    _wall_start_s: float = 0.0
    _start_ticks: int = 0

    def restart(self, wall_s: float, ticks: int) -> None:
        """Pace from now: ``ticks`` run at wall time ``wall_s``."""
        self._wall_start_s, self._start_ticks = wall_s, ticks

    def due(self, wall_s: float, ticks: int, daq_clock_us: int) -> int:
        """Ticks due at ``wall_s`` with ``ticks`` run (``daq_clock_us`` unused)."""
        target = int((wall_s - self._wall_start_s) * self.speed / self.tick_s)
        return target - (ticks - self._start_ticks)

    def wait_s(self, wall_s: float, ticks: int) -> float:
        """Wall seconds until the next tick is due."""
        return self._wall_start_s + (ticks - self._start_ticks + 1) * self.tick_s / self.speed - wall_s


@dataclass
class LockstepPacer:
    """The clock within ``gate.lead_s`` of the consumed DAQ, at most ``speed``, at least 1x.

    Attributes
    ----------
    gate : LockstepGate
    speed : float
        Upper bound, simulated seconds per wall second; ``inf``: none.
    tick_s : float
        Simulated seconds per base tick.
    """

    gate: LockstepGate
    speed: float
    tick_s: float
    _wall_s: float = 0.0
    _target_ticks: float = 0.0

    def restart(self, wall_s: float, ticks: int) -> None:
        """Pace from now: ``ticks`` run at wall time ``wall_s``."""
        self._wall_s, self._target_ticks = wall_s, float(ticks)

    def due(self, wall_s: float, ticks: int, daq_clock_us: int) -> int:
        """Ticks due at ``wall_s`` with ``ticks`` run and the XCP clock at ``daq_clock_us``.

        The target advances by real time since the last call at least, by ``speed`` times
        it at most, and within that as far as the gate's headroom allows.
        """
        elapsed_s = max(0.0, wall_s - self._wall_s)
        self._wall_s = wall_s
        target = self._target_ticks
        floor = target + elapsed_s * REAL_TIME / self.tick_s
        ceiling = math.inf if math.isinf(self.speed) else target + elapsed_s * self.speed / self.tick_s
        allowed = ticks + self.gate.headroom_s(daq_clock_us) / self.tick_s
        self._target_ticks = target = max(floor, min(ceiling, allowed))
        return int(target + 1e-9) - ticks

    def wait_s(self, wall_s: float, ticks: int) -> float:
        """Wall seconds until the next tick is due at real time (the gate may open sooner)."""
        return (ticks + 1 - self._target_ticks) * self.tick_s / REAL_TIME


Pacer = FreeRunningPacer | LockstepPacer

__all__ = ["DEFAULT_LEAD_S", "FreeRunningPacer", "LockstepGate", "LockstepPacer", "Pacer"]
