"""Reconnecting to an ECU and telling whether it was reset meanwhile (pure parts).

An ECU reset (a reboot) stops DAQ, ends the XCP session and puts every calibration back
at its boot value. After a reconnect benchctl knows it by two signs:

- a calibration it wrote (to something other than its original) reads back as the
  original again (:func:`reverted_calibrations`);
- the ECU clock (GET_DAQ_CLOCK) is behind the last ECU time seen before the link was
  lost (:func:`clock_jumped_back`).

:meth:`benchctl.ecu.session.EcuSession.reconnect` applies them and returns a
:class:`ReconnectResult`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

#: A clock behind the last time seen by more than this is a jump back, ns.
CLOCK_BACK_TOLERANCE_NS = 1_000_000

#: Pause between two reconnect attempts, s.
RECONNECT_PAUSE_S = 0.1


@dataclass(frozen=True)
class ReconnectResult:
    """What :meth:`EcuSession.reconnect` found.

    Attributes
    ----------
    reset_detected : bool
        The ECU was reset while the link was down (``reverted`` or ``clock_jumped_back``).
        Its calibrations are at boot values and DAQ is stopped: the sweep's results since
        the link was lost are not valid.
    attempts : int
        Transport open + CONNECT attempts made.
    elapsed_s : float
        Host wall time the reconnect took, s.
    reverted : tuple of str
        Calibrations benchctl wrote that read back as their originals.
    clock_jumped_back : bool
        The ECU clock read after CONNECT is behind the last ECU time seen before.
    values : mapping name -> float
        Every written calibration as read after the reconnect (physical).
    daq_stopped : bool
        A DAQ stream was running and has been stopped (ended on the host, STOP sent to
        the ECU); start a new one with :meth:`EcuSession.start_daq`.
    """

    reset_detected: bool
    attempts: int
    elapsed_s: float
    reverted: tuple[str, ...] = ()
    clock_jumped_back: bool = False
    values: Mapping[str, float] = field(default_factory=dict)
    daq_stopped: bool = False

    def to_dict(self) -> dict[str, object]:
        """JSON-ready mapping."""
        return {"reset_detected": self.reset_detected, "attempts": self.attempts,
                "elapsed_s": self.elapsed_s, "reverted": list(self.reverted),
                "clock_jumped_back": self.clock_jumped_back, "values": dict(self.values),
                "daq_stopped": self.daq_stopped}


def reverted_calibrations(now: Mapping[str, bytes], written: Mapping[str, bytes],
                          originals: Mapping[str, bytes]) -> tuple[str, ...]:
    """Names whose bytes read now are their original's although benchctl wrote something else.

    Parameters
    ----------
    now : mapping name -> bytes
        Raw bytes read after the reconnect.
    written : mapping name -> bytes
        The last bytes benchctl wrote (restores included).
    originals : mapping name -> bytes
        The bytes read before the first write.

    Returns
    -------
    tuple of str
        In the order of ``written``. A name last written with its original is never listed.
    """
    return tuple(name for name, data in written.items()
                 if data != originals.get(name) and now.get(name) == originals.get(name))


def clock_jumped_back(before_ns: int | None, raw_after_ns: int | None, wrap_ns: int | None,
                      elapsed_s: float = 0.0) -> bool:
    """Whether an ECU clock reading is behind the last ECU time seen.

    Parameters
    ----------
    before_ns : int or None
        Last (unwrapped) ECU time seen before the link was lost.
    raw_after_ns : int or None
        Clock read after reconnecting, converted to ns, not unwrapped.
    wrap_ns : int or None
        Period of the clock counter; a difference is judged modulo it, within half of it.
    elapsed_s : float
        Host time between the two readings, s. A counter that may have wrapped meanwhile
        (``wrap_ns`` under ``4 * elapsed_s``, e.g. 32 bits of 1 ns) tells nothing.

    Returns
    -------
    bool
        False when either time is unknown or the counter is too short to tell.
    """
    if before_ns is None or raw_after_ns is None:
        return False
    if wrap_ns and wrap_ns < 4 * elapsed_s * 1e9:
        return False
    step = int(raw_after_ns) - int(before_ns)
    if wrap_ns:
        half = wrap_ns // 2
        step = (step + half) % wrap_ns - half
    return step < -CLOCK_BACK_TOLERANCE_NS
